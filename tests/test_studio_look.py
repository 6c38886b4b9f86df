"""The Robot panel's Look: the verdict on an observation against the plan's start scene (pure, no
camera), and the gate on Send to robot driven through the panel's handles on a real server, with
synthetic camera images of the studio's own scene."""

import json
import math

import cv2
import numpy as np
import pytest
import viser

from gsc.execution.base import ExecutionResult, StepReport
from gsc.execution.safety import RobotCalibration
from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP, CameraCalibration, TagMap
from gsc.perception.reconstruct import Observation, Sighting
from gsc.perception.render import SyntheticCamera
from gsc.models.untrained import untrained_library
from gsc.planning.planner import PlanParams
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object, resting_pose
from studio import state as S
from studio.app import Studio, main
from studio.perceived import MOVED_M, judge



class FakeRobot:
    """The robot backend protocol: every step succeeds at once."""

    name = "fake"

    def __init__(self):
        self.calls, self.armed = [], False

    def connect(self):
        pass

    def arm(self):
        self.armed = True

    def disarm(self):
        self.armed = False

    def stop(self):
        pass

    def run(self, scene, skeleton, actions, progress=None, stop=None):
        self.calls.append(scene)
        result = ExecutionResult(success=True, scene=scene)
        for i, step in enumerate(skeleton):
            result.reports.append(StepReport(i, step, "succeeded", scene=scene))
            progress(result.reports[-1])
        return result


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


PLANNED = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25), at("blue_box", 0.6, 0.2)))


def observed(scene: Scene, shift: dict[str, tuple[float, float, float]] | None = None, **fields) -> Observation:
    """An observation that saw every object of `scene` (those in `shift` moved by (dx, dy, dyaw)), less what
    `fields` (missing, ambiguous, ...) says otherwise."""
    shift = shift or {}
    seen = {}
    for i, o in enumerate(scene.objects):
        if o.name in fields.get("missing", {}) or o.name in fields.get("ambiguous", {}):
            continue
        dx, dy, dyaw = shift.get(o.name, (0.0, 0.0, 0.0))
        x, y, z = o.pose.position
        seen[o.name] = Sighting(i, Pose.from_xyz_yaw(x + dx, y + dy, z, o.pose.yaw + dyaw), "table", 0.0, np.zeros((4, 2)))
    return Observation(scene, seen, **fields)


# --- the verdict, pure ----------------------------------------------------------------------------


def test_everything_seen_where_planned_may_send():
    v = judge(observed(PLANNED, {"hook": (0.004, -0.003, 0.01)}), PLANNED)
    assert v.may_send and v.complete and v.reason() is None
    assert [c.status for c in v.checks] == ["seen"] * 3
    hook = next(c for c in v.checks if c.name == "hook")
    assert hook.offset.distance == pytest.approx(0.005) and hook.offset.dyaw == pytest.approx(0.01)
    assert "✓ `hook` seen, 0.5 cm from the plan's pose (x +0.4, y -0.3, z +0.0 cm; yaw +0.6°)" in v.markdown()


def test_a_missing_object_is_named_with_why_and_blocks():
    why = "its tag (id 4) is not visible: occluded, or the object is not where it was"
    v = judge(observed(PLANNED, missing={"hook": why}), PLANNED)
    assert not v.may_send and not v.complete and v.named("missing") == ["hook"]
    assert v.reason() == "not seen: hook"
    assert f"`hook` **NOT SEEN**: {why}" in v.markdown()


def test_an_object_whose_support_is_unknown_is_named_and_blocks():
    why = "the image does not show what it stands on"
    v = judge(observed(PLANNED, ambiguous={"blue_box": why}), PLANNED)
    assert not v.may_send and not v.complete and v.reason() == "support unknown: blue_box"
    assert f"`blue_box` **SUPPORT UNKNOWN**: {why}" in v.markdown()


