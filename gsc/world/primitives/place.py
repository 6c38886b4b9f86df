"""place(obj, target): put the held object down, upright, on the table or on a rack.

Parameters (x, y, z, yaw): where the object's centre goes on the target's footprint (table:
world x in [0.28, 0.70], y in [-0.45, 0.45]; rack: its top, x in +-0.11, y in +-0.16 in the
rack's frame), the height of the object's bottom above the target's top when released
(0 .. 0.1 m), and the object's yaw relative to the target's (-pi/2 .. pi/2). Because the
footprint depends on the target, x and y stay fractions in [-1, 1] after `scale`; the mapping
onto the target happens in `object_pose`.
"""

from __future__ import annotations

import math

import numpy as np

from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.motion import APPROACH, RETREAT, Gripper, Move, MotionScript, Record
from gsc.world.panda import MAX_WIDTH
from gsc.world.poses import Pose, from_yaw
from gsc.world.primitives.base import Primitive, at_height, travel
from gsc.world.primitives.pick import hand_levels
from gsc.world.scene import Scene
from gsc.world.symbolic import SymbolicState

RELEASE_Z = 0.01  # the heuristic lets go this far above the target
RACK_X = (-O.RACK_SIZE[0] / 2, O.RACK_SIZE[0] / 2)
RACK_Y = (-O.RACK_SIZE[1] / 2, O.RACK_SIZE[1] / 2)
TABLE_REGION_X = (0.40, 0.66)  # where the heuristic puts an object's centre on the table ...
TABLE_REGION_Y = (-0.38, 0.38)
TABLE_REGION_RADIUS = 0.66  # ... inside the workspace
RACK_MARGIN = 0.01  # and on a rack, this far inside its edges
MAX_TRIES = 80


