"""Each primitive executed with real physics: heuristic success, and the failure paths."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.eval.evaluate import trial_seed
from gsc.world import predicates as P
from gsc.world.motion import MotionScript
from gsc.world.poses import Pose
from gsc.world.primitives import PRIMITIVES, PrimitiveError
from gsc.world.primitives.pick import box_grasp_fits
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.tasks import TASKS, sample_scene

PICK, PLACE, PULL, PUSH = (PRIMITIVES[n] for n in ("pick", "place", "pull", "push"))


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


def polar(name, r, azimuth, yaw=0.0):
    return at(name, r * math.cos(azimuth), r * math.sin(azimuth), yaw)


def run(world, prim, scene, args, params=None):
    params = prim.heuristic(scene, args, np.random.default_rng(0)) if params is None else params
    return prim.execute(world, scene, args, params)


def test_pick_and_place_a_box(world):
    scene = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25)))
    out = run(world, PICK, scene, ("red_box",))
    assert out.success, out.reason
    assert out.scene.held == "red_box" and out.scene.get("red_box").pose.position[2] > 0.25
    assert [c.__class__.__name__ for c in out.script.commands].count("Gripper") == 2
    placed = run(world, PLACE, out.scene, ("red_box", "table"))
    assert placed.success, placed.reason
    assert P.on(placed.scene, "red_box", "table") and placed.scene.held is None


def test_place_on_the_rack(world):
    scene = Scene((at("rack", 0.55, 0.2, math.atan2(0.2, 0.55)), at("yellow_box", 0.5, -0.15)))
    held = run(world, PICK, scene, ("yellow_box",))
    out = run(world, PLACE, held.scene, ("yellow_box", "rack"))
    assert out.success, out.reason
    assert P.on(out.scene, "yellow_box", "rack")


def test_pull_brings_a_far_box_into_the_workspace(world):
    scene = Scene((polar("yellow_box", 0.73, 0.3, 0.5), at("hook", 0.42, -0.1)))
    assert not P.inworkspace(scene, "yellow_box")
    held = run(world, PICK, scene, ("hook",))
    assert held.success, held.reason
    out = run(world, PULL, held.scene, ("yellow_box", "hook"))
    assert out.success, out.reason
    assert P.inworkspace(out.scene, "yellow_box") and out.scene.held == "hook"


def test_push_puts_a_box_under_the_rack(world):
    scene = Scene((polar("rack", 0.78, 0.1, 0.1), polar("cyan_box", 0.58, 0.1), at("hook", 0.45, -0.25)))
    held = run(world, PICK, scene, ("hook",))
    out = run(world, PUSH, held.scene, ("cyan_box", "hook", "rack"))
    assert out.success, out.reason
    assert P.under(out.scene, "cyan_box", "rack")
    assert out.scene.get("rack").pose.distance(scene.get("rack").pose)[0] < 0.02


def test_bad_parameters_are_refused(world):
    scene = Scene((at("red_box", 0.5, 0.1),))
    with pytest.raises(PrimitiveError, match="finite"):
        PICK.execute(world, scene, ("red_box",), [0.0, float("nan"), 0.0, 0.0])
    with pytest.raises(PrimitiveError, match="4 parameters"):
        PICK.execute(world, scene, ("red_box",), [0.0, 0.0])
    with pytest.raises(PrimitiveError, match="no object named"):
        PICK.execute(world, scene, ("ghost",), [0.0] * 4)


def test_preconditions_fail_without_moving_anything(world):
    scene = Scene((polar("red_box", 0.75, 0.0),))
    out = PICK.execute(world, scene, ("red_box",), [0.0] * 4)
    assert not out.success and out.reason.startswith("precondition") and out.scene is scene
    out = PULL.execute(world, Scene((polar("red_box", 0.75, 0.0), at("hook", 0.45, -0.2))), ("red_box", "hook"), [0.0] * 4)
    assert not out.success and "needs hook in the hand" in out.reason


def test_a_grasp_beside_the_box_closes_on_nothing(world):
    scene = Scene((at("red_box", 0.5, 0.1),))
    params = PICK.unscale((0.2, 0.1, 0.0, 0.0))  # 20 cm off along x, 10 cm along y
    out = PICK.execute(world, scene, ("red_box",), params)
    assert not out.success and "closed on nothing" in out.reason


def test_a_grasp_whose_nearer_finger_comes_down_on_the_box_fails_and_does_not_fit(world):
    scene = Scene((at("blue_box", 0.5, 0.05, 0.2),))  # 5 x 5 cm: 6.8 cm across the fingers turned 30 degrees
    z = PICK.scale(PICK.heuristic(scene, ("blue_box",), np.random.default_rng(0)))[2]
    yaw = math.radians(30)
    for along, holds in ((0.0, True), (0.02, False)):  # along the line the fingers close on
        point = (-math.sin(yaw) * along, math.cos(yaw) * along)
        assert box_grasp_fits(scene.get("blue_box").size, yaw, point) == holds
        out = PICK.execute(world, scene, ("blue_box",), PICK.unscale((*point, z, yaw)))
        assert out.success == holds, out.reason


def test_placing_onto_another_box_is_a_collision(world):
    scene = Scene((at("red_box", 0.5, 0.1), at("blue_box", 0.55, -0.2)))
    held = run(world, PICK, scene, ("red_box",))
    x, y = 0.55, -0.2  # right on top of the blue box
    params = PLACE.params_at(held.scene, "table", x, y, 0.0, 0.0)
    out = PLACE.execute(world, held.scene, ("red_box", "table"), params)
    assert not out.success
    assert "blue_box" in out.reason
    blue = scene.get("blue_box")  # the outcome says where: on the blue box's top, under the red box
    assert out.contact is not None and np.hypot(out.contact[0] - x, out.contact[1] - y) < 0.06
    assert abs(out.contact[2] - (blue.pose.position[2] + blue.size[2] / 2)) < 0.02


def test_motion_script_json_round_trip(world):
    scene = Scene((at("red_box", 0.5, 0.1),))
    script = PICK.compile(scene, ("red_box",), PICK.scale(PICK.heuristic(scene, ("red_box",), np.random.default_rng(0))))
    again = MotionScript.from_json(script.to_json())
    assert again.to_json() == script.to_json()
    with pytest.raises(ValueError, match="phase"):
        MotionScript.from_json({**script.to_json(), "commands": [{"move": script.to_json()["commands"][1]["move"], "phase": "dance", "speed": 1}]})


def test_scale_maps_the_reference_ranges():
    assert np.allclose(PULL.scale([-1, -1, -1, -1]), [-0.2, -0.4, -0.05, -math.pi / 2])
    assert np.allclose(PUSH.scale([1, 1, 1, 1]), [-0.2, 0.4, 0.05, math.pi / 2])
    assert np.allclose(PICK.scale([-1, 1, 0, 1]), [-0.2, 0.1, 0.0, 3 * math.pi / 4])
    p = np.array([0.3, -0.2, 0.9, -0.5])
    assert np.allclose(PICK.unscale(PICK.scale(p)), p)


def test_pull_turns_the_hook_when_a_square_stroke_would_sweep_a_bystander(world):
    # hook_reach/2's fourth trial: the blue box stands beside the yellow box's way in, where the
    # handle and the hand across it pass in a square pull
    scene = sample_scene(TASKS["hook_reach/2"], trial_seed(0, 3))
    held = run(world, PICK, scene, ("hook",))
    args = ("yellow_box", "hook")
    square = PULL.stroke(held.scene, args, 0.0)
    assert PULL.clearance(held.scene, args, square) < 0.005
    out = run(world, PULL, held.scene, args, PULL.unscale(square))
    assert not out.success and "blue_box" in out.reason
    chosen = PULL.scale(PULL.heuristic(held.scene, args, np.random.default_rng(0)))
    assert chosen[3] != 0.0 and PULL.clearance(held.scene, args, chosen) > PULL.clearance(held.scene, args, square)
    out = run(world, PULL, held.scene, args)
    assert out.success, out.reason


def test_a_stroke_over_open_table_is_clear_and_one_through_a_box_is_not(world):
    held = run(world, PICK, Scene((polar("yellow_box", 0.73, 0.3), at("hook", 0.42, -0.1))), ("hook",)).scene
    args = ("yellow_box", "hook")
    stroke = PULL.stroke(held, args, 0.0)
    assert PULL.clearance(held, args, stroke) == math.inf  # nothing else on the table
    in_the_way = held.with_objects(held.objects + (polar("red_box", 0.55, 0.3),))  # on the box's way in
    assert PULL.clearance(in_the_way, args, stroke) == 0.0
    far = held.with_objects(held.objects + (polar("red_box", 0.55, -0.6),))
    assert 0.1 < PULL.clearance(far, args, stroke) < math.inf


def test_a_push_turned_into_the_racks_legs_is_not_clear(world):
    scene = Scene((polar("rack", 0.78, 0.1, 0.1), polar("cyan_box", 0.58, 0.1), at("hook", 0.45, -0.25)))
    held = run(world, PICK, scene, ("hook",)).scene
    args = ("cyan_box", "hook", "rack")
    assert len(P.legs(held.get("rack"))) == 4 and P.legs(held.get("hook")) == []
    square, turned = (PUSH.stroke(held, args, math.radians(a)) for a in (0, 30))
    assert PUSH.clearance(held, args, square) > 0.01  # the head goes in between the legs ...
    assert run(world, PUSH, held, args, PUSH.unscale(square)).success
    assert PUSH.clearance(held, args, turned) == 0.0  # ... turned 30 degrees it runs into one
    assert "rack was moved" in run(world, PUSH, held, args, PUSH.unscale(turned)).reason


def _stroke_clearance_pose_by_pose(prim, scene, args, physical, held, end):
    """What `HookStroke.clearance` measures, from a Pose and a SceneObject made at every point of the stroke."""
    from dataclasses import replace

    from gsc.world import footprint as F
    from gsc.world import objects as O
    from gsc.world.primitives.hook import STROKE_SAMPLE
    from gsc.world.primitives.pick import hand_levels

    obj, hook = scene.get(args[0]), scene.get(args[1])
    start, stop = prim.hook_poses(scene, obj.name, physical)
    travel = np.subtract(stop.position, start.position)
    a = np.array(obj.pose.position)
    b = a + travel if end is None else np.asarray(end, dtype=float)
    levels = []
    for f in np.linspace(0.0, 1.0, max(2, int(np.ceil(np.linalg.norm(travel) / STROKE_SAMPLE)) + 1)):
        here = Pose.make(start.position + f * travel, start.orientation)
        levels += [(r, 0.0, start.position[2] + O.HOOK_SIZE[2] / 2) for r in P.shapes(replace(hook, pose=here))]
        levels += hand_levels(here * held.inverse())
        carried = replace(obj, pose=Pose.make(a + f * (b - a), obj.pose.orientation))
        levels += [(r, 0.0, P.top_z(obj)) for r in P.shapes(carried)]
    legs = [leg for name in args[2:] for leg in P.legs(scene.get(name))]
    low = [r for r, _, high in levels if high < O.RACK_CLEARANCE]
    return min(P.nearest(levels, [o for o in scene.objects if o.name not in args]), F.nearest([(r, leg) for r in low for leg in legs]))


_STROKE_SCENE = Scene((polar("rack", 0.8, 0.35, 0.3), polar("cyan_box", 0.62, 0.35), polar("red_box", 0.55, -0.3, 0.4),
                       polar("blue_box", 0.75, -0.05), at("hook", 0.4, -0.05)))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from([("pull", ("red_box", "hook")), ("pull", ("blue_box", "hook")), ("push", ("cyan_box", "hook", "rack"))]),
       st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.floats(-0.15, 0.05), st.floats(-0.3, 0.3),
       st.one_of(st.none(), st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2))))
def test_a_strokes_clearance_is_the_least_over_the_poses_along_it(case, params, grasp_x, grasp_yaw, end):
    """Exactly the pose-by-pose measurement (the sweep moves each part without turning it), for the
    hook grasped at different points of its handle, the stroked object carried or set at an end of its own."""
    from gsc.world import objects as O

    name, args = case
    prim = PRIMITIVES[name]
    grasp = PICK.on_handle(np.array([grasp_x, O.HOOK_HANDLE_Y, 0.0, grasp_yaw]))
    held = PICK.grasp_pose(_STROKE_SCENE, "hook", grasp).inverse() * _STROKE_SCENE.get("hook").pose
    physical = prim.scale(np.array(params))
    stop = None if end is None else np.add(_STROKE_SCENE.get(args[0]).pose.position, (*end, 0.0))
    measured = prim.clearance(_STROKE_SCENE, args, physical, held, stop)
    assert measured == _stroke_clearance_pose_by_pose(prim, _STROKE_SCENE, args, physical, held, stop)


@settings(max_examples=80, deadline=None)
@given(st.sampled_from([("constrained_packing/2", "red_box", "rack"), ("rearrangement_push/1", "yellow_box", "table"),
                        ("hook_reach/1", "hook", "table")]),
       st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
def test_params_for_inverts_where_a_place_puts_its_object(case, params):
    task, obj, target = case
    scene = sample_scene(TASKS[task], 3)
    place = PRIMITIVES["place"]
    pose = place.object_pose(scene, obj, target, place.scale(params))
    back = place.params_for(scene, obj, target, pose, place.scale(params)[2])
    again = place.object_pose(scene, obj, target, place.scale(back))
    np.testing.assert_allclose(again.position, pose.position, atol=1e-6)
    turn = 2 * math.pi / (1 if obj == "hook" else 2)  # a box turned by half a turn is the same box
    assert abs(math.remainder(again.yaw - pose.yaw, turn)) < 1e-6


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.2, 0.2), st.floats(-0.1, 0.1), st.floats(-0.05, 0.05), st.floats(-math.pi / 4, 3 * math.pi / 4))
def test_on_handle_slides_a_hook_grasp_along_the_fingers_onto_the_handle(x, y, z, yaw):
    from gsc.world import objects as O

    moved = PICK.on_handle(np.array([x, y, z, yaw]))
    assert moved[2] == z and moved[3] == yaw  # height and turn as drawn
    if abs(math.cos(yaw)) < 0.5:  # the fingers close nearly along the handle: nothing to centre
        np.testing.assert_array_equal(moved, [x, y, z, yaw])
        return
    assert abs(moved[1] - O.HOOK_HANDLE_Y) < 1e-12
    shift = moved[:2] - (x, y)
    assert abs(shift[0] * math.cos(yaw) + shift[1] * math.sin(yaw)) < 1e-9  # along the fingers' line, not along the tool's x


def test_a_hook_grasped_on_the_handle_sits_in_the_hand_where_the_grasp_put_it(world):
    from gsc.world import objects as O

    scene = Scene((at("hook", 0.45, -0.1, 0.4), at("red_box", 0.55, 0.25)))
    for x, dy in ((-0.08, 0.012), (0.0, -0.02)):
        drawn = np.array([x, O.HOOK_HANDLE_Y + dy, 0.0, 0.1])
        grasp = PICK.on_handle(drawn)
        out = PICK.execute(world, scene, ("hook",), PICK.unscale(grasp))
        assert out.success, out.reason
        planned = PICK.grasp_pose(scene, "hook", grasp).inverse() * scene.get("hook").pose
        np.testing.assert_allclose(out.scene.grasp.offset.position, planned.position, atol=3e-3)


@pytest.mark.parametrize("yaw", [0.0, 0.8])
def test_the_modelled_hand_reaches_as_low_as_the_simulated_one(world, yaw):
    import pybullet as pb

    from gsc.world.poses import top_down
    from gsc.world.primitives.pick import hand_levels
    from gsc.world.robot import HAND_LINK

    tool = Pose.make((0.5, 0.1, 0.22), top_down(yaw))
    world.reset(Scene((at("red_box", 0.3, -0.3),)).replace(tool=tool, joints=None))
    reached = world.robot.tool_pose()
    assert np.linalg.norm(np.subtract(reached.position, tool.position)) < 0.002
    lowest = pb.getAABB(world.robot.body, HAND_LINK, physicsClientId=world.c)[0][2]  # the hand's body, without the fingers
    (_, body_low, _), _ = hand_levels(reached)
    assert lowest - 0.005 <= body_low <= lowest + 0.001  # a place next to a tall box hit it when this was 8 mm too high
