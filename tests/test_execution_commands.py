"""`gsc execute` on saved sessions: in simulation, against franky-sim, with perception from an image file."""

import json

import cv2
import numpy as np
import pytest

from gsc.execution.commands import ExecuteConfig, add_execute, run_execute
from gsc.execution.sim import heuristic_actions
from gsc.session import Session, save
from gsc.world import encoding as E
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.skeleton import parse

SKELETON = parse(["pick(red_box)", "place(red_box, table)"])


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


SCENE = Scene((at("red_box", 0.5, 0.1, 0.3), at("yellow_box", 0.45, -0.25)))


def session_with(actions, root, name="demo", with_plan=True, skeleton=SKELETON):
    K = len(skeleton)
    arrays = {
        "candidate_actions": np.asarray(actions, dtype=np.float32)[None],
        "candidate_states": np.zeros((1, K + 1, E.ROWS, E.F), np.float32),
        "candidate_scores": np.ones((1, K), np.float32),
        "ranking": np.array([0]),
    }
    return save(Session(name, SCENE, skeleton, {}, None, arrays if with_plan else None), root)


@pytest.fixture(scope="module")
def actions(world):
    return heuristic_actions(world, SCENE, SKELETON)


def test_the_parser_builds_the_config():
    import argparse

    parser = argparse.ArgumentParser()
    add_execute(parser.add_subparsers())
    args = parser.parse_args(["execute", "--session", "sessions/x", "--backend", "franka", "--host", "10.0.0.2", "--yes"])
    assert (args.backend, args.host, args.yes, args.speed) == ("franka", "10.0.0.2", True, 0.2)


def test_simulation_backend_runs_the_chosen_plan(tmp_path, actions):
    path = session_with(actions, tmp_path)
    lines = []
    assert run_execute(ExecuteConfig(str(path), "sim", json=str(tmp_path / "out.json")), echo=lines.append) == 0
    assert "step 1/2 pick(red_box): ok" in lines and lines[-1] == "done: every step succeeded"
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["success"] and [s["status"] for s in out["steps"]] == ["succeeded", "succeeded"]


def test_bad_input_is_refused_before_anything_runs(tmp_path, actions):
    lines = []
    assert run_execute(ExecuteConfig(str(tmp_path / "nothing"), "sim"), echo=lines.append) == 2 and "no such session" in lines[-1]
    path = session_with(actions, tmp_path, "empty", with_plan=False)
    assert run_execute(ExecuteConfig(str(path), "sim"), echo=lines.append) == 2 and "has no plan" in lines[-1]
    path = session_with(actions, tmp_path)
    assert run_execute(ExecuteConfig(str(path), "franka"), echo=lines.append) == 2 and "--host" in lines[-1]


def test_a_failing_step_fails_the_command(tmp_path):
    path = session_with(np.array([[1.0, 1.0, 0.0, -0.5], [0.0, 0.0, 0.0, 0.0]]), tmp_path)
    lines = []
    assert run_execute(ExecuteConfig(str(path), "sim"), echo=lines.append) == 1
    assert any("pick(red_box): FAILED (grasp failed" in line for line in lines)


def test_the_scene_is_perceived_from_the_camera_first(tmp_path, actions):
    from gsc.perception.calibration import CameraCalibration, TagMap
    from gsc.perception.render import SyntheticCamera

    moved = SCENE.with_pose("yellow_box", at("yellow_box", 0.45, -0.22).pose)  # someone nudged it by 3 cm
    with SyntheticCamera(CameraCalibration.load(), TagMap.load()) as camera:
        cv2.imwrite(str(tmp_path / "frame.png"), camera.render(moved.replace(joints=None)))
    path = session_with(actions, tmp_path)
    lines = []
    assert run_execute(ExecuteConfig(str(path), "sim", camera=(str(tmp_path / "frame.png"),), json=str(tmp_path / "o.json")), echo=lines.append) == 0
    assert any(line.startswith("perceived: yellow_box is 3.0 cm") for line in lines)
    final = Scene.from_json(json.loads((tmp_path / "o.json").read_text())["scene"])
    assert abs(final.get("yellow_box").pose.position[1] + 0.22) < 0.005  # the run started from what the camera saw
    # an object the camera cannot see is named, and nothing runs
    with SyntheticCamera(CameraCalibration.load(), TagMap.load()) as camera:
        cv2.imwrite(str(tmp_path / "frame.png"), camera.render(moved.replace(joints=None), hide_tags=("red_box",)))
    assert run_execute(ExecuteConfig(str(path), "sim", camera=(str(tmp_path / "frame.png"),)), echo=lines.append) == 1
    assert "red_box" in lines[-1] and "not seen" in lines[-1]


@pytest.fixture(scope="module")
def sim():
    pytest.importorskip("franky")
    from gsc.execution.simserver import FrankySim

    with FrankySim() as server:
        yield server


def test_franka_backend_against_franky_sim(tmp_path, actions, sim):
    path = session_with(actions[:1], tmp_path, skeleton=SKELETON[:1])  # the pick: enough for the command's path
    asked, lines = [], []
    declined = ExecuteConfig(str(path), "franka", host=sim.host, speed=1.0)
    assert run_execute(declined, echo=lines.append, confirm=lambda q: asked.append(q) or False) == 1
    assert sim.host in asked[0] and lines[-1] == "not confirmed: nothing was sent to the robot"
    assert any(line.startswith("dry run in simulation: 1 step,") for line in lines)
    lines.clear()
    agreed = ExecuteConfig(str(path), "franka", host=sim.host, speed=1.0, yes=True, json=str(tmp_path / "o.json"))
    assert run_execute(agreed, echo=lines.append) == 0, lines
    assert "step 1/1 pick(red_box): ok" in lines
    assert json.loads((tmp_path / "o.json").read_text())["success"]
    # a workspace that excludes the box: refused before any question is asked
    calib = json.loads(open("assets/calibration/robot_identity.json").read())
    calib["workspace"]["high"] = [0.85, 0.05, 0.7]
    (tmp_path / "fence.json").write_text(json.dumps(calib))
    lines.clear()
    fenced = ExecuteConfig(str(path), "franka", host=sim.host, calib=str(tmp_path / "fence.json"))
    assert run_execute(fenced, echo=lines.append, confirm=lambda q: pytest.fail("asked")) == 1
    assert any("outside the workspace: step 1" in line for line in lines) and lines[-1].startswith("refused")
