"""The evaluation's campaigns: the main table, the held-out suite, the constraint and gamma studies,
the closed loop.

Each writes `gsc eval` result files under a results root (`docs/results/<split>/`: one per task and
planner, `<task>/gsc_<preset>.json` for GSC) and a small summary; `gsc report` turns them into the
tables. Every evaluation resumes where an interrupted run left it (gsc.eval.evaluate).

- `main`: every task of the ten x planner (GSC with each preset, Random CEM, Policy CEM).
- `heldout`: the held-out skeleton suite (`assets/tasks/heldout/`), GSC with each preset.
- `constraints`: constrained packing 1-3 with the paper's method without and with spread-placements
  guidance (the paper's comparison), beside the `full` preset (the main table's file).
- `gamma`: hook_reach/2 and rearrangement_push/2 with the paper's method for gamma in {0, 0.25,
  0.5, 0.75, 1}, with how consistent the chains were with their actions and one failure of each kind
  drawn.
- `search`: the `search` preset beside `full` and beside `full` with as many more candidates as the
  search's extra planning time buys (the same trials), so a gain is the method's and not the budget's.
- `closed_loop`: the perturbation protocol (an object displaced 5-10 cm after step 2) on
  hook_reach/1, constrained_packing/2 and rearrangement_push/1, with and without re-planning, and
  blind (the first plan's rehearsed motions replayed).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from gsc.eval.evaluate import EvalConfig, evaluate, label
from gsc.eval.gamma_examples import make_examples
from gsc.eval.report import task_dir
from gsc.planning.planner import PlanParams
from gsc.world.tasks import HELDOUT, TASKS

PRESET_NAMES = ("full", "paper")
SPREAD = ({"kind": "spread_placements", "weight": 1.0},)
# The constraints study's settings by summary key: the paper's packing comparison (the paper's method
# without a constraint, and guided by spread placements), and the project's planner.
CONSTRAINT_PLANS = {"without_guidance": ("paper", {}), "with_guidance": ("paper", {"constraints": SPREAD}), "full": ("full", {})}
PACKING = ("constrained_packing/1", "constrained_packing/2", "constrained_packing/3")
GAMMAS = (0.0, 0.25, 0.5, 0.75, 1.0)
GAMMA_TASKS = ("hook_reach/2", "rearrangement_push/2")
LOOP_TASKS = ("hook_reach/1", "constrained_packing/2", "rearrangement_push/1")
LOOP_LABELS = {"replan": "with_replanning", "open": "without_replanning", "blind": "blind"}  # mode -> summary key


def result_path(root: Path, config: EvalConfig) -> Path:
    """Where a task's result of a planner lives under a results root (what `gsc report` reads)."""
    return task_dir(root, config.task) / f"{label(config)}.json"


def run_main(base: EvalConfig, root: Path, tasks=tuple(TASKS), planners=("gsc", "random_cem", "policy_cem"),
             presets=PRESET_NAMES, runner=None) -> dict:
    out = {}
    for task in tasks:
        for planner in planners:
            for preset in presets if planner == "gsc" else (base.preset,):
                config = replace(base, task=task, task_file=None, planner=planner, preset=preset)
                config = replace(config, out=str(result_path(root, config)))
                out[f"{task} {label(config)}"] = evaluate(config, runner=runner)["summary"]["success"]
    return out


def run_heldout(base: EvalConfig, root: Path, presets=PRESET_NAMES, runner=None) -> dict:
    return run_main(base, root, tasks=tuple(HELDOUT), planners=("gsc",), presets=presets, runner=runner)


def run_constraints(base: EvalConfig, root: Path, runner=None) -> dict:
    out: dict = {}
    for task in PACKING:
        for key, (preset, settings) in CONSTRAINT_PLANS.items():
            config = replace(base, task=task, task_file=None, planner="gsc", preset=preset, plan={**base.plan, **settings})
            path = result_path(root, config) if key == "full" else root / "constraints" / task.replace("/", "_") / f"{key}.json"
            out.setdefault(task, {})[key] = evaluate(replace(config, out=str(path)), runner=runner)["summary"]["success"]
    _write(root / "constraints" / "summary.json", out)
    return out


