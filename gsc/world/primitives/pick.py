"""pick(obj): grasp an object from above and lift it to transit height.

Parameters (x, y, z, yaw): the grasp point in the object's frame (x in +-0.2, y in +-0.1,
z in +-0.05 m) and the gripper's yaw relative to the object's (-pi/4 .. 3pi/4; at 0 the fingers
close along the object's y axis). The tool always points straight down.
"""

from __future__ import annotations

import math

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.motion import APPROACH, GRASP_EPSILON, RETREAT, Gripper, Move, MotionScript, Record
from gsc.world.panda import MAX_WIDTH, canonical_gripper_yaw
from gsc.world.poses import Pose, heading, top_down
from gsc.world.primitives.base import Primitive, at_height, travel
from gsc.world.scene import Scene
from gsc.world.symbolic import SymbolicState

FINGERTIP_DROP = 0.007  # the fingertips sit this far below the tool point ...
MIN_TOOL_Z = 0.012  # ... so the tool point stays this high, to keep them off the table
FINGER_DEPTH = 0.025  # the heuristic closes the fingers this far below an object's top
LIFTED_Z = 0.25  # a picked object must end at least this high
FINGER_CLEARANCE = 0.01  # a box grasp wants the open fingers this much wider than the box across them
PAD_INSET = 0.01  # ... and the middle of their pads this far inside the box's sides
ROUNDING = 1e-9  # m: a box exactly at either limit (the yellow box's 7 cm across the fingers) fits at every yaw


def width_across_fingers(size, yaw: float) -> float:
    """A box's width between the fingers when the gripper is turned by `yaw` relative to it (at 0
    they close along the box's y axis)."""
    return abs(math.sin(yaw)) * size[0] + abs(math.cos(yaw)) * size[1]


def grasp_command(kind: str, size, yaw: float) -> Gripper:
    """The grasp a pick at `yaw` (relative to the object) commands: the width of the part between the
    fingers (within the open hand) and the tolerances of holding it. The hook's handle and head are
    cylinders of `HOOK_RADIUS`. A squeezed box turns towards the side its width across the fingers
    decreases to (not always the side nearer to across: the red box at 50 degrees turns to its 5.5 cm),
    but fingers that grip may stop it part-way: from its narrower side to its width across the fingers
    at that yaw, it is the box held."""
    if kind == "hook":
        return Gripper("grasp", 2 * O.HOOK_RADIUS)
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    side = size[1] if s * size[1] <= c * size[0] else size[0]  # where |c| sy + |s| sx falls to: yaw 0 or pi/2
    width = min(max(side, 0.0), MAX_WIDTH)
    narrowest, widest = min(size[0], size[1], width), min(max(width_across_fingers(size, yaw), width), MAX_WIDTH)
    return Gripper("grasp", width, width - narrowest + GRASP_EPSILON, widest - width + GRASP_EPSILON)


def box_grasp_fits(size, yaw: float, at=(0.0, 0.0)) -> bool:
    """Whether the open fingers, closing through the point `at` (x, y in the box's frame), straddle
    the box at that yaw with half of `FINGER_CLEARANCE` to spare on either side, and their pads
    come down over it, `PAD_INSET` inside its sides. In the pick data a wider grasp mostly fails,
    and when it holds, the fingers have tipped the box into the hand, where it stays wedged when
    they open to set it down. Off centre, the nearer finger comes down on the box or the pads
    close beside it: of 120 simulated grasps whose nearer finger, fully open, came down on the box,
    39 held; of the 30 whose came down beside it, 25, and all 24 of those with the pads 1 cm inside."""
    c, s = math.cos(yaw), math.sin(yaw)
    along = -s * at[0] + c * at[1]  # along the line the fingers close on (the box's y at yaw 0)
    across = c * at[0] + s * at[1]
    half_across = abs(c) * size[0] / 2 + abs(s) * size[1] / 2
    return (width_across_fingers(size, yaw) / 2 + abs(along) <= (MAX_WIDTH - FINGER_CLEARANCE) / 2 + ROUNDING
            and abs(across) <= half_across - PAD_INSET + ROUNDING)


