"""What every primitive shares: parameter scaling, argument checks, execution and the common failure tests.

A primitive is described and compiled here without the simulator: `execute` runs it in whatever
`TableWorld` it is handed, so the skill models and the planner load without PyBullet."""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gsc.world import objects as O
from gsc.world.motion import RETREAT, TRANSIT, Move, MotionScript, Record
from gsc.world.panda import TOOL_YAW_AT_ZERO
from gsc.world.poses import Pose, from_yaw, heading, multiply, wrap_angle
from gsc.world.scene import Scene
from gsc.world.symbolic import SymbolicState

if TYPE_CHECKING:
    from gsc.world.sim import TableWorld

ARC_STEP = 0.5  # rad of azimuth between via points of a transit
ARC_MIN_RADIUS = 0.40  # m: transits keep this far from the base axis
WRIST_STEP = math.pi / 3  # rad of heading change between via points
DISTURB_TRANSLATION = 0.05  # an object that is not an argument may not move more than this (m) ...
DISTURB_ROTATION = math.radians(5.0)  # ... or turn more than this
HEURISTIC_NOISE = 0.05  # std of the noise added to heuristic actions, in normalised units
UNIFORM_FRACTION = 0.1  # share of uniform actions in the data-collection mix


class PrimitiveError(ValueError):
    """Parameters or arguments a primitive cannot take at all (wrong shape, NaN, unknown object)."""


def failure_cause(reason: str) -> str:
    """A failure reason with its numbers taken out, so that failures group by what went wrong."""
    return re.sub(r"-?\d+(\.\d+)?", "#", reason)[:80]


@dataclass(frozen=True)
class Outcome:
    success: bool
    reason: str  # empty on success; else what went wrong, in words
    scene: Scene  # the world after the step (the input scene when it never ran)
    script: MotionScript | None = None
    record: Record | None = None
    contact: tuple[float, float, float] | None = None  # where the collision the reason names happened (world)


