"""Safety before motion, without a robot: the calibration file, the workspace checks, the dry run."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.execution.base import SafetyRefusal
from gsc.execution.safety import FLANGE_TO_TOOL, RobotCalibration, Workspace, check_scripts, dry_run
from gsc.world.motion import APPROACH, TRANSIT, Gripper, Move, MotionScript
from gsc.world.poses import Pose, from_axis_angle, from_yaw, top_down
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.skeleton import parse

IDENTITY = RobotCalibration()


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


def tool(x, y, z, yaw=0.0):
    return Pose.make((x, y, z), top_down(yaw))


def script(*commands):
    return MotionScript("pick", ("red_box",), tuple(commands))


def test_the_shipped_calibration_is_the_identity_with_the_panda_tool():
    calib = RobotCalibration.load("assets/calibration/robot_identity.json")
    assert calib.world_to_base.distance(Pose()) == (0.0, 0.0)
    d, a = calib.flange_to_tool.distance(FLANGE_TO_TOOL)
    assert d < 1e-9 and a < 1e-9 and calib.workspace == Workspace()


def test_calibration_round_trip_and_errors(tmp_path):
    calib = RobotCalibration(Pose.make((0.1, -0.2, 0.0), from_yaw(0.3)), workspace=Workspace(min_z=0.02))
    path = tmp_path / "c.json"
    path.write_text(json.dumps(calib.to_json()))
    back = RobotCalibration.load(path)
    assert back.world_to_base.distance(calib.world_to_base)[0] < 1e-12 and back.workspace == calib.workspace
    for text, message in [
        ("{", "not valid JSON"),
        (json.dumps({"schema": 2}), "schema 2"),
        (json.dumps({"world_to_base": {"position": [0, 0]}}), "world_to_base"),
        (json.dumps({"workspace": {"low": [0, 0, 0], "high": [0, 1, 1]}}), "low < high"),
        (json.dumps({"workspace": {"lo": [0, 0, 0]}}), "workspace"),
        (json.dumps({"base": {}}), "unknown fields"),
    ]:
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            RobotCalibration.load(path)
    with pytest.raises(ValueError, match="no such calibration"):
        RobotCalibration.load(tmp_path / "missing.json")


def test_the_perception_pose_is_read_checked_and_defaults_for_older_files(tmp_path, world):
    from gsc.execution.safety import PERCEPTION_POSE, check_look

    doc = json.loads(open("assets/calibration/robot_identity.json").read())
    doc.pop("perception_pose", None)  # a file written before the field existed
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    assert RobotCalibration.load(path).perception_pose == PERCEPTION_POSE
    doc["perception_pose"] = {"position": [0.3, 0.1, 0.5], "orientation": list(top_down(0.2))}
    path.write_text(json.dumps(doc))
    calib = RobotCalibration.load(path)
    assert calib.perception_pose.distance(Pose.make((0.3, 0.1, 0.5), top_down(0.2)))[0] < 1e-12
    assert RobotCalibration.from_json(calib.to_json()).perception_pose == calib.perception_pose
    doc["perception_pose"]["position"] = [0.3, 0.1, 0.9]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="perception_pose.*outside the workspace"):
        RobotCalibration.load(path)
    # the move there is checked like any motion: from the robot's home pose it is clear; past the base axis it is not
    scene = Scene((make_object("red_box", resting_pose("box", (0.08, 0.055, 0.08), 0.5, 0.1, 0.0)),))
    assert check_look(world, scene, RobotCalibration()) == []
    behind = RobotCalibration(perception_pose=Pose.make((0.05, -0.1, 0.5), top_down(0.0)))
    assert any("base axis" in p for p in check_look(world, scene.replace(tool=Pose.make((0.05, 0.3, 0.5), top_down(0.0))), behind))


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1),
    st.floats(-math.pi, math.pi),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
)
def test_world_and_base_coordinates_invert(t, axis, angle, p):
    calib = RobotCalibration(Pose.make(t, from_axis_angle(axis, angle)))
    pose = Pose.make(p, top_down(0.4))
    back = calib.to_world(calib.to_base(pose))
    assert back.distance(pose)[0] < 1e-9 and back.distance(pose)[1] < 1e-6


@pytest.mark.parametrize(
    "pose, problem",
    [
        (tool(0.5, 0.0, 0.2), None),
        (tool(0.95, 0.0, 0.2), "x = 0.950 m is outside the workspace box"),
        (tool(0.5, -0.6, 0.2), "y = -0.600 m is outside"),
        (tool(0.5, 0.0, 0.8), "z = 0.800 m is outside"),
        (tool(0.5, 0.0, 0.005), "below the minimum height 0.010"),
        (tool(0.8, 0.5, 0.3), "beyond the reach limit"),
        (tool(0.08, 0.0, 0.3), "keep-out radius"),
        (Pose.make((0.5, 0.0, 0.2), from_axis_angle((1, 0, 0), math.pi * 0.6)), "leans"),
        (Pose.make((0.5, 0.0, 0.2)), "leans 180 deg"),  # pointing up
    ],
)
def test_workspace_problems(pose, problem):
    found = Workspace().problem(pose, Pose())
    assert (found is None) if problem is None else (problem in found), found


def test_the_workspace_is_checked_in_the_world_frame_and_reach_about_the_base():
    # the base stands 0.3 m along world x: a tool at world x = 0.5 is 0.2 m from it, inside the keep-out ring
    base_at_03 = RobotCalibration(world_to_base=Pose.make((-0.3, 0.0, 0.0)))
    assert "keep-out" in Workspace().problem(tool(0.4, 0.0, 0.3), base_at_03.world_to_base)
    assert Workspace().problem(tool(0.6, 0.0, 0.3), base_at_03.world_to_base) is None


def test_check_scripts_names_step_command_and_problem():
    ok = script(Gripper("open", 0.08), Move(tool(0.5, 0.1, 0.4), TRANSIT), Move(tool(0.5, 0.1, 0.05), APPROACH))
    low = script(Move(tool(0.5, 0.1, 0.4), TRANSIT), Move(tool(0.5, 0.1, 0.002), APPROACH), Gripper("grasp", 0.12))
    assert check_scripts([ok], IDENTITY, start=tool(0.4, 0.0, 0.44)) == []
    v = check_scripts([ok, low], IDENTITY)
    assert [(x.step, x.command) for x in v] == [(1, 1), (1, 2)]
    assert "below the minimum height" in str(v[0]) and str(v[0]).startswith("step 2, command 2")
    assert "gripper width 0.120" in v[1].problem
    # a line from one side of the base to the other passes through the robot's own column
    across = script(Move(tool(0.1, -0.3, 0.4), TRANSIT), Move(tool(0.1, 0.3, 0.4), TRANSIT))
    assert "line passes" in check_scripts([across], IDENTITY)[0].problem
    # the robot's start pose counts too
    assert check_scripts([ok], IDENTITY, start=tool(0.5, 0.0, 0.9))[0].command == -1


def test_dry_run_compiles_every_step_and_refuses_a_failing_one(world):
    scene = Scene((at("red_box", 0.5, 0.1, 0.3),))
    good = dry_run(world, scene, parse(["pick(red_box)"]), np.array([[0.0, 0.0, 0.0, -0.5]]))
    assert good.failures == [] and good.scripts[0].primitive == "pick" and len(good.scripts[0].moves()) >= 3
    assert check_scripts(good.scripts, IDENTITY, scene.tool) == []
    miss = np.array([[1.0, 1.0, 0.0, -0.5]])
    with pytest.raises(SafetyRefusal, match="step 1 .* fails in simulation: grasp failed") as info:
        dry_run(world, scene, parse(["pick(red_box)"]), miss)
    assert info.value.recover and "override" in info.value.recover
    overridden = dry_run(world, scene, parse(["pick(red_box)"]), miss, allow_failure=True)
    assert overridden.failures[0][0] == 0 and overridden.scripts[0] is not None
    # a step after the failed pick cannot even be compiled (nothing is held): refused even when overridden
    with pytest.raises(SafetyRefusal, match="step 2 .* no motion to send"):
        dry_run(world, scene, parse(["pick(red_box)", "place(red_box, table)"]), np.vstack([miss, np.zeros(4)]), allow_failure=True)
