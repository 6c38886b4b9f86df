"""Evaluation: a two-trial run for each planner, and the report built from small results files."""

import json
from pathlib import Path

import pytest

from gsc.eval.evaluate import EvalConfig, evaluate, trial_seed
from gsc.eval.gamma_examples import make_examples
from gsc.world.tasks import get
from gsc.eval.report import build, markdown


@pytest.mark.parametrize("planner", ["gsc", "random_cem", "policy_cem", "oracle"])
def test_two_trial_evaluation(tmp_path, tiny_models, planner):
    out = tmp_path / "hook_reach_1" / f"{planner}.json"
    config = EvalConfig(task="hook_reach/1", planner=planner, trials=2, seed=0, out=str(out), models=str(tiny_models),
                        plan={"candidates": 4, "steps": 3}, cem={"population": 64, "iterations": 2, "elites": 4}, best_of=2)
    report = evaluate(config, progress=False)
    summary = report["summary"]
    assert summary["trials"] == 2 and 0.0 <= summary["success"] <= 1.0
    for r in report["trials"]:
        assert r["seed"] == trial_seed(0, r["trial"]) and r["planning_s"] >= 0.0
        assert r["success"] or r["reason"]
    if planner == "gsc":
        assert all(1 <= r["attempts"] <= 2 for r in report["trials"]) and "best_of_k_success" in summary
        steps = len(get("hook_reach/1").skeleton)
        for r in report["trials"]:  # one error per step that succeeded, from the predicted states to the reached ones
            done = steps if r["failed_step"] is None else r["failed_step"] - 1
            assert len(r["prediction_error_cm"]) == done and all(e >= 0.0 for e in r["prediction_error_cm"])
            assert isinstance(r["predicted_goal"], bool)
        assert 0.0 <= summary["predicted_goal"] <= 1.0
    saved = json.loads(out.read_text())
    assert saved["summary"] == summary
    again = evaluate(config, progress=False)  # same seeds, same results
    assert [r["success"] for r in again["trials"]] == [r["success"] for r in report["trials"]]


def test_report_builds_from_results(tmp_path):
    def write(task, planner, success, best=None):
        d = tmp_path / task.replace("/", "_")
        d.mkdir(exist_ok=True)
        summary = {"task": task, "planner": planner, "trials": 4, "success": success}
        if best is not None:
            summary["best_of_k_success"] = best
        (d / f"{planner}.json").write_text(json.dumps({"summary": summary, "trials": []}))

    write("hook_reach/1", "gsc", 0.75, 1.0)
    write("hook_reach/1", "random_cem", 0.25)
    write("constrained_packing/2", "policy_cem", 0.5)
    summary = build(tmp_path)
    assert summary["tasks"]["hook_reach/1"] == {"gsc": 0.75, "gsc_best_of_k": 1.0, "trials": 4, "gsc_trials": 4, "random_cem": 0.25, "random_cem_trials": 4}
    table = markdown(summary)
    assert "| hook_reach/1 | 0.75 | 1.00 | 0.25 | - | - | 0.84 | 0.88 | 0.54 | 4 |" in table
    assert (tmp_path / "success.png").stat().st_size > 1000 and json.loads((tmp_path / "summary.json").read_text()) == summary


@pytest.mark.parametrize("mode", ["replan", "open", "blind"])
def test_closed_loop_trials_run_with_a_perturbation(tmp_path, tiny_models, mode):
    config = EvalConfig(task="hook_reach/1", planner="gsc", trials=1, seed=1, models=str(tiny_models),
                        plan={"candidates": 2, "steps": 2}, closed_loop=mode, perturb_after=2)
    record = evaluate(config, progress=False)["trials"][0]
    assert record["events"] and all(0.0 <= e["q"] <= 1.0 for e in record["events"])
    if mode != "replan":
        assert record["replans"] == 0 and [e["step"] for e in record["events"]] == [1, 2, 3, 4]


