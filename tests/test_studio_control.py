"""One controller at a time (studio.control), without a browser: two browsers stood for by their client
ids, a robot backend that behaves like the Franka executor (an arming lasts one run, Stop disarms)."""

import threading

import pytest
import viser

from gsc.execution.base import ExecutionResult, StepReport
from gsc.models.untrained import untrained_library
from studio import state as S
from studio.app import Studio
from studio.control import ARMED, NOT_YOURS, Control


class Browser:
    """What the studio needs of a viser client here: its id (notifications to it are logged, not shown)."""

    def __init__(self, client_id: int):
        self.client_id = client_id


A, B = Browser(1001), Browser(1002)


class OneRunRobot:
    name = "one-run"

    def __init__(self):
        self.armed, self.calls, self._stop = False, 0, threading.Event()

    def connect(self):
        pass

    def arm(self):
        self.armed = True
        self._stop.clear()

    def disarm(self):
        self.armed = False

    def stop(self):
        self.armed = False
        self._stop.set()

    def run(self, scene, skeleton, actions, progress=None, stop=None):
        """Moves until Stop (or 30 s): the run a second browser has to be able to stop."""
        self.calls += 1
        progress(StepReport(0, skeleton[0], "running", scene=scene))
        stopped = self._stop.wait(30)
        self.armed = False
        report = StepReport(0, skeleton[0], "stopped" if stopped else "succeeded", scene=scene)
        progress(report)
        return ExecutionResult(success=not stopped, scene=scene, reports=[report], stopped=stopped)


def test_control_is_the_arming_browsers_until_released():
    c = Control()
    assert c.permits(A) and c.permits(B) and not c.holds(A)
    c.take(A)
    assert c.holds(A) and c.permits(A) and not c.permits(B) and c.permits(None)  # None: Python, the operator
    assert c.describe() == "control held by browser 1001"
    c.release()
    assert c.permits(B) and not c.held
    c.take(None)
    assert not c.permits(A) and c.describe() == "control held by Python"


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    s = Studio(server, untrained_library(), sessions_root=tmp_path_factory.mktemp("sessions"))
    s.edit_params(lambda st: S.apply_preset(st, "paper"))
    s.update_params(candidates=4, steps=6)
    s.executor_panel.confirm = lambda client, on_confirm: on_confirm(client)  # the dialog, confirmed at once
    yield s
    s.close()
    server.stop()


@pytest.fixture
def robot(studio):
    robot = OneRunRobot()
    studio.runs.robot_factory = lambda address: robot
    assert studio.jobs.wait(30)
    studio.plan()
    assert studio.jobs.wait(60) and studio.state.plan is not None
    studio.runs.connect("10.0.0.2", A)
    studio.log.clear()
    yield robot
    if studio.runs.control.held:
        studio.runs.stop()
        studio.jobs.wait(30)
        studio.runs.arm(False)


def last(s: Studio) -> tuple[str, str]:
    title, body, error = s.log[-1]
    assert error
    return title, body


def test_only_the_browser_that_armed_acts_on_the_run_tab_the_others_can_stop(studio, robot):
    s, runs = studio, studio.runs
    runs.arm(True, A)
    assert robot.armed and runs.control.holds(A) and "control held by browser 1001" in s.executor_panel.robot_status.content
    runs.request_send(B)
    assert last(s) == ("Cannot send to the robot", NOT_YOURS) and robot.calls == 0
    assert runs.confirm_send(B) is None and robot.calls == 0
    runs.arm(False, B)
    assert last(s) == ("Cannot arm or disarm the robot", NOT_YOURS) and robot.armed and s.executor_panel.armed.value
    assert runs.simulate(B) is None and last(s)[0] == "Cannot simulate"
    runs.connect("10.0.0.3", B)
    assert last(s)[0] == "Cannot connect to the robot" and runs.robot_address == "10.0.0.2"
    runs.set_value("robot_speed", 1.0, B)
    assert last(s)[0] == "Cannot change the run's settings" and runs.robot_speed == 0.2
    assert s.executor_panel.robot_speed.value == 0.2  # what that browser moved is put back
    runs.set_value("robot_speed", 0.1, A)
    assert runs.robot_speed == 0.1
    runs.request_send(A)  # confirmed at once (the fixture's dialog)
    assert s.jobs.busy == "robot run" and robot.calls == 1
    runs.arm(False, A)  # not even the holder disarms mid-run: Stop robot is for that
    assert "press Stop robot" in last(s)[1] and runs.control.holds(A)
    runs.stop()  # the Stop buttons ask no one: any browser may press them
    assert s.jobs.wait(30)
    assert s.status == "Robot run stopped." and not runs.robot_armed and not runs.control.held  # the run ended: released
    runs.arm(True, B)  # ... and another browser may take control
    assert runs.control.holds(B)


def test_while_armed_the_plan_scene_and_skeleton_are_not_edited_by_anyone(studio, robot):
    s = studio
    s.runs.arm(True, A)
    before = (s.state.task, s.state.scene, list(s.state.skeleton), s.state.plan, s.state.rank)
    for who in (A, B, None):
        s.select_task("hook_reach/2", 0, who)
        assert last(s) == ("Cannot change the task now", ARMED)
        assert s.plan(who) is None and last(s) == ("Cannot plan now", ARMED)
        s.choose(1, who)
        assert last(s) == ("Cannot choose another plan now", ARMED)
        s.edit_skeleton(lambda st: S.remove_step(st, 0), who)
        assert last(s) == ("Cannot edit the skeleton now", ARMED)
        name = s.state.scene.objects[-1].name
        s.release(name, (0.3, 0.3, 0.0), (1.0, 0.0, 0.0, 0.0), who)
        assert last(s) == ("Cannot move objects now", ARMED)
        assert not s.load_session("anything", who) and last(s) == ("Cannot load a session now", ARMED)
    assert (s.state.task, s.state.scene, list(s.state.skeleton), s.state.plan, s.state.rank) == before
    s.runs.arm(False, A)  # disarmed: edits go through again
    s.choose(1, B)
    assert s.state.rank == 1


def test_a_browser_that_leaves_in_control_disarms_an_idle_robot(studio, robot):
    s = studio
    s.runs.arm(True, A)
    s.runs.browser_left(B)  # another browser leaving changes nothing
    assert robot.armed and s.runs.control.holds(A)
    s.runs.browser_left(A)
    assert not robot.armed and not s.runs.control.held and s.log[-1][0] == "Robot disarmed"
