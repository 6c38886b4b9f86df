"""The studio in headless Chromium (software WebGL): the end-to-end flow a person goes through, presets
and a task file made and opened again, several browsers on one state, a browser that leaves mid-plan,
an evaluation that outlives its browser and opens a trial, a failed simulation marked in the scene, the
view buttons, a glTF file downloaded and read back, and a shipped hook session sent to the robot
(franky-sim) and run to the end, the Robot panel's Look at a synthetic camera image naming what it
misses and holding Send back; and behind its token: a browser without it gets nothing, and of two
browsers with it the one that arms the robot is the only one that can send, while the other can still
stop the run."""

import contextlib
import dataclasses
import io
import logging
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from gsc.execution.sim import heuristic_actions
from gsc.models.untrained import untrained_library
from gsc.planning.planner import PRESET_NOTES, PlanParams
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.skeleton import parse
from studio import app as studio_app
from studio import auth
from studio import browser as B
from studio import state as S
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


@contextlib.contextmanager
def serving(token, sessions, tasks, **params):
    """A studio on untrained networks planning `quick`ly (`params` on top), served as `gsc-studio` serves it
    (behind the gate with a token)."""
    served = auth.open_server("127.0.0.1", 0, token)
    s = Studio(served.server, untrained_library(), sessions_root=sessions, tasks_root=tasks)
    quick(s)
    if params:
        s.update_params(**params)
    try:
        yield served, s
    finally:
        s.close()
        served.stop()


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    with serving(None, tmp_path_factory.mktemp("sessions"), tmp_path_factory.mktemp("tasks")) as (_, s):
        s.runs.sim_speed = 4.0
        yield s


@pytest.fixture(scope="module")
def gated(tmp_path_factory):
    with serving(TOKEN, tmp_path_factory.mktemp("sessions"), tmp_path_factory.mktemp("tasks"), candidates=4, steps=10) as served_studio:
        yield served_studio


def quick(s: Studio) -> None:
    """The paper's planner with 8 candidates: plans from the untrained networks in a fraction of a second."""
    s.edit_params(lambda st: S.apply_preset(st, "paper"))
    s.update_params(candidates=8)


@pytest.fixture(scope="module")
def browser():
    with B.chromium() as b:
        yield b


def url(s: Studio) -> str:
    return f"http://127.0.0.1:{s.server.get_port()}"


@contextlib.contextmanager
def studio_page(studio, browser):
    p = B.open_studio(browser, url(studio), viewport=B.SMALL)
    try:
        yield p
    finally:
        if not p.is_closed():
            p.close()


@pytest.fixture(scope="module")
def page(studio, browser):
    """The first browser's page (opened once: loading the studio in software WebGL takes a while)."""
    with studio_page(studio, browser) as p:
        yield p


def test_end_to_end_plan_scrub_simulate_screenshot(studio, page, tmp_path):
    s = studio
    B.choose(page, "Task", "hook_reach/2")
    B.wait_for(lambda: s.state.task == "hook_reach/2", 30, "the task to change")
    page.get_by_role("button", name="Plan").click()
    page.get_by_text("Plan ready").first.wait_for(timeout=60_000)
    assert s.state.plan is not None and len(s.state.trace.frames) == s.state.params.num_steps + 1
    page.get_by_role("tab", name="Player").click()
    timeline = page.get_by_role("slider").first
    timeline.focus()
    timeline.press("Home")  # scrub to the noisiest step
    B.wait_for(lambda: s.state.step == 0, 20, "the player to scrub to step 0")
    for _ in range(3):
        timeline.press("ArrowRight")
    B.wait_for(lambda: s.state.step == 3, 20, "the player to step forward")
    page.get_by_role("tab", name="Run").click()
    page.get_by_role("button", name="Simulate").click()
    B.wait_for(lambda: s.status.startswith("Simulation ") and s.jobs.busy is None and s.runs.reports, 120, "the simulation")
    page.get_by_text(f"{s.runs.reports[0].step} {s.runs.reports[0].status}").first.wait_for(timeout=20_000)  # the outcome shows
    B.dismiss_notifications(page)
    page.wait_for_timeout(1500)
    out = os.environ.get("GSC_SCREENSHOTS") or str(tmp_path)
    page.screenshot(path=os.path.join(out, "e2e.png"))
    assert B.blankness(B.canvas_png(page)) < 0.9  # the 3D canvas shows the scene, not one flat colour