class Place(Primitive):
    name = "place"
    arg_kinds = (("box", "hook"), ("table", "rack"))
    param_names = ("x", "y", "z", "yaw")
    low = (-1.0, -1.0, 0.0, -math.pi / 2)
    high = (1.0, 1.0, 0.1, math.pi / 2)
    moves = (0,)

    def symbolic_check(self, state: SymbolicState, args) -> str | None:
        obj, target = args
        if state.held != obj:
            return f"{obj} is not in the hand (it holds {state.held or 'nothing'})"
        return None

    def symbolic_apply(self, state: SymbolicState, args) -> SymbolicState:
        obj, target = args
        return state.holding(None).moved(obj, beyond=False, under=False, support=target)

    def footprint_range(self, scene: Scene, target: str) -> tuple[tuple[float, float], tuple[float, float]]:
        if scene.get(target).kind == "rack":
            return RACK_X, RACK_Y
        return O.PLACE_X, O.PLACE_Y

    def target_frame(self, scene: Scene, target: str) -> Pose:
        """The frame the footprint's x and y are in: a rack's own (level, at its top's height 0), the world for the table."""
        t = scene.get(target)
        return Pose.from_xyz_yaw(*t.pose.position[:2], 0.0, t.pose.yaw) if t.kind == "rack" else Pose()

    def object_pose(self, scene: Scene, obj: str, target: str, physical: np.ndarray) -> Pose:
        """Where the placed object's origin goes."""
        (x0, x1), (y0, y1) = self.footprint_range(scene, target)
        u, v, z, yaw = physical
        x = x0 + (u + 1.0) / 2.0 * (x1 - x0)
        y = y0 + (v + 1.0) / 2.0 * (y1 - y0)
        o, t = scene.get(obj), scene.get(target)
        top = P.top_z(t)
        frame = self.target_frame(scene, target)
        xy = frame.transform((x, y, 0.0))
        height = top + z + O.bottom_offset(o.kind, o.size)
        return Pose.make((xy[0], xy[1], height), from_yaw(frame.yaw + yaw))

    def compile(self, scene: Scene, args, physical: np.ndarray) -> MotionScript:
        obj, target = args
        hand = self.object_pose(scene, obj, target, physical) * scene.grasp.offset.inverse()
        above = at_height(hand, max(O.LIFT_Z, hand.position[2]))
        cmds = [
            *travel(scene, above),
            Move(hand, APPROACH),
            Gripper("open", MAX_WIDTH),
            Move(above, RETREAT),
        ]
        return MotionScript(self.name, tuple(args), tuple(cmds))

    def may_touch(self, args) -> set[str]:
        return {args[1]}

    def judge(self, before: Scene, after: Scene, record: Record, args, physical: np.ndarray) -> str | None:
        obj, target = args
        if after.held == obj:
            return f"{obj} is still in the hand"
        if not P.upright(after, obj):
            return f"{obj} fell over"
        if not P.on(after, obj, target):
            return f"{obj} did not end up on {target}"
        return None

    def heuristic(self, scene: Scene, args, rng: np.random.Generator) -> np.ndarray:
        """The clearest of a few random spots on the target, released just above it, yaw 0."""
        obj, target = args
        o, t = scene.get(obj), scene.get(target)
        if t.kind == "rack":
            (x0, x1), (y0, y1) = RACK_X, RACK_Y
            hx, hy = o.size[0] / 2 + RACK_MARGIN, o.size[1] / 2 + RACK_MARGIN
            x0, x1, y0, y1 = x0 + hx, x1 - hx, y0 + hy, y1 - hy
        else:
            (x0, x1), (y0, y1) = TABLE_REGION_X, TABLE_REGION_Y
        best, best_gap = None, -np.inf
        for _ in range(MAX_TRIES):
            x, y = rng.uniform(x0, max(x0, x1)), rng.uniform(y0, max(y0, y1))
            if t.kind != "rack" and math.hypot(x, y) > TABLE_REGION_RADIUS:
                continue
            params = self.params_at(scene, target, x, y, RELEASE_Z, 0.0)
            gap = self.room(scene, obj, target, params)
            if gap > best_gap:
                best, best_gap = params, gap
            if gap >= 0.0:
                break
        return best if best is not None else self.params_at(scene, target, 0.5 * (x0 + x1), 0.5 * (y0 + y1), RELEASE_Z, 0.0)

    def params_at(self, scene: Scene, target: str, x: float, y: float, z: float, yaw: float) -> np.ndarray:
        (x0, x1), (y0, y1) = self.footprint_range(scene, target)
        u = 2.0 * (x - x0) / (x1 - x0) - 1.0
        v = 2.0 * (y - y0) / (y1 - y0) - 1.0
        return np.clip(np.array([u, v, *self.unscale((0.0, 0.0, z, yaw))[2:]]), -1.0, 1.0)

    def params_for(self, scene: Scene, obj: str, target: str, pose: Pose, z: float) -> np.ndarray:
        """The parameters that set `obj` down at `pose` (its xy and yaw; released `z` above the
        target): the inverse of `object_pose`, a box's yaw taken modulo its half turn into range."""
        frame = self.target_frame(scene, target)
        x, y, _ = frame.inverse().transform(pose.position)
        turn = 2.0 * math.pi / O.symmetry(scene.get(obj).kind)
        yaw = (pose.yaw - frame.yaw + turn / 2.0) % turn - turn / 2.0
        return self.params_at(scene, target, float(x), float(y), z, yaw)

    def hand_room(self, scene: Scene, obj: str, target: str, params: np.ndarray) -> float:
        """`hand_room` of this place of the object held in `scene` (-inf: it holds nothing)."""
        if scene.grasp is None or scene.grasp.obj != obj:
            return -math.inf
        after = scene.with_pose(obj, self.object_pose(scene, obj, target, self.scale(params)))
        return hand_room(after, obj, target, scene.grasp.offset)

    def room(self, scene: Scene, obj: str, target: str, params: np.ndarray) -> float:
        """How much room the placed object has: its smallest distance to another object minus the gap it needs."""
        pose = self.object_pose(scene, obj, target, self.scale(params))
        placed = scene.with_pose(obj, pose).replace(grasp=None)
        here = placed.get(obj)
        worst = np.inf
        for other in placed.objects:
            if other.name in (obj, target):
                continue
            gap = 0.10 if {"rack", "hook"} & {other.kind, here.kind} else 0.04
            worst = min(worst, P.clearance(here, other) - gap)
        return worst


def hand_room(after: Scene, obj: str, target: str, held: Pose) -> float:
    """The least distance (m) from the hand letting go of `obj` where `after` has it (`held`: the
    object's pose in the tool frame) and from the object itself, seen from above, to anything but
    the target that reaches up to them (+inf: nothing does)."""
    placed = after.get(obj)
    levels = hand_levels(placed.pose * held.inverse()) + [(r, P.bottom_z(placed), math.inf) for r in P.shapes(placed)]
    return P.nearest(levels, [o for o in after.objects if o.name not in (obj, target)])
