"""Physical sanity of candidate chains: solid parts that interpenetrate at a predicted state, box
grasps the open fingers cannot straddle, picks and places whose hand comes down on a neighbour,
pulls or pushes that sweep one or ask the arm to reach down too close to its base, strokes whose
effect the rollout of the actions does not show, and places that leave an object out of reach of
the pick that needs it again. `candidate_checks` runs them all; `rank` orders candidates by them.
What each check was measured to catch is in docs/history.md.

The success classifiers were trained on states the simulator produced, where two objects never
overlap, so they say nothing useful about a predicted state in which a placed box sits inside
another one, or a hook is set down across a box: ranking puts such chains last. The solid parts
are the boxes' footprints and the hook's two bars (`gsc.world.objects`), as oriented rectangles
(separating-axis test); two parts count only when their vertical extents overlap too (a box on the
rack top does not collide with one on the table beneath it, nor a held hook with what it passes
over).

The grasp check reads only a chain's actions and the boxes' sizes: a pick turned so that the box is
wider across the fingers than they open, less a centimetre (`gsc.world.primitives.pick`), mostly
fails, and when it holds the box is tipped and wedged in the hand, so the place after it cannot let
go.

The hand check follows each candidate's actions through the chain: a pick fixes where the object
sits in the hand (objects do not slip), a place where it goes, and so where the hand comes down to
let go; a pull or push moves things where the given states put them (the planner gives the
rollout's). A place is clear when the hand's body and its open fingers
(`gsc.world.primitives.pick.hand_levels`) and the object it sets down, seen from above, keep
`HAND_CLEARANCE` from every object that reaches higher than their lowest points: a hand that comes
down closer mostly hits the neighbour. A chain is credited with the fraction of its places that are
clear, since in packing four boxes few chains have them all. The pick check is the hand check at
each grasp, against everything but the object picked (and what rests on it), with `PICK_CLEARANCE`.

The stroke check follows the same walk to each pull and push and sweeps the hook, the hand holding
it and the stroked object along the stroke, a push's rack counting by its legs
(`gsc.world.primitives.hook.HookStroke.clearance`): strokes that disturb a neighbour or come down on
it are those whose sweep passes within a few millimetres of it.

The effects check reads the states after the strokes, which claim where they leave their object (a
pull: in the workspace; a push: under the rack), from the rollout of the actions through the
dynamics models, which follow the actions far more closely than the chain's own states.
"""
from __future__ import annotations

import numpy as np

from gsc.world import encoding as E
from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.primitives import PRIMITIVES, STROKES
from gsc.world.primitives.pick import box_grasp_fits, hand_levels
from gsc.world.primitives.place import hand_room
from gsc.world.panda import MIN_LOW_REACH
from gsc.world.scene import Scene

_BOX, _HOOK = E.KIND_FEATURE["box"], E.KIND_FEATURE["hook"]
HAND_CLEARANCE = 0.02  # m, between the hand letting go and anything that reaches up to it
PICK_CLEARANCE = 0.005  # m, between the hand coming down to a grasp and anything but what it picks
STROKE_CLEARANCE = 0.005  # m, between a stroke (the hook, the hand, the object it moves) and the others
_HOOK_BARS = P.local_shapes("hook", O.HOOK_SIZE)  # the hook's bars in its own frame


