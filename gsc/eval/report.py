"""`gsc report`: result files -> the tables, `summary.json`, a failure breakdown and a bar chart.

Results live in `RESULTS/<split>/<task with '/' as '_'>/<label>.json` (what `gsc study` writes;
`gsc_full.json`, `gsc_paper.json`, `random_cem.json`, `policy_cem.json`, `policy_shooting.json`).
The main table puts the paper's figures (its tables 1 and 2; GSC on constrained packing is the
paper's with-guidance row) beside ours; the held-out suite has a table of its own. A column with no
result file yet is marked pending.
"""

from __future__ import annotations

import json
from pathlib import Path

from gsc.world.tasks import HELDOUT, TASKS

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
# summary key -> (result file label, what of its summary)
SOURCES = {
    "full": ("gsc_full", "success"), "full_best_of_k": ("gsc_full", "best_of_k_success"),
    "paper": ("gsc_paper", "success"), "paper_best_of_k": ("gsc_paper", "best_of_k_success"),
    "search": ("gsc_search", "success"), "search_best_of_k": ("gsc_search", "best_of_k_success"),
    "random_cem": ("random_cem", "success"), "policy_cem": ("policy_cem", "success"),
    "policy_shooting": ("policy_shooting", "success"),
}
GSC_COLUMNS = (("full", "GSC full"), ("full_best_of_k", "full best-of-5"), ("paper", "GSC paper"),
               ("paper_best_of_k", "paper best-of-5"), ("search", "GSC search"), ("search_best_of_k", "search best-of-5"))
MAIN_COLUMNS = GSC_COLUMNS + (("random_cem", "Random CEM"), ("policy_cem", "Policy CEM"), ("policy_shooting", "policy shooting"))
HELDOUT_COLUMNS = GSC_COLUMNS


def task_dir(root: Path, task: str) -> Path:
    return Path(root) / task.replace("/", "_")


def _load(root: Path, task: str, name: str) -> dict | None:
    path = task_dir(root, task) / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def task_row(root: Path, task: str, split: str) -> dict:
    """One task's figures from its result files under `root` (the split's folder)."""
    row: dict = {"split": split}
    for key, (name, field) in SOURCES.items():
        result = _load(root, task, name)
        if result is not None and field in result["summary"]:
            row[key] = result["summary"][field]
            row.setdefault("trials", result["summary"]["trials"])
            row[f"{key}_trials"] = result["summary"]["trials"]
            row[f"{name}_planning_s"] = round(result["summary"]["planning_s_mean"], 2)
    return row


def collect_summary(root: str | Path, split: str = "test") -> dict:
    base = Path(root) / split
    rows = {task: task_row(base, task, split) for task in (*TASKS, *HELDOUT)}
    return {"split": split, "tasks": {t: r for t, r in rows.items() if len(r) > 1}, "heldout": [t for t in HELDOUT if len(rows[t]) > 1]}


def _cell(row: dict, key: str) -> str:
    return f"{row[key]:.2f}" if key in row else "pending"


def _trials(row: dict, columns) -> str:
    """The row's trial counts, column by column where they differ ("100 / 50"), in column order."""
    return " / ".join(dict.fromkeys(str(row[f"{k}_trials"]) for k, _ in columns if f"{k}_trials" in row)) or "-"


