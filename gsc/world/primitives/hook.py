"""pull(obj, hook) and push(obj, hook, rack): strokes of the held hook along the table.

Both work in the object's radial frame: origin at the object's centre, x pointing away from
the robot's base. Parameters (r, d, y, theta): the hook's origin is put down at (r, y - 0.01)
in that frame turned by theta (so at y = 0 the middle of the head lines up with the object),
with the hook's yaw equal to the frame's; then it slides a distance d along the radial
direction (negative: towards the base) and lifts off.

- pull: r in [-0.2, 0], d in [-0.4, -0.1]: the head comes down behind the object and drags it in.
- push: r in [-0.4, -0.2], d in [0.1, 0.4]: the head comes down in front and shoves it out.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.motion import APPROACH, RETREAT, STROKE, Move, MotionScript, Record
from gsc.world.poses import Pose, from_yaw
from gsc.world.primitives.base import Primitive, at_height, travel
from gsc.world.primitives.pick import hand_levels
from gsc.world.scene import Scene
from gsc.world.symbolic import SymbolicState

SLIDE_Z = O.HOOK_SIZE[2] / 2 + 0.005  # the hook's origin height while sliding: 5 mm above the table
HEAD_CENTRE_Y = sum(O.HOOK_HEAD_Y) / 2  # 0.01: the middle of the head in the hook frame
HEAD_INNER_X = O.HOOK_HEAD_X - O.HOOK_RADIUS  # 0.16: the head's face towards the handle
HEAD_OUTER_X = O.HOOK_HEAD_X + O.HOOK_RADIUS  # 0.20: the head's outside face
PULL_GAP = 0.025  # the heuristic sets the head down this far behind the object in a pull ...
PUSH_GAP = 0.04  # ... and this far in front of it in a push (more room: the arm is folded close to the base)
MIN_PROGRESS = 0.01  # the object must move at least this far in the stroke's direction
RACK_STILL = 0.02  # push: the rack may not move more than this
PULL_TARGET_RADIUS = 0.52  # the heuristic pulls objects in to about this radius (the hook's tail stays clear of the base)
PULL_THETA = 0.0  # the heuristic's hook yaw offset for a pull
PUSH_THETA = 0.0  # a push goes square: the head has to pass between the rack's legs
PULL_THETAS = tuple(math.radians(a) for a in (0, 15, -15, 30, -30, 45, -45))  # the yaws a pull heuristic tries, in order
PULL_ROOM = 0.02  # ... taking the first whose stroke keeps this clear of the others (else the clearest)
STROKE_SAMPLE = 0.02  # m between the poses a stroke's sweep is checked at


class HookStroke(Primitive):
    """The machinery shared by pull and push; `direction` is -1 (pull) or +1 (push)."""

    param_names = ("r", "d", "y", "theta")
    direction: int
    theta: float  # the heuristic's theta

    def symbolic_check(self, state: SymbolicState, args) -> str | None:
        hook = args[1]
        if state.held != hook:
            return f"{self.name} needs {hook} in the hand (it holds {state.held or 'nothing'})"
        if args[0] in state.under:
            return f"{args[0]} is under the rack"
        return None

    def radial_frame(self, scene: Scene, obj: str, theta: float) -> Pose:
        x, y, _ = scene.get(obj).pose.position
        return Pose.from_xyz_yaw(x, y, 0.0, math.atan2(y, x) + theta)

    def hook_poses(self, scene: Scene, obj: str, physical: np.ndarray) -> tuple[Pose, Pose]:
        """The hook's pose where it is set down and where the stroke ends."""
        r, d, y, theta = physical
        frame = self.radial_frame(scene, obj, theta)
        start = frame.transform((r, y - HEAD_CENTRE_Y, 0.0))
        start[2] = SLIDE_Z
        x0, y0, _ = scene.get(obj).pose.position
        radial = np.array([x0, y0, 0.0]) / max(math.hypot(x0, y0), 1e-9)
        orientation = from_yaw(frame.yaw)
        return Pose.make(start, orientation), Pose.make(start + d * radial, orientation)

    withdraws: bool = False  # slide back to the start before lifting (a push ends with the head under the rack)

    def tool_poses(self, scene: Scene, obj: str, physical: np.ndarray, held: Pose | None = None) -> tuple[Pose, Pose]:
        """The tool's pose where the hook is set down and where the stroke ends (`held`: the hook's
        pose in the tool frame, default the scene's grasp)."""
        to_tool = (scene.grasp.offset if held is None else held).inverse()
        return tuple(p * to_tool for p in self.hook_poses(scene, obj, physical))

    def compile(self, scene: Scene, args, physical: np.ndarray) -> MotionScript:
        start, end = self.tool_poses(scene, args[0], physical)
        leave = start if self.withdraws else end
        cmds = [
            *travel(scene, at_height(start, O.LIFT_Z)),
            Move(start, APPROACH),
            Move(end, STROKE),
            *([Move(start, RETREAT)] if self.withdraws else []),
            Move(at_height(leave, O.LIFT_Z), RETREAT),
        ]
        return MotionScript(self.name, tuple(args), tuple(cmds))

    collision_words = "the hook came down on"

    def judge(self, before: Scene, after: Scene, record: Record, args, physical: np.ndarray) -> str | None:
        obj, hook = args[0], args[1]
        if after.held != hook:
            return f"{hook} slipped out of the hand"
        if not P.upright(after, obj):
            return f"{obj} fell over"
        progress = self.direction * (P.radius(after.get(obj)) - P.radius(before.get(obj)))
        if progress < MIN_PROGRESS:
            return f"{obj} moved {progress * 100:.1f} cm {'in' if self.direction < 0 else 'out'} (needs 1 cm)"
        return self.judge_result(before, after, args)

    def judge_result(self, before: Scene, after: Scene, args) -> str | None:
        return None

    def clearance(self, scene: Scene, args, physical: np.ndarray, held: Pose | None = None, end=None) -> float:
        """How close (m, seen from above) the stroke comes to the objects it should leave alone: the
        hook's bars and the hand holding it (`held`: the hook's pose in the tool frame, default the
        scene's grasp) at every `STROKE_SAMPLE` from where the hook is set down to where the stroke
        ends, and the stroked object on its way to `end` (xyz; default: carried the whole stroke),
        against everything at their heights (a push's rack only by its legs: the head goes in under
        its top)."""
        obj, hook = scene.get(args[0]), scene.get(args[1])
        held = scene.grasp.offset if held is None else held
        start, stop = self.hook_poses(scene, obj.name, physical)
        travel = np.subtract(stop.position, start.position)
        a = np.array(obj.pose.position)
        b = a + travel if end is None else np.asarray(end, dtype=float)  # the stroke runs level
        f = np.linspace(0.0, 1.0, max(2, int(np.ceil(np.linalg.norm(travel) / STROKE_SAMPLE)) + 1))[:, None]
        hook_path, obj_path = (start.position + f * travel)[:, :2], (a + f * (b - a))[:, :2]  # (S, 2)
        # nothing turns along the stroke: each part is its shape at the origin, turned, carried along its path
        turned = Pose.make(np.zeros(3), start.orientation)
        hook_top = start.position[2] + O.HOOK_SIZE[2] / 2
        levels = [(F.Sweep.along(r, hook_path), 0.0, hook_top) for r in P.shapes(replace(hook, pose=turned))]
        hand = zip(hand_levels(turned * held.inverse()), hand_levels(Pose.make(start.position, start.orientation) * held.inverse()))
        levels += [(F.Sweep.along(r, hook_path), low, high) for (r, _, _), (_, low, high) in hand]  # heights at the real pose
        carried = replace(obj, pose=Pose.make(np.zeros(3), obj.pose.orientation))
        levels += [(F.Sweep.along(r, obj_path), 0.0, P.top_z(obj)) for r in P.shapes(carried)]
        legs = [leg for name in args[2:] for leg in P.legs(scene.get(name))]  # a push's rack
        low = [sweep for sweep, _, high in levels if high < O.RACK_CLEARANCE]  # what passes under its top
        return min(P.nearest(levels, [o for o in scene.objects if o.name not in args]), F.nearest([(s, leg) for s in low for leg in legs]))

    def heuristic(self, scene: Scene, args, rng: np.random.Generator) -> np.ndarray:
        return self.unscale(self.stroke(scene, args, self.theta))

    def stroke(self, scene: Scene, args, theta: float) -> np.ndarray:
        """The heuristic's physical parameters with the hook turned by theta."""
        o = scene.get(args[0])
        heading = self.radial_frame(scene, args[0], theta).yaw
        depth = P.footprint(o).extent_along((np.cos(heading), np.sin(heading)))  # half the object along the hook's axis
        return np.array([self.reach(depth), self.distance(scene, args), self.lateral(scene, args), theta])

    def lateral(self, scene: Scene, args) -> float:
        return 0.0


