"""The Franka executor against franky-sim (a simulated FR3 speaking the libfranka protocol) on loopback.

Frame facts these tests rely on, read from franky-sim: the FR3 starts with its end effector at
about (0.554, 0, 0.521) in its base frame pointing straight down, and its end-effector frame
(`F_T_EE`, the Franka Hand's default) is the flange turned by -45 deg about z and moved 0.1034 m
along z; the simulated Panda's tool point is 0.105 m along the same axis, so the tool sits
1.6 mm beyond the robot's end-effector frame.
"""

import math
import threading
import time

import numpy as np
import pytest

from gsc.execution.base import ConnectionLost, ExecutionError, SafetyRefusal
from gsc.execution.safety import RobotCalibration, Workspace
from gsc.world.poses import Pose, from_yaw
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.skeleton import parse

franky = pytest.importorskip("franky")
pytest.importorskip("franky_sim")

from gsc.execution.franka import FrankaExecutor  # noqa: E402
from gsc.execution.sim import heuristic_actions  # noqa: E402
from gsc.execution.simserver import FrankySim  # noqa: E402

F_T_EE_FR3 = Pose.make((0.0, 0.0, 0.1034), from_yaw(-math.pi / 4))  # franky-sim's (and Desk's) Franka Hand
CALIBRATION = "assets/calibration/robot_identity.json"


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


SCENE = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25)))
PICK_PLACE = parse(["pick(red_box)", "place(red_box, table)"])


@pytest.fixture(scope="module")
def plan(world):
    return heuristic_actions(world, SCENE, PICK_PLACE)


def when(condition, then, delay: float) -> None:
    """On a thread: wait until `condition()`, wait `delay` seconds more, then call `then()`."""

    def wait():
        while not condition():
            time.sleep(0.002)
        time.sleep(delay)
        then()

    threading.Thread(target=wait, daemon=True).start()


@pytest.fixture(scope="module")
def sim():
    with FrankySim() as server:
        yield server


@pytest.fixture
def fresh_sim():
    with FrankySim() as server:
        yield server


@pytest.fixture
def executor(sim, world):
    ex = FrankaExecutor(sim.host, CALIBRATION, speed=1.0, world=world)
    ex.connect()
    yield ex
    ex.disconnect()


def test_pick_and_place_reaches_every_waypoint(executor, plan):
    reports = []
    executor.arm()
    result = executor.run(SCENE, PICK_PLACE, plan, progress=reports.append)
    assert result.success, result.first_failure
    assert [(r.index, r.status) for r in reports] == [(0, "running"), (0, "succeeded"), (1, "running"), (1, "succeeded")]
    assert not executor.armed  # one arming, one run
    # every move of the dry run's scripts was sent, in order, and reached within 2 mm and 0.5 deg
    sent = [m.target for m in executor.moves]
    scripted = [c.pose for s in executor.prepare(SCENE, PICK_PLACE, plan).scripts for c in s.moves()]
    assert len(sent) == 6 and all(a.distance(b)[0] < 0.02 for a, b in zip(sent, scripted))
    # independently of the executor's frame code: the FR3's own report, turned into the tool point
    ee_to_tool = F_T_EE_FR3.inverse() * RobotCalibration().flange_to_tool
    for m in executor.moves:
        d, a = (m.ee_in_base * ee_to_tool).distance(m.target)
        assert d < 0.002 and a < math.radians(0.5), (m.phase, d, a)
    # the gripper: open, grasp the box across its 5.5 cm side, open again
    assert [(g.action, round(g.width, 3)) for g in executor.grips] == [("open", 0.08), ("grasp", 0.055), ("open", 0.08)]
    assert all(g.ok for g in executor.grips) and abs(executor.grips[1].measured - 0.055) < 0.01
    # the scene after each step: the box in hand after the pick, on the table after the place
    assert reports[1].scene.held == "red_box" and reports[3].scene.held is None
    assert result.scene.tool.distance(executor.tool_pose())[0] < 1e-3


