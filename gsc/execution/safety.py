"""What must hold before anything is sent to a robot: the calibration, the workspace, the dry run.

`RobotCalibration` (a JSON file, see `assets/calibration/robot_identity.json`) holds the
world-to-robot-base transform, the flange-to-tool offset and the workspace the tool point must
stay in. `check_scripts` tests every waypoint of every motion script against it before the
first motion is sent; `dry_run` runs the whole plan in the PyBullet table world first, so what is
sent is exactly what was simulated.

Why checking waypoints is enough: each move is a straight line of the tool point, and the box,
the half-space above the minimum height, the ball of the reach limit are convex, so a line
between two allowed points stays allowed. The one region that is not convex (the keep-out
cylinder around the base axis) is checked along each line as well.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsc.execution.base import SafetyRefusal
from gsc.perception.calibration import read_pose
from gsc.world.motion import TRANSIT, Gripper, Move, MotionScript
from gsc.world.poses import Pose, top_down, up_vector
from gsc.world.primitives import PRIMITIVES, Outcome, PrimitiveError
from gsc.world.robot import MAX_WIDTH
from gsc.world.scene import Scene, SceneError
from gsc.world.sim import TableWorld
from gsc.world.skeleton import Step

SCHEMA = 1
# The tool point of the simulated Panda (`panda_grasptarget` in pybullet_data's panda.urdf): the hand
# sits on the flange turned by -pi/4 about z, and the tool point is 0.105 m beyond it along z.
FLANGE_TO_TOOL = Pose.make((0.0, 0.0, 0.105), (math.cos(-math.pi / 8), 0.0, 0.0, math.sin(-math.pi / 8)))
# Where the tool goes before the overhead camera takes an image (world frame, pointing down): pulled back
# over the base and raised, so the arm stands outside the camera's view of the table (docs/robot.md).
PERCEPTION_POSE = Pose.make((0.15, 0.0, 0.55), top_down(0.0))


@dataclass(frozen=True)
class Workspace:
    """Where the tool point may go, in the world frame (metres); reach and keep-out are about the robot base."""

    low: tuple[float, float, float] = (0.05, -0.55, 0.0)
    high: tuple[float, float, float] = (0.85, 0.55, 0.70)
    min_z: float = 0.010  # the fingertips reach 7 mm below the tool point: this keeps them 3 mm off the table
    max_reach: float = 0.85  # distance of the tool point from the base origin
    min_radius: float = 0.12  # horizontal distance from the base axis (the robot's own column)
    max_tilt_deg: float = 30.0  # the tool's z axis may lean at most this far from pointing straight down

    def problem(self, pose: Pose, base: Pose) -> str | None:
        """Why the tool may not be at `pose` (world frame), or None. `base` maps world to base coordinates."""
        p = pose.p
        if not np.all(np.isfinite(p)):
            return f"position {p.tolist()} is not finite"
        lo, hi = np.array(self.low), np.array(self.high)
        for axis, name in enumerate("xyz"):
            if not lo[axis] <= p[axis] <= hi[axis]:
                return f"{name} = {p[axis]:.3f} m is outside the workspace box [{lo[axis]:.3f}, {hi[axis]:.3f}]"
        if p[2] < self.min_z:
            return f"z = {p[2]:.3f} m is below the minimum height {self.min_z:.3f} m"
        b = base.transform(p)
        if np.linalg.norm(b) > self.max_reach:
            return f"{np.linalg.norm(b):.3f} m from the robot base, beyond the reach limit {self.max_reach:.3f} m"
        if math.hypot(b[0], b[1]) < self.min_radius:
            return f"{math.hypot(b[0], b[1]):.3f} m from the base axis, inside the keep-out radius {self.min_radius:.3f} m"
        tool_z = up_vector(pose.orientation)  # straight down is (0, 0, -1)
        tilt = math.degrees(math.acos(float(np.clip(-tool_z[2], -1.0, 1.0))))
        if tilt > self.max_tilt_deg:
            return f"the tool leans {tilt:.0f} deg from pointing down (at most {self.max_tilt_deg:.0f})"
        return None

    def line_problem(self, a: Pose, b: Pose, base: Pose) -> str | None:
        """The keep-out cylinder is not convex: sample the line between two allowed waypoints."""
        pa, pb = base.transform(a.p), base.transform(b.p)
        for s in np.linspace(0.0, 1.0, 21):
            q = pa + s * (pb - pa)
            if math.hypot(q[0], q[1]) < self.min_radius:
                return f"the line passes {math.hypot(q[0], q[1]):.3f} m from the base axis (keep-out radius {self.min_radius:.3f} m)"
        return None


@dataclass(frozen=True)
class RobotCalibration:
    """`world_to_base` maps world coordinates to robot-base coordinates: p_base = world_to_base * p_world.
    `perception_pose` is the tool pose (world frame) the arm is moved to before the camera looks."""

    world_to_base: Pose = field(default_factory=Pose)
    flange_to_tool: Pose = FLANGE_TO_TOOL
    workspace: Workspace = field(default_factory=Workspace)
    perception_pose: Pose = PERCEPTION_POSE

    def to_base(self, pose: Pose) -> Pose:
        return self.world_to_base * pose

    def to_world(self, pose: Pose) -> Pose:
        return self.world_to_base.inverse() * pose

    def to_json(self) -> dict:
        w = self.workspace
        return {
            "schema": SCHEMA,
            "world_to_base": self.world_to_base.to_json(),
            "flange_to_tool": self.flange_to_tool.to_json(),
            "workspace": {"low": list(w.low), "high": list(w.high), "min_z": w.min_z, "max_reach": w.max_reach,
                          "min_radius": w.min_radius, "max_tilt_deg": w.max_tilt_deg},
            "perception_pose": self.perception_pose.to_json(),
        }

    @staticmethod
    def from_json(data: dict, where: str = "calibration") -> "RobotCalibration":
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a JSON object")
        if data.get("schema", SCHEMA) != SCHEMA:
            raise ValueError(f"{where}: schema {data.get('schema')!r} is not supported (this code reads {SCHEMA})")
        unknown = set(data) - {"schema", "world_to_base", "flange_to_tool", "workspace", "perception_pose", "comment"}
        if unknown:
            raise ValueError(f"{where}: unknown fields {sorted(unknown)}")
        ws = data.get("workspace", {})
        if not isinstance(ws, dict) or set(ws) - set(Workspace.__dataclass_fields__):
            raise ValueError(f"{where}.workspace: expected an object with fields {list(Workspace.__dataclass_fields__)}")
        try:
            workspace = Workspace(**{k: (tuple(float(x) for x in v) if isinstance(v, list) else float(v)) for k, v in ws.items()})
            base = read_pose(data.get("world_to_base", Pose().to_json()), f"{where}.world_to_base")
            tool = read_pose(data.get("flange_to_tool", FLANGE_TO_TOOL.to_json()), f"{where}.flange_to_tool")
            look = read_pose(data.get("perception_pose", PERCEPTION_POSE.to_json()), f"{where}.perception_pose")
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None
        if any(len(v) != 3 for v in (workspace.low, workspace.high)) or not np.all(np.array(workspace.low) < np.array(workspace.high)):
            raise ValueError(f"{where}.workspace: low and high must be three numbers each with low < high")
        if (problem := workspace.problem(look, base)) is not None:
            raise ValueError(f"{where}.perception_pose: {problem}")
        return RobotCalibration(base, tool, workspace, look)

    @staticmethod
    def load(path: str | Path) -> "RobotCalibration":
        path = Path(path)
        try:
            return RobotCalibration.from_json(json.loads(path.read_text()), str(path))
        except FileNotFoundError:
            raise ValueError(f"{path}: no such calibration file") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None


@dataclass(frozen=True)
class Violation:
    step: int  # 0-based
    command: int  # index in the step's script; -1 for the robot's start pose
    pose: Pose  # the waypoint, world frame
    problem: str

    def __str__(self) -> str:
        where = "the robot's current pose" if self.command < 0 else f"command {self.command + 1}"
        p = ", ".join(f"{v:.3f}" for v in self.pose.position)
        return f"step {self.step + 1}, {where} (tool at [{p}]): {self.problem}"


def check_scripts(scripts: Sequence[MotionScript], calibration: RobotCalibration, start: Pose | None = None) -> list[Violation]:
    """Every waypoint (and gripper width) of every script that the robot must not be sent; empty when all are safe.

    `start` is the tool's pose before the first script (world frame): the first line starts there.
    """
    ws, base = calibration.workspace, calibration.world_to_base
    out: list[Violation] = []
    prev = start
    if start is not None and (problem := ws.problem(start, base)):
        out.append(Violation(0, -1, start, problem))
    for i, script in enumerate(scripts):
        for j, cmd in enumerate(script.commands):
            if isinstance(cmd, Move):
                problem = ws.problem(cmd.pose, base) or (ws.line_problem(prev, cmd.pose, base) if prev is not None else None)
                if problem:
                    out.append(Violation(i, j, cmd.pose, problem))
                prev = cmd.pose
            elif isinstance(cmd, Gripper) and not 0.0 <= cmd.width <= MAX_WIDTH:
                out.append(Violation(i, j, prev or Pose(), f"gripper width {cmd.width:.3f} m is outside [0, {MAX_WIDTH}]"))
    return out


def look_script(calibration: RobotCalibration) -> MotionScript:
    """The one transit that takes the tool to the perception pose, out of the camera's way."""
    return MotionScript("look", (), (Move(calibration.perception_pose, TRANSIT),))