def markdown(summary: dict) -> str:
    """The main table (the ten tasks, with the paper's figures) and the held-out suite's table."""
    head = "| task | " + " | ".join(label for _, label in MAIN_COLUMNS) + " | paper's GSC | paper's Policy CEM | paper's Random CEM | trials |"
    lines = [f"Split: {summary['split']}. Single-shot unless it says best-of-5. Trials: per column, in column order, where they differ.",
             "", head, "|" + "---|" * (len(MAIN_COLUMNS) + 5)]
    for task, row in summary["tasks"].items():
        if task in summary["heldout"]:
            continue
        paper = PAPER.get(task, {})
        ref = [f"{paper[k]:.2f}" if k in paper else "-" for k in ("gsc", "policy_cem", "random_cem")]
        lines.append(f"| {task} | " + " | ".join([_cell(row, k) for k, _ in MAIN_COLUMNS] + ref) + f" | {_trials(row, MAIN_COLUMNS)} |")
    if summary["heldout"]:
        lines += ["", "Held-out skeletons (assets/tasks/heldout/):", "",
                  "| task | steps | " + " | ".join(label for _, label in HELDOUT_COLUMNS) + " | trials |",
                  "|" + "---|" * (len(HELDOUT_COLUMNS) + 3)]
        for task in summary["heldout"]:
            row = summary["tasks"][task]
            lines.append(f"| {task} | {len(HELDOUT[task].skeleton)} | " + " | ".join(_cell(row, k) for k, _ in HELDOUT_COLUMNS)
                         + f" | {_trials(row, HELDOUT_COLUMNS)} |")
    return "\n".join(lines) + "\n"


def headline(summary: dict) -> str:
    """The README's results: single-shot and best-of-5 of the GSC presets beside the paper's GSC, then the
    held-out suite (no paper figures: the paper never ran those skeletons)."""
    cols = tuple((key, "best-of-5" if key.endswith("best_of_k") else label) for key, label in GSC_COLUMNS)
    head = " | ".join(label for _, label in cols)
    main = [f"| task | {head} | paper's GSC | trials |", "|---|" + "---|" * (len(cols) + 2)]
    held = [f"| held-out task | steps | {head} | trials |", "|---|---|" + "---|" * (len(cols) + 1)]
    for task, row in summary["tasks"].items():
        cells = " | ".join(_cell(row, k) for k, _ in cols)
        trials = " / ".join(dict.fromkeys(str(row[k]) for k in ("full_trials", "paper_trials", "search_trials") if k in row))  # where they differ
        if task in summary["heldout"]:
            held.append(f"| {task.split('/', 1)[1]} | {len(HELDOUT[task].skeleton)} | {cells} | {trials} |")
        else:
            paper = PAPER.get(task, {}).get("gsc")
            main.append(f"| {task} | {cells} | {'-' if paper is None else f'{paper:.2f}'} | {trials} |")
    return "\n".join(main) + ("\n\n" + "\n".join(held) if len(held) > 2 else "") + "\n"


# Failure classes, first match wins: (name, how it compares with STAP's judges, does a trial's reason belong)
CAUSES = (
    ("contact on a place, pull or push approach", "stricter than STAP, whose place, pull and push fail on a bystander moved 5 cm or 5 deg, not on a touch",
     lambda prim, why: "during the approach" in why and prim != "pick"),
    ("contact on a pick approach", "as STAP's pick", lambda prim, why: "during the approach" in why),
    ("a bystander moved 5 cm or 5 deg", "as STAP", lambda prim, why: "was disturbed" in why or "was moved" in why),
    ("the step's effect not reached", "the sample did not do what its chain predicted",
     lambda prim, why: any(w in why for w in ("did not end up", "fell over", "(needs 1 cm)", "still outside", "slipped"))),
    ("grasp or reach", "the fingers or the arm", lambda prim, why: "grasp failed" in why or "short of its" in why),
)


def cause_class(primitive: str | None, reason: str) -> str:
    return next((name for name, _, belongs in CAUSES if belongs(primitive, reason)), "other")


def _causes_line(trials: list[dict]) -> str:
    """The failed trials by class, and how many of them a later candidate of the best-of-k saved (the
    ranking had put a failing chain first)."""
    failed = [t for t in trials if not t["success"]]
    counts: dict[str, int] = {}
    for t in failed:
        c = cause_class(t.get("failed_primitive"), t.get("reason", ""))
        counts[c] = counts.get(c, 0) + 1
    by_class = ", ".join(f"{name} {n}" for name, n in sorted(counts.items(), key=lambda kv: -kv[1])) or "none"
    saved = sum(bool(t.get("best_of_k_success")) for t in failed)
    return f"{len(failed)} failed: {by_class}; {saved} of them succeeded with a later candidate"