def test_the_command_line_offers_every_closed_loop_mode():
    from gsc import cli
    from gsc.eval.evaluate import LOOP_MODES
    from gsc.eval.studies import LOOP_LABELS
    from gsc.planning.closed_loop import MODES

    assert cli.LOOP_MODES == LOOP_MODES == MODES == tuple(LOOP_LABELS)
    with pytest.raises(ValueError, match="closed_loop is one of replan, open, blind"):
        EvalConfig(task="hook_reach/1", closed_loop="shut")


def test_a_bf16_evaluation_records_its_precision_and_a_bad_one_is_refused(tmp_path, tiny_models):
    config = EvalConfig(task="hook_reach/1", trials=1, models=str(tiny_models), precision="bf16",
                        plan={"candidates": 2, "steps": 2}, best_of=1, out=str(tmp_path / "gsc.json"))
    report = evaluate(config, progress=False)
    assert report["config"]["precision"] == "bf16" and report["summary"]["trials"] == 1
    with pytest.raises(ValueError, match="precision must be one of"):
        EvalConfig(task="hook_reach/1", precision="fp16")


def test_the_gamma_examples_are_chosen_replayed_and_drawn(tmp_path):
    files = {}
    for gamma in (0.0, 1.0):  # the shipped models, so that first steps succeed and there are errors to rank by
        files[gamma] = tmp_path / f"gamma_{gamma:.2f}.json"
        evaluate(EvalConfig(task="hook_reach/2", trials=4, plan={"candidates": 4, "steps": 4, "gamma": gamma}, best_of=1,
                            out=str(files[gamma])), progress=False)
    summary = make_examples(EvalConfig(task="hook_reach/2"), {"hook_reach/2": files}, tmp_path / "gamma")
    assert summary and set(summary) <= {"hallucination", "myopic"}
    for example in summary.values():
        assert example["replayed_failed_step"] == example["failed_step"]  # planned again, the same plan came out
        assert example["prediction_error_cm"]
    assert json.loads((tmp_path / "gamma" / "examples.json").read_text()) == summary
    assert (tmp_path / "gamma" / "examples.png").stat().st_size > 10_000


def test_the_main_tables_plan_settings_fill_in_under_the_given_ones():
    from gsc.eval.studies import CLEAR, main_plan

    plan = main_plan("hook_reach/2", {"candidates": 16, "rounds": 1})
    assert plan["candidates"] == 16 and plan["rounds"] == 1  # what the command line says wins
    assert plan["refine"] == CLEAR["refine"] and plan["constraints"] == CLEAR["constraints"]
    own = {"constraints": [{"kind": "spread_placements", "weight": 1.0}]}
    assert main_plan("constrained_packing/1", own) == own  # a plan with its own constraints is left alone


def test_the_constraints_study_runs_each_packing_task_with_each_setting_under_the_given_plan(tmp_path, monkeypatch):
    from gsc.eval import studies

    seen = []

    def fake_evaluate(config, runner=None):
        seen.append(config)
        return {"summary": {"success": len(seen) / 10}}

    monkeypatch.setattr(studies, "evaluate", fake_evaluate)
    base = EvalConfig(task="hook_reach/1", trials=3, plan={"candidates": 4, "steps": 3})
    out = studies.run_constraints(base, tmp_path)
    tasks = ["constrained_packing/1", "constrained_packing/2", "constrained_packing/3"]
    assert [(c.task, Path(c.out).stem) for c in seen] == [(t, label) for t in tasks for label in studies.CONSTRAINT_PLANS]
    kinds = {Path(c.out).stem: [k["kind"] for k in c.plan["constraints"]] for c in seen}
    assert kinds == {"with_guidance": ["spread_placements"], "without_guidance": [], "with_clear_places": ["clear_places"]}
    clear = next(c.plan for c in seen if Path(c.out).stem == "with_clear_places")
    assert clear["refine"] == studies.CLEAR["refine"] and clear["alpha"] == 0.0 and clear["candidates"] == 4
    assert all(c.planner == "gsc" and c.trials == 3 for c in seen)
    assert json.loads((tmp_path / "constraints" / "summary.json").read_text()) == out
    assert out["constrained_packing/3"]["with_clear_places"] == 0.9
