"""What ships can be sent to a Franka: every example session succeeds in simulation and passes the Franka
executor's dry run and workspace checks from franky-sim's measured pose, and a plan of every task from the
shipped models makes only motions the hand and the workspace allow."""

from pathlib import Path

import pytest
import torch

from gsc.eval.evaluate import trial_seed
from gsc.execution.commands import ExecuteConfig, run_execute
from gsc.execution.franka import FrankaExecutor
from gsc.execution.sim import SimExecutor
from gsc.models.library import SkillLibrary
from gsc.planning.planner import PlanParams, plan
from gsc.session import list_sessions, load
from gsc.world import objects as O
from gsc.world.motion import Gripper
from gsc.world.tasks import TASKS, sample_scene

SESSIONS = Path(__file__).resolve().parents[1] / "sessions"
SHIPPED = list_sessions(SESSIONS)
CALIBRATION = "assets/calibration/robot_identity.json"


def test_every_task_family_ships_an_example():
    assert {name.split("-")[0] for name in SHIPPED} >= {"hook_reach", "constrained_packing", "rearrangement_push"}


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_session_succeeds_in_simulation(name):
    lines = []
    assert run_execute(ExecuteConfig(str(SESSIONS / name), "sim"), echo=lines.append) == 0, lines
    assert lines[-1] == "done: every step succeeded"


@pytest.fixture(scope="module")
def sim():
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
    from gsc.execution.simserver import FrankySim

    with FrankySim() as server:
        yield server


def test_every_shipped_session_passes_the_franka_checks_from_the_robot_s_pose(sim, world):
    """Connected, the dry run starts from the pose the robot reports (franky-sim's FR3 starts elsewhere than a
    session's arm), so a plan that only works from the session's own joints is refused here."""
    ex = FrankaExecutor(sim.host, CALIBRATION, speed=1.0, world=world)
    ex.connect()
    try:
        for name in SHIPPED:
            s = load(SESSIONS / name)
            prepared = ex.prepare(s.scene, s.skeleton, s.chosen()[0])  # SafetyRefusal where a step fails
            assert prepared.safe, (name, prepared.violations)
    finally:
        ex.disconnect()


@pytest.fixture(scope="module")
def shipped():
    return SkillLibrary.load()


@pytest.mark.parametrize("task_name", sorted(TASKS))
def test_a_plan_of_every_task_is_motions_a_franka_can_make(shipped, world, task_name):
    """On a dev seed, with few candidates: whether the plan works is the planner's business; what it sends, as
    far as it runs in simulation, must pass the Franka executor's dry run and workspace checks, and every grasp
    asks for the width of the part between the fingers."""
    task = TASKS[task_name]
    seed = trial_seed(0, 0)
    scene = sample_scene(task, seed)
    p = plan(scene, task.skeleton, PlanParams(rounds=1, refine=0, candidates=4, steps=5), torch.Generator().manual_seed(seed), shipped)
    sim = SimExecutor(world)
    ran = sim.run(scene, p.skeleton, p.actions)
    k = sum(o.script is not None for o in sim.outcomes)  # the steps that moved, a failed last one included
    ex = FrankaExecutor("127.0.0.1", CALIBRATION, world=world, allow_sim_failure=not ran.success)
    prepared = ex.prepare(scene, p.skeleton[:k], p.actions[:k])  # not connected: from the plan's own start
    assert prepared.safe, prepared.violations
    assert [f for f, _ in prepared.dry.failures] == ([] if ran.success or k < len(sim.outcomes) else [k - 1])
    for step, out in zip(p.skeleton[:k], prepared.dry.outcomes):
        if step.primitive == "pick":
            (g,) = [c for c in out.script.commands if isinstance(c, Gripper) and c.action == "grasp"]
            o = scene.get(step.args[0])
            assert g.width in ((2 * O.HOOK_RADIUS,) if o.kind == "hook" else o.size[:2]), (step, g.width)


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_session_runs_to_the_end_on_franky_sim(sim, name):
    """`gsc execute --backend franka` against franky-sim: connected, dry-run from the robot's pose, every
    step sent and judged; the hook's grasp included."""
    lines = []
    config = ExecuteConfig(str(SESSIONS / name), "franka", host=sim.host, yes=True, speed=1.0)
    assert run_execute(config, echo=lines.append) == 0, lines
    assert lines[-1] == "done: every step succeeded"