def test_an_object_moved_beyond_the_tolerance_is_named_blocks_and_asks_for_a_new_plan():
    v = judge(observed(PLANNED, {"red_box": (MOVED_M + 0.005, 0.0, 0.0)}), PLANNED)
    assert not v.may_send and v.complete  # everything was seen: the perceived scene can be planned from
    assert v.named("moved") == ["red_box"] and "re-plan from the perceived scene" in v.reason()
    assert "`red_box` **MOVED** 2.5 cm" in v.markdown()
    turned = judge(observed(PLANNED, {"hook": (0.0, 0.0, math.radians(20))}), PLANNED)
    assert turned.named("moved") == ["hook"] and "yaw +20.0°" in turned.markdown()


def test_held_objects_assumed_supports_extras_and_problems():
    extra = Scene((*PLANNED.objects, at("yellow_box", 0.4, 0.3)))
    obs = observed(extra, assumed={"red_box": "on the table, as the expected scene has it"}, problems=["tag 9 is seen twice"])
    v = judge(obs, PLANNED)
    assert v.named("extra") == ["yellow_box"] and not v.may_send and "not in the plan's scene: yellow_box" in v.reason()
    text = v.markdown()
    assert "(assumed: on the table, as the expected scene has it)" in text and "- tag 9 is seen twice" in text


# --- the gate, through the panel's handles ---------------------------------------------------------


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    s = Studio(server, untrained_library(), sessions_root=tmp_path_factory.mktemp("sessions"),
               tasks_root=tmp_path_factory.mktemp("tasks"))
    S.apply_params(s.state, PlanParams(alpha=1.0, constraints=(), candidates=4, steps=6, rounds=1, refine=0))
    yield s
    s.close()
    server.stop()


@pytest.fixture(scope="module")
def camera():
    calib, tags = CameraCalibration.load(DEFAULT_CAMERA), TagMap.load(DEFAULT_TAG_MAP)
    with SyntheticCamera(calib, tags) as cam:
        yield cam


def photo(camera, scene: Scene, path, hide=()) -> str:
    """The overhead camera's image of `scene` with the arm at the perception pose, written to `path`."""
    cv2.imwrite(str(path), camera.render(scene, hide_tags=hide, arm_at=RobotCalibration().perception_pose))
    return str(path)


def click(button) -> None:
    button.value = True


def test_send_waits_for_a_look_that_sees_the_plans_scene(studio, camera, tmp_path):
    s, panel = studio, studio.executor_panel
    robot = FakeRobot()
    s.runs.robot_factory = lambda address: robot
    assert "trusted unseen" in panel.perceived.content
    click(s.plan_bar.plan)
    assert s.jobs.wait(60) and s.state.plan is not None, s.log
    plan = s.state.plan
    panel.address.value = "10.0.0.2"
    click(panel.connect)
    panel.armed.value = True
    assert not panel.send.disabled  # no camera: the plan's scene is trusted unseen, as before

    panel.camera.value = str(tmp_path / "nothing.png")
    assert panel.send.disabled and "press Look" in s.look.refusal()
    click(panel.look)
    assert "**Look failed**" in panel.perceived.content and "no such image file" in panel.perceived.content
    assert s.state.plan is plan and panel.camera.value == str(tmp_path / "nothing.png")  # nothing lost

    panel.camera.value = photo(camera, plan.scene, tmp_path / "hidden.png", hide=("hook",))
    click(panel.look)
    assert "`hook` **NOT SEEN**" in panel.perceived.content and panel.send.disabled
    s.runs.request_send(None)
    assert s.log[-1][:2] == ("Cannot send to the robot", "the camera does not see the plan's scene (not seen: hook)")
    assert set(s.look.view.nodes) == {"yellow_box"}

    panel.camera.value = photo(camera, plan.scene, tmp_path / "all.png")
    click(panel.look)
    assert "The camera sees the plan's scene" in panel.perceived.content and not panel.send.disabled
    assert set(s.look.view.nodes) == set(plan.scene.names)
    for name in plan.scene.names:  # each ghost where the object is planned (the synthetic camera is exact to a few mm)
        assert np.linalg.norm(np.subtract(s.look.view.nodes[name].position, plan.scene.get(name).pose.position)) < 0.005
    click(panel.send)
    s.runs.confirm_send(None)
    assert s.jobs.wait(10) and len(robot.calls) == 1
    assert s.look.refusal() is not None and not s.look.view.nodes  # after a run the camera must look again

    bad = tmp_path / "camera.json"
    bad.write_text(json.dumps({"width": 640}))
    real, s.look.camera_calib = s.look.camera_calib, bad
    try:
        click(panel.look)
    finally:
        s.look.camera_calib = real
    assert "**Look failed**" in panel.perceived.content and "missing field 'K'" in panel.perceived.content
    panel.camera.value = ""
    s.runs.robot, s.runs.robot_armed = None, False
    s.runs.control.release()