def test_a_shifted_base_is_commanded_in_the_robot_frame(sim, world, plan):
    # the robot base stands 4 cm behind and 2 cm left of the world origin, turned by 5 degrees
    base_in_world = Pose.make((-0.04, 0.02, 0.0), from_yaw(math.radians(5.0)))
    calib = RobotCalibration(world_to_base=base_in_world.inverse())
    ex = FrankaExecutor(sim.host, calib, speed=1.0, world=world)
    ex.connect()
    try:
        ex.arm()
        result = ex.run(SCENE, PICK_PLACE[:1], plan[:1])
        assert result.success, result.first_failure
        ee_to_tool = F_T_EE_FR3.inverse() * calib.flange_to_tool
        for m in ex.moves:
            want = base_in_world.inverse().matrix() @ m.target.matrix()  # numpy, not the executor's Pose code
            got = (m.ee_in_base * ee_to_tool).matrix()
            assert np.abs(want[:3, 3] - got[:3, 3]).max() < 0.002
            assert np.abs(want[:3, :3] - got[:3, :3]).max() < 0.01
    finally:
        ex.disconnect()


def test_stop_halts_the_arm_mid_motion(sim, world, plan):
    ex = FrankaExecutor(sim.host, CALIBRATION, speed=0.3, world=world)
    ex.connect()
    try:
        ex.arm()
        when(lambda: len(ex.moves) >= 1, ex.stop, 0.3)  # during the approach
        result = ex.run(SCENE, PICK_PLACE, plan)
        assert result.stopped and not result.success
        assert [r.status for r in result.reports] == ["stopped"] and "approach move" in result.reports[0].reason
        assert len(ex.moves) == 1 and ex.grips[0].action == "open" and len(ex.grips) == 1  # nothing sent after Stop
        stop = ex.last_stop
        assert stop is not None and stop.preempted - stop.requested < 0.1 and stop.latency < 1.0
        approach = PRIMITIVES["pick"].compile(SCENE, ("red_box",), PRIMITIVES["pick"].scale(plan[0])).moves()[-2]
        here = ex.tool_pose()
        assert here.distance(approach.pose)[0] > 0.05 and here.position[2] > approach.pose.position[2] + 0.05
        time.sleep(0.3)
        assert ex.tool_pose().distance(here)[0] < 1e-3  # it holds still
        # left safe: no errors, disarmed, and it can be armed and moved again
        assert not ex.armed
        ex.speed = 1.0
        ex.arm()
        again = ex.run(SCENE, PICK_PLACE[:1], plan[:1])
        assert again.success, again.first_failure
    finally:
        ex.disconnect()


def test_stop_during_a_gripper_command(fresh_sim, world, plan):
    ex = FrankaExecutor(fresh_sim.host, CALIBRATION, speed=1.0, world=world)
    ex.connect()
    try:
        ex.arm()
        when(lambda: len(ex.moves) == 2 and ex._gripping, ex.stop, 0.1)  # during the grasp
        result = ex.run(SCENE, PICK_PLACE, plan)
        assert result.stopped and "the gripper grasp" in result.reports[-1].reason
        assert [g.action for g in ex.grips] == ["open"] and len(ex.moves) == 2  # the grasp never completed
        assert 0.056 < ex.gripper_width() < 0.078  # the fingers stopped part-way, and the gripper still reports
        assert result.reports[-1].scene.held is None  # an interrupted step leaves the objects as they were
        # franky-sim never answers the grasp it stopped (a real gripper reports it aborted): the executor
        # notices, and wants a new connection before it moves anything again
        with pytest.raises(ConnectionLost, match="never answered"):
            ex.arm()
    finally:
        ex.disconnect()


def test_a_killed_simulator_is_reported_within_5_s(fresh_sim, world, plan):
    ex = FrankaExecutor(fresh_sim.host, CALIBRATION, speed=0.3, world=world)
    ex.connect()
    killed = []
    reports = []
    ex.arm()
    when(lambda: len(ex.moves) >= 1, lambda: (fresh_sim.kill(), killed.append(time.monotonic())), 0.2)
    with pytest.raises(ConnectionLost, match="lost the connection") as info:
        ex.run(SCENE, PICK_PLACE, plan, progress=reports.append)
    reported = time.monotonic() - killed[0]
    assert reported < 5.0, reported
    assert info.value.recover and info.value.result is not None
    assert reports[-1].status == "failed" and "lost the connection" in reports[-1].reason
    assert not ex.connected and not ex.armed
    with pytest.raises(ExecutionError, match="not connected"):
        ex.run(SCENE, PICK_PLACE, plan)


