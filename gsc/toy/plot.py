"""Draw the toy figure: panel (a) the regions and training transitions, (b)-(e) sampled chains."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402
from torch import Tensor  # noqa: E402

from gsc.toy.domain import BOTTOM, GOAL, GOAL_LEFT_HALF, LAYOUT, START, TOP, Disk, Square  # noqa: E402

if TYPE_CHECKING:
    from gsc.toy.figure import ToyResult

REGION_COLOURS = [(START, "tab:red"), (TOP, "tab:blue"), (BOTTOM, "tab:blue"), (GOAL, "tab:green")]
NODE_COLOURS = ["tab:red", "tab:blue", "tab:green"]
TITLES = {
    "a": "(a) regions and skill data",
    "b": "(b) composed chain",
    "c": "(c) start fixed",
    "d": "(d) + goal in left half (guidance)",
    "e": "(e) start and goal fixed",
}


def _regions(ax) -> None:
    for region, colour in REGION_COLOURS:
        if isinstance(region, Square):
            (x0, y0), _ = region.corners()
            patch = Rectangle((x0, y0), 2 * region.half, 2 * region.half, fill=False, ec=colour, lw=1.5)
        elif isinstance(region, Disk):
            patch = Circle(region.center, region.radius, fill=False, ec=colour, lw=1.5)
        ax.add_patch(patch)
    ax.set_xlim(-1.45, 1.45)
    ax.set_ylim(-1.15, 1.15)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _links(ax, segments: list[tuple[Tensor, Tensor]], count: int, colour: str) -> None:
    for s, s_next in segments:
        for p, q in zip(s[:count].tolist(), s_next[:count].tolist()):
            ax.plot([p[0], q[0]], [p[1], q[1]], color=colour, lw=0.4, alpha=0.35)


def draw_toy_figure(result: ToyResult, png: str, lines: int = 60) -> None:
    """Write the five-panel figure of a `ToyResult` to `png`."""
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.4))
    ax = axes[0]
    _regions(ax)
    for name, colour in (("reach", "tab:purple"), ("push", "tab:orange")):
        d = result.data[name]
        _links(ax, [(d[:, :2], d[:, 4:])], lines // 2, colour)
        ax.plot([], [], color=colour, label=f"skill {name}")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(TITLES["a"])
    for ax, (name, x) in zip(axes[1:], result.panels.items()):
        _regions(ax)
        states = LAYOUT.states(x)  # (N, 3, 2)
        _links(ax, [(states[:, 0], states[:, 1]), (states[:, 1], states[:, 2])], lines, "0.3")
        for k, colour in enumerate(NODE_COLOURS):
            ax.scatter(states[:, k, 0], states[:, k, 1], s=2, color=colour, alpha=0.5, label=f"s{k}")
        ax.set_title(TITLES[name])
    (x0, y0), (x1, y1) = GOAL_LEFT_HALF.low, GOAL_LEFT_HALF.high
    axes[3].add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="k", ls="--", lw=1.0))
    axes[1].legend(loc="upper left", fontsize=8, markerscale=4)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