class Pick(Primitive):
    name = "pick"
    arg_kinds = (("box", "hook"),)
    param_names = ("x", "y", "z", "yaw")
    low = (-0.2, -0.1, -0.05, -math.pi / 4)
    high = (0.2, 0.1, 0.05, 3 * math.pi / 4)
    moves = (0,)
    settles = False

    def symbolic_check(self, state: SymbolicState, args) -> str | None:
        (obj,) = args
        if state.held is not None:
            return f"the hand already holds {state.held}"
        if obj in state.near:
            return f"{obj} is too close to the base to pick (the workspace starts at x = {O.WORKSPACE_X_MIN:.2f} m)"
        if obj in state.beyond:
            return f"{obj} is out of the workspace (pull it closer first)"
        if obj in state.under:
            return f"{obj} is under the rack"
        on_top = [o for o, s in state.support.items() if s == obj]
        if on_top:
            return f"{', '.join(on_top)} rests on {obj}"
        return None

    def symbolic_apply(self, state: SymbolicState, args) -> SymbolicState:
        (obj,) = args
        return state.holding(obj).moved(obj)

    def precondition(self, scene: Scene, args) -> str | None:
        (obj,) = args
        if not P.inworkspace(scene, obj):
            return f"{obj} is not in the workspace"
        return None

    def grasp_pose(self, scene: Scene, obj: str, physical: np.ndarray) -> Pose:
        o = scene.get(obj)
        x, y, z, yaw = physical
        point = o.pose.transform((x, y, z))
        point[2] = max(point[2], MIN_TOOL_Z)
        if o.kind == "hook":
            # The hook is not symmetric: keep the yaw as given, so at yaw 0 the tool's x axis runs along the
            # handle towards the head. Flipping it would leave the later strokes beyond the wrist's range.
            return Pose.make(point, top_down(o.pose.yaw + yaw))
        azimuth = math.atan2(point[1], point[0])
        return Pose.make(point, top_down(canonical_gripper_yaw(o.pose.yaw + yaw, azimuth)))

    def on_handle(self, physical: np.ndarray) -> np.ndarray:
        """A hook grasp (physical parameters) moved along the line the fingers close on until it lies
        on the handle's axis. Fingers closing off the axis do not keep the offset: a Franka hand's
        coupled fingers centre the handle between them, and this world's (driven one by one) leave it
        2 cm to the far side of the tool point for any offset beyond a few mm, so only a grasp on
        the axis ends with the hook in the hand where the grasp put it. Grasps whose fingers close
        within 60 degrees of along the handle are left as they are (the fingers cannot centre it)."""
        x, y, z, yaw = physical
        across = math.cos(yaw)  # at yaw 0 the fingers close along the hook's y axis
        if abs(across) < 0.5:
            return np.array(physical, dtype=float)
        t = (O.HOOK_HANDLE_Y - y) / across
        return np.array([x - t * math.sin(yaw), O.HOOK_HANDLE_Y, z, yaw])

    def compile(self, scene: Scene, args, physical: np.ndarray) -> MotionScript:
        grasp = self.grasp_pose(scene, args[0], physical)
        above = at_height(grasp, O.LIFT_Z)
        o = scene.get(args[0])
        cmds = [
            Gripper("open", MAX_WIDTH),
            *travel(scene, above),
            Move(grasp, APPROACH),
            grasp_command(o.kind, o.size, physical[3]),
            Move(above, RETREAT),
        ]
        return MotionScript(self.name, tuple(args), tuple(cmds))

    def may_touch(self, args) -> set[str]:
        return {args[0]}

    def judge(self, before: Scene, after: Scene, record: Record, args, physical: np.ndarray) -> str | None:
        (obj,) = args
        if record.grasp_failure:
            return f"grasp failed: {record.grasp_failure}"
        if after.held != obj:
            return f"{obj} was not held after lifting"
        if after.get(obj).pose.position[2] < LIFTED_Z:
            return f"{obj} was not lifted (it is at z = {after.get(obj).pose.position[2]:.2f} m)"
        return None

    def heuristic(self, scene: Scene, args, rng: np.random.Generator) -> np.ndarray:
        """Fingers 2.5 cm down from the top; of the grasps that fit, the one leaving the hand most room.

        A box is grasped at its centre across a side narrower than the open fingers; the hook at a
        point along the back half of its handle, fingers across it.
        """
        o = scene.get(args[0])
        top = O.top_offset(o.kind, o.size)
        z = float(np.clip(top - FINGER_DEPTH, self.low[2], self.high[2]))
        if o.kind == "hook":
            candidates = [(x, O.HOOK_HANDLE_Y, 0.0) for x in HOOK_GRASP_XS]
        else:
            candidates = [(0.0, 0.0, yaw) for yaw in (0.0, math.pi / 2) if box_grasp_fits(o.size, yaw)]
            candidates = candidates or [(0.0, 0.0, 0.0 if o.size[1] <= o.size[0] else math.pi / 2)]
        # enough room is enough: among grasps with HAND_ROOM to spare, the preferred point (yaw 0 for a box)
        best = max(candidates, key=lambda c: (min(self._hand_room(scene, args[0], c, z), HAND_ROOM), -abs(c[0] - HOOK_GRASP_PREFERRED) - abs(c[2])))
        return self.unscale((best[0], best[1], z, best[2]))

    def _hand_room(self, scene: Scene, obj: str, grasp, z: float) -> float:
        """Distance from the hand's footprint at this grasp to the nearest other object."""
        hand = hand_footprint(self.grasp_pose(scene, obj, np.array([*grasp[:2], z, grasp[2]])))
        others = [o for o in scene.objects if o.name != obj and not P.on(scene, o.name, obj)]
        return min((P.distance_to(hand, o) for o in others), default=1.0)