def test_a_moved_object_blocks_until_the_perceived_scene_is_planned_from(studio, camera, tmp_path):
    s, panel = studio, studio.executor_panel
    assert s.jobs.wait(30)
    s.select_task("hook_reach/1", 0)
    click(s.plan_bar.plan)
    assert s.jobs.wait(60) and s.state.plan is not None
    hook = s.state.plan.scene.get("hook")
    x, y, z = hook.pose.position
    moved = s.state.plan.scene.with_pose("hook", Pose.from_xyz_yaw(x - 0.05, y, z, hook.pose.yaw))
    panel.camera.value = photo(camera, moved, tmp_path / "moved.png")
    click(panel.look)
    assert "`hook` **MOVED** 5.0 cm" in panel.perceived.content and "re-plan from the perceived scene" in s.look.refusal()
    assert not panel.use_perceived.disabled
    click(panel.use_perceived)
    assert s.state.plan is None and s.state.scene.get("hook").pose.distance(moved.get("hook").pose)[0] < 0.005
    assert not s.look.view.nodes and panel.use_perceived.disabled  # the Look was of the old scene
    click(s.plan_bar.plan)
    assert s.jobs.wait(60) and s.state.plan is not None
    click(panel.look)  # the camera still sees the moved hook: now where the plan has it
    assert s.look.refusal() is None, panel.perceived.content
    panel.camera.value = ""


def test_with_two_cameras_a_look_takes_one_source_each_and_fuses_them(studio, tmp_path):
    from gsc.perception.calibration import load_cameras

    s, panel = studio, studio.executor_panel
    pair = "assets/calibration/camera_pair.json"
    assert s.jobs.wait(30)
    click(s.plan_bar.plan)
    assert s.jobs.wait(60) and s.state.plan is not None
    scene, tags = s.state.plan.scene, TagMap.load(DEFAULT_TAG_MAP)
    files = []
    for cam, hide in zip(load_cameras(pair), (("hook",), ())):  # the overhead view misses the hook, the far one sees it
        with SyntheticCamera(cam, tags) as synthetic:
            files.append(str(tmp_path / f"{cam.name}.png"))
            cv2.imwrite(files[-1], synthetic.render(scene, hide_tags=hide, arm_at=RobotCalibration().perception_pose))
    real, s.look.camera_calib = s.look.camera_calib, pair
    try:
        panel.camera.value = files[0]
        click(panel.look)
        assert "**Look failed**" in panel.perceived.content and "1 image source(s) for the 2 camera(s)" in panel.perceived.content
        panel.camera.value = ", ".join(files)
        click(panel.look)
        assert "The camera sees the plan's scene" in panel.perceived.content, panel.perceived.content
        assert s.look.current().observation.seen["hook"].camera == "far"
    finally:
        s.look.camera_calib = real
        panel.camera.value = ""


def test_a_bad_camera_calibration_is_refused_at_the_command_line(tmp_path, capsys):
    bad = tmp_path / "camera.json"
    bad.write_text("{not json")
    assert main(["--camera-calib", str(bad), "--untrained", "--port", "0"]) == 2
    assert "camera.json: not valid JSON" in capsys.readouterr().err
