"""The studio behind its token, in headless Chromium: a browser without the token gets nothing; with
it the studio works, and of two browsers the one that arms the robot (franky-sim) is the only one
that can send, while the other can still stop the run."""

import dataclasses
import logging

import numpy as np
import pytest

from gsc.execution.sim import heuristic_actions
from gsc.models.untrained import untrained_library
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.skeleton import parse
from studio import auth
from studio import browser as B
from studio.app import Studio
from studio.control import ARMED, NOT_YOURS
from studio.placement import settled

why = B.available()
pytestmark = pytest.mark.skipif(why is not None, reason=why or "")

TOKEN = "browser-test-token-0123456789"


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


SCENE = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25)))  # tests/test_execution_franka.py's
PICK_PLACE = parse(["pick(red_box)", "place(red_box, table)"])


@pytest.fixture(scope="module")
def gated(tmp_path_factory):
    served = auth.open_server("127.0.0.1", 0, TOKEN)
    s = Studio(served.server, untrained_library(), sessions_root=tmp_path_factory.mktemp("sessions"))
    s.update_settings(candidates=4, steps=10)
    yield served, s
    s.close()
    served.stop()


@pytest.fixture(scope="module")
def browser():
    with B.chromium() as b:
        yield b


def test_a_browser_without_the_token_gets_no_panel_and_no_scene(gated, browser, caplog):
    served, s = gated
    caplog.set_level(logging.WARNING, logger="studio.auth")
    page = browser.new_page(viewport=B.SMALL)
    try:
        for target in ("/", "/?token=not-the-token-0123456789"):
            response = page.goto(f"http://127.0.0.1:{served.port}{target}")
            assert response.status == 403 and "needs its token" in page.content()
        page.wait_for_timeout(3000)  # (a browser with the page counts as a viser client about 2 s after it loads)
        assert page.get_by_role("button", name="Plan").count() == 0 and page.locator("canvas").count() == 0
        assert not s.server.get_clients()
    finally:
        page.close()
    logged = [r.getMessage() for r in caplog.records]
    assert "refused GET / from 127.0.0.1: no token" in logged  # (and the browser's favicon.ico, refused the same)
    assert "refused GET / from 127.0.0.1: a wrong token in the URL" in logged
    assert all(m.startswith("refused GET /") for m in logged)


def test_one_browser_arms_the_other_cannot_send_but_can_stop(gated, browser, world):
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
    from gsc.execution.simserver import FrankySim

    served, s = gated
    scene = settled(s.world, SCENE)

    def pick_and_place(state) -> None:
        state.scene, state.skeleton, state.custom = scene, list(PICK_PLACE), True

    s.edit_skeleton(pick_and_place)
    a = B.open_studio(browser, served.url, viewport=B.SMALL)  # the token in the URL, then the cookie
    B.wait_for(lambda: len(s.server.get_clients()) == 1, 60, "the first browser to connect")
    (a_id,) = s.server.get_clients()
    a.get_by_role("button", name="Plan").click()  # with the token, the studio works
    a.get_by_text("Plan ready").first.wait_for(timeout=120_000)
    plan = s.state.plan
    actions = np.broadcast_to(heuristic_actions(world, plan.scene, plan.skeleton), plan.candidate_actions.shape).copy()
    s.state.plan = dataclasses.replace(plan, candidate_actions=actions)  # (the untrained models' plans fail the dry run)
    b = B.open_studio(browser, served.url, timeout_s=400.0, viewport=B.SMALL)
    B.wait_for(lambda: len(s.server.get_clients()) == 2, 60, "the second browser to connect")
    try:
        with FrankySim() as sim:
            for page in (a, b):
                page.get_by_role("tab", name="Run").click()
                page.get_by_text("Robot", exact=True).first.click()  # unfold the Robot folder
            B.field(a, "Robot address").fill(sim.host)
            B.wait_for(lambda: s.executor_panel.address.value == sim.host, 60, "the address to arrive")
            a.get_by_role("button", name="Connect").click()
            B.wait_for(lambda: s.runs.robot is not None, 60, "the robot to connect")
            a.get_by_label("Armed").check()
            B.wait_for(lambda: s.runs.control.held, 60, "the robot to be armed")
            assert s.runs.control.holder == a_id
            b.get_by_role("button", name="Send to robot").click()
            B.wait_for(lambda: ("Cannot send to the robot", NOT_YOURS, True) in s.log, 120, "the second browser's send to be refused")
            b.get_by_text("Another browser armed the robot").first.wait_for(timeout=120_000)  # ... and told to it
            b.get_by_role("button", name="Plan").click()
            B.wait_for(lambda: ("Cannot plan now", ARMED, True) in s.log, 120, "a plan to be refused while armed")
            s.runs.set_value("robot_speed", 0.05)  # slow: the run outlasts the second browser's Stop
            a.get_by_role("button", name="Send to robot").click()
            a.get_by_role("button", name="Confirm: move the robot").click()
            B.wait_for(lambda: s.jobs.busy == "robot run" and any(r.status == "running" for r in s.runs.reports), 120,
                       "the robot to move")
            b.get_by_role("button", name="Stop robot").click()
            B.wait_for(lambda: s.jobs.busy is None, 120, "the run to stop")
            assert s.status == "Robot run stopped.", s.log
            assert not s.runs.robot_armed and not s.runs.control.held  # the run is over: control is released
            s.runs.robot.disconnect()
    finally:
        s.runs.robot, s.runs.robot_armed = None, False
        a.close()
        b.close()