def test_presets_and_a_task_with_a_goal_saved_and_loaded(studio, page):
    s = studio
    assert s.jobs.wait(60)
    page.get_by_role("tab", name="Parameters").click()
    B.choose(page, "Preset", "full")
    B.wait_for(lambda: s.state.params == PlanParams(), 30, "the full preset")
    page.get_by_text(PRESET_NOTES["full"]).first.wait_for(timeout=30_000)
    refine, rounds = page.get_by_label("Refine steps").first, page.get_by_label("Rounds").first
    B.wait_for(lambda: refine.input_value() == "200" and rounds.input_value() == "3", 30, "the fields to follow the preset")
    rounds.fill("1")
    B.wait_for(lambda: s.state.params.rounds == 1, 30, "the edit to reach the state")
    B.wait_for(lambda: page.get_by_label("Preset").first.input_value() == "custom", 30, "the preset to say custom")
    page.get_by_text("differs from full in rounds").first.wait_for(timeout=30_000)
    quick(s)

    page.get_by_role("tab", name="Task").click()
    page.get_by_role("button", name="Add goal predicate").click()
    B.wait_for(lambda: len(s.state.goal) == len(s.state.source.goal) + 1, 30, "a goal predicate to be added")
    goal = list(s.state.goal)
    B.text_box(page, "Task name").fill("browser/made")
    B.wait_for(lambda: s.goal_panel.name.value == "browser/made", 30, "the task's name")
    page.get_by_role("button", name="Save task").click()
    B.wait_for(lambda: (s.tasks_root / "browser_made.json").exists(), 60, "the task file")
    page.get_by_text("Task saved").first.wait_for(timeout=30_000)
    B.choose(page, "Task", "hook_reach/3")
    B.wait_for(lambda: s.state.task == "hook_reach/3", 60, "another task")
    B.choose(page, "Task files", "browser_made.json")
    page.get_by_role("button", name="Load task").click()
    B.wait_for(lambda: s.state.task == "browser/made", 60, "the task file to load")
    assert s.state.goal == goal and s.goal_panel.status.content.startswith("✓")
    page.get_by_text("Task loaded").first.wait_for(timeout=30_000)
    B.wait_for(lambda: page.get_by_label("Task").first.input_value() == "browser/made", 30, "the task dropdown to follow")


def traced(s) -> int:
    """Frames of the trace being sampled (none before the sampler's first frame)."""
    trace = s.state.trace
    return 0 if trace is None else len(trace.frames)


def paced(seconds: float):
    """`run_plan` with each sampler step held `seconds`: a plan that outlasts the test on any machine
    (the untrained models sample 1024 steps in seconds), without the CPU load of a big one."""
    real = studio_app.run_plan

    def run_plan(scene, skeleton, params, seed, library, on_step, job):
        def slow_step(i, steps, frame):
            time.sleep(seconds)
            on_step(i, steps, frame)

        return real(scene, skeleton, params, seed, library, slow_step, job)

    return run_plan