class Primitive(ABC):
    """A parameterised skill. Subclasses fill in the class attributes and the abstract methods."""

    name: str
    arg_kinds: tuple[tuple[str, ...], ...]  # allowed kinds, per argument
    param_names: tuple[str, str, str, str]
    low: tuple[float, float, float, float]
    high: tuple[float, float, float, float]
    moves: tuple[int, ...]  # the arguments whose pose this skill changes (the end effector always does)
    settles: bool = True  # let the world come to rest before judging

    # --- parameters -------------------------------------------------------------------------------

    def scale(self, params) -> np.ndarray:
        """Normalised parameters in [-1, 1] -> physical values (clipped into range first)."""
        p = np.asarray(params, dtype=float)
        if p.shape != (4,):
            raise PrimitiveError(f"{self.name} takes 4 parameters, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise PrimitiveError(f"{self.name} parameters must be finite, got {p.tolist()}")
        lo, hi = np.array(self.low), np.array(self.high)
        return lo + (np.clip(p, -1.0, 1.0) + 1.0) / 2.0 * (hi - lo)

    def unscale(self, physical) -> np.ndarray:
        lo, hi = np.array(self.low), np.array(self.high)
        return np.clip(2.0 * (np.asarray(physical, dtype=float) - lo) / (hi - lo) - 1.0, -1.0, 1.0)

    def sample(self, scene: Scene, args, rng: np.random.Generator, uniform: bool | None = None) -> np.ndarray:
        """A data-collection action: the heuristic plus N(0, 0.05) noise, or (10% of the time) uniform."""
        if uniform is None:
            uniform = rng.random() < UNIFORM_FRACTION
        if uniform:
            return rng.uniform(-1.0, 1.0, 4)
        return np.clip(self.heuristic(scene, args, rng) + rng.normal(0.0, HEURISTIC_NOISE, 4), -1.0, 1.0)

    # --- arguments --------------------------------------------------------------------------------

    def check_args(self, kinds: dict[str, str], args) -> str | None:
        """Arity, existence and kinds; `kinds` maps object names (the table included) to kinds."""
        sig = ", ".join("|".join(k) for k in self.arg_kinds)
        if len(args) != len(self.arg_kinds):
            return f"{self.name} takes {len(self.arg_kinds)} argument(s) ({sig}), got {len(args)}"
        for i, (a, allowed) in enumerate(zip(args, self.arg_kinds)):
            if a not in kinds:
                return f"no object named {a!r} in the scene"
            if kinds[a] not in allowed:
                return f"argument {i + 1} of {self.name} must be a {' or '.join(allowed)}; {a} is a {kinds[a]}"
        if len(set(args)) != len(args):
            return f"{self.name} needs distinct arguments, got {list(args)}"
        return None

    # --- provided by each primitive ---------------------------------------------------------------

    collision_words = "collided with"  # how a contact on the way down is reported

    def may_touch(self, args) -> set[str]:
        """What the robot and its load may touch on the way down (the table always)."""
        return set()

    @abstractmethod
    def symbolic_check(self, state: SymbolicState, args) -> str | None:
        """Why the step cannot run in this symbolic state, or None."""

    @abstractmethod
    def symbolic_apply(self, state: SymbolicState, args) -> SymbolicState:
        """The symbolic state after the step."""

    def precondition(self, scene: Scene, args) -> str | None:
        """Geometric preconditions on a concrete scene (beyond the symbolic ones)."""
        return None

    @abstractmethod
    def compile(self, scene: Scene, args, physical: np.ndarray) -> MotionScript:
        """The motion script that carries out the step with these physical parameters."""

    @abstractmethod
    def judge(self, before: Scene, after: Scene, record: Record, args, physical: np.ndarray) -> str | None:
        """The failure reason, or None for success."""

    @abstractmethod
    def heuristic(self, scene: Scene, args, rng: np.random.Generator) -> np.ndarray:
        """A sensible action in normalised units (data collection adds noise to it)."""

    # --- execution --------------------------------------------------------------------------------

    def execute(self, world: TableWorld, scene: Scene, args, params, script: MotionScript | None = None) -> Outcome:
        """Run the step from `scene` in `world` and judge it. `script`: motions compiled beforehand, run
        instead of the ones `params` give from `scene` (a blind replay of a rehearsal's)."""
        args = tuple(args)
        reason = self.check_args(SymbolicState.of(scene).kinds, args)
        if reason:
            raise PrimitiveError(reason)
        physical = self.scale(params)
        reason = self.symbolic_check(SymbolicState.of(scene), args) or self.precondition(scene, args)
        if reason:
            return Outcome(False, f"precondition: {reason}", scene)
        script = self.compile(scene, args, physical) if script is None else script
        world.reset(scene)
        record = world.run(script)
        if self.settles:
            world.settle()
        after = world.read()
        if world.lost:
            return Outcome(False, f"physics blew up: {', '.join(world.lost)} left the world", after, script, record)
        collision = collisions(record, "approach", self.may_touch(args), self.collision_words)
        reason = (
            collision
            or reach_failure(record)
            or self.judge(scene, after, record, args, physical)
            or disturbance(scene, after, keep=args)
        )
        contact = collision_point(record, "approach", self.may_touch(args)) if collision else None
        return Outcome(reason is None, reason or "", after, script, record, contact)


# --- shared helpers -------------------------------------------------------------------------------


def reach_failure(record: Record) -> str | None:
    for phase, err in record.missed:
        if phase in ("approach", "stroke"):
            return f"the tool stopped {err * 100:.1f} cm short of its {phase} target"
    return None


def disturbance(before: Scene, after: Scene, keep) -> str | None:
    """An object that is not an argument moved more than 5 cm or turned more than 5 degrees."""
    for o in before.objects:
        if o.name in keep:
            continue
        d, a = o.pose.distance(after.get(o.name).pose)
        if d > DISTURB_TRANSLATION or a > DISTURB_ROTATION:
            return f"{o.name} was disturbed (moved {d * 100:.1f} cm, turned {math.degrees(a):.1f} deg)"
    return None


def _hits(record: Record, phase: str, allowed) -> list[str]:
    return sorted(record.touched(phase) - set(allowed))


def collisions(record: Record, phase: str, allowed, words: str = "collided with") -> str | None:
    hit = _hits(record, phase, allowed)
    return f"{words} {', '.join(hit)} during the {phase}" if hit else None


def collision_point(record: Record, phase: str, allowed) -> tuple[float, float, float] | None:
    """Where the first object `collisions` names was touched."""
    hit = _hits(record, phase, allowed)
    return record.point(phase, hit[0]) if hit else None


def lift_first(scene: Scene) -> list[Move]:
    """A move straight up to lift height when the tool starts low (primitives begin in free space)."""
    t = scene.tool
    if t.position[2] >= O.LIFT_Z - 0.05:
        return []
    return [Move(Pose.make((t.position[0], t.position[1], O.LIFT_Z), t.orientation), RETREAT)]


def travel(scene: Scene, goal: Pose) -> list[Move]:
    """From wherever the tool is to `goal` (at lift height) through free space.

    Two things a straight line gets wrong are avoided with explicit via points:
    - far-apart poses are joined by an arc around the robot's base (never closer to its axis than
      ARC_MIN_RADIUS): a line between the two sides of the table passes next to the base axis;
    - the wrist turns the way that stays inside joint 7's range: the heading is interpolated in
      "wrist coordinates" (heading minus the arm's azimuth minus pi/4, about joint 7's angle),
      where the shortest rotation could run into the joint limit.
    """
    moves = lift_first(scene)
    start = moves[-1].pose if moves else scene.tool
    a0, a1 = (math.atan2(p.position[1], p.position[0]) for p in (start, goal))
    r0, r1 = (math.hypot(p.position[0], p.position[1]) for p in (start, goal))
    turn = wrap_angle(a1 - a0)
    w0, w1 = (wrap_angle(heading(p.orientation) - a - TOOL_YAW_AT_ZERO) for p, a in ((start, a0), (goal, a1)))
    spin = turn + (w1 - w0)  # heading change: the arm's turn plus the wrist's, never across the wrist's +-pi
    n = max(int(abs(turn) // ARC_STEP), int(abs(spin) // WRIST_STEP))
    for k in range(1, n + 1):
        s = k / (n + 1)
        a, r = a0 + s * turn, max(ARC_MIN_RADIUS, r0 + s * (r1 - r0))
        z = start.position[2] + s * (goal.position[2] - start.position[2])
        orientation = multiply(from_yaw(s * spin), start.orientation)  # turn about world z only
        moves.append(Move(Pose.make((r * math.cos(a), r * math.sin(a), z), orientation), TRANSIT))
    moves.append(Move(goal, TRANSIT))
    return moves


def at_height(pose: Pose, z: float) -> Pose:
    return Pose.make((pose.position[0], pose.position[1], z), pose.orientation)
