"""Evaluation: a two-trial run for each planner, splits, presets, resuming, the studies and the report."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from gsc.eval import evaluate as ev
from gsc.eval.evaluate import SPLITS, EvalConfig, EvalError, evaluate, trial_seed
from gsc.eval.gamma_examples import make_examples
from gsc.planning.planner import PlanParams
from gsc.world.tasks import get
from gsc.eval.report import build, markdown

TINY = {"candidates": 4, "steps": 3, "refine": 0, "rounds": 1}  # the full preset's steps, cheaply


@pytest.mark.parametrize("planner", ["gsc", "random_cem", "policy_cem", "policy_shooting", "oracle"])
def test_two_trial_evaluation(tmp_path, tiny_models, planner):
    out = tmp_path / "hook_reach_1" / f"{planner}.json"
    config = EvalConfig(task="hook_reach/1", planner=planner, trials=2, seed=0, out=str(out), models=str(tiny_models),
                        plan=TINY, cem={"population": 64, "iterations": 2, "elites": 4}, best_of=2)
    report = evaluate(config, progress=False)
    summary = report["summary"]
    assert summary["trials"] == 2 and 0.0 <= summary["success"] <= 1.0
    for r in report["trials"]:
        assert r["seed"] == trial_seed(0, r["trial"]) and r["planning_s"] >= 0.0
        assert r["success"] or r["reason"]
    if planner == "gsc":
        assert all(1 <= r["attempts"] <= 2 for r in report["trials"]) and "best_of_k_success" in summary
    if planner != "oracle":  # every planner's plans are diagnosed alike
        steps = len(get("hook_reach/1").skeleton)
        for r in report["trials"]:  # one error per step that succeeded, from the predicted states to the reached ones
            done = steps if r["failed_step"] is None else r["failed_step"] - 1
            assert len(r["prediction_error_cm"]) == done and all(e >= 0.0 for e in r["prediction_error_cm"])
            assert isinstance(r["predicted_goal"], bool)
        assert 0.0 <= summary["predicted_goal"] <= 1.0
        assert summary["predicted_success_mean"] == pytest.approx(sum(r["score"] for r in report["trials"]) / 2)
        longest = max(len(r["prediction_error_cm"]) for r in report["trials"])
        assert len(summary["prediction_error_cm_by_step"]) == longest
    saved = json.loads(out.read_text())
    assert saved["summary"] == summary and summary["split"] == "dev" and summary["seed"] == 0
    assert saved["config"]["task_spec"] == get("hook_reach/1").to_json()
    if planner == "gsc":
        assert saved["config"]["params"]["refine"] == 0 and saved["config"]["params"]["rank_checks"] is True
        assert all(r["chosen_checks"] and all(0.0 <= v <= 1.0 for v in r["chosen_checks"].values()) for r in report["trials"])
    (meta,) = saved["meta"]
    assert set(meta["models"]) >= {"pick/score", "pull/q"} and meta["cpu"] and "started" in meta
    again = evaluate(replace(config, out=str(tmp_path / "again.json")), progress=False)  # same seeds, same results
    assert [r["success"] for r in again["trials"]] == [r["success"] for r in report["trials"]]


def test_report_builds_the_main_and_held_out_tables_from_the_test_split(tmp_path):
    from gsc.world.tasks import HELDOUT

    def write(task, name, success, best=None, trials=4):
        d = tmp_path / "test" / task.replace("/", "_")
        d.mkdir(parents=True, exist_ok=True)
        summary = {"task": task, "trials": trials, "success": success, "planning_s_mean": 1.5, "failures": {"step 2 pull: x": 1}}
        if best is not None:
            summary.update(best_of_k_success=best, best_of=5)
        (d / f"{name}.json").write_text(json.dumps({"summary": summary, "trials": []}))

    write("hook_reach/1", "gsc_full", 0.75, 1.0)
    write("hook_reach/1", "gsc_paper", 0.5, 0.75)
    write("hook_reach/1", "random_cem", 0.25)
    write("hook_reach/1", "gsc_search", 1.0, 1.0)
    heldout = next(iter(HELDOUT))
    write(heldout, "gsc_full", 1.0, 1.0)
    summary = build(tmp_path)
    row = summary["tasks"]["hook_reach/1"]
    assert {k: row[k] for k in ("split", "full", "paper", "full_best_of_k", "trials", "random_cem")} == {
        "split": "test", "full": 0.75, "paper": 0.5, "full_best_of_k": 1.0, "trials": 4, "random_cem": 0.25}
    assert summary["heldout"] == [heldout] and summary["tasks"][heldout]["full"] == 1.0
    table = markdown(summary)
    assert "| hook_reach/1 | 0.75 | 1.00 | 0.50 | 0.75 | 1.00 | 1.00 | 0.25 | pending | pending | 0.84 | 0.88 | 0.54 | 4 |" in table
    assert f"| {heldout} | {len(HELDOUT[heldout].skeleton)} | 1.00 | 1.00 | pending | pending | pending | pending | 4 |" in table
    assert json.loads((tmp_path / "summary.json").read_text()) == summary  # the test split's is the headline
    readme = (tmp_path / "test" / "headline.md").read_text()
    assert "| hook_reach/1 | 0.75 | 1.00 | 0.50 | 0.75 | 1.00 | 1.00 | 0.84 | 4 |" in readme
    assert f"| {heldout.split('/')[1]} | {len(HELDOUT[heldout].skeleton)} | 1.00 | 1.00 | pending | pending | pending | pending | 4 |" in readme
    assert (tmp_path / "test" / "success.png").stat().st_size > 1000
    assert "step 2 pull: x (1)" in (tmp_path / "test" / "failures.md").read_text()
    write("hook_reach/2", "gsc_full", 0.5, 0.5)
    write("hook_reach/2", "policy_shooting", 0.5, trials=2)  # fewer trials: the trials column says both
    assert "| hook_reach/2 | 0.50 | 0.50 | pending | pending | pending | pending | pending | pending | 0.50 | 0.84 | 0.82 | 0.40 | 4 / 2 |" in markdown(build(tmp_path))


@pytest.mark.parametrize("mode", ["replan", "open", "blind"])
def test_closed_loop_trials_run_with_a_perturbation(tmp_path, tiny_models, mode):
    config = EvalConfig(task="hook_reach/1", planner="gsc", trials=1, seed=1, models=str(tiny_models),
                        plan={**TINY, "candidates": 2, "steps": 2}, closed_loop=mode, perturb_after=2)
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
                        plan={**TINY, "candidates": 2, "steps": 2}, best_of=1, out=str(tmp_path / "gsc.json"))
    report = evaluate(config, progress=False)
    assert report["config"]["precision"] == "bf16" and report["summary"]["trials"] == 1
    with pytest.raises(ValueError, match="precision must be one of"):
        EvalConfig(task="hook_reach/1", precision="fp16")
    with pytest.raises(EvalError, match="holds results of other settings .*precision"):
        evaluate(EvalConfig(task="hook_reach/1", trials=1, models=str(tiny_models), precision="fp32",
                            plan={**TINY, "candidates": 2, "steps": 2}, best_of=1, out=str(tmp_path / "gsc.json")), progress=False)


def test_the_gamma_examples_are_chosen_replayed_and_drawn(tmp_path):
    files = {}
    for gamma in (0.0, 1.0):  # the shipped models, so that first steps succeed and there are errors to rank by
        files[gamma] = tmp_path / f"gamma_{gamma:.2f}.json"
        evaluate(EvalConfig(task="hook_reach/2", preset="paper", trials=4, plan={"candidates": 4, "steps": 4, "gamma": gamma},
                            best_of=1, out=str(files[gamma])), progress=False)
    summary = make_examples(EvalConfig(task="hook_reach/2"), {"hook_reach/2": files}, tmp_path / "gamma")
    assert summary and set(summary) <= {"hallucination", "myopic"}
    for example in summary.values():
        assert example["replayed_failed_step"] == example["failed_step"]  # planned again, the same plan came out
        assert example["prediction_error_cm"]
    assert json.loads((tmp_path / "gamma" / "examples.json").read_text()) == summary
    assert (tmp_path / "gamma" / "examples.png").stat().st_size > 10_000


def fake_evaluations(monkeypatch):
    from gsc.eval import studies

    seen = []

    def fake_evaluate(config, runner=None):
        seen.append(config)
        return {"summary": {"success": len(seen) / 10, "prediction_error_cm_mean": 1.0, "predicted_goal": 0.5}}

    monkeypatch.setattr(studies, "evaluate", fake_evaluate)
    return seen


def test_the_main_study_runs_every_preset_and_planner_into_its_file(tmp_path, monkeypatch):
    from gsc.eval import studies

    seen = fake_evaluations(monkeypatch)
    base = EvalConfig(task="hook_reach/1", split="test", trials=3, plan={"candidates": 4})
    studies.run_main(base, tmp_path, tasks=("hook_reach/2",), planners=("gsc", "policy_cem"))
    assert [(c.planner, c.preset, Path(c.out).relative_to(tmp_path).as_posix()) for c in seen] == [
        ("gsc", "full", "hook_reach_2/gsc_full.json"), ("gsc", "paper", "hook_reach_2/gsc_paper.json"),
        ("policy_cem", "full", "hook_reach_2/policy_cem.json")]
    assert all(c.split == "test" and c.seed == SPLITS["test"] and c.plan == {"candidates": 4} for c in seen)
    full, paper = seen[0].params(), seen[1].params()
    assert full.refine == 200 and full.rank_checks and not paper.rank_checks and paper.refine == 0 and paper.candidates == 4
    seen.clear()
    studies.run_heldout(base, tmp_path)
    from gsc.world.tasks import HELDOUT

    assert [(c.task, c.preset) for c in seen] == [(t, p) for t in HELDOUT for p in ("full", "paper")]


def test_the_constraints_study_runs_each_packing_task_with_each_setting_under_the_given_plan(tmp_path, monkeypatch):
    from gsc.eval import studies

    seen = fake_evaluations(monkeypatch)
    base = EvalConfig(task="hook_reach/1", trials=3, plan={"candidates": 4, "steps": 3})
    out = studies.run_constraints(base, tmp_path)
    tasks = ["constrained_packing/1", "constrained_packing/2", "constrained_packing/3"]
    assert [(c.task, c.preset) for c in seen] == [(t, studies.CONSTRAINT_PLANS[k][0]) for t in tasks for k in studies.CONSTRAINT_PLANS]
    kinds = {Path(c.out).stem: [k["kind"] for k in c.params().constraints] for c in seen}
    assert kinds == {"with_guidance": ["spread_placements"], "without_guidance": [], "gsc_full": ["clear_places"]}
    full = [c for c in seen if c.preset == "full"]
    assert [Path(c.out) for c in full] == [tmp_path / t.replace("/", "_") / "gsc_full.json" for t in tasks]  # the main table's files
    assert full[0].params().refine == 200 and full[0].params().alpha == 0.0 and full[0].params().candidates == 4
    assert all(c.planner == "gsc" and c.trials == 3 for c in seen)
    assert json.loads((tmp_path / "constraints" / "summary.json").read_text()) == out
    assert out["constrained_packing/3"]["full"] == 0.9


def test_the_search_study_gives_full_the_candidates_the_searchs_extra_time_buys(tmp_path, monkeypatch):
    from gsc.eval import studies

    seen = []
    seconds = {"full": 2.0, "search": 3.1}

    def fake_evaluate(config, runner=None):
        seen.append(config)
        key = "search" if config.params().search else "full"
        return {"summary": {"success": 0.5 + 0.1 * len(seen), "best_of_k_success": 0.9, "planning_s_mean": seconds[key]}}

    monkeypatch.setattr(studies, "evaluate", fake_evaluate)
    base = EvalConfig(task="hook_reach/1", trials=3, plan={"candidates": 8})
    out = studies.run_search(base, tmp_path, tasks=("rearrangement_push/3",))
    assert [(c.preset, Path(c.out).relative_to(tmp_path).as_posix(), c.params().candidates) for c in seen] == [
        ("full", "rearrangement_push_3/gsc_full.json", 8), ("search", "rearrangement_push_3/gsc_search.json", 8),
        ("full", "search/rearrangement_push_3/full_equal_compute.json", 12)]  # 8 x 3.1 / 2.0, rounded
    assert not seen[2].params().search and seen[1].params().search == PlanParams.preset("search").search
    row = out["rearrangement_push/3"]
    assert row["equal_compute_candidates"] == 12 and row["full_equal_compute"]["success"] == pytest.approx(0.8)
    assert json.loads((tmp_path / "search" / "summary.json").read_text()) == out
    assert studies.equal_compute_candidates(16, 1.0, 2.0) == 16  # a faster search still leaves full its own
    seen.clear()
    seconds["search"] = 1.5
    out = studies.run_search(base, tmp_path / "faster", tasks=("rearrangement_push/3",))
    assert [c.preset for c in seen] == ["full", "search"]  # full is its own equal-compute run: not run twice
    assert out["rearrangement_push/3"]["full_equal_compute"] == out["rearrangement_push/3"]["full"]


def test_splits_name_their_seeds_and_a_split_with_another_seed_is_refused():
    assert EvalConfig(task="hook_reach/1").seed == 0 and EvalConfig(task="hook_reach/1").split == "dev"
    test = EvalConfig(task="hook_reach/1", split="test")
    assert test.seed == SPLITS["test"] != 0
    assert EvalConfig(task="hook_reach/1", seed=SPLITS["test"]).split == "test"
    assert EvalConfig(task="hook_reach/1", seed=12345).split is None
    with pytest.raises(EvalError, match="give a split or a seed, not both"):
        EvalConfig(task="hook_reach/1", split="test", seed=3)
    with pytest.raises(EvalError, match="unknown split 'val'"):
        EvalConfig(task="hook_reach/1", split="val")
    with pytest.raises(ValueError, match="unknown preset 'fancy'"):
        EvalConfig(task="hook_reach/1", preset="fancy")
    with pytest.raises(ValueError, match="unknown plan parameter"):
        EvalConfig(task="hook_reach/1", plan={"gama": 0.3})
    with pytest.raises(EvalError, match="bad CEM parameters"):
        EvalConfig(task="hook_reach/1", planner="policy_cem", cem={"populaton": 10})


def test_a_task_file_is_evaluated_and_recorded_whole(tmp_path):
    from gsc.world.tasks import dumps

    task = get("hook_reach/1")
    path = tmp_path / "mine.json"
    path.write_text(dumps(task).replace('"hook_reach/1"', '"mine/reach"'))
    config = EvalConfig(task_file=str(path), planner="oracle", trials=1)
    assert config.task == "mine/reach"
    report = evaluate(config, progress=False)
    assert report["config"]["task_spec"]["skeleton"] == list(task.skeleton) and report["summary"]["task"] == "mine/reach"
    with pytest.raises(EvalError, match="name two tasks"):
        EvalConfig(task="hook_reach/2", task_file=str(path))


def test_an_evaluation_skips_the_trials_on_disk_and_redoes_a_cut_off_one(tmp_path, monkeypatch):
    config = EvalConfig(task="hook_reach/1", planner="oracle", trials=3, seed=5, out=str(tmp_path / "oracle.json"))
    full = evaluate(config, progress=False)
    settings = full["config"]
    log = ev.partial(Path(config.out))
    lines = [json.dumps({"config": settings}), json.dumps({"meta": full["meta"][0]}), json.dumps({"record": full["trials"][1]}),
             json.dumps({"record": full["trials"][2]})[:40]]  # trial 2's line cut off by a kill
    Path(config.out).unlink()
    log.write_text("\n".join(lines))
    ran = []
    real = ev.run_trial
    monkeypatch.setattr(ev, "run_trial", lambda job: ran.append(job[1]) or real(job))
    report = evaluate(config, progress=False)
    assert sorted(ran) == [0, 2] and report["trials"][1] == full["trials"][1]  # trial 1 was read back, not redone
    assert [r["success"] for r in report["trials"]] == [r["success"] for r in full["trials"]]
    assert not log.exists() and json.loads(Path(config.out).read_text())["trials"] == report["trials"]
    ran.clear()
    assert evaluate(config, progress=False)["trials"] == report["trials"] and ran == []  # a finished file is taken as it is
    assert len(evaluate(replace(config, trials=4), progress=False)["trials"]) == 4
    assert ran == [3]  # more trials asked for: only the new one runs
    before = Path(config.out).read_text()
    assert len(evaluate(replace(config, trials=2), progress=False)["trials"]) == 4 and ran == [3]
    assert Path(config.out).read_text() == before  # fewer trials asked for: the file is left whole


def test_a_killed_evaluation_resumes_without_redoing_or_losing_a_trial(tmp_path):
    out = tmp_path / "oracle.json"
    command = [sys.executable, "-m", "gsc.cli", "eval", "--task", "hook_reach/1", "--planner", "oracle", "--trials", "4",
               "--seed", "5", "--out", str(out)]
    log = ev.partial(out)
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and process.poll() is None:
        if log.exists() and log.read_text().count('"record"') >= 2:
            break
        time.sleep(0.2)
    assert process.poll() is None, "the run ended before it could be killed"
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    before = [json.loads(line)["record"] for line in log.read_text().splitlines() if '"record"' in line]
    assert 2 <= len(before) < 4 and not out.exists()
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    assert [r["trial"] for r in report["trials"]] == [0, 1, 2, 3]
    for r in before:  # the trials on disk were kept as they were (their timing too), not run again
        assert report["trials"][r["trial"]] == r
    assert len(report["meta"]) == 2 and not log.exists()