def test_a_frozen_robot_is_reported_within_5_s(fresh_sim, world, plan):
    """SIGSTOP: the robot stops answering without closing anything, as with a pulled cable."""
    ex = FrankaExecutor(fresh_sim.host, CALIBRATION, speed=0.3, world=world)
    ex.connect()
    frozen = []
    ex.arm()
    when(lambda: len(ex.moves) >= 1, lambda: (fresh_sim.freeze(), frozen.append(time.monotonic())), 0.2)
    with pytest.raises(ConnectionLost):
        ex.run(SCENE, PICK_PLACE, plan)
    assert time.monotonic() - frozen[0] < 5.0


def test_a_waypoint_outside_the_workspace_is_refused_before_any_motion(sim, world, plan):
    # a fence at y = 0.05: the box at y = 0.1 cannot be reached inside it
    calib = RobotCalibration(workspace=Workspace(high=(0.85, 0.05, 0.70)))
    ex = FrankaExecutor(sim.host, calib, speed=1.0, world=world)
    ex.connect()
    try:
        before = ex.tool_pose()
        ex.arm()
        with pytest.raises(SafetyRefusal, match=r"step 1, command \d+ .*y = 0\.\d+ m is outside the workspace box"):
            ex.run(SCENE, PICK_PLACE, plan)
        assert ex.moves == [] and ex.grips == []
        assert ex.tool_pose().distance(before)[0] < 1e-4  # nothing moved
        assert not ex.armed
    finally:
        ex.disconnect()


def test_a_plan_that_fails_in_simulation_is_refused_unless_overridden(sim, world):
    miss = np.array([[1.0, 1.0, 0.0, -0.5]])  # grasp 20 cm beside the box (yaw 0): the fingers close on nothing
    ex = FrankaExecutor(sim.host, CALIBRATION, speed=1.0, world=world)
    ex.connect()
    try:
        ex.arm()
        with pytest.raises(SafetyRefusal, match="fails in simulation: grasp failed"):
            ex.run(SCENE, PICK_PLACE[:1], miss)
        assert ex.moves == []
        ex.allow_sim_failure = True
        ex.arm()
        result = ex.run(SCENE, PICK_PLACE[:1], miss)
        assert len(ex.moves) == len(ex.prepare(SCENE, PICK_PLACE[:1], miss).scripts[0].moves())  # sent as simulated
        # franky-sim's gripper has nothing to catch and closes to the width asked for, so it reports a grasp
        assert [g.action for g in ex.grips] == ["open", "grasp"] and result.reports[0].status == "succeeded"
    finally:
        ex.disconnect()


def test_it_needs_an_address_a_connection_and_arming(sim, world, plan):
    with pytest.raises(ExecutionError, match="address"):
        FrankaExecutor("", CALIBRATION)
    with pytest.raises(ExecutionError, match="speed"):
        FrankaExecutor(sim.host, CALIBRATION, speed=1.5)
    ex = FrankaExecutor(sim.host, CALIBRATION, world=world)
    with pytest.raises(ExecutionError, match="not connected"):
        ex.run(SCENE, PICK_PLACE, plan)
    with pytest.raises(ExecutionError, match="not connected"):
        ex.arm()
    ex.connect()
    try:
        with pytest.raises(ExecutionError, match="not armed"):
            ex.run(SCENE, PICK_PLACE, plan)
        ex.arm()
        ex.disarm()
        with pytest.raises(ExecutionError, match="not armed"):
            ex.run(SCENE, PICK_PLACE, plan)
    finally:
        ex.disconnect()


def test_nobody_at_the_address_is_a_clear_error():
    ex = FrankaExecutor("127.3.2.1")  # no server there
    t0 = time.monotonic()
    with pytest.raises(ConnectionLost, match="127.3.2.1"):
        ex.connect()
    assert time.monotonic() - t0 < 5.0 and not ex.connected


def test_a_robot_error_is_reported_with_a_recover_action(executor):
    """franky-sim simulates no reflexes, but its gripper refuses a grasp wider than the hand: a real
    CommandException through the protocol, which is what any robot-side refusal looks like to franky."""
    from gsc.execution.base import RobotError

    executor.arm()
    with pytest.raises(RobotError, match="Command failed") as info:
        executor._call(lambda: executor._gripper.grasp(0.2, 0.05, 20.0, 0.01, 0.01), "grasp", worker=executor._hand)
    assert "Recover" in info.value.recover and not executor.armed and executor.connected
    assert executor.recover() is True
    executor.arm()
    assert executor.armed