# Where along the handle (hook frame x) the heuristic grasps: not past x = 0.03, because in a pull the
# object sits just inside the head (x > 0.065) and a hand nearer the head would come down on it; and
# not too far back, or in a push the hand ends up next to the robot's base.
HOOK_GRASP_XS = tuple(np.linspace(-0.12, 0.03, 6))
HOOK_GRASP_PREFERRED = 0.0
HAND_HALF_SPAN = 0.105  # the Panda hand seen from above: 0.21 m along the finger axis ...
HAND_HALF_DEPTH = 0.03  # ... by 0.06 m across it
HAND_ROOM = 0.03  # clearance around the hand that counts as enough
PALM_ABOVE_TIPS = 0.042  # the hand's body starts this far above the fingertips (its collision shape, tool pointing down) ...
FINGER_HALF = 0.012  # ... below it only the fingers, about 2.4 cm square each


def hand_footprint(tool: Pose) -> F.Rect:
    """The hand seen from above, at a tool pose pointing straight down."""
    return F.Rect(tuple(tool.position[:2]), (HAND_HALF_DEPTH, HAND_HALF_SPAN), heading(tool.orientation))


def hand_levels(tool: Pose) -> list[tuple[F.Rect, float, float]]:
    """What of the hand reaches how low, at a tool pose pointing straight down: (footprint seen from
    above, its lowest z, its highest: none, the arm is above) for the body and for the open fingers."""
    tips = float(tool.position[2]) - FINGERTIP_DROP
    fingers = F.Rect(tuple(tool.position[:2]), (FINGER_HALF, MAX_WIDTH / 2 + FINGER_HALF), heading(tool.orientation))
    return [(hand_footprint(tool), tips + PALM_ABOVE_TIPS, math.inf), (fingers, tips, math.inf)]
