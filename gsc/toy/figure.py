"""The toy figure, panels (a) to (e) of the paper's toy-domain figure, and its figures of merit.

(a) the four state regions and the training transitions of both skills;
(b) the composed 2-link chain (reach, push): s1 must come out in the bottom circle;
(c) the same with the start state fixed (Known);
(d) start fixed and the goal guided into the left half of the green square (inside_region);
(e) start and goal both fixed (Known).

Sampling is ancestral with Langevin corrector steps: without them the composed score (a sum of
noised scores) leaves a visible column of s1 samples between the two circles (Du et al. 2023);
`gamma_sweep` in the figures reports the bottom-circle fraction of panel (b) for several gammas.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import torch
from torch import Tensor

from gsc.diffusion.chain import ChainEps, ChainLayout, Link, compose_chain
from gsc.diffusion.constraints import compile_constraints
from gsc.diffusion.guidance import guided
from gsc.diffusion.known import Known
from gsc.diffusion.samplers import SAMPLERS, Langevin
from gsc.diffusion.schedule import CosineSchedule, EpsFn
from gsc.toy.domain import (ACTION_DIM, BOTTOM, GOAL, GOAL_LEFT_HALF, LAYOUT, SKILLS, START, STATE_DIM, TOP, ToyChainView,
                            dynamics_error)
from gsc.threads import torch_threads
from gsc.toy.model import LinkEpsNet, LinkNetConfig, TrainConfig, train_link_model

FIXED_START = (-1.05, 0.05)
FIXED_GOAL = (1.05, -0.05)


@dataclass(frozen=True)
class ToyConfig:
    seed: int = 0
    transitions: int = 4096  # per skill
    net: LinkNetConfig = field(default_factory=LinkNetConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    samples: int = 1000  # chains per panel
    sampler: str = "ancestral"
    steps: int = 64
    langevin: Langevin | None = field(default_factory=Langevin)
    gamma: float = 1.0  # s1 distributed as skill 2's precondition; see gamma_sweep for others
    gamma_sweep: tuple[float, ...] = (0.0, 0.5, 1.0)
    alpha: float = 50.0  # guidance weight of the left-half constraint in panel (d)
    guide_goal_only: bool = True  # apply the guidance gradient to the goal node only (Algorithm 1)
    threads: int | None = 1  # torch intra-op threads while running (tiny batches gain nothing from more)


@dataclass
class ToyResult:
    data: dict[str, Tensor]  # skill -> transitions (n, 6)
    panels: dict[str, Tensor]  # "b".."e" -> chains (N, 10)
    sweep: dict[float, Tensor]  # gamma -> panel (b) chains at that gamma
    metrics: dict


def train_skills(config: ToyConfig, schedule: CosineSchedule) -> tuple[dict[str, Tensor], dict[str, LinkEpsNet]]:
    data, models = {}, {}
    for i, (name, sample) in enumerate(SKILLS.items()):
        g = torch.Generator().manual_seed(config.seed * 1000 + i)
        data[name] = sample(config.transitions, g)
        models[name] = train_link_model(data[name], STATE_DIM, ACTION_DIM, schedule, g, config.net, config.train)
    return data, models


def _chain(models: dict[str, LinkEpsNet], gamma: float) -> ChainEps:
    return compose_chain(models, [Link("reach", gamma=gamma), Link("push")], STATE_DIM, ACTION_DIM)


def _sample(config: ToyConfig, schedule: CosineSchedule, eps_fn: EpsFn, known: Known | None, salt: int) -> Tensor:
    g = torch.Generator().manual_seed(config.seed * 1000 + 100 + salt)
    x_T = torch.randn(config.samples, LAYOUT.dim, generator=g)  # (N, D)
    if known is not None:
        eps_fn = known.wrap(eps_fn, schedule)
    x = SAMPLERS[config.sampler](eps_fn, x_T, schedule, steps=config.steps, generator=g, corrector=config.langevin)
    return x if known is None else known.apply(x)


def sample_panels(config: ToyConfig, schedule: CosineSchedule, models: dict[str, LinkEpsNet]) -> dict[str, Tensor]:
    chain = _chain(models, config.gamma)
    start = LAYOUT.known_state(0, torch.tensor([FIXED_START]))
    ends = start.union(LAYOUT.known_state(-1, torch.tensor([FIXED_GOAL])))
    log_h = compile_constraints([GOAL_LEFT_HALF], lambda x0: ToyChainView(x0, LAYOUT))
    goal_dims = LAYOUT.known_state(-1, torch.zeros(1, STATE_DIM)).mask if config.guide_goal_only else None
    panels: dict[str, tuple[EpsFn, Known | None]] = {
        "b": (chain, None),
        "c": (chain, start),
        "d": (guided(start.wrap(chain, schedule), schedule, log_h, config.alpha, dims=goal_dims), start),
        "e": (chain, ends),
    }
    return {name: _sample(config, schedule, eps, known, i) for i, (name, (eps, known)) in enumerate(panels.items())}


def sample_gamma_sweep(
    config: ToyConfig, schedule: CosineSchedule, models: dict[str, LinkEpsNet], panel_b: Tensor
) -> dict[float, Tensor]:
    """Panel (b) again at every gamma of the sweep, from the same noise (panel (b) itself at config.gamma)."""
    return {
        gamma: panel_b if gamma == config.gamma else _sample(config, schedule, _chain(models, gamma), None, 0)
        for gamma in config.gamma_sweep
    }


def _fraction(mask: Tensor) -> float:
    return round(mask.float().mean().item(), 4)


def measure(panels: dict[str, Tensor], sweep: dict[float, Tensor], layout: ChainLayout = LAYOUT) -> dict:
    def goal_left(x: Tensor) -> Tensor:
        s2 = layout.state(x, -1)
        return GOAL.contains(s2) & (s2[:, 0] < GOAL.center[0])

    def in_circles(x: Tensor) -> dict:
        return {"bottom": _fraction(BOTTOM.contains(layout.state(x, 1))), "top": _fraction(TOP.contains(layout.state(x, 1)))}

    b = panels["b"]
    return {
        "bottom_circle_fraction": _fraction(BOTTOM.contains(layout.state(b, 1))),
        "left_half_with_guidance": _fraction(goal_left(panels["d"])),
        "left_half_without_guidance": _fraction(goal_left(panels["c"])),
        "dynamics_error": round(dynamics_error(layout, b).mean().item(), 4),
        "gamma_sweep": {str(gamma): in_circles(x) for gamma, x in sweep.items()},
        "per_panel": {
            name: {
                "start_in_red_square": _fraction(START.contains(layout.state(x, 0))),
                "s1_in_bottom_circle": _fraction(BOTTOM.contains(layout.state(x, 1))),
                "s1_in_top_circle": _fraction(TOP.contains(layout.state(x, 1))),
                "goal_in_green_square": _fraction(GOAL.contains(layout.state(x, -1))),
                "dynamics_error": round(dynamics_error(layout, x).mean().item(), 4),
            }
            for name, x in panels.items()
        },
    }


def run_toy(config: ToyConfig) -> ToyResult:
    schedule = CosineSchedule()
    with torch_threads(config.threads):
        t0 = time.perf_counter()
        data, models = train_skills(config, schedule)
        t1 = time.perf_counter()
        with torch.no_grad():
            panels = sample_panels(config, schedule, models)
            sweep = sample_gamma_sweep(config, schedule, models, panels["b"])
        t2 = time.perf_counter()
    metrics = measure(panels, sweep)
    metrics["samples_per_panel"] = config.samples
    metrics["train_seconds"] = round(t1 - t0, 2)
    metrics["sample_seconds"] = round(t2 - t1, 2)
    metrics["config"] = asdict(config)
    return ToyResult(data, panels, sweep, metrics)


def run_toy_figure(png: str | None, seed: int) -> dict:
    """Train both skills (seeded), sample panels (b)-(e), draw them to `png`, return the figures."""
    from gsc.toy.plot import draw_toy_figure

    result = run_toy(ToyConfig(seed=seed))
    if png:
        draw_toy_figure(result, png)
    return result.metrics