def test_the_scene_after_each_step_is_perceived(sim, world, plan):
    """The perception hook sees the world after every step: here a camera rendering of the predicted world."""
    from gsc.perception import CameraCalibration, TagMap, perceive
    from gsc.perception.render import SyntheticCamera

    camera, tags = CameraCalibration.load(), TagMap.load()
    seen = []
    with SyntheticCamera(camera, tags) as synthetic:
        def look(expected):
            seen.append(expected)
            return perceive(synthetic.render(expected.replace(joints=None)), camera, tags, expected)

        ex = FrankaExecutor(sim.host, CALIBRATION, speed=1.0, world=world, perceive=look)
        ex.connect()
        try:
            ex.arm()
            result = ex.run(SCENE, PICK_PLACE[:1], plan[:1])
        finally:
            ex.disconnect()
    assert result.success and len(seen) == 2  # from the perception pose, before the run and after the step
    look = RobotCalibration.load(CALIBRATION).perception_pose
    assert all(s.tool.distance(look)[0] < 0.01 for s in seen)
    after = result.reports[0].scene
    assert after.held == "red_box" and after.tool.distance(seen[-1].tool)[0] < 1e-9  # robot state from the robot
    d = np.linalg.norm(after.get("hook").pose.p - SCENE.get("hook").pose.p)
    assert d < 0.005 and after.get("hook").pose != SCENE.get("hook").pose  # the hook as the camera saw it


def test_an_object_whose_support_cannot_be_told_stops_the_run_before_any_motion_of_the_plan(sim, world, plan):
    from gsc.perception import CameraCalibration, TagMap, perceive
    from gsc.perception.render import SyntheticCamera

    camera, tags = CameraCalibration.load(), TagMap.load()
    look = RobotCalibration.load(CALIBRATION).perception_pose
    stacked = make_object("yellow_box", resting_pose("yellow_box", make_object("yellow_box", Pose()).size, 0.5, 0.1, 0.3, 0.08))
    world_now = Scene((at("rack", 0.65, -0.2), at("red_box", 0.5, 0.1, 0.3), stacked))  # yellow on red, the rack's tag hidden
    with SyntheticCamera(camera, tags) as synthetic:
        image = synthetic.render(world_now, hide_tags=("rack",), arm_at=look)
        ex = FrankaExecutor(sim.host, CALIBRATION, speed=1.0, world=world, perceive=lambda expected: perceive(image, camera, tags, None))
        ex.connect()
        try:
            ex.arm()
            with pytest.raises(ExecutionError, match="yellow_box.*does not show what it stands on"):
                ex.run(SCENE, PICK_PLACE, plan)
        finally:
            ex.disconnect()
    assert [m.target for m in ex.moves] == [look] and ex.grips == []  # only the move to look from
    assert ex.moves[0].target.distance(ex.moves[0].reached)[0] < 0.01 and not ex.armed


def test_gsc_execute_with_a_camera_looks_from_the_perception_pose_first(sim, world, plan, tmp_path, monkeypatch):
    import cv2

    import gsc.execution.franka as franka_module
    from gsc.execution.commands import ExecuteConfig, run_execute
    from gsc.perception import CameraCalibration, TagMap
    from gsc.perception.render import SyntheticCamera
    from gsc.session import Session, save
    from gsc.world import encoding as E

    look = RobotCalibration.load(CALIBRATION).perception_pose
    with SyntheticCamera(CameraCalibration.load(), TagMap.load()) as synthetic:
        cv2.imwrite(str(tmp_path / "frame.png"), synthetic.render(SCENE, arm_at=look))
    arrays = {"candidate_actions": np.asarray(plan[:1], np.float32)[None], "candidate_states": np.zeros((1, 2, E.ROWS, E.F), np.float32),
              "candidate_scores": np.ones((1, 1), np.float32), "ranking": np.array([0])}
    path = save(Session("look", SCENE, PICK_PLACE[:1], {}, None, arrays), tmp_path)
    made = []

    class Recorded(FrankaExecutor):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, world=world, **kwargs)
            made.append(self)

    monkeypatch.setattr(franka_module, "FrankaExecutor", Recorded)
    lines = []
    code = run_execute(ExecuteConfig(str(path), "franka", host=sim.host, yes=True, speed=1.0, camera=(str(tmp_path / "frame.png"),)),
                       echo=lines.append)
    assert code == 0, lines
    moves = made[0].moves
    assert moves[0].target == look and moves[0].step == -1  # the camera looked first, the arm out of its way
    assert moves[-1].target == look and len(moves) == 1 + len(made[0].prepare(SCENE, PICK_PLACE[:1], plan[:1]).scripts[0].moves()) + 1
