"""The gamma study's two failure examples, one of each kind, drawn from above.

By the composition formula (gsc.diffusion.chain) gamma = 0 makes every state where the previous
skill takes the chain (the forward factorisation) and gamma = 1 where the next skill can start
(the backward one), so gamma = 1 is the end with the weak forward signal and gamma = 0 the one with
the weak backward signal (the paper's text names them the other way round):

- **hallucination** (weak forward signal): among the failed gamma = 1 trials, the one whose
  predicted states were furthest from the states its actions reached (`prediction_error_cm`);
- **myopic** (weak backward signal): among the failed gamma = 0 trials, one that failed as late as
  any (a missed goal counts as latest), and of those the one whose chain followed its actions most
  closely: it failed by where the earlier steps left things, not by mispredicting them.

Each example is planned again from its trial's seed with the study's settings (the same plan comes
out) and run in the simulator; each panel shows one step: where the objects came to rest (filled)
and where the chain predicted them (dashed outline).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from gsc.eval.evaluate import EvalConfig, task_library
from gsc.execution.sim import SimExecutor
from gsc.planning.planner import plan
from gsc.world import predicates as P
from gsc.world.sim import TableWorld
from gsc.world.tasks import sample_scene

COLOURS = {"red_box": "#d62728", "yellow_box": "#e6b800", "blue_box": "#1f77b4", "cyan_box": "#17becf",
           "hook": "#555555", "rack": "#8c564b"}


def choose(results: dict[float, dict]) -> dict[str, dict]:
    """{"hallucination": trial record, "myopic": trial record} from {gamma: result file}; a kind
    without a failed trial to show is left out."""
    out = {}
    failed = [t for t in results.get(1.0, {}).get("trials", []) if not t["success"] and t["prediction_error_cm"]]
    if failed:
        out["hallucination"] = max(failed, key=lambda t: np.mean(t["prediction_error_cm"]))
    failed = [t for t in results.get(0.0, {}).get("trials", []) if not t["success"] and t["prediction_error_cm"]]
    if failed:  # the furthest it got (a missed goal is furthest), then the closest it followed its actions
        out["myopic"] = min(failed, key=lambda t: (-(t["failed_step"] or 10**6), np.mean(t["prediction_error_cm"])))
    return out


def replay(config: EvalConfig, trial: dict):
    """(the scene, the plan, the execution result) of one trial, planned again from its seed."""
    task = config.task_spec()
    scene = sample_scene(task, trial["seed"])
    library = task_library(config, task)
    with TableWorld() as world:
        p = plan(scene, task.skeleton, config.params(), torch.Generator().manual_seed(trial["seed"]), library)
        return scene, p, SimExecutor(world).run(scene, p.skeleton, p.actions)


def draw(examples: dict[str, tuple[str, float, dict, tuple]], path: Path) -> None:
    """One row per example {kind: (task, gamma, trial record, replay(...))}, one panel per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    columns = max(len(r[3][1].skeleton) + 1 for r in examples.values())
    fig, axes = plt.subplots(len(examples), columns, figsize=(2.3 * columns, 2.6 * len(examples)), squeeze=False)
    for row, (kind, (task, gamma, trial, (scene, p, result))) in enumerate(examples.items()):
        reached = [scene] + [r.scene for r in result.reports]
        for k in range(columns):
            ax = axes[row, k]
            ax.set_xlim(0.1, 0.95)
            ax.set_ylim(-0.5, 0.5)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if k >= len(reached):
                ax.axis("off")
                continue
            for o in reached[k].objects:
                for rect in P.shapes(o):
                    ax.add_patch(Polygon(rect.corners(), closed=True, color=COLOURS.get(o.name, "k"), alpha=0.55))
            if k <= len(p.skeleton):
                for o in p.predicted_scene(k).objects:
                    for rect in P.shapes(o):
                        ax.add_patch(Polygon(rect.corners(), closed=True, fill=False, ls="--", lw=1.2,
                                             ec=COLOURS.get(o.name, "k")))
            step = "start" if k == 0 else f"{k}. {p.skeleton[k - 1]}"
            status = "" if k == 0 else f" ({result.reports[k - 1].status})"
            ax.set_title(step + status, fontsize=6.5)
        axes[row, 0].set_ylabel(f"{kind}\n{task}, gamma {gamma:g}\ntrial {trial['trial']}", fontsize=7)
    fig.suptitle("seen from above, the robot's base to the left: filled, where the objects came to rest; "
                 "dashed, where the chain predicted them", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def make_examples(base: EvalConfig, files: dict[str, dict[float, Path]], out_dir: Path) -> dict:
    """Choose, replay and draw the examples from the study's result files {task: {gamma: path}};
    writes examples.png and examples.json into `out_dir` and returns what the json holds."""
    chosen: dict[str, tuple] = {}
    for task, by_gamma in files.items():  # the first task with an example of a kind gives it
        results = {g: json.loads(Path(f).read_text()) for g, f in by_gamma.items() if Path(f).exists()}
        for kind, trial in choose(results).items():
            if kind not in chosen:
                gamma = 1.0 if kind == "hallucination" else 0.0
                chosen[kind] = (task, gamma, trial, results[gamma]["config"])
    drawn, summary = {}, {}
    for kind, (task, gamma, trial, recorded) in chosen.items():
        config = replace(base, task=task, task_file=None, preset=recorded["preset"], plan={**recorded["plan"]},
                         precision=recorded["precision"])
        scene, p, result = replay(config, trial)
        drawn[kind] = (task, gamma, trial, (scene, p, result))
        summary[kind] = {"task": task, "gamma": gamma, "trial": trial["trial"], "seed": trial["seed"],
                         "prediction_error_cm": trial["prediction_error_cm"], "predicted_goal": trial["predicted_goal"],
                         "reason": trial["reason"], "failed_step": trial["failed_step"],
                         "replayed_failed_step": None if result.first_failure is None else result.first_failure.index + 1}
    if drawn:
        out_dir.mkdir(parents=True, exist_ok=True)
        draw(drawn, out_dir / "examples.png")
        (out_dir / "examples.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary
