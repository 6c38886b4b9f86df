"""The ten tasks: seeded sampling meets the initial predicates, and the oracle solves them."""

import json

import numpy as np
import pytest

from gsc.cli import main
from gsc.world import predicates as P
from gsc.world.oracle import solve
from gsc.world.tasks import TASKS, TaskError, get, sample_scene


def test_there_are_the_papers_ten_tasks():
    assert sorted(TASKS) == sorted(
        [f"hook_reach/{i}" for i in (1, 2, 3)] + [f"constrained_packing/{i}" for i in (1, 2, 3)]
        + [f"rearrangement_push/{i}" for i in (1, 2, 3, 4)]
    )
    with pytest.raises(TaskError, match="unknown task"):
        get("hook_reach/9")


@pytest.mark.parametrize("name", sorted(TASKS))
def test_sampled_scenes_meet_the_initial_predicates(name):
    task = TASKS[name]
    for seed in (0, 1):
        scene = sample_scene(task, seed)
        assert P.failing(scene, task.initial) == []
        assert {o.name for o in scene.objects} == {n for n, _ in task.objects}
    assert sample_scene(task, 3) == sample_scene(task, 3)  # same seed, same scene
    assert sample_scene(task, 3) != sample_scene(task, 4)


@pytest.mark.parametrize("name", ["hook_reach/1", "constrained_packing/2", "rearrangement_push/1"])
def test_oracle_solves(world, name):
    task = TASKS[name]
    result = solve(sample_scene(task, 0), task.skeleton, task.goal, world, np.random.default_rng(0))
    assert result.success, [(l.step, l.outcome.reason) for l in result.tried]
    assert P.failing(result.scene, task.goal) == []
    assert [str(l.step) for l in result.path] == list(task.skeleton)


def test_world_demo_command(capsys):
    assert main(["world", "demo", "--task", "hook_reach/1", "--seed", "0"]) == 0
    out = capsys.readouterr().out
    assert "step 4: pick(yellow_box)" in out and "goal holds" in out


def test_world_check_of_one_task(tmp_path, capsys):
    out = tmp_path / "check.json"
    assert main(["world", "check", "--tasks", "hook_reach/1", "--seeds", "2", "--oracle-seeds", "1", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["primitives"] == {} and list(report["tasks"]) == ["hook_reach/1"]
    assert report["tasks"]["hook_reach/1"] == {"valid_scenes": 1.0, "oracle_success": 1.0}  # the oracle solves its scene
    assert report["config"]["tasks"] == ["hook_reach/1"] and report["primitives_per_second"] > 0
    capsys.readouterr()
    assert main(["world", "check", "--tasks", "hook_reach/9"]) == 2  # a user error: one line, exit 2
    assert capsys.readouterr().err.startswith("error: unknown task 'hook_reach/9'")