def failures_markdown(root: str | Path, split: str = "test", top: int = 4) -> str:
    """Per task, each GSC preset's most frequent failures (step, primitive, cause), and for each how
    often its chosen chain failed a physical check and how that chain then fared."""
    base = Path(root) / split
    lines = [f"# Failures by cause ({split} split)", "",
             "Per task and preset: the most frequent failures (step, primitive and cause, of the trials), and of the chosen",
             "chains how many failed at least one physical check (gsc.planning.feasibility; for `paper` computed after",
             "planning on the chosen chain alone) with their success rate, beside the success rate of those that passed all.",
             ""]
    for task in (*TASKS, *HELDOUT):
        for preset in ("full", "paper", "search"):
            result = _load(base, task, f"gsc_{preset}")
            if result is None:
                continue
            s, trials = result["summary"], result["trials"]
            flagged = [t for t in trials if any(v < 1.0 for v in t.get("chosen_checks", {}).values())]
            clean = [t for t in trials if t not in flagged]
            rate = lambda ts: f"{sum(t['success'] for t in ts)}/{len(ts)}" if ts else "-"  # noqa: E731
            causes = "; ".join(f"{k} ({v})" for k, v in list(s["failures"].items())[:top]) or "none"
            checked = (f"chosen chains failing a check {len(flagged)} (succeeded {rate(flagged)}), passing all {len(clean)} "
                       f"(succeeded {rate(clean)})") if any("chosen_checks" in t for t in trials) else "checks of the chosen chains not recorded"
            lines.append(f"- **{task}**, `{preset}`: {s['success']:.2f} single-shot, {s['best_of_k_success']:.2f} best-of-"
                         f"{s['best_of']}; {checked}. Failures: {causes}. By class: {_causes_line(trials)}.")
    lines += ["", "Failure classes and how each compares with STAP's judges:", ""]
    lines += [f"- {name}: {how}." for name, how, _ in CAUSES]
    return "\n".join(lines) + "\n"


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(summary["tasks"])
    keys = [k for k, _ in MAIN_COLUMNS if any(k in summary["tasks"][t] for t in tasks) and "best_of" not in k]
    fig, ax = plt.subplots(figsize=(max(8, 0.9 * len(tasks)), 4))
    width = 0.8 / (len(keys) + 1)
    x = np.arange(len(tasks))
    for j, key in enumerate(keys):
        ax.bar(x + j * width, [summary["tasks"][t].get(key, 0.0) for t in tasks], width, label=dict(MAIN_COLUMNS)[key])
    ax.scatter(x + width * (len(keys) - 1) / 2, [PAPER.get(t, {}).get("gsc", np.nan) for t in tasks], marker="_", s=400,
               color="black", label="paper's GSC", zorder=3)
    ax.set_xticks(x + width * (len(keys) - 1) / 2)
    ax.set_xticklabels([t.replace("_", " ").replace("/", "\n") for t in tasks], fontsize=7)
    ax.set_ylabel(f"success rate ({summary['split']} split, single-shot)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build(root: str | Path = "docs/results", split: str = "test") -> dict:
    """Write `<root>/<split>/summary.json`, `table.md`, `headline.md` (the README's tables), `failures.md`
    and `success.png`; the test split's
    summary is also `<root>/summary.json`, the headline."""
    root = Path(root)
    summary = collect_summary(root, split)
    out = root / split
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(summary, indent=1) + "\n"
    (out / "summary.json").write_text(text)
    if split == "test":
        (root / "summary.json").write_text(text)
    (out / "table.md").write_text(markdown(summary))
    (out / "headline.md").write_text(headline(summary))
    (out / "failures.md").write_text(failures_markdown(root, split))
    if summary["tasks"]:
        plot(summary, out / "success.png")
    return summary