def check_look(world: TableWorld, scene: Scene, calibration: RobotCalibration) -> list[str]:
    """Why the tool may not go from `scene`'s tool pose to the perception pose (and back the same line):
    the workspace along the line, and the move run in simulation (contacts, falling short)."""
    script = look_script(calibration)
    problems = [v.problem for v in check_scripts([script], calibration, scene.tool)]
    world.reset(scene)
    record = world.run(script)
    touched = sorted(set().union(*record.contacts.values()) - {scene.held})
    if touched:
        problems.append(f"in simulation the arm touches {', '.join(touched)} on the way")
    if record.missed:
        problems.append(f"in simulation the tool stops {record.missed[0][1] * 100:.1f} cm short of it")
    return problems


@dataclass
class DryRun:
    outcomes: list[Outcome]  # one per step, in order
    failures: list[tuple[int, str]]  # (step, reason) of the steps that failed in simulation

    @property
    def scripts(self) -> list[MotionScript]:
        return [o.script for o in self.outcomes]  # type: ignore[misc]


def dry_run(world: TableWorld, scene: Scene, skeleton: Sequence[Step], actions: np.ndarray, allow_failure: bool = False) -> DryRun:
    """Run the whole plan in simulation; refuse (SafetyRefusal) when a step fails, unless `allow_failure`.

    With `allow_failure` a failed step is still sent as simulated and the next step starts from the
    scene the simulator left; a step that cannot even be compiled (a failed precondition) is refused.
    """
    outcomes, failures = [], []
    for i, step in enumerate(skeleton):
        try:
            out = PRIMITIVES[step.primitive].execute(world, scene, step.args, actions[i])
        except (PrimitiveError, SceneError) as e:
            raise SafetyRefusal(f"dry run: step {i + 1} ({step}) cannot run: {e}; nothing was sent to the robot") from None
        if not out.success:
            failures.append((i, out.reason))
            if not allow_failure:
                raise SafetyRefusal(
                    f"dry run: step {i + 1} ({step}) fails in simulation: {out.reason}; nothing was sent to the robot",
                    recover="re-plan, or override the dry run explicitly if the simulation is known to be wrong here",
                )
            if out.script is None:
                raise SafetyRefusal(f"dry run: step {i + 1} ({step}) has no motion to send: {out.reason}")
        outcomes.append(out)
        scene = out.scene
    return DryRun(outcomes, failures)
