"""The shipped checkpoints in assets/models: they load by default, and plan every task end to end."""

import dataclasses

import numpy as np
import pytest
import torch

from gsc.execution.sim import SimExecutor
from gsc.models.library import DEFAULT_ROOT, SKILLS, SkillLibrary
from gsc.planning.planner import PlanParams, plan
from gsc.world.tasks import TASKS, sample_scene


@pytest.fixture(scope="module")
def shipped():
    return SkillLibrary.load()  # the default root: what every command uses


def test_every_skill_ships_its_models(shipped):
    for skill in SKILLS:
        for name in ("score", "q", "dynamics", "card"):
            suffix = ".md" if name == "card" else ".json"
            assert (DEFAULT_ROOT / skill / f"{name}{suffix}").exists(), f"{skill}/{name}{suffix}"
        assert shipped.dynamics(skill) is not None


def test_the_loaded_weights_are_frozen_and_guidance_still_reaches_the_chain(shipped):
    """Planning differentiates through the networks with respect to their inputs only."""
    skill = shipped.models["place"]
    frozen = [skill.net, shipped.classifiers["place"], shipped.dynamics("place"), shipped.critic("place")]
    assert not any(p.requires_grad for m in frozen for p in m.parameters())
    task = TASKS["constrained_packing/1"]
    guided = PlanParams(rounds=1, refine=0, candidates=2, steps=3, alpha=1.0, constraints=({"kind": "spread_placements", "weight": 1.0},))
    plain = dataclasses.replace(guided, alpha=0.0)
    a, b = (plan(sample_scene(task, 0), task.skeleton, p, torch.Generator().manual_seed(0), shipped).candidate_actions for p in (guided, plain))
    assert np.isfinite(a).all() and np.abs(a - b).max() > 1e-4  # the constraint's gradient moved the chain


@pytest.mark.parametrize("name", sorted(TASKS))
def test_plans_every_task_end_to_end(shipped, world, name):
    task = TASKS[name]
    scene = sample_scene(task, 0)
    p = plan(scene, task.skeleton, PlanParams(rounds=1, refine=0, candidates=2, steps=3), torch.Generator().manual_seed(0), shipped)
    assert p.actions.shape == (len(task.skeleton), 4) and np.all(np.abs(p.actions) <= 1.0)
    assert np.all((p.candidate_scores >= 0) & (p.candidate_scores <= 1))
    result = SimExecutor(world).run(scene, p.skeleton, p.actions)
    assert result.reports and result.reports[0].status in ("succeeded", "failed")


def test_models_check_runs_each_policy_in_the_simulator_and_names_its_settings(monkeypatch):
    from gsc import cli
    from gsc.eval import models_check
    from gsc.eval.models_check import ModelsCheckConfig, run_models_check
    from gsc.models.library import PRECISIONS

    asked = []
    planner = models_check.plan
    monkeypatch.setattr(models_check, "plan", lambda scene, steps, params, *a: asked.append(params) or planner(scene, steps, params, *a))

    assert set(cli.PRECISIONS) == set(PRECISIONS)  # the command line offers exactly the library's precisions
    config = ModelsCheckConfig(scenes=2, skills=("pick",), steps=2, ranked_of=2, precision="bf16", corrector=1, start_guidance=1.5)
    report = run_models_check(config, progress=False)
    assert (report["sampler"], report["steps"], report["precision"], report["scenes"], report["corrector"], report["scene_set"],
            report["start_guidance"]) == ("fast", 2, "bf16", 2, 1, 0, 1.5)
    # what the planner was asked for
    assert [(q.steps, q.corrector, q.candidates, q.start_guidance) for q in asked] == [(2, 1, 2, 1.5)] * 2
    scenes = [[], []]
    drawn = models_check.sample_skill_scene
    for k in (0, 1):
        monkeypatch.setattr(models_check, "sample_skill_scene", lambda *a: scenes[k].append(drawn(*a)) or scenes[k][-1])
        run_models_check(dataclasses.replace(config, scene_set=k, corrector=0), progress=False)
    assert len(scenes[0]) == len(scenes[1]) == 2 and scenes[0][0].scene != scenes[1][0].scene  # another set of scenes
    with pytest.raises(ValueError, match="scene_set"):
        ModelsCheckConfig(scene_set=-1)
    for key in ("skills", "data_distribution", "ranked_of_2"):
        assert set(report[key]) == {"pick"} and report[key]["pick"] in (0.0, 0.5, 1.0)

    configs = []  # the command line: guidance at w = 2 unless told otherwise, 0 turning it off
    monkeypatch.setattr(models_check, "run_models_check", lambda c: configs.append(c) or {})
    for argv in ([], ["--start-guidance", "0"]):
        assert cli.main(["models", "check", "--scenes", "1", *argv]) == 0
    assert [c.start_guidance for c in configs] == [2.0, 0.0]


def test_the_default_precision_is_bf16_only_where_the_cpu_computes_it(monkeypatch):
    from gsc.models import library as L

    for native, name in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(L, "native_bf16", lambda: native)
        assert L.default_precision() == name
        lib = L.SkillLibrary.load(skills=("pick",))
        assert lib.precision == name and next(lib.models["pick"].net.parameters()).dtype == L.PRECISIONS[name]
    with pytest.raises(ValueError, match="precision must be one of"):
        L.SkillLibrary.load(skills=("pick",), precision="fp16")
