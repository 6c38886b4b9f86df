"""State encoding: every feature in [-1, 1], exact round trip, skill object order."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.world import encoding as E
from gsc.world.poses import Pose, angle_between, join_tilt_yaw, top_down
from gsc.world.scene import Grasp, Scene, make_object

xs, ys, yaws = st.floats(0.3, 0.8), st.floats(-0.4, 0.4), st.floats(-math.pi, math.pi)


def scene_from(bx, by, byaw, hx, hy, hyaw, tilt=(0.0, 0.0)):
    up = np.array([tilt[0], tilt[1], 1.0])
    box_pose = Pose.make((bx, by, 0.05), join_tilt_yaw(up / np.linalg.norm(up), byaw))
    box = make_object("blue_box", box_pose)
    hook = make_object("hook", Pose.from_xyz_yaw(hx, hy, 0.02, hyaw))
    rack = make_object("rack", Pose.from_xyz_yaw(0.7, -0.3, 0.16, 0.4))
    return Scene((box, hook, rack), tool=Pose.make((0.5, 0.1, 0.3), top_down(0.7)), gripper=0.05)


@settings(max_examples=60, deadline=None)
@given(xs, ys, yaws, xs, ys, yaws, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3))
def test_round_trip(bx, by, byaw, hx, hy, hyaw, tx, ty):
    scene = scene_from(bx, by, byaw, hx, hy, hyaw, (tx, ty))
    state = E.normalize(E.encode(scene))
    assert state.shape == (E.ROWS, E.F)
    assert state.min() >= -1.0 and state.max() <= 1.0
    back = E.decode(state, scene)
    for a in scene.objects:
        b = back.get(a.name)
        assert np.allclose(a.pose.position, b.pose.position, atol=1e-9)
        # boxes and racks look the same turned by pi: compare up to their symmetry
        turns = [0.0, math.pi] if a.kind != "hook" else [0.0]
        err = min(angle_between(a.pose.orientation, (b.pose * Pose.from_xyz_yaw(0, 0, 0, t)).orientation) for t in turns)
        assert err < 1e-6
    assert np.allclose(back.tool.position, scene.tool.position) and angle_between(back.tool.orientation, scene.tool.orientation) < 1e-6
    assert math.isclose(back.gripper, scene.gripper, abs_tol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=E.ROWS * E.F, max_size=E.ROWS * E.F))
def test_one_objects_pose_decodes_as_in_the_whole_scene(values):
    scene = scene_from(0.5, 0.0, 0.3, 0.6, -0.2, 0.0)
    state = np.array(values).reshape(E.ROWS, E.F)
    whole = E.decode(state, scene)
    for o in scene.objects:
        assert E.decode_pose(state, scene, o.name) == whole.get(o.name).pose


@settings(max_examples=40, deadline=None)
@given(xs, ys, yaws, xs, ys, yaws, st.booleans())
def test_a_state_alone_gives_back_its_scene(bx, by, byaw, hx, hy, hyaw, holding):
    """`scene_of` needs no template: kinds and sizes come from the rows, names from `names` or the row."""
    scene = scene_from(bx, by, byaw, hx, hy, hyaw)
    if holding:
        tool = Pose.make((bx, by, 0.15), top_down(0.7))
        scene = scene.replace(tool=tool, grasp=Grasp("blue_box", tool.inverse() * scene.get("blue_box").pose))
    back = E.scene_of(E.encode(scene), {2: "blue_box"})
    assert back.names == ("blue_box", "hook_3", "rack_4") and back.held == scene.held
    same = E.decode(E.encode(scene), scene, normalized=False)
    for a, b in zip(same.objects, back.objects):
        assert (a.kind, a.pose) == (b.kind, b.pose) and np.allclose(a.size, b.size)
    assert back.tool == same.tool and back.grasp == same.grasp


def test_grasp_round_trips_through_the_held_flag():
    scene = scene_from(0.5, 0.0, 0.3, 0.6, -0.2, 0.0)
    box = scene.get("blue_box")
    held = scene.replace(grasp=Grasp("blue_box", scene.tool.inverse() * box.pose))
    back = E.decode(E.normalize(E.encode(held)), held)
    assert back.held == "blue_box" and E.decode(E.normalize(E.encode(scene)), scene).held is None


def test_even_the_biggest_things_stay_inside_the_range():
    """The reference code's rack size fell outside [-1, 1]; here nothing does, the table included."""
    scene = scene_from(0.5, 0.0, 0.3, 0.6, -0.2, 0.0)
    raw = E.encode(scene)
    lo, hi = np.array(E.NORMALISATION["low"]), np.array(E.NORMALISATION["high"])
    used = ~np.isnan(raw)
    assert np.all((raw >= lo) | ~used) and np.all((raw <= hi) | ~used)
    assert np.all(E.normalize(raw)[~E.occupied(scene)] == 0.0)  # empty rows are zero


def test_skill_order_puts_arguments_first():
    scene = scene_from(0.5, 0.0, 0.3, 0.6, -0.2, 0.0)
    assert E.canonical_order(scene) == ["table", "blue_box", "hook", "rack"]
    assert E.skill_order(scene, ("blue_box", "rack")) == ["blue_box", "rack", "table", "hook"]
    perm = E.permutation(scene, ("blue_box", "rack"))
    canon = E.encode(scene)
    skill = E.encode(scene, E.skill_order(scene, ("blue_box", "rack")))
    assert np.array_equal(np.nan_to_num(canon[perm], nan=7.0), np.nan_to_num(skill, nan=7.0))
    assert sorted(perm.tolist()) == list(range(E.ROWS))


def test_the_named_indices_name_the_features():
    named = {"x": E.X, "y": E.Y, "z": E.Z, "cos_yaw": E.COS_YAW, "sin_yaw": E.SIN_YAW, "up_x": E.UP_X, "up_y": E.UP_Y,
             "size_x": E.SIZE_X, "size_y": E.SIZE_Y, "size_z": E.SIZE_Z, "held": E.HELD, "gripper": E.GRIPPER}
    assert all(E.FEATURES[i] == name for name, i in named.items())
    assert E.FEATURES[E.SIZE] == ("size_x", "size_y", "size_z") and E.FEATURES[E.YAW] == ("cos_yaw", "sin_yaw")
    assert E.FEATURES[E.UP] == ("up_x", "up_y") and E.FEATURES[E.POSITION] == ("x", "y", "z") and E.FEATURES[E.XY] == ("x", "y")
