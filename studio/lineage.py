"""The search's lineage in the player: which candidates survived each resampling, as a chart and a line.

A lineage (steps, N) gives, for every sampler step, the candidate at the step before that each
candidate came from (gsc.planning.planner.Plan.lineage). The chart draws every candidate's thread
across the steps, grey, with the shown candidates' ancestry in colour, a cross where a thread ends
(no copy of it survived the resampling) and the player's step as a line.
"""

from __future__ import annotations

import numpy as np

CHART_DPI = 100
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def resampled_steps(lineage: np.ndarray) -> list[int]:
    """The steps at which some candidate is not its own predecessor's continuation."""
    ident = np.arange(lineage.shape[1])
    return [i for i in range(lineage.shape[0]) if not np.array_equal(lineage[i], ident)]


def ancestry(lineage: np.ndarray, candidate: int, step: int) -> list[int]:
    """The slots candidate `candidate` at step `step` occupied at steps 0..step (its thread backwards)."""
    path = [candidate]
    for i in range(min(step, lineage.shape[0] - 1), 0, -1):
        path.append(int(lineage[i, path[-1]]))
    return path[::-1]


def search_line(lineage: np.ndarray | None, step: int) -> str:
    """What the search did, up to and at the player's step, in a line of markdown."""
    if lineage is None:
        return "*No population search in this plan (preset `search` turns it on).*"
    steps = resampled_steps(lineage)
    if not steps:
        return "The search kept every candidate: its weights stayed even."
    here = ""
    if step < lineage.shape[0] and step in steps:
        parents = len(set(lineage[step].tolist()))
        here = f" **At this step** {lineage.shape[1]} candidates come from {parents} ({lineage.shape[1] - parents} let go)."
    return f"Resampled at steps {', '.join(str(i + 1) for i in steps)}.{here}"


def lineage_chart(lineage: np.ndarray, step: int, shown: list[int]) -> np.ndarray:
    """The lineage as an RGB image (H, W, 3) uint8: threads by step, `shown` candidates' (indices) in colour."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    steps, n = lineage.shape
    fig = Figure(figsize=(4.2, 1.2 + 0.06 * n), dpi=CHART_DPI)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    i, c = np.meshgrid(np.arange(1, steps), np.arange(n), indexing="ij")  # every thread's segment into step i
    segments = np.stack([np.stack([i - 1, lineage[1:]], -1), np.stack([i, c], -1)], -2).reshape(-1, 2, 2)
    ax.add_collection(LineCollection(segments, colors="#c8c8c8", linewidths=0.8, zorder=1))
    ended = [(k - 1, e) for k in range(1, steps) for e in sorted(set(range(n)) - set(lineage[k].tolist()))]
    if ended:
        ax.scatter(*zip(*ended), marker="x", color="#888888", s=12, zorder=2)
    for j, c in enumerate(shown):
        ax.plot(range(steps), ancestry(lineage, c, steps - 1), color=PALETTE[j % len(PALETTE)], lw=1.8, zorder=3)
    for i in resampled_steps(lineage):
        ax.axvline(i - 0.5, color="#f0c040", lw=4, alpha=0.35, zorder=0)
    ax.axvline(min(step, steps - 1), color="#333333", lw=1.0, ls="--", zorder=4)
    ax.set_xlim(-0.3, steps - 0.7)
    ax.set_ylim(-0.7, n - 0.3)
    ax.invert_yaxis()
    ax.set_xlabel("sampler step (yellow: resampled)", fontsize=7)
    ax.set_ylabel("candidate", fontsize=7)
    ax.set_xticks(range(steps), [str(i + 1) for i in range(steps)], fontsize=6)
    ax.tick_params(axis="y", labelsize=6)
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout(pad=0.4)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