class Pull(HookStroke):
    name = "pull"
    arg_kinds = (("box",), ("hook",))
    low = (-0.2, -0.4, -0.05, -math.pi / 2)
    high = (0.0, -0.1, 0.05, math.pi / 2)
    moves = (0, 1)
    direction = -1
    theta = PULL_THETA

    def symbolic_apply(self, state: SymbolicState, args) -> SymbolicState:
        return state.moved(args[0], beyond=False)

    def judge_result(self, before: Scene, after: Scene, args) -> str | None:
        if not P.inworkspace(after, args[0]):
            return f"{args[0]} is still outside the workspace"
        return None

    def heuristic(self, scene: Scene, args, rng: np.random.Generator) -> np.ndarray:
        """Square to the object unless the hand or the handle would sweep over a bystander on the way
        in: then the first of `PULL_THETAS` that keeps `PULL_ROOM` clear, or failing all, the clearest."""
        best, room = None, -1.0
        for theta in PULL_THETAS:
            physical = self.stroke(scene, args, theta)
            c = self.clearance(scene, args, physical) if scene.grasp else math.inf
            if c >= PULL_ROOM:
                return self.unscale(physical)
            if c > room:
                best, room = physical, c
        return self.unscale(best)

    @staticmethod
    def reach(depth: float) -> float:
        return depth + PULL_GAP - HEAD_INNER_X  # the head's inside face just behind the object

    @staticmethod
    def distance(scene: Scene, args) -> float:
        return -(P.radius(scene.get(args[0])) - PULL_TARGET_RADIUS)


