"""The evaluation's campaigns: the main table, the constraint and gamma studies, the closed loop.

Each writes `gsc eval` result files under `docs/results/` (one per task and setting) and a small
summary; `gsc report` turns the main table into markdown and a plot.

- `main`: every task x planner (GSC, Random CEM, Policy CEM); GSC's drawn places are refined
  towards room for the hand (the clear_places constraint; the paper's packing comparison guides
  with spread placements, which made no difference here: `constraints`).
- `constraints`: constrained packing 1-3 with and without spread-placements guidance, and with the
  main table's clear_places refinement (`CONSTRAINT_PLANS`).
- `gamma`: hook_reach/2 and rearrangement_push/2 for gamma in {0, 0.25, 0.5, 0.75, 1}, with how
  consistent the chains were with their actions and one failure of each kind drawn.
- `closed_loop`: the perturbation protocol (an object displaced 5-10 cm after step 2) on
  hook_reach/1, constrained_packing/2 and rearrangement_push/1, with and without re-planning, and
  blind (the first plan's rehearsed motions replayed).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from gsc.eval.evaluate import EvalConfig, evaluate
from gsc.eval.gamma_examples import make_examples
from gsc.eval.report import task_dir
from gsc.world.tasks import TASKS

SPREAD = ({"kind": "spread_placements", "weight": 1.0},)
# The main table's plans: no guidance, the drawn chains' places refined towards room for the hand
# (gsc.planning.planner.refine_actions), up to three batches of candidates drawn while none passes
# every physical check. On packing, spread guidance, the paper's, made no difference
# (the constraints study); most failures were hands coming down on a neighbour.
CLEAR = {"alpha": 0.0, "refine": 200, "constraints": ({"kind": "clear_places", "weight": 100.0},), "rounds": 3}
# The constraints study's settings, by summary key: the paper's packing comparison (spread
# placements guiding the sampler, or no constraint), and the constraint the main table plans with.
CONSTRAINT_PLANS = {"with_guidance": {"constraints": SPREAD}, "without_guidance": {"constraints": ()}, "with_clear_places": CLEAR}
GAMMAS = (0.0, 0.25, 0.5, 0.75, 1.0)
GAMMA_TASKS = ("hook_reach/2", "rearrangement_push/2")
LOOP_TASKS = ("hook_reach/1", "constrained_packing/2", "rearrangement_push/1")
LOOP_LABELS = {"replan": "with_replanning", "open": "without_replanning", "blind": "blind"}  # mode -> summary key


def main_plan(task: str, plan: dict) -> dict:
    """GSC's settings for the main table on `task`: `CLEAR` under the plan's own settings, unless the
    plan names its own constraints."""
    return plan if "constraints" in plan else {**CLEAR, **plan}


def run_main(base: EvalConfig, root: Path, tasks=tuple(TASKS), planners=("gsc", "random_cem", "policy_cem"), runner=None) -> dict:
    out = {}
    for task in tasks:
        for planner in planners:
            path = task_dir(root, task) / f"{planner}.json"
            plan = main_plan(task, base.plan) if planner == "gsc" else base.plan
            config = replace(base, task=task, planner=planner, plan=plan, out=str(path))
            out[f"{task} {planner}"] = evaluate(config, runner=runner)["summary"]["success"]
    return out


def run_constraints(base: EvalConfig, root: Path, runner=None) -> dict:
    out: dict = {}
    for task in ("constrained_packing/1", "constrained_packing/2", "constrained_packing/3"):
        for label, settings in CONSTRAINT_PLANS.items():
            path = root / "constraints" / task.replace("/", "_") / f"{label}.json"
            config = replace(base, task=task, planner="gsc", plan={**base.plan, **settings}, out=str(path))
            out.setdefault(task, {})[label] = evaluate(config, runner=runner)["summary"]["success"]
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
            config = replace(base, task=task, planner="gsc", plan={**base.plan, "gamma": gamma}, out=str(path))
            summary = evaluate(config, runner=runner)["summary"]
            out.setdefault(task, {})[f"{gamma:.2f}"] = summary["success"]
            consistency.setdefault(task, {})[f"{gamma:.2f}"] = {k: summary[k] for k in ("prediction_error_cm_mean", "predicted_goal")}
            files.setdefault(task, {})[gamma] = path
    _write(root / "gamma" / "summary.json", out)
    _write(root / "gamma" / "consistency.json", consistency)
    plot_gamma(out, root / "gamma" / "gamma.png")
    make_examples(base, {t: files[t] for t in sorted(files, key=lambda t: t != "rearrangement_push/2")}, root / "gamma")
    return out


def run_closed_loop(base: EvalConfig, root: Path, runner=None) -> dict:
    out: dict = {}
    for task in LOOP_TASKS:
        for mode, label in LOOP_LABELS.items():
            path = root / "closed_loop" / task.replace("/", "_") / f"{mode}.json"
            config = replace(base, task=task, planner="gsc", closed_loop=mode, perturb_after=2, out=str(path))
            out.setdefault(task, {})[label] = evaluate(config, runner=runner)["summary"]["success"]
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


STUDIES = {"main": run_main, "constraints": run_constraints, "gamma": run_gamma, "closed_loop": run_closed_loop}
