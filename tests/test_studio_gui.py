"""The studio driven through its GUI handles, without a browser: a real viser server on a free port,
handle values set from Python (which runs their callbacks), untrained networks."""

import dataclasses
import json
import threading
import time

import numpy as np
import pytest
import viser

from gsc.execution.base import ExecutionResult, StepReport
from gsc.planning.planner import PRESET_NOTES, PlanParams
from gsc.world import predicates as P
from gsc.world.tasks import TASKS, dumps, load_task
from studio import state as S
from studio import task_files
from studio.app import Studio, main
from studio.lineage import resampled_steps
from studio.params_panel import ELSEWHERE, WIDGETS, shown_value
from gsc.models.untrained import untrained_library


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    s = Studio(server, untrained_library(), sessions_root=tmp_path_factory.mktemp("sessions"),
               tasks_root=tmp_path_factory.mktemp("tasks"))
    s.runs.sim_speed = 0.0
    yield s
    s.close()
    server.stop()


def fresh(s: Studio, task="hook_reach/1", seed=0, candidates=4, steps=6) -> Studio:
    assert s.jobs.wait(30)
    s.select_task(task, seed)
    s.state.shown = "1-4"
    # quick plans from untrained networks: one round, no refinement, no constraints
    S.apply_params(s.state, PlanParams(alpha=1.0, constraints=(), candidates=candidates, steps=steps, rounds=1, refine=0))
    s.state.sampler_seed = 0
    s.runs.executor_factory = s.runs.sim_executor
    s.log.clear()
    s.refresh()
    return s


def click(button) -> None:
    button.value = True


def plan_now(s: Studio):
    click(s.plan_bar.plan)
    assert s.jobs.wait(60)
    assert s.state.plan is not None, s.log
    return s.state.plan


