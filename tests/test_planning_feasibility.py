"""Candidate ranking's physical checks: boxes interpenetrating at a predicted state, box grasps too wide for the fingers,
places whose hand comes down on a neighbour, strokes that sweep one, strokes whose effect the states after them lack."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.eval.evaluate import trial_seed
from gsc.planning.feasibility import (WALKED_CHECKS, candidate_checks, clear_places, clear_strokes, effects_hold, grasps_fit,
                                      penetration, physically_possible, place_room, reachable_places)
from gsc.planning.feasibility import rank
from gsc.world import encoding as E
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.panda import MAX_WIDTH
from gsc.world.primitives import PRIMITIVES
from gsc.world.primitives.pick import box_grasp_fits, width_across_fingers
from gsc.world.scene import Grasp, resting_pose
from gsc.world.skeleton import parse
from gsc.world.tasks import TASKS, sample_scene


def _two_boxes(first, second, kinds=("box", "box")):
    """A normalised (1, 1, ROWS, F) state holding two objects given as (x, y, z, yaw, sx, sy, sz)."""
    state = np.full((E.ROWS, E.F), np.nan)
    for r, (x, y, z, yaw, sx, sy, sz), kind in zip((2, 3), (first, second), kinds):
        k = 2 if kind == "box" else 1
        state[r] = 0.0
        state[r, :5] = (x, y, z, math.cos(k * yaw), math.sin(k * yaw))
        state[r, 7:10] = (sx, sy, sz)
        state[r, E.KIND_FEATURE[kind]] = 1.0
    return E.normalize(state)[None, None]


sizes = st.floats(0.03, 0.1)
yaws = st.floats(-math.pi, math.pi)


@settings(max_examples=60, deadline=None)
@given(sizes, sizes, sizes, sizes, yaws, yaws, st.floats(0.002, 0.05))
def test_apart_is_possible_and_overlap_is_not(ax, ay, bx, by, yaw_a, yaw_b, gap):
    a = (0.5, 0.0, 0.04, yaw_a, ax, ay, 0.08)
    reach = 0.5 * math.hypot(ax, ay) + 0.5 * math.hypot(bx, by)  # circumscribed circles apart: surely disjoint
    far = _two_boxes(a, (0.5 + reach + gap, 0.0, 0.04, yaw_b, bx, by, 0.08))
    assert penetration(far)[0] < 1e-6
    inside = _two_boxes(a, (0.5 + 0.2 * min(ax, ay), 0.0, 0.04, yaw_b, bx, by, 0.08))
    assert penetration(inside)[0] > 0.005 and not physically_possible(inside)[0]
    swapped = _two_boxes((0.5 + 0.2 * min(ax, ay), 0.0, 0.04, yaw_b, bx, by, 0.08), a)
    assert abs(penetration(swapped)[0] - penetration(inside)[0]) < 1e-6


def test_a_box_above_another_is_not_inside_it():
    stacked = _two_boxes((0.5, 0.0, 0.04, 0.0, 0.06, 0.06, 0.08), (0.5, 0.0, 0.21, 0.0, 0.06, 0.06, 0.08))
    assert physically_possible(stacked)[0]


def test_the_hook_is_its_two_bars():
    hook = (0.5, 0.0, 0.02, 0.0, *O.HOOK_SIZE)  # handle along x at y = -0.09, head across at x = 0.68
    inside_the_l = _two_boxes(hook, (0.6, 0.03, 0.04, 0.0, 0.05, 0.05, 0.08), ("hook", "box"))
    on_the_handle = _two_boxes(hook, (0.45, -0.09, 0.04, 0.0, 0.05, 0.05, 0.08), ("hook", "box"))
    on_the_head = _two_boxes(hook, (0.68, 0.05, 0.04, 0.0, 0.05, 0.05, 0.08), ("hook", "box"))
    lifted = _two_boxes((0.5, 0.0, 0.40, 0.0, *O.HOOK_SIZE), (0.45, -0.09, 0.04, 0.0, 0.05, 0.05, 0.08), ("hook", "box"))
    assert physically_possible(inside_the_l)[0] and physically_possible(lifted)[0]
    assert not physically_possible(on_the_handle)[0] and not physically_possible(on_the_head)[0]


def test_sampled_task_scenes_are_possible_and_impossible_chains_rank_last():
    for name in TASKS:
        for seed in range(3):
            s = E.normalize(E.encode(sample_scene(TASKS[name], seed)))
            assert physically_possible(np.stack([s, s])[None], clearance=0.0)[0], (name, seed)
    good = _two_boxes((0.5, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08), (0.7, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08))
    bad = _two_boxes((0.5, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08), (0.51, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08))
    states = np.concatenate([bad, good])  # the impossible chain has the higher Q
    assert list(rank(np.array([[0.99], [0.5]]), {"possible": physically_possible(states)})) == [1, 0]
    both_bad = np.concatenate([bad, bad, good])  # among chains failing the same check, Q decides
    assert list(rank(np.array([[0.2], [0.9], [0.1]]), {"possible": physically_possible(both_bad)})) == [2, 1, 0]
    rolled = np.concatenate([good, bad, good])  # a rollout that fails counts against the chain
    checks = {"possible": physically_possible(both_bad[[2, 2, 2]]), "rollout_possible": physically_possible(rolled)}
    assert list(rank(np.array([[0.9], [0.8], [0.5]]), checks, np.ones((3, 1)))) == [0, 2, 1]
    assert list(rank(np.array([[0.9], [0.8], [0.5]]), checks, np.array([[0.1], [1.0], [1.0]]))) == [2, 0, 1]  # Q along the rollout multiplies in


@settings(max_examples=80, deadline=None)
@given(sizes, sizes, yaws)
def test_a_box_grasp_fits_when_the_box_is_narrower_than_the_open_fingers(sx, sy, yaw):
    width = width_across_fingers((sx, sy, 0.08), yaw)
    assert min(sx, sy) - 1e-9 <= width <= math.hypot(sx, sy) + 1e-9  # between the narrow side and the diagonal
    assert abs(width - width_across_fingers((sx, sy, 0.08), yaw + math.pi)) < 1e-9  # the fingers are symmetric
    assert width_across_fingers((sx, sy, 0.08), 0.0) == sy and abs(width_across_fingers((sx, sy, 0.08), math.pi / 2) - sx) < 1e-9
    if abs(width - (MAX_WIDTH - 0.01)) > 1e-9:  # at the limit itself, see the next test
        assert box_grasp_fits((sx, sy, 0.08), yaw) == (width <= MAX_WIDTH - 0.01)


def test_a_box_exactly_at_the_limit_fits_at_every_yaw_whatever_the_rounding():
    yellow = (0.07, 0.05, 0.065)  # 7 cm across the fingers at a quarter turn: the open fingers' 8 cm less 1 cm
    yaws = [k * math.pi / 2 for k in (-3, -1, 1, 3, 5)]
    assert max(width_across_fingers(yellow, y) for y in yaws) > 0.07  # the rounding this test is about
    assert all(box_grasp_fits(yellow, y) for y in yaws)
    assert not any(box_grasp_fits(yellow, y, (1e-6, 0.0)) for y in yaws)  # a micrometre off centre along the closing line


@settings(max_examples=150, deadline=None)
@given(sizes, sizes, yaws, st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(0.0, 0.03))
def test_an_off_centre_box_grasp_fits_while_the_nearer_finger_has_room_and_the_pads_are_over_the_box(sx, sy, yaw, along, across, further):
    size = (sx, sy, 0.08)
    closing, side = np.array([-math.sin(yaw), math.cos(yaw)]), np.array([math.cos(yaw), math.sin(yaw)])
    point = along * closing + across * side
    fits = box_grasp_fits(size, yaw, point)
    assert fits == box_grasp_fits(size, yaw, -point) == box_grasp_fits(size, yaw + math.pi, point)  # symmetric fingers
    room = (MAX_WIDTH - 0.01) / 2 - width_across_fingers(size, yaw) / 2 - abs(along)
    pads = abs(math.cos(yaw)) * sx / 2 + abs(math.sin(yaw)) * sy / 2 - 0.01 - abs(across)
    if min(room, pads) > 1e-9 or min(room, pads) < -1e-9:
        assert fits == (min(room, pads) > 0)
    if not fits and room < 0:  # further out along the closing line never fits again
        assert not box_grasp_fits(size, yaw, point + np.sign(along or 1.0) * further * closing)


def test_a_chain_whose_box_grasp_is_too_wide_ranks_last():
    scene = sample_scene(TASKS["constrained_packing/2"], 0)
    skeleton = parse(TASKS["constrained_packing/2"].skeleton)[:2]  # pick(red_box), place(red_box, rack)
    pick = PRIMITIVES["pick"]
    assert scene.get("red_box").size[:2] == (0.08, 0.055)
    across_narrow = pick.unscale((0.0, 0.0, 0.0, 0.0))  # the fingers close across the 5.5 cm side
    across_wide = pick.unscale((0.0, 0.0, 0.0, math.pi / 2))  # across the 8 cm side: as wide as they open
    place = np.array([0.0, 0.0, 0.0, 1.0])  # the place's yaw at its end of the range: no grasp, not checked
    actions = np.stack([np.stack([across_wide, place]), np.stack([across_narrow, place])])
    assert list(grasps_fit(skeleton, scene, actions)) == [False, True]
    off_centre = pick.unscale((0.0, 0.02, 0.0, 0.0))  # 2 cm along the closing line: the nearer finger lands on the box
    assert not grasps_fit(skeleton, scene, np.stack([np.stack([off_centre, place])]))[0]
    s = E.normalize(E.encode(scene))
    states = np.stack([np.stack([s, s, s])] * 2)
    checks = {"possible": physically_possible(states), "grasps_fit": grasps_fit(skeleton, scene, actions)}
    assert list(rank(np.array([[0.99, 0.99], [0.5, 0.5]]), checks)) == [1, 0]


def test_a_place_onto_an_empty_rack_is_clear_and_one_onto_a_standing_box_is_not():
    pick, place = PRIMITIVES["pick"], PRIMITIVES["place"]
    skeleton = parse(("pick(red_box)", "place(red_box, rack)"))
    grasp = pick.unscale((0.0, 0.0, 0.0, 0.0))
    empty = sample_scene(TASKS["constrained_packing/2"], 0)  # the rack is empty; the boxes on the table stand below its top
    centre = place.params_at(empty, "rack", 0.0, 0.0, 0.01, 0.0)
    states = np.zeros((1, 3, E.ROWS, E.F))  # only pulls and pushes read the predicted states
    assert clear_places(skeleton, empty, np.array([[grasp, centre]]), states)[0] == 1.0
    crowded = sample_scene(TASKS["constrained_packing/1"], 0)  # the blue box already stands on the rack
    rack, blue = crowded.get("rack"), crowded.get("blue_box")
    x, y, _ = rack.pose.inverse().transform(blue.pose.position)  # where the blue box is, in the rack's frame
    onto_blue = place.params_at(crowded, "rack", x, y, 0.01, 0.0)
    assert clear_places(skeleton, crowded, np.array([[grasp, onto_blue]]), states)[0] == 0.0
    no_place = parse(("pick(red_box)",))
    assert clear_places(no_place, crowded, np.array([[grasp]]), states[:, :2])[0] == 1.0  # nothing to check


def test_a_pull_whose_hand_sweeps_the_blue_box_is_not_clear_and_the_turned_one_is():
    pick, pull = PRIMITIVES["pick"], PRIMITIVES["pull"]
    scene = sample_scene(TASKS["hook_reach/2"], trial_seed(0, 3))  # the blue box stands beside the yellow box's way in
    skeleton = parse(("pick(hook)", "pull(yellow_box, hook)"))
    grasp = pick.heuristic(scene, ("hook",), np.random.default_rng(0))
    square, turned = (pull.unscale(pull.stroke(scene, ("yellow_box", "hook"), math.radians(t))) for t in (0, -30))
    actions = np.array([[grasp, square], [grasp, turned]])
    states = np.repeat(E.normalize(E.encode(scene))[None, None], 3, axis=1).repeat(2, axis=0)  # where the stroke leaves the box
    assert list(clear_strokes(skeleton, scene, actions, states)) == [0.0, 1.0]
    assert list(clear_strokes(skeleton[:1], scene, actions[:, :1], states[:, :2])) == [1.0, 1.0]  # no stroke to check


def test_a_push_counts_when_the_state_after_it_has_the_box_under_the_rack():
    task = TASKS["rearrangement_push/1"]
    scene = sample_scene(task, 0)
    rack, box = scene.get("rack"), scene.get("yellow_box")
    under = scene.with_pose("yellow_box", resting_pose(box.kind, box.size, *rack.pose.position[:2], rack.pose.yaw))
    assert P.under(under, "yellow_box", "rack") and not P.under(scene, "yellow_box", "rack")
    skeleton = parse(task.skeleton)
    short, pushed = (np.repeat(E.normalize(E.encode(s))[None], len(skeleton) + 1, axis=0) for s in (scene, under))
    assert list(effects_hold(skeleton, scene, np.stack([short, pushed]))) == [0.0, 1.0]  # the place on the table claims nothing
    assert list(effects_hold(skeleton[:3], scene, np.stack([short, pushed])[:, :4])) == [1.0, 1.0]  # no claim to check


def test_a_place_counts_as_reachable_only_inside_the_workspace_when_a_later_pick_needs_it():
    pick, place = PRIMITIVES["pick"], PRIMITIVES["place"]
    scene = sample_scene(TASKS["rearrangement_push/2"], 0)
    skeleton = parse(TASKS["rearrangement_push/2"].skeleton)  # places the hook on the table, picks it up again later
    grasp = pick.heuristic(scene, ("hook",), np.random.default_rng(0))
    near, far = (place.params_at(scene, "table", r, 0.0, 0.01, 0.0) for r in (0.45, O.WORKSPACE_RADIUS + 0.1))
    actions = np.zeros((2, len(skeleton), 4))
    actions[:, 0], actions[0, 1], actions[1, 1] = grasp, near, far
    states = np.zeros((2, len(skeleton) + 1, E.ROWS, E.F))  # only pulls and pushes read them
    assert list(reachable_places(skeleton, scene, actions, states)) == [1.0, 0.0]
    assert list(reachable_places(skeleton[:2], scene, actions[:, :2], states[:, :3])) == [1.0, 1.0]  # nothing picks it again


def test_a_pick_beside_a_standing_box_is_not_clear_and_one_in_the_open_is():
    from gsc.planning.feasibility import PICK_CLEARANCE, clear_picks, pick_room
    from gsc.world.poses import Pose

    pick = PRIMITIVES["pick"]
    skeleton = parse(("pick(red_box)",))
    scene = sample_scene(TASKS["constrained_packing/2"], 0)
    red, yellow = scene.get("red_box"), scene.get("yellow_box")
    grasp = pick.unscale((0.0, 0.0, 0.0, 0.0))  # fingers across the red box's y side
    states = np.zeros((1, 2, E.ROWS, E.F))  # picks read only the scene and the actions
    beside = red.pose.transform((0.0, red.size[1] / 2 + yellow.size[1] / 2 + 0.01, 0.0))  # 1 cm off the side the fingers come down by
    crowded = scene.with_pose("yellow_box", Pose.make((beside[0], beside[1], yellow.pose.position[2]), red.pose.orientation))
    room = pick_room(skeleton, crowded, np.array([[grasp]]), states)
    assert room.shape == (1, 1) and room[0, 0] < PICK_CLEARANCE and clear_picks(skeleton, crowded, np.array([[grasp]]), states)[0] == 0.0
    out = red.pose.transform((0.0, red.size[1] / 2 + yellow.size[1] / 2 + 0.08, 0.0))  # 8 cm off: past the open fingers
    apart = scene.with_pose("yellow_box", Pose.make((out[0], out[1], yellow.pose.position[2]), red.pose.orientation))
    assert pick_room(skeleton, apart, np.array([[grasp]]), states)[0, 0] > PICK_CLEARANCE
    assert clear_picks(skeleton, apart, np.array([[grasp]]), states)[0] == 1.0
    no_pick = parse(("place(red_box, rack)",))
    assert clear_picks(no_pick, scene, np.array([[grasp]]), states)[0] == 1.0  # nothing to check


def test_a_push_that_needs_the_arm_down_next_to_its_base_is_out_of_reach():
    import math

    from gsc.planning.feasibility import strokes_in_reach
    from gsc.world.panda import MIN_LOW_REACH
    from gsc.world.poses import Pose

    scene = sample_scene(TASKS["rearrangement_push/1"], 0)
    pick, push = PRIMITIVES["pick"], PRIMITIVES["push"]
    skeleton = parse(("pick(hook)", "push(yellow_box, hook, rack)"))
    box, rack = scene.get("yellow_box"), scene.get("rack")
    azimuth = math.atan2(rack.pose.position[1], rack.pose.position[0])
    states = np.zeros((1, 3, E.ROWS, E.F))  # the walk reads the states only after a stroke
    stroke = (-0.3, 0.2, 0.0, 0.0)  # the hook set down 30 cm behind the box, in front of the rack
    for radius, in_reach in ((0.45, False), (0.60, True)):
        at = scene.with_pose("yellow_box", Pose.make((radius * math.cos(azimuth), radius * math.sin(azimuth), box.pose.position[2]),
                                                     box.pose.orientation))
        grasp = pick.heuristic(at, ("hook",), np.random.default_rng(0))
        held = pick.grasp_pose(at, "hook", pick.scale(grasp)).inverse() * at.get("hook").pose
        start, _ = push.tool_poses(at, "yellow_box", np.array(stroke), held)
        assert (math.hypot(*start.position[:2]) >= MIN_LOW_REACH) == in_reach
        assert strokes_in_reach(skeleton, at, np.array([[grasp, push.unscale(stroke)]]), states)[0] == float(in_reach)
    assert strokes_in_reach(skeleton[:1], scene, np.zeros((1, 1, 4)), states[:, :2])[0] == 1.0  # no stroke: nothing to check


def test_checks_of_candidates_followed_once_equal_each_check_following_them_itself():
    task = TASKS["rearrangement_push/2"]  # picks, places and a push
    scene, skeleton = sample_scene(task, 0), parse(task.skeleton)
    rng = np.random.default_rng(0)
    N, K = 6, len(skeleton)
    actions = rng.uniform(-1, 1, (N, K, len(PRIMITIVES["pick"].param_names)))
    start = E.normalize(E.encode(scene))
    states = np.repeat(start[None, None], K + 1, axis=1).repeat(N, axis=0)
    states = np.where(np.isnan(states), states, states + rng.normal(0, 0.05, states.shape))
    checks = candidate_checks(skeleton, scene, actions, states)
    assert set(WALKED_CHECKS) <= set(checks)
    for name, check in WALKED_CHECKS.items():
        np.testing.assert_array_equal(checks[name], check(skeleton, scene, actions, states), err_msg=name)
    assert len({tuple(v) for v in checks.values()}) > 1  # the candidates differ, and the checks see it


def test_the_ranking_measures_a_place_the_way_the_place_primitive_does():
    """`place_room` follows the chain's pick to the place; `Place.hand_room` starts from the scene holding
    the box: the same hand over the same neighbours, the same room (and none when nothing is held)."""
    pick, place = PRIMITIVES["pick"], PRIMITIVES["place"]
    scene = sample_scene(TASKS["constrained_packing/1"], 0)
    grasp = pick.unscale((0.0, 0.0, 0.0, 0.0))
    tool = pick.grasp_pose(scene, "red_box", pick.scale(grasp))
    held = scene.replace(tool=tool, joints=None, grasp=Grasp("red_box", tool.inverse() * scene.get("red_box").pose))
    skeleton, states = parse(("pick(red_box)", "place(red_box, table)")), np.zeros((1, 3, E.ROWS, E.F))
    rooms = []
    for x in np.linspace(0.35, 0.65, 4):
        for y in np.linspace(-0.4, 0.4, 5):
            params = place.params_at(scene, "table", x, y, 0.01, 0.0)
            rooms.append(place.hand_room(held, "red_box", "table", params))
            assert rooms[-1] == place_room(skeleton, scene, np.array([[grasp, params]]), states)[0, 0]
    assert min(rooms) == 0.0 and any(0.0 < r < math.inf for r in rooms)  # down on a neighbour, and clear of all
    assert place.hand_room(scene, "red_box", "table", params) == -math.inf