def _parts(x: np.ndarray, rows: np.ndarray, hooks: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rectangles of the solid parts of `rows` (`hooks`: which of them are hooks): centres (..., P, 2), yaws,
    half extents (..., P, 2), z, half heights, owner rows (P,)."""
    centres, yaws, halves, zs, heights, owners = [], [], [], [], [], []
    for r, hook in zip(rows, hooks):
        row = x[..., r, :]
        if hook:
            yaw = E.yaws(row, O.symmetry("hook"))
            for bar in _HOOK_BARS:
                centres.append(F.to_world(np.array(bar.center), row[..., E.XY], F.axes(yaw)))
                yaws.append(yaw)
                halves.append(np.broadcast_to(np.array(bar.half), row.shape[:-1] + (2,)))
                zs.append(row[..., E.Z])
                heights.append(np.full(row.shape[:-1], O.HOOK_RADIUS))
                owners.append(r)
        else:
            centres.append(row[..., E.XY])
            yaws.append(E.yaws(row, O.symmetry("box")))
            halves.append(0.5 * row[..., E.SIZE_X : E.SIZE_Y + 1])
            zs.append(row[..., E.Z])
            heights.append(0.5 * row[..., E.SIZE_Z])
            owners.append(r)
    return (np.stack(centres, -2), np.stack(yaws, -1), np.stack(halves, -2), np.stack(zs, -1), np.stack(heights, -1),
            np.array(owners))


def penetration(states: np.ndarray) -> np.ndarray:
    """Deepest overlap between two solid parts of different objects at any node (m; negative: the
    smallest clearance along a separating axis, -inf when no two parts share a level):
    (N, nodes, rows, F) -> (N,)."""
    kinds = states[0, 0]  # the rows are the same objects in every candidate and node
    rows = np.flatnonzero((kinds[:, _BOX] > 0.0) | (kinds[:, _HOOK] > 0.0))
    if len(rows) < 2:
        return np.full(states.shape[0], -np.inf)
    centre, yaw, half, z, height, owner = _parts(E.denormalize(np.asarray(states, dtype=float)), rows, kinds[rows, _HOOK] > 0.0)
    axes = F.axes(yaw)  # (..., P, 2, 2)
    corners = F.corners(centre, half, axes)  # (..., P, 4, 2)
    i, j = np.triu_indices(len(owner), k=1)
    keep = owner[i] != owner[j]
    i, j = i[keep], j[keep]
    gap = F.separation(corners[..., i, :, :], axes[..., i, :, :], corners[..., j, :, :], axes[..., j, :, :])  # (N, nodes, pairs)
    stacked = np.abs(z[..., i] - z[..., j]) >= height[..., i] + height[..., j]
    depth = np.where(stacked, -np.inf, -gap)
    return depth.reshape(depth.shape[0], -1).max(-1)


def physically_possible(states: np.ndarray, clearance: float = -0.005) -> np.ndarray:
    """(N,) True where every two parts at one level stay `clearance` apart at every predicted state
    (the default tolerates 5 mm of overlap: predicted states are not exact, and a pulled box rests
    against the hook)."""
    return penetration(states) <= -clearance


def grasps_fit(skeleton, scene: Scene, actions: np.ndarray) -> np.ndarray:
    """(N,) True where every pick of a box in the chain has the open fingers straddle it
    (`box_grasp_fits` at the grasp's point and yaw); actions (N, K, A) normalised, the skeleton's
    steps parsed, sizes from `scene`."""
    fits = np.ones(actions.shape[0], dtype=bool)
    pick = PRIMITIVES["pick"]
    for k, step in enumerate(skeleton):
        o = scene.get(step.args[0]) if step.primitive == "pick" else None
        if o is not None and o.kind == "box":
            fits &= np.array([box_grasp_fits(o.size, g[3], g[:2]) for g in map(pick.scale, actions[:, k])])
    return fits


def walk(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray):
    """Follow one candidate's actions (K, A) through the chain: yields (step index, step, the scene
    before it, the scene after it, the held object's pose in the tool frame before it or None). A
    pick fixes where the object sits in the hand (objects do not slip), a place sets it down where
    its action says; what a pull or push leaves is taken from `states` (K + 1, rows, F)."""
    current, in_hand = scene, scene.grasp.offset if scene.grasp else None
    for k, step in enumerate(skeleton):
        prim, before, held = PRIMITIVES[step.primitive], current, in_hand
        if step.primitive == "pick":
            grasp = prim.grasp_pose(current, step.args[0], prim.scale(actions[k]))
            in_hand = grasp.inverse() * current.get(step.args[0]).pose
        elif step.primitive == "place":
            if in_hand is not None:
                current = current.with_pose(step.args[0], prim.object_pose(current, *step.args, prim.scale(actions[k])))
            in_hand = None
        else:
            current = E.decode(states[k + 1], scene)
        yield k, step, before, current, held


def walks(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray) -> list[list]:
    """Every candidate's `walk` (actions (N, K, A), states (N, K + 1, rows, F)), as lists: the
    checks below take it as `walked` so that `candidate_checks` follows each candidate once."""
    return [list(walk(skeleton, scene, a, s)) for a, s in zip(actions, states)]


def _followed(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None) -> list[list]:
    return walked if walked is not None else walks(skeleton, scene, actions, states)


def place_room(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N, places) the least distance (m) from the hand letting go at each of the chain's places, and
    the object it sets down, to anything that reaches up to them (+inf: nothing does; -inf: the hand
    holds nothing to place); actions (N, K, A) normalised, states (N, K + 1, rows, F) canonical:
    where pulls and pushes leave things (the chain's predicted states, or better the rollout of its
    actions through the dynamics models); `walked`: their `walks`, where already followed.
    `gsc.planning.clearance` is the same in torch."""
    places = [k for k, step in enumerate(skeleton) if step.primitive == "place"]
    room = np.full((actions.shape[0], len(places)), -np.inf)
    for n, path in enumerate(_followed(skeleton, scene, actions, states, walked)):
        for k, step, _, after, held in path:
            if step.primitive != "place" or held is None:
                continue
            room[n, places.index(k)] = hand_room(after, *step.args, held)
    return room


def pick_room(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N, picks) the least distance (m) from the hand coming down to each of the chain's grasps (its
    body and its open fingers, `hand_levels`) to anything else that reaches up to them, the picked
    object and what rests on it aside (+inf: nothing does); arguments as for `place_room`."""
    picks = [k for k, step in enumerate(skeleton) if step.primitive == "pick"]
    room = np.full((actions.shape[0], len(picks)), np.inf)
    pick = PRIMITIVES["pick"]
    for n, path in enumerate(_followed(skeleton, scene, actions, states, walked)):
        for k, step, before, _, _ in path:
            if step.primitive == "pick":
                obj = step.args[0]
                grasp = pick.grasp_pose(before, obj, pick.scale(actions[n, k]))
                others = [o for o in before.objects if o.name != obj and not P.on(before, o.name, obj)]
                room[n, picks.index(k)] = P.nearest(hand_levels(grasp), others)
    return room


def clear_picks(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N,) the fraction of the chain's picks whose hand, coming down, keeps `PICK_CLEARANCE` from
    everything but what it picks (1 for a chain without picks); arguments as for `place_room`."""
    room = pick_room(skeleton, scene, actions, states, walked)
    return (room >= PICK_CLEARANCE).mean(1) if room.shape[1] else np.ones(actions.shape[0])


def clear_places(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N,) the fraction of the chain's places whose hand, letting go, keeps `HAND_CLEARANCE` from
    everything that reaches up to it (1 for a chain without places); arguments as for `place_room`."""
    room = place_room(skeleton, scene, actions, states, walked)
    return (room >= HAND_CLEARANCE).mean(1) if room.shape[1] else np.ones(actions.shape[0])


def reachable_places(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N,) the fraction of the chain's places of an object that a later step picks up again which
    set it down inside the workspace, where the pick can reach it (1 for a chain without such
    places); arguments as for `place_room`."""
    later = [k for k, step in enumerate(skeleton) if step.primitive == "place"
             and any(s.primitive == "pick" and s.args[0] == step.args[0] for s in skeleton[k + 1:])]
    if not later:
        return np.ones(actions.shape[0])
    inside = np.zeros(actions.shape[0])
    for n, path in enumerate(_followed(skeleton, scene, actions, states, walked)):
        for k, step, _, after, _ in path[: later[-1] + 1]:
            inside[n] += k in later and P.inworkspace(after, step.args[0])
    return inside / len(later)


def _per_stroke(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, passes, walked: list | None) -> np.ndarray:
    """(N,) the fraction of the chain's pulls and pushes that `passes(prim, physical parameters, step,
    scene before, scene after, held)` (1 for a chain without strokes), following each candidate's
    walk; arguments as for `place_room`."""
    strokes = sum(step.primitive in STROKES for step in skeleton)
    if not strokes:
        return np.ones(actions.shape[0])
    passed = np.zeros(actions.shape[0])
    for n, path in enumerate(_followed(skeleton, scene, actions, states, walked)):
        for k, step, before, after, held in path:
            if step.primitive in STROKES and held is not None:
                prim = PRIMITIVES[step.primitive]
                passed[n] += passes(prim, prim.scale(actions[n, k]), step, before, after, held)
    return passed / strokes


def clear_strokes(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N,) the fraction of the chain's pulls and pushes whose hook, hand and stroked object keep
    `STROKE_CLEARANCE` from the objects they should leave alone (`HookStroke.clearance`, the
    stroked object carried to where `states` put it; 1 for a chain without strokes); arguments as
    for `place_room`."""
    def clear(prim, physical, step, before, after, held) -> bool:
        end = after.get(step.args[0]).pose.position
        return prim.clearance(before, step.args, physical, held, end) >= STROKE_CLEARANCE

    return _per_stroke(skeleton, scene, actions, states, clear, walked)


def strokes_in_reach(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N,) the fraction of the chain's pulls and pushes whose tool, where the hook is set down and
    where the stroke ends, stays `MIN_LOW_REACH` from the base's axis, where the arm can take it
    down to the table (1 for a chain without strokes); arguments as for `place_room`. Closer in, the
    tool leaves its line down and the hook's head comes down beside where it was meant to."""
    def in_reach(prim, physical, step, before, after, held) -> bool:
        tools = prim.tool_poses(before, step.args[0], physical, held)
        return min(np.hypot(*t.position[:2]) for t in tools) >= MIN_LOW_REACH

    return _per_stroke(skeleton, scene, actions, states, in_reach, walked)


# the checks that follow each candidate through its skeleton: `candidate_checks` walks the candidates once for all of them
WALKED_CHECKS = {"clear_picks": clear_picks, "clear_places": clear_places, "clear_strokes": clear_strokes,
                 "strokes_in_reach": strokes_in_reach, "reachable_places": reachable_places}


def nodes_before_stroke(skeleton) -> int:
    """How many leading nodes of the chain come before its first pull or push (all K + 1 without
    one). The chain's states after a stroke are too far from what the actions do to be checked for
    interpenetration; where the rollout is there, it is checked instead."""
    return next((k for k, step in enumerate(skeleton) if step.primitive in STROKES), len(skeleton)) + 1


def candidate_checks(skeleton, scene: Scene, actions: np.ndarray, states: np.ndarray,
                     rollout_states: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Every physical check of the candidate chains by name, each (N,) in [0, 1] (a fraction where a
    chain has several places, picks or strokes): actions (N, K, A) normalised, the chain's states
    (N, K + 1, rows, F) and, where given, the rollout of the actions through the dynamics models,
    which then also says where strokes leave things."""
    moved = states if rollout_states is None else rollout_states
    checks = {"possible": physically_possible(states if rollout_states is None else states[:, : nodes_before_stroke(skeleton)])}
    if rollout_states is not None:
        checks["rollout_possible"] = physically_possible(rollout_states)
    checks["grasps_fit"] = grasps_fit(skeleton, scene, actions)
    walked = walks(skeleton, scene, actions, moved)
    for name, check in WALKED_CHECKS.items():
        checks[name] = check(skeleton, scene, actions, moved, walked)
    if rollout_states is not None:
        checks["effects_hold"] = effects_hold(skeleton, scene, rollout_states, walked)
    return {name: np.asarray(v, dtype=float) for name, v in checks.items()}


def all_passed(checks: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) True for the candidates that pass every check in full."""
    return np.all([v >= 1.0 for v in checks.values()], axis=0)


def rank(scores: np.ndarray, checks: dict[str, np.ndarray] | None, rollout_scores: np.ndarray | None = None) -> np.ndarray:
    """Candidates best first: first by how many of the physical checks they pass (`candidate_checks`,
    fractions allowed; None: no checks, the paper's ranking), then by the product of their Q scores
    (N, K) (times Q along the rollout where given). Among candidates that fail the same checks Q still
    decides; ties keep sampling order."""
    q = np.prod(scores, axis=1)
    if rollout_scores is not None:
        q = q * np.prod(rollout_scores, axis=1)
    passed = sum(checks.values()) if checks else np.zeros(len(q))
    return np.lexsort((-q, -passed))


def effects_hold(skeleton, scene: Scene, states: np.ndarray, walked: list | None = None) -> np.ndarray:
    """(N,) the fraction of the chain's strokes whose effect on their object holds at the state after
    them (canonical, (N, K + 1, rows, F): the rollout of the actions, where this check has its
    use): a pull leaves it in the workspace, a push under the rack (their symbolic effects; 1 for
    a chain without strokes). Places are left out: the place dynamics are too coarse at the rack's
    edge to say whether a box stays on it. `walked`, where given, is the walks of these states (a
    stroke's scene after it is their decoding)."""
    claims = [(k, step) for k, step in enumerate(skeleton) if step.primitive in STROKES]
    if not claims:
        return np.ones(states.shape[0])
    held = np.zeros(states.shape[0])
    for n in range(states.shape[0]):
        for k, step in claims:
            after, obj = E.decode(states[n, k + 1], scene) if walked is None else walked[n][k][3], step.args[0]
            held[n] += P.inworkspace(after, obj) if step.primitive == "pull" else P.under(after, obj, step.args[2])
    return held / len(claims)