def release(s: Studio, name: str, x: float, y: float, wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
    """What a browser's drag does: the gizmo moved, then its callbacks with phase 'end'."""
    gizmo = s.view.handle(name)
    gizmo.position, gizmo.wxyz = (x, y, float(gizmo.position[2])), wxyz
    event = viser.TransformControlsEvent(client=None, client_id=None, target=gizmo, phase="end")
    for callback in list(gizmo._impl_aux.update_cb):
        callback(event)


def errors(s: Studio) -> list[str]:
    return [f"{t}: {b}" for t, b, e in s.log if e]


def test_opens_on_hook_reach_with_the_world_in_view(studio):
    s = studio
    assert s.state.task == "hook_reach/1" and s.task_panel.task.value == "hook_reach/1"
    assert s.state.params == PlanParams() and s.params_panel.preset.value == "full"  # the table's planner
    assert PRESET_NOTES["full"] in s.params_panel.note.content
    world = s.world.read()
    for o in s.state.scene.objects:
        assert s.view.poses[o.name].distance(world.get(o.name).pose)[0] < 1e-6  # the view shows the settled world
        gizmo = s.view.handle(o.name)
        assert np.allclose(gizmo.position, o.pose.position, atol=1e-6)
    assert np.allclose(s.view._robot_cfg[:7], world.joints, atol=1e-6)
    assert len(s.task_panel.step_handles) == 4 and s.task_panel.status.content.startswith("✓")


def test_task_dropdown_and_resample(studio):
    s = fresh(studio)
    s.task_panel.task.value = "constrained_packing/2"
    assert s.state.task == "constrained_packing/2" and set(s.state.scene.names) == {"rack", "red_box", "yellow_box", "cyan_box"}
    assert set(s.view.poses) == set(s.state.scene.names) and len(s.task_panel.step_handles) == 6
    before = s.state.scene
    s.task_panel.seed.value = 5
    click(s.task_panel.resample)
    assert s.state.seed == 5 and s.state.scene != before
    assert s.sessions_panel.name.value == "constrained_packing-2_seed5"


def test_skeleton_editor(studio):
    s = fresh(studio)
    panel = s.task_panel
    panel.step_handles[0]["actions"].value = "Down"  # pull before the hook is picked
    assert [st.primitive for st in s.state.skeleton] == ["pull", "pick", "place", "pick"]
    assert panel.status.content.startswith("✗ step 1: pull(yellow_box, hook)")
    panel.step_handles[1]["actions"].value = "Up"
    assert panel.status.content.startswith("✓")
    click(panel.add)
    assert len(panel.step_handles) == 5 and "hand already holds" in panel.status.content
    new = panel.step_handles[4]
    new["primitive"].value = "place"
    assert s.state.skeleton[4].primitive == "place" and len(panel.step_handles[4]["args"]) == 2
    panel.step_handles[4]["args"][0].value = "yellow_box"
    assert s.state.skeleton[4].args == ("yellow_box", "table") and panel.status.content.startswith("✓")
    panel.step_handles[4]["actions"].value = "Remove"
    assert len(s.state.skeleton) == 4 and s.state.custom
    click(panel.reset)
    assert not s.state.custom and s.state.skeleton == list(TASKS["hook_reach/1"].steps)


def test_drag_release_moves_settles_or_reverts(studio):
    s = fresh(studio, "hook_reach/2")
    target = (0.45, 0.35) if all(np.hypot(0.45 - o.pose.position[0], 0.35 - o.pose.position[1]) > 0.15
                                 for o in s.state.scene.objects if o.name != "blue_box") else (0.55, -0.35)
    release(s, "blue_box", *target, wxyz=(np.cos(0.2), 0.0, 0.0, np.sin(0.2)))
    moved = s.state.scene.get("blue_box").pose
    assert np.hypot(moved.position[0] - target[0], moved.position[1] - target[1]) < 0.01 and abs(moved.yaw - 0.4) < 0.02
    assert s.world.read().get("blue_box").pose.distance(moved)[0] < 1e-6 and s.view.poses["blue_box"] == moved
    assert s.last_release_s is not None and not errors(s)
    rack = s.state.scene.get("rack").pose.position
    release(s, "blue_box", rack[0], rack[1])  # onto the rack's top
    assert P.on(s.state.scene, "blue_box", "rack")
    settled = s.state.scene
    release(s, "blue_box", 1.5, 0.0)  # off the table
    assert s.state.scene == settled and "hang off the table" in errors(s)[-1]
    assert np.allclose(s.view.handle("blue_box").position, settled.get("blue_box").pose.position, atol=1e-6)  # put back
    assert s.world.read().get("blue_box").pose.distance(settled.get("blue_box").pose)[0] < 1e-4
    release(s, "blue_box", 0.0, 0.05)
    assert "robot's base" in errors(s)[-1]
    s.task_panel.drag.value = False  # no handles: the objects hang under plain frames
    assert not isinstance(s.view.handle("blue_box"), viser.TransformControlsHandle)
    assert np.allclose(s.view.handle("blue_box").position, settled.get("blue_box").pose.position, atol=1e-6)
    s.task_panel.drag.value = True
    assert isinstance(s.view.handle("blue_box"), viser.TransformControlsHandle)


def test_parameters_panel_builds_the_plan_parameters(studio):
    s = fresh(studio)
    p, f = s.params_panel, s.params_panel.fields
    f["gamma"].value = 0.3
    p.per_link.value = True
    assert len(p.link_sliders) == 3 and all(sl.value == 0.3 for sl in p.link_sliders)
    p.link_sliders[1].value = 0.9
    f["alpha"].value = 4.0
    f["start_guidance"].value = 1.5
    f["candidates"].value = 7
    p.seed.value = 11
    f["sampler"].value = "ancestral"
    assert f["steps"].value == 128  # the sampler's default step count
    f["steps"].value = 9
    params = S.plan_params(s.state)
    assert params.gammas == (0.3, 0.9, 0.3, 0.3) and params.gamma == 0.3 and params.alpha == 4.0
    assert params.sampler == "ancestral" and params.num_steps == 9 and params.candidates == 7 and s.state.sampler_seed == 11
    assert params.start_guidance == 1.5
    f["candidates"].value = 0  # the planner refuses it: named, and the box put back
    assert "candidates must be at least 1" in errors(s)[-1] and f["candidates"].value == 7 and s.state.params.candidates == 7


# Every PlanParams field through its widget, a value away from the full preset's (sampler before steps: switching resets them).
THROUGH_WIDGETS = {"gamma": 0.35, "alpha": 2.5, "sampler": "ancestral", "steps": 17, "corrector": 2, "start_guidance": 1.5,
                   "candidates": 5, "rounds": 2, "rank_checks": False, "rollout_check": False, "refine": 7,
                   "places_from_states": False, "grasps_on_handle": False, "search": 3, "search_moves": 2}


def test_every_plan_parameter_round_trips_through_the_parameters_tab(studio):
    s = fresh(studio)
    p = s.params_panel
    fields = [f for f in S.PARAM_FIELDS if f not in ELSEWHERE]
    assert list(p.fields) == fields and set(THROUGH_WIDGETS) == set(fields) and set(WIDGETS) == set(fields)
    for name, value in THROUGH_WIDGETS.items():
        p.fields[name].value = value
    p.per_link.value = True
    p.link_sliders[0].value = 0.8
    c = s.constraints_panel
    c.kind.value = "clear_places"
    click(c.add)
    got = S.plan_params(s.state)
    assert {name: getattr(got, name) for name in THROUGH_WIDGETS} == THROUGH_WIDGETS
    assert got.gammas == (0.8, 0.35, 0.35, 0.35) and got.constraints[0]["kind"] == "clear_places" and got.trace
    assert p.preset.value == "custom" and "differs from full in" in p.note.content
    odd = PlanParams.preset("paper", **{**THROUGH_WIDGETS, "gamma": 0.6, "gammas": [0.2, 0.4, 0.6, 0.8]})
    s.edit_params(lambda st: S.apply_params(st, odd))  # and back: the state into every widget
    for name, handle in p.fields.items():
        assert handle.value == shown_value(odd, name), name
    assert p.per_link.value and [sl.value for sl in p.link_sliders] == [0.2, 0.4, 0.6]
    assert S.plan_params(s.state) == dataclasses.replace(odd, trace=True)


def test_presets_in_the_parameters_tab(studio):
    s = fresh(studio)
    p = s.params_panel
    assert p.preset.value == "custom"  # fresh()'s quick settings
    p.preset.value = "paper"
    assert s.state.params == PlanParams.preset("paper") and PRESET_NOTES["paper"] in p.note.content
    assert not p.fields["rank_checks"].value and p.fields["rounds"].value == 1 and not s.constraints_panel.entries
    p.preset.value = "full"
    assert s.state.params == PlanParams() and p.fields["refine"].value == 200 and len(s.constraints_panel.entries) == 1
    p.fields["rounds"].value = 1
    assert p.preset.value == "custom" and s.state.params.rounds == 1 and "rounds" in p.note.content
    p.preset.value = "custom"  # not a choice: the dropdown says what the fields are
    assert p.preset.value == "custom" and s.state.params.rounds == 1
    p.fields["rounds"].value = 3
    assert p.preset.value == "full"
    s.constraints_panel.entries[0]["fields"]["weight"].value = "10"  # the preset's constraint edited
    assert p.preset.value == "custom"


def test_constraints_panel_edits_checks_and_draws(studio):
    s = fresh(studio)
    c = s.constraints_panel
    c.kind.value = "inside_region"
    click(c.add)
    assert len(c.entries) == 1 and c.entries[0]["status"].content == "✓ ok"
    assert "/constraints/c0/region" in c.regions
    c.entries[0]["fields"]["high"].value = "0.3, 0.1"
    assert c.entries[0]["status"].content.startswith("✗") and "'high'" in c.entries[0]["status"].content
    assert "/constraints/c0/region" not in c.regions  # an invalid constraint is not drawn
    click(s.plan_bar.plan)
    assert s.jobs.wait(10) and "constraint 1" in errors(s)[-1] and s.state.plan is None
    c.entries[0]["fields"]["high"].value = "0.7, 0.3"
    c.kind.value = "keep_away"
    click(c.add)
    assert len(c.entries) == 2 and "/constraints/c1/away" in c.regions
    click(c.entries[0]["remove"])
    assert [e.spec["kind"] for e in s.state.constraints] == ["keep_away"]
    plan = plan_now(s)  # guidance through the untrained networks
    assert plan.params.constraints[0]["kind"] == "keep_away"


def test_plan_progress_player_and_candidates(studio):
    s = fresh(studio, candidates=6, steps=8)
    plan = plan_now(s)
    trace = s.state.trace
    assert len(trace.frames) == 9 and not trace.live and s.plan_bar.progress.value == 100.0
    assert s.plan_bar.cancel.disabled and s.log[-1][0] == "Plan ready"
    assert s.player.timeline.max == 8 and s.player.timeline.value == 8
    table = s.player.table.content
    assert table.count("\n| ") == 6 and f"#{plan.ranking[0]}" in table.splitlines()[2]
    failed = [name for name, v in plan.checks.items() if v[plan.ranking[0]] < 1.0]
    assert table.splitlines()[2].endswith(f"| {', '.join(failed) or 'none'} |")  # the checks the best one fails
    ghosts = s.chain_view._nodes["ghosts/hook"]
    clean = np.array(ghosts.batched_positions)
    s.player.timeline.value = 2  # scrub back towards the noise
    assert s.state.step == 2 and not np.allclose(np.array(ghosts.batched_positions), clean)
    assert "Step **3** of 9" in s.player.where.content
    s.player.shown.value = "1-2"
    assert len(s.chain_view._nodes["ghosts/hook"].batched_positions) == 2 * 4  # 2 candidates x 4 nodes (the hook moves from the first step on)
    s.player.shown.value = "1-99"
    assert "only 6 candidates" in errors(s)[-1] and s.state.shown == "1-2"
    s.player.choice.value = "rank 3"
    assert s.state.rank == 2 and np.array_equal(S.chosen(s.state).actions, plan.candidate_actions[plan.ranking[2]])
    click(s.player.play)
    assert s.player.playing and s.player.play.label == "Pause"
    try:
        seen = set()
        for _ in range(40):
            seen.add(s.state.step)
            threading.Event().wait(0.05)
    finally:
        click(s.player.play)
    assert not s.player.playing and s.player.play.label == "Play"
    assert len(seen) > 2  # the player steps through the timeline


def test_the_player_shows_which_candidates_the_search_kept(studio):
    s = fresh(studio, "rearrangement_push/1", candidates=6, steps=8)
    assert not s.player.lineage.visible and "No population search" in s.player.search.content
    s.update_params(search=3)
    plan = plan_now(s)
    resampled = resampled_steps(plan.lineage)
    assert plan.lineage.shape == (8, 6) and resampled  # an untrained chain's weights are far from even
    assert s.player.lineage.visible and f"Resampled at steps {', '.join(str(i + 1) for i in resampled)}." in s.player.search.content
    shown = s.player.lineage.image
    s.player.timeline.value = resampled[0]
    parents = len(set(plan.lineage[resampled[0]].tolist()))
    assert f"6 candidates come from {parents} ({6 - parents} let go)" in s.player.search.content
    assert not np.array_equal(s.player.lineage.image, shown)  # the step's marker moved
    s.update_params(search=0)
    plan_now(s)
    assert not s.player.lineage.visible and "No population search" in s.player.search.content


def test_a_second_plan_is_refused_cancel_and_live_streaming(studio):
    s = fresh(studio, candidates=8, steps=900)
    s.update_params(sampler="ancestral", steps=900)
    click(s.plan_bar.plan)
    job = s.jobs.current
    assert job is not None and s.jobs.busy == "planning"
    for _ in range(200):
        if len(s.state.trace.frames) >= 3:
            break
        threading.Event().wait(0.02)
    assert 3 <= len(s.state.trace.frames) < 900 and s.state.trace.live  # frames stream in while sampling runs
    assert 0 < s.plan_bar.progress.value < 100
    click(s.plan_bar.plan)  # a second Plan while one runs
    assert "Plan refused" in errors(s)[-1] and "planning is already running" in errors(s)[-1]
    s.select_task("hook_reach/2", 0)  # editing the problem waits too
    assert "Cannot change the task" in errors(s)[-1] and s.state.task == "hook_reach/1"
    click(s.plan_bar.cancel)
    assert s.jobs.wait(30) and job.cancelled
    assert s.state.plan is None and not s.state.trace.live and s.status == "Planning cancelled."
    plan_later = fresh(s)
    assert plan_now(plan_later) is not None  # the studio plans again afterwards


class FakeExecutor:
    """The executor protocol, for the panel: reports every step, can be held until Stop."""

    name = "fake"

    def __init__(self, hold=False):
        self.hold, self.calls = hold, []

    def run(self, scene, skeleton, actions, progress=None, stop=None):
        self.calls.append((scene, tuple(skeleton), np.array(actions)))
        result = ExecutionResult(success=True, scene=scene)
        for i, step in enumerate(skeleton):
            progress(StepReport(i, step, "running", scene=scene))
            if self.hold and stop.wait(10):
                report = StepReport(i, step, "stopped", "stopped by the operator", scene)
                result.reports.append(report), progress(report)
                result.success, result.stopped = False, True
                return result
            report = StepReport(i, step, "succeeded", scene=scene)
            result.reports.append(report), progress(report)
        return result

    def connect(self):
        self.connected = True

    def arm(self):
        self.armed = True

    def disarm(self):
        self.armed = False

    def stop(self):
        self.stopped = True


def test_executor_panel_against_the_protocol(studio):
    s = fresh(studio)
    click(s.executor_panel.simulate)
    assert "press Plan first" in errors(s)[-1]
    plan = plan_now(s)
    fake = FakeExecutor()
    s.runs.executor_factory = lambda on_frame: fake
    click(s.executor_panel.simulate)
    assert s.jobs.wait(10)
    scene, skeleton, actions = fake.calls[0]
    assert scene == plan.scene and skeleton == plan.skeleton and np.array_equal(actions, plan.actions)
    assert [r.status for r in s.runs.reports] == ["succeeded"] * 4 and s.executor_panel.outcome.content.count("✓") == 4
    assert s.status == "Simulation succeeded."
    held = FakeExecutor(hold=True)
    s.runs.executor_factory = lambda on_frame: held
    click(s.executor_panel.simulate)
    assert not s.executor_panel.stop.disabled
    click(s.executor_panel.stop)
    assert s.jobs.wait(10) and s.status == "Simulation stopped." and s.runs.reports[-1].status == "stopped"


def test_simulate_runs_the_plan_in_pybullet_and_animates(studio):
    s = fresh(studio)
    plan = plan_now(s)
    drawn = []
    real = s.runs.animator

    def counting(scene):
        animate = real(scene)

        def on_frame(world):
            drawn.append(world.steps)
            animate(world)

        return on_frame

    s.runs.animator = counting
    try:
        click(s.executor_panel.simulate)
        assert s.jobs.wait(120)
    finally:
        s.runs.animator = real
    assert s.runs.reports and s.runs.reports[0].status in ("succeeded", "failed") and len(drawn) > 10
    assert s.state.scene.joints != plan.scene.joints  # the arm moved, and the studio's world followed
    assert np.allclose(s.world.read().joints, s.state.scene.joints, atol=1e-3)
    assert np.allclose(s.view._robot_cfg[:7], s.state.scene.joints, atol=1e-6)
    click(s.executor_panel.back)
    assert s.state.scene == plan.scene and s.state.plan is plan


def test_send_to_robot_needs_an_address_a_connection_arming_and_a_confirmation(studio):
    s = fresh(studio)
    robot = FakeExecutor()
    s.runs.robot_factory = lambda address: robot
    plan_now(s)
    click(s.executor_panel.send)
    assert "no robot is connected" in errors(s)[-1]
    click(s.executor_panel.connect)
    assert "Type the robot's address" in errors(s)[-1] and s.runs.robot is None
    s.executor_panel.address.value = "10.0.0.2"
    click(s.executor_panel.connect)
    assert s.runs.robot is robot and robot.connected and s.executor_panel.send.disabled
    s.runs.request_send(None)
    assert "not armed" in errors(s)[-1] and not robot.calls
    s.executor_panel.armed.value = True
    assert robot.armed and not s.executor_panel.send.disabled
    click(s.executor_panel.send)  # asks for a confirmation first: nothing runs
    assert s.jobs.wait(1) and not robot.calls
    s.runs.confirm_send(None)
    assert s.jobs.wait(10) and len(robot.calls) == 1 and s.status.startswith("Robot run succeeded")
    s.executor_panel.armed.value = False
    assert not robot.armed and s.executor_panel.send.disabled
    s.runs.robot, s.runs.robot_armed = None, False


def test_session_round_trip_through_the_panel(studio):
    s = fresh(studio, "constrained_packing/2", candidates=5, steps=5)
    s.state.constraints.append(S.ConstraintEntry({"kind": "spread_placements", "weight": 2.0}))
    s.update_params(gamma=0.25, rollout_check=False, grasps_on_handle=False)
    plan = plan_now(s)
    s.player.choice.value = "rank 2"
    s.sessions_panel.name.value = "packing"
    click(s.sessions_panel.save)
    folder = s.sessions_root / "packing"
    assert (folder / "session.json").exists() and (folder / "trace.npz").exists()
    assert "packing" in s.sessions_panel.sessions.options
    chosen = plan.candidate(1)
    fresh(s, "hook_reach/1")
    s.sessions_panel.sessions.value = "packing"
    click(s.sessions_panel.load)
    st = s.state
    assert st.task == "constrained_packing/2" and st.scene == plan.scene and tuple(st.skeleton) == plan.skeleton
    assert st.params.gamma == 0.25 and [c.spec for c in st.constraints] == [{"kind": "spread_placements", "weight": 2.0}]
    assert not st.params.rollout_check and not st.params.grasps_on_handle and st.params == plan.params
    assert np.array_equal(st.plan.actions, chosen.actions)  # the chosen candidate is the saved plan
    assert np.array_equal(st.trace.frames[0], plan.trace[0]) and len(st.trace.frames) == len(plan.trace) + 1
    assert s.player.timeline.max == len(plan.trace) and "/chain" in s.chain_view._root.name
    assert s.world.read().get("red_box").pose.distance(plan.scene.get("red_box").pose)[0] < 1e-4


def test_a_corrupt_session_is_refused_and_changes_nothing(studio):
    s = fresh(studio, "hook_reach/1")
    plan_now(s)
    s.save_session("good")
    folder = s.sessions_root / "good"
    broken = s.sessions_root / "broken"
    broken.mkdir(exist_ok=True)
    (broken / "session.json").write_text("{not json")
    fresh(s, "hook_reach/3")
    plan = plan_now(s)
    before = (s.state.scene, list(s.state.skeleton), s.state.plan, s.state.task)
    s.sessions_panel.refresh_list()
    s.sessions_panel.sessions.value = "broken"
    click(s.sessions_panel.load)
    assert "Session not loaded" in errors(s)[-1] and "not valid JSON" in errors(s)[-1]
    assert (s.state.scene, list(s.state.skeleton), s.state.plan, s.state.task) == before
    with np.load(folder / "trace.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["trace"] = arrays["trace"][:, :, :-4]  # a trace of the wrong width
    np.savez(folder / "trace.npz", **arrays)
    assert not s.load_session("good")
    assert "trace has chains of width" in errors(s)[-1] and s.state.plan is plan
    doc = json.loads((folder / "session.json").read_text())
    doc["params"]["sampler"] = "magic"
    (folder / "session.json").write_text(json.dumps(doc))
    assert not s.load_session("good") and "params" in errors(s)[-1] and s.state.task == "hook_reach/3"


def test_export_animation_is_one_html_page(studio):
    s = fresh(studio)
    click(s.sessions_panel.export)
    assert "Plan first" in errors(s)[-1]
    plan_now(s)
    s.sessions_panel.name.value = "../outside"
    click(s.sessions_panel.export)
    assert "Animation not exported" in errors(s)[-1] and not (s.sessions_root.parent / "outside").exists()
    s.sessions_panel.name.value = "anim"
    click(s.sessions_panel.export)
    page = (s.sessions_root / "anim" / "denoising.html").read_text()
    assert page.lstrip().lower().startswith("<!doctype html>") and "__VISER_EMBED_DATA__" in page and len(page) > 100_000


def test_send_to_robot_through_the_franka_backend_on_franky_sim(studio):
    """The real backend behind the panel: connect, arm, confirm; the untrained plan's dry run fails, so
    the executor refuses before any motion and the studio says why (and that it disarmed)."""
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
    from gsc.execution.simserver import FrankySim
    from studio.executor_panel import franka_backend

    s = fresh(studio)
    s.runs.robot_factory = franka_backend
    plan_now(s)
    with FrankySim() as sim:
        s.executor_panel.address.value = sim.host
        click(s.executor_panel.connect)
        assert s.runs.robot is not None and s.runs.robot.connected, errors(s)
        s.executor_panel.armed.value = True
        assert s.runs.robot.armed and "armed" in s.executor_panel.robot_status.content
        s.runs.request_send(None)
        job = s.runs.confirm_send(None)
        assert job is not None and s.jobs.wait(60)
        assert "Robot run failed: dry run: step 1" in errors(s)[-1] and "to recover: re-plan" in errors(s)[-1]
        assert not s.runs.robot_armed and s.executor_panel.send.disabled
        s.runs.robot.disconnect()
    s.runs.robot, s.runs.robot_armed = None, False


def test_goal_editor_checks_live_and_shows_what_holds(studio):
    s = fresh(studio)
    g = s.goal_panel
    assert len(g.goal_handles) == 1 and g.status.content == "✓ 1 predicate, 0 holding now"
    assert "○ `inhand(yellow_box)`" in g.predicates.content and "✓ `beyondworkspace(yellow_box)`" in g.predicates.content
    click(g.add)
    assert len(g.goal_handles) == 2 and s.state.goal[1] == "on(hook, yellow_box)"
    g.goal_handles[1]["predicate"].value = "free"
    assert s.state.goal[1] == "free(hook)" and len(g.goal_handles[1]["args"]) == 1
    g.goal_handles[1]["not"].value = True
    assert s.state.goal[1] == "not free(hook)" and "○ `not free(hook)`" in g.predicates.content
    g.goal_handles[1]["predicate"].value = "on"
    g.goal_handles[1]["args"][1].value = "table"
    assert s.state.goal[1] == "not on(hook, table)" and "0 holding now" in g.status.content  # the hook lies on the table
    click(g.goal_handles[1]["remove"])
    click(g.goal_handles[0]["remove"])
    assert s.state.goal == [] and g.status.content.startswith("✗ no goal predicates")
    click(g.reset)
    assert s.state.goal == ["inhand(yellow_box)"]


def test_save_and_load_a_task_file_through_the_panel(studio):
    s = fresh(studio, "hook_reach/2")
    g = s.goal_panel
    assert g.name.value == "custom/hook_reach/2" and g.description.value == TASKS["hook_reach/2"].description
    g.goal_handles[0]["args"][1].value = "table"  # on(yellow_box, table): pulled in and set down
    s.edit_skeleton(lambda st: S.remove_step(st, 4))
    s.edit_skeleton(lambda st: S.add_step(st, "place"))
    s.task_panel.step_handles[4]["args"][1].value = "table"
    g.name.value = "mine/pull_in"
    g.description.value = "Pull the yellow box in and set it on the table."
    click(g.save)
    path = s.tasks_root / "mine_pull_in.json"
    assert s.log[-1][:2] == ("Task saved", str(path)) and path.read_text() == dumps(load_task(path))
    assert "mine_pull_in.json" in g.files.options
    s.task_panel.task.value = "hook_reach/1"
    (s.tasks_root / "broken.json").write_text('{"name": "broken", "objects": []}')
    g.refresh_list()
    g.files.value = "broken.json"
    before = (s.state.task, s.state.scene, list(s.state.skeleton), list(s.state.goal))
    click(g.load)
    assert "Task not loaded" in errors(s)[-1] and "broken.json" in errors(s)[-1]
    assert (s.state.task, s.state.scene, list(s.state.skeleton), list(s.state.goal)) == before  # nothing lost
    g.files.value = "mine_pull_in.json"
    click(g.load)
    st = s.state
    assert st.task == "mine/pull_in" and st.goal == ["on(yellow_box, table)"] and str(st.skeleton[-1]) == "place(yellow_box, table)"
    assert s.task_panel.task.value == "mine/pull_in" and "mine/pull_in" in s.task_panel.task.options
    assert g.goal_handles[0]["args"][1].value == "table" and "set it on the table" in s.task_panel.description.content
    assert set(s.view.poses) == set(st.scene.names) and not st.custom
    plan_now(s)  # the loaded task plans like any other
    s.task_panel.task.value = "hook_reach/1"
    s.task_panel.task.value = "mine/pull_in"  # the loaded task stays among the tasks
    assert s.state.goal == ["on(yellow_box, table)"]


def test_a_malformed_task_file_is_refused_before_anything_starts(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**TASKS["hook_reach/1"].to_json(), "goal": ["near(hook)"]}))
    assert main(["--task-file", str(bad), "--untrained", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "bad.json.goal[0]" in err and "unknown predicate" in err
    assert main(["--task-file", str(tmp_path / "none.json"), "--untrained"]) == 2
    assert "no such task file" in capsys.readouterr().err
    assert main(["--tasks", str(task_files.ASSETS / "tasks"), "--untrained"]) == 2
    assert "not written from the studio" in capsys.readouterr().err


def test_opens_on_a_task_from_a_file_with_a_preset(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(dumps(dataclasses.replace(TASKS["hook_reach/3"], name="mine/reach", goal=("on(yellow_box, table)",))))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    s = Studio(server, untrained_library(), task=load_task(path), preset="paper", sessions_root=tmp_path, tasks_root=tmp_path)
    try:
        assert s.state.task == "mine/reach" and s.state.goal == ["on(yellow_box, table)"] and s.task_panel.task.value == "mine/reach"
        assert s.state.params == PlanParams.preset("paper") and s.params_panel.preset.value == "paper"
        assert not s.constraints_panel.entries and not s.params_panel.fields["rank_checks"].value
    finally:
        s.close()
        server.stop()


def wait_until(predicate, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_evaluate_runs_trials_in_the_background_and_opens_one_to_replay(studio):
    s = fresh(studio)
    p = s.evaluate_panel
    p.trials.value, p.seed.value = 3, 0
    click(p.run)
    ev = s.evaluator.current
    assert ev is not None and not p.stop.disabled and p.run.disabled
    assert plan_now(s) is not None  # the studio plans beside the evaluation
    assert ev.finished.wait(300) and ev.status == "done" and ev.done == 3, ev.error
    assert p.progress.value == 100.0 and "/ 3** succeeded" in p.status.content and "done: 3 trials" in p.status.content
    assert p.chart.visible and set(p.buttons) == {0, 1, 2} and p.run.disabled is False
    assert ev.config.task == "hook_reach/1" and ev.config.plan["candidates"] == 4  # the studio's settings
    i = next(iter(p.buttons))
    record = ev.records[i]
    click(p.buttons[i])  # plans the trial again from its seed, then simulates it
    wait_until(lambda: s.jobs.busy is None and s.status.startswith("Simulation "))
    assert s.state.seed == s.state.sampler_seed == record["seed"] and s.state.task == "hook_reach/1"
    assert np.allclose(s.state.plan.scores, record["scores"], atol=1e-5)  # the trial's own plan came out again
    failed = next((r for r in s.runs.reports if r.status == "failed"), None)
    assert (failed is None) == record["success"] and (failed is None or failed.index + 1 == record["failed_step"])
    p.trials.value = 50
    click(p.run)
    ev = s.evaluator.current
    wait_until(lambda: ev.done >= 1)
    click(p.stop)
    assert ev.finished.wait(120) and ev.status == "cancelled" and 1 <= ev.done < 50
    assert "cancelled after" in p.status.content and len(p.buttons) == ev.done
    p.trials.value = 0  # the box refuses what the config would
    click(p.run)
    assert s.evaluator.current is ev and "trials must be" in errors(s)[-1]


class FailingExecutor(FakeExecutor):
    """The second step collides with the rack and shoves it 6 cm."""

    def run(self, scene, skeleton, actions, progress=None, stop=None):
        rack = scene.get("rack")
        moved = dataclasses.replace(rack, pose=dataclasses.replace(rack.pose, position=tuple(np.add(rack.pose.position, (0.06, 0, 0)))))
        after = dataclasses.replace(scene, objects=tuple(moved if o.name == "rack" else o for o in scene.objects))
        result = ExecutionResult(success=False, scene=after)
        for report in (StepReport(0, skeleton[0], "succeeded", "", scene),
                       StepReport(1, skeleton[1], "failed", "collided with rack during the approach", after, (0.55, 0.1, 0.17))):
            result.reports.append(report), progress(report)
        return result


def test_a_failed_simulation_is_marked_in_the_scene_and_the_player_jumps_to_it(studio):
    s = fresh(studio, "hook_reach/2", candidates=2, steps=4)
    plan_now(s)
    s.runs.executor_factory = lambda on_frame: FailingExecutor()
    assert s.failure_panel.show.disabled and s.failure_view.drawn is None
    click(s.executor_panel.simulate)
    assert s.jobs.wait(30)
    f = s.state.failure
    assert f is not None and f.index == 1 and f.named == ("rack",) and [m.name for m in f.moved] == ["rack"]
    assert s.failure_view.drawn is f and not s.failure_panel.show.disabled and "rack` moved 6.0 cm" in s.failure_panel.text.content
    assert s.player.focus.options[2].endswith("✗")
    click(s.failure_panel.show)
    assert s.state.focus == 1 and s.player.focus.value == s.player.focus.options[2]
    assert s.state.step == len(s.state.trace.frames) - 1  # on the clean chain
    s.player.focus.value = "all steps"
    assert s.state.focus is None
    click(s.executor_panel.back)
    assert s.state.failure is None and s.failure_view.drawn is None and s.failure_panel.show.disabled


def test_the_scene_and_the_plan_export_to_gltf(studio):
    from gsc.export import read_poses

    s = fresh(studio)
    s.sessions_panel.name.value = "gltf"
    click(s.sessions_panel.glb_plan)
    assert "Plan first" in errors(s)[-1]
    click(s.sessions_panel.glb_scene)
    poses = read_poses(s.sessions_root / "gltf" / "scene.glb")
    assert all(poses[f"scene/{o.name}"].distance(o.pose)[0] < 1e-5 for o in s.state.scene.objects)
    plan = plan_now(s)
    click(s.sessions_panel.glb_plan)
    poses = read_poses(s.sessions_root / "gltf" / "plan.glb")
    chosen = S.chosen(s.state)
    for k in range(len(plan.skeleton) + 1):
        predicted = chosen.predicted_scene(k)
        for o in predicted.objects:
            assert poses[f"state_{k}/{o.name}"].distance(o.pose)[0] < 1e-4, (k, o.name)