class Push(HookStroke):
    name = "push"
    arg_kinds = (("box",), ("hook",), ("rack",))
    low = (-0.4, 0.1, -0.05, -math.pi / 2)
    high = (-0.2, 0.4, 0.05, math.pi / 2)
    moves = (0, 1)
    direction = 1
    withdraws = True
    theta = PUSH_THETA

    def symbolic_apply(self, state: SymbolicState, args) -> SymbolicState:
        return state.moved(args[0], under=True, beyond=args[2] in state.beyond)

    def judge_result(self, before: Scene, after: Scene, args) -> str | None:
        obj, rack = args[0], args[2]
        shift, turn = before.get(rack).pose.distance(after.get(rack).pose)
        if shift > RACK_STILL or turn > math.radians(5):
            return f"{rack} was moved ({shift * 100:.1f} cm)"
        if not P.under(after, obj, rack):
            return f"{obj} did not end up under {rack}"
        return None

    @staticmethod
    def reach(depth: float) -> float:
        return -(depth + PUSH_GAP + HEAD_OUTER_X)  # the head's outside face just in front of the object

    def lateral(self, scene: Scene, args) -> float:
        """Shift the head sideways onto the rack's centre line: it is 0.20 wide and the opening 0.30."""
        frame = self.radial_frame(scene, args[0], self.theta)
        local = frame.inverse().transform(scene.get(args[2]).pose.position)
        return float(np.clip(local[1], self.low[2], self.high[2]))

    @staticmethod
    def distance(scene: Scene, args) -> float:
        o, rack = scene.get(args[0]), scene.get(args[2])
        radial = np.array(o.pose.position[:2]) / max(P.radius(o), 1e-9)
        return float(np.dot(rack.pose.position[:2], radial)) - P.radius(o)  # bring it to the rack's middle
