"""`gsc report`: evaluation results -> a markdown table, `summary.json` and a bar chart.

Results live in `RESULTS/<task with '/' as '_'>/<planner>.json` (what `gsc eval --out` writes).
The table puts the paper's figures (its tables 1 and 2; GSC on constrained packing is the
paper's with-guidance row) beside ours.
"""

from __future__ import annotations

import json
from pathlib import Path

from gsc.world.tasks import TASKS

PAPER = {
    "hook_reach/1": {"random_cem": 0.54, "policy_cem": 0.88, "gsc": 0.84},
    "hook_reach/2": {"random_cem": 0.40, "policy_cem": 0.82, "gsc": 0.84},
    "hook_reach/3": {"random_cem": 0.30, "policy_cem": 0.76, "gsc": 0.76},
    "rearrangement_push/1": {"random_cem": 0.30, "policy_cem": 0.40, "gsc": 0.68},
    "rearrangement_push/2": {"random_cem": 0.10, "policy_cem": 0.52, "gsc": 0.60},
    "rearrangement_push/3": {"random_cem": 0.02, "policy_cem": 0.18, "gsc": 0.18},
    "constrained_packing/1": {"random_cem": 0.45, "policy_cem": 0.65, "gsc": 0.75},
    "constrained_packing/2": {"random_cem": 0.45, "policy_cem": 0.68, "gsc": 1.00},
    "constrained_packing/3": {"random_cem": 0.10, "policy_cem": 0.20, "gsc": 1.00},
}
COLUMNS = (("gsc", "GSC single-shot"), ("gsc_best_of_k", "GSC best-of-k"), ("random_cem", "Random CEM"), ("policy_cem", "Policy CEM"), ("oracle", "oracle"))


def task_dir(root: Path, task: str) -> Path:
    return Path(root) / task.replace("/", "_")


def collect_summary(root: str | Path) -> dict:
    tasks: dict = {}
    for task in TASKS:
        row: dict = {}
        for planner in ("gsc", "random_cem", "policy_cem", "oracle"):
            path = task_dir(Path(root), task) / f"{planner}.json"
            if not path.exists():
                continue
            s = json.loads(path.read_text())["summary"]
            row[planner] = s["success"]
            if planner == "gsc":
                row["gsc_best_of_k"] = s["best_of_k_success"]
            row.setdefault("trials", s["trials"])
            row[f"{planner}_trials"] = s["trials"]
        if row:
            tasks[task] = row
    return {"tasks": tasks}


def markdown(summary: dict) -> str:
    head = "| task | " + " | ".join(label for _, label in COLUMNS) + " | paper GSC | paper Policy CEM | paper Random CEM | trials |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 5)]
    for task, row in summary["tasks"].items():
        cells = [f"{row[k]:.2f}" if k in row else "-" for k, _ in COLUMNS]
        paper = PAPER.get(task, {})
        ref = [f"{paper[k]:.2f}" if k in paper else "-" for k in ("gsc", "policy_cem", "random_cem")]
        lines.append(f"| {task} | " + " | ".join(cells + ref) + f" | {row.get('trials', '-')} |")
    return "\n".join(lines) + "\n"


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(summary["tasks"])
    keys = [k for k, _ in COLUMNS if any(k in summary["tasks"][t] for t in tasks)]
    fig, ax = plt.subplots(figsize=(max(8, 1.2 * len(tasks)), 4))
    width = 0.8 / (len(keys) + 1)
    x = np.arange(len(tasks))
    for j, key in enumerate(keys):
        ax.bar(x + j * width, [summary["tasks"][t].get(key, 0.0) for t in tasks], width, label=dict(COLUMNS)[key])
    ax.scatter(x + width * (len(keys) - 1) / 2, [PAPER.get(t, {}).get("gsc", np.nan) for t in tasks], marker="_", s=400,
               color="black", label="paper GSC", zorder=3)
    ax.set_xticks(x + width * (len(keys) - 1) / 2)
    ax.set_xticklabels([t.replace("_", " ").replace("/", "\n") for t in tasks], fontsize=8)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build(root: str | Path = "docs/results") -> dict:
    root = Path(root)
    summary = collect_summary(root)
    (root / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (root / "table.md").write_text(markdown(summary))
    if summary["tasks"]:
        plot(summary, root / "success.png")
    return summary