def test_browsers_share_one_state_and_one_plan_at_a_time(studio, browser, page, monkeypatch):
    s = studio
    monkeypatch.setattr(studio_app, "run_plan", paced(0.25))  # 1024 steps: over four minutes
    assert s.jobs.wait(60)
    a, b = page, B.open_studio(browser, url(s), timeout_s=400.0, viewport=B.SMALL)
    a.get_by_role("tab", name="Task").click()
    B.choose(a, "Task", "constrained_packing/1")
    B.wait_for(lambda: s.state.task == "constrained_packing/1", 60, "the task to change")
    B.wait_for(lambda: b.get_by_label("Task").first.input_value() == "constrained_packing/1", 60, "the second browser to follow")
    s.update_params(sampler="ancestral", steps=1024)
    a.get_by_role("button", name="Plan").click()
    B.wait_for(lambda: s.jobs.busy == "planning" and traced(s) > 2, 60, "planning to start")
    b.get_by_role("button", name="Plan").click()
    refused = lambda: any(title == "Plan refused" and "planning is already running" in body for title, body, _ in s.log)  # noqa: E731
    B.wait_for(refused, 120, "the second plan to be refused")  # (a loaded machine is slow to deliver the click)
    b.get_by_text("planning is already running").first.wait_for(timeout=120_000)  # ... and told to that browser
    a.close()  # the browser that asked leaves mid-plan
    seen = traced(s)
    B.wait_for(lambda: traced(s) > seen + 5, 60, "sampling to go on without its browser")
    assert s.jobs.busy == "planning"
    b.get_by_role("button", name="Cancel").click()  # the other browser can still cancel it ...
    B.wait_for(lambda: s.jobs.busy is None, 60, "the plan to stop")
    assert s.status == "Planning cancelled." and s.log[-1][0] == "Planning cancelled"  # (told to a browser that left)
    s.update_params(sampler="fast", steps=10, candidates=4)
    b.get_by_role("button", name="Plan").click()  # ... and plan again: the server is undisturbed
    b.get_by_text("Plan ready").first.wait_for(timeout=60_000)
    assert s.state.plan is not None and len(s.state.trace.frames) == 11
    b.close()


@pytest.fixture(scope="module")
def bench_page(studio, browser):
    """A page of its own for the workbench tests (the first browser's is closed by the test before them)."""
    with studio_page(studio, browser) as p:
        yield p


def test_an_evaluation_outlives_its_browser_shows_its_rate_and_opens_a_trial(studio, browser, bench_page):
    page = bench_page
    s = studio
    assert s.jobs.wait(60)
    quick(s)
    b = B.open_studio(browser, url(s), viewport=B.SMALL)
    b.get_by_role("tab", name="Evaluate").click()
    b.get_by_label("Trials").first.fill("4")
    B.wait_for(lambda: int(s.evaluate_panel.trials.value) == 4, 30, "the trial count")
    b.get_by_role("button", name="Evaluate", exact=True).click()
    B.wait_for(lambda: s.evaluator.current is not None, 60, "the evaluation to start")
    b.close()  # the browser that started it leaves: the run goes on, on the server
    ev = s.evaluator.current
    assert ev.finished.wait(300) and ev.status == "done" and ev.done == 4, ev.error
    assert ev.config.preset == "paper" and ev.config.plan == {"candidates": 8}
    page.get_by_role("tab", name="Evaluate").click()  # another browser sees the whole run
    page.get_by_text(f"{ev.succeeded} / 4").first.wait_for(timeout=60_000)
    page.get_by_text("done: 4 trials").first.wait_for(timeout=60_000)
    assert s.evaluate_panel.chart.visible
    first = ev.order[0]
    page.get_by_role("button", name=re.compile(rf"^#{first + 1} ")).click()  # open a trial: planned again, then simulated
    record = ev.records[first]
    B.wait_for(lambda: s.state.sampler_seed == record["seed"] and s.jobs.busy is None and s.status.startswith("Simulation "),
               180, "the trial to be planned again and simulated")
    assert np.allclose(s.state.plan.scores, record["scores"], atol=1e-5)


def red_pixels(png: bytes) -> int:
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int(((rgb[..., 0] > 180) & (rgb[..., 1] < 90) & (rgb[..., 2] < 90)).sum())


def test_a_failed_simulation_is_marked_in_the_scene(studio, bench_page):
    s, page = studio, bench_page
    assert s.jobs.wait(60)
    quick(s)
    page.get_by_role("tab", name="Task").click()
    B.choose(page, "Task", "hook_reach/1")
    B.wait_for(lambda: s.state.task == "hook_reach/1" and s.state.plan is None, 60, "the task")
    page.get_by_role("button", name="Plan").click()
    B.wait_for(lambda: s.state.plan is not None and s.jobs.busy is None, 60, "the plan")
    page.get_by_role("tab", name="Run").click()
    page.get_by_role("button", name="Simulate").click()
    B.wait_for(lambda: s.jobs.busy is None and s.runs.reports and s.status.startswith("Simulation "), 120, "the simulation")
    with s.lock:  # (the run's end sets the status, then redraws, under the lock)
        failure, drawn = s.state.failure, s.failure_view.drawn
    assert failure is not None and drawn is failure  # the untrained networks' plan fails, and it is drawn
    page.get_by_text(f"Step {failure.label}").first.wait_for(timeout=30_000)
    page.get_by_role("button", name="Show the failing step").click()
    B.wait_for(lambda: s.state.focus == failure.index, 30, "the player to jump to the failing step")
    B.dismiss_notifications(page)
    page.wait_for_timeout(2000)
    shown = red_pixels(B.canvas_png(page))
    s.failure_view._root.visible = False
    page.wait_for_timeout(2000)
    hidden = red_pixels(B.canvas_png(page))
    s.failure_view._root.visible = True
    assert shown > hidden + 100, (shown, hidden)  # the red outline is drawn in the browser


def test_the_view_buttons_move_the_browsers_camera(studio, bench_page):
    from studio.camera import VIEWS

    s, page = studio, bench_page

    def looks_along(view: str) -> bool:  # some browser's camera, as it reports it (another one may be open)
        want = np.divide(VIEWS[view][0], np.linalg.norm(VIEWS[view][0]))
        seen = [np.subtract(c.camera.position, c.camera.look_at) for c in s.server.get_clients().values()]
        return any(np.allclose(v / np.linalg.norm(v), want, atol=0.02) for v in seen)

    for view in ("Top", "Front", "Robot view", "Frame"):
        page.get_by_role("button", name=view, exact=True).click()
        B.wait_for(lambda: looks_along(view), 30, f"the {view} view")  # as the browser reports its camera


def test_a_glb_is_downloaded_and_read_back(studio, bench_page, tmp_path):
    from gsc.export import read_poses

    s, page = studio, bench_page
    page.get_by_role("tab", name="Sessions").click()
    with page.expect_download(timeout=60_000) as download:
        page.get_by_role("button", name="Export the scene (glTF)").click()
    path = tmp_path / "scene.glb"
    download.value.save_as(path)
    poses = read_poses(path)
    for o in s.state.scene.objects:
        assert poses[f"scene/{o.name}"].distance(o.pose)[0] < 1e-5


def test_a_shipped_hook_session_is_sent_to_the_robot_and_runs_to_the_end(studio, bench_page):
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
    from gsc.execution.simserver import FrankySim

    s, name = studio, "hook_reach-1_seed0"
    assert s.jobs.wait(60)
    shutil.copytree(Path(__file__).resolve().parents[1] / "sessions" / name, s.sessions_root / name)
    page = bench_page  # the last of the workbench page's tests: it closes the page, so the token tests' load alone
    try:
        page.get_by_role("tab", name="Sessions").click()
        page.get_by_role("button", name="Refresh the list").click()
        B.wait_for(lambda: name in s.sessions_panel.sessions.options, 60, "the session to be listed")
        B.choose(page, "Saved sessions", name)
        page.get_by_role("button", name="Load session").click()
        B.wait_for(lambda: s.status == f"Loaded session {name}.", 60, "the session to load")
        with FrankySim() as sim:
            try:
                page.get_by_role("tab", name="Run").click()
                page.get_by_text("Robot", exact=True).first.click()  # unfold the Robot folder
                B.text_box(page, "Robot address").fill(sim.host)
                B.wait_for(lambda: s.executor_panel.address.value == sim.host, 60, "the address to arrive")
                page.get_by_role("button", name="Connect").click()
                B.wait_for(lambda: s.runs.robot is not None, 60, "the robot to connect")
                page.get_by_label("Armed").check()
                B.wait_for(lambda: s.runs.control.held, 60, "the robot to be armed")
                s.runs.set_value("robot_speed", 1.0)
                page.get_by_role("button", name="Send to robot").click()
                page.get_by_role("button", name="Confirm: move the robot").click()
                B.wait_for(lambda: s.status.startswith("Robot run "), 300, "the robot run to end")
                assert s.status == "Robot run succeeded.", s.log
                assert [r.status for r in s.runs.reports if r.status != "running"] == ["succeeded"] * 4
                s.runs.robot.disconnect()
            finally:
                s.runs.robot, s.runs.robot_armed = None, False
    finally:
        page.close()