def run_gamma(base: EvalConfig, root: Path, runner=None) -> dict:
    """Success per gamma (summary.json, gamma.png); how far the chosen chains' predicted states were
    from the reached ones and how often their predicted end met the goal (consistency.json); one
    failure of each kind drawn (gsc.eval.gamma_examples: examples.png, examples.json)."""
    out: dict = {}
    consistency: dict = {}
    files: dict = {}
    for task in GAMMA_TASKS:
        for gamma in GAMMAS:
            path = root / "gamma" / task.replace("/", "_") / f"gamma_{gamma:.2f}.json"
            config = replace(base, task=task, task_file=None, planner="gsc", preset="paper", plan={**base.plan, "gamma": gamma},
                             out=str(path))
            summary = evaluate(config, runner=runner)["summary"]
            out.setdefault(task, {})[f"{gamma:.2f}"] = summary["success"]
            consistency.setdefault(task, {})[f"{gamma:.2f}"] = {k: summary[k] for k in ("prediction_error_cm_mean", "predicted_goal")}
            files.setdefault(task, {})[gamma] = path
    _write(root / "gamma" / "summary.json", out)
    _write(root / "gamma" / "consistency.json", consistency)
    plot_gamma(out, root / "gamma" / "gamma.png")
    make_examples(base, {t: files[t] for t in sorted(files, key=lambda t: t != "rearrangement_push/2")}, root / "gamma")
    return out


def run_search(base: EvalConfig, root: Path, tasks=tuple(TASKS), runner=None) -> dict:
    """Per task: `full` and `search` (the main table's files), then `full` with its candidates scaled by
    the ratio of their mean planning times (search/<task>/full_equal_compute.json; `full` itself where
    the search took no longer); summary.json has the three success rates, their planning times and the
    candidates the budget bought."""
    out: dict = {}
    for task in tasks:
        runs = {}
        for preset in ("full", "search"):
            config = replace(base, task=task, task_file=None, planner="gsc", preset=preset)
            runs[preset] = evaluate(replace(config, out=str(result_path(root, config))), runner=runner)["summary"]
        own = PlanParams.preset("full", **base.plan).candidates
        candidates = equal_compute_candidates(own, runs["search"]["planning_s_mean"], runs["full"]["planning_s_mean"])
        config = replace(base, task=task, task_file=None, planner="gsc", preset="full", plan={**base.plan, "candidates": candidates},
                         out=str(root / "search" / task.replace("/", "_") / "full_equal_compute.json"))
        runs["full_equal_compute"] = runs["full"] if candidates == own else evaluate(config, runner=runner)["summary"]
        out[task] = {key: {"success": s["success"], "best_of_k_success": s["best_of_k_success"], "planning_s_mean": s["planning_s_mean"]}
                     for key, s in runs.items()}
        out[task]["equal_compute_candidates"] = candidates
    _write(root / "search" / "summary.json", out)
    return out


def equal_compute_candidates(candidates: int, search_s: float, full_s: float) -> int:
    """The candidates `full` draws in the time the search took: its own scaled by the time ratio, never fewer."""
    return max(candidates, int(round(candidates * search_s / full_s)))


def run_closed_loop(base: EvalConfig, root: Path, runner=None) -> dict:
    out: dict = {}
    for task in LOOP_TASKS:
        for mode, key in LOOP_LABELS.items():
            path = root / "closed_loop" / task.replace("/", "_") / f"{mode}.json"
            config = replace(base, task=task, task_file=None, planner="gsc", closed_loop=mode, perturb_after=2, out=str(path))
            out.setdefault(task, {})[key] = evaluate(config, runner=runner)["summary"]["success"]
    _write(root / "closed_loop" / "summary.json", out)
    return out


def plot_gamma(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4))  # wide enough for the axis label
    for task, rates in summary.items():
        ax.plot([float(g) for g in rates], list(rates.values()), marker="o", label=task)
    ax.set_xlabel("gamma (weight of the previous skill's marginal at a shared state)")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")


STUDIES = {"main": run_main, "heldout": run_heldout, "constraints": run_constraints, "gamma": run_gamma,
           "search": run_search, "closed_loop": run_closed_loop}