class FakeRobot:
    """A robot backend that connects and arms (nothing here runs on it)."""

    name = "fake"

    def connect(self):
        pass

    def arm(self):
        pass

    def disarm(self):
        pass


def test_the_robot_panel_looks_before_sending_and_names_what_the_camera_misses(studio, browser, tmp_path):
    import cv2

    from gsc.execution.safety import RobotCalibration
    from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP, CameraCalibration, TagMap
    from gsc.perception.render import SyntheticCamera

    s = studio
    assert s.jobs.wait(60)
    quick(s)
    s.select_task("hook_reach/1", 0)  # (its objects are all in the overhead camera's view, the arm at the perception pose)
    s.plan()
    assert s.jobs.wait(60) and s.state.plan is not None, s.log
    scene = s.state.plan.scene
    with SyntheticCamera(CameraCalibration.load(DEFAULT_CAMERA), TagMap.load(DEFAULT_TAG_MAP)) as camera:
        for file, hide in (("all.png", ()), ("no_hook.png", ("hook",))):
            cv2.imwrite(str(tmp_path / file), camera.render(scene, hide_tags=hide, arm_at=RobotCalibration().perception_pose))
    s.runs.robot_factory = lambda address: FakeRobot()
    s.runs.connect("fake-robot")
    try:
        with studio_page(s, browser) as page:
            page.get_by_role("tab", name="Run").click()
            page.get_by_text("Robot", exact=True).first.click()  # unfold the Robot folder
            page.get_by_label("Armed").check()
            B.wait_for(lambda: s.runs.control.held, 60, "the robot to be armed")
            send = page.get_by_role("button", name="Send to robot")
            B.wait_for(send.is_enabled, 60, "Send to robot to open (no camera: the scene is trusted unseen)")
            page.get_by_text("the plan's scene is trusted unseen").first.wait_for(timeout=60_000)

            B.text_box(page, "Camera").fill(str(tmp_path / "all.png"))
            B.wait_for(lambda: s.look.spec == str(tmp_path / "all.png"), 60, "the camera to arrive")
            B.wait_for(send.is_disabled, 60, "Send to robot to wait for a Look")
            page.get_by_role("button", name="Look", exact=True).click()
            page.get_by_text("The camera sees the plan's scene").first.wait_for(timeout=60_000)
            for name in scene.names:
                page.get_by_text(re.compile(rf"{name} seen, \d+\.\d cm from the plan's pose")).first.wait_for(timeout=30_000)
            assert set(s.look.view.nodes) == set(scene.names)  # a ghost of each at its perceived pose
            assert all(h.name == f"/perceived/{n}" for n, h in s.look.view.nodes.items())
            B.wait_for(send.is_enabled, 60, "Send to robot to open")

            B.text_box(page, "Camera").fill(str(tmp_path / "no_hook.png"))
            B.wait_for(lambda: s.look.spec == str(tmp_path / "no_hook.png"), 60, "the second image to arrive")
            page.get_by_role("button", name="Look", exact=True).click()
            page.get_by_text("NOT SEEN").first.wait_for(timeout=60_000)
            page.get_by_text(re.compile(r"hook NOT SEEN: its tag \(id \d+\) not visible")).first.wait_for(timeout=30_000)
            assert set(s.look.view.nodes) == set(scene.names) - {"hook"} and s.executor_panel.send.disabled
            B.wait_for(send.is_disabled, 60, "Send to robot to stay closed")
    finally:
        s.runs.arm(False)
        s.look.set_camera("")
        s.runs.robot, s.runs.robot_armed = None, False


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
            B.text_box(a, "Robot address").fill(sim.host)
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

