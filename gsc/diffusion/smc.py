"""Sequential Monte Carlo inside the reverse diffusion: the N samples are a population that is
reweighted, resampled and moved at chosen sampler steps (resample-move SMC).

Weights are Feynman-Kac potentials on the denoised estimate: at the j-th resampling step a sample's
log-weight grows by beta (r_j - r_{j-1}), r_j = `reward(denoised)` and r_0 = 0, so along a lineage
the increments telescope to beta r of its last estimate: the population tracks the sampler's
distribution tilted by exp(beta r), the tilt read early from what each estimate already shows.

Resampling is systematic, on the weights capped so that no sample fills more than `cap` of the
population (a few good chains are kept instead of one winner cloned); each copy carries the ratio of
its true weight to the capped one as its log-weight, so the weights stay proper. It happens only when
the effective sample size falls below `ess` of N. After it, `moves` Langevin steps at that noise level
(the composed score's MCMC correction, `Langevin`) let the copies of one parent part; or, with no
moves and `eta` 1, the sampler's next step is the ancestral one (the DDPM posterior), whose noise
parts them at no network call (one Langevin step costs one).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from gsc.diffusion.samplers import Langevin

Reward = Callable[[Tensor], Tensor]  # denoised chains (N, D) -> their log-potential (N,)


def effective_size(log_w: Tensor) -> float:
    """The effective sample size 1 / sum w^2 of normalised weights given as logs (N,)."""
    w = torch.softmax(log_w.double(), 0)
    return float(1.0 / (w * w).sum())


def capped(w: Tensor, cap: float) -> Tensor:
    """Weights (N,) summing to 1, lowered where above `cap` and the excess spread over the rest in
    proportion (water-filling), evenly where the rest weigh nothing; a cap below 1 / N is raised to 1 / N."""
    cap = max(cap, 1.0 / len(w))
    w = w.double() / w.sum()
    fixed = torch.zeros_like(w, dtype=torch.bool)
    while True:
        over = (w > cap * (1 + 1e-12)) & ~fixed
        if not over.any():
            return w
        fixed |= over
        free = max(1.0 - cap * int(fixed.sum()), 0.0)
        rest = torch.where(fixed, 0.0, w)
        if rest.sum() <= 0:
            rest = (~fixed).double()
        w = torch.where(fixed, torch.full_like(w, cap), rest / rest.sum() * free)  # normalised first: subnormals keep their share


def systematic(w: Tensor, generator: torch.Generator) -> Tensor:
    """Ancestor indices (N,) by systematic resampling of normalised weights w (N,): each index i is
    drawn floor(N w_i) or ceil(N w_i) times."""
    n = len(w)
    u = (torch.rand((), generator=generator, dtype=torch.float64) + torch.arange(n, dtype=torch.float64)) / n
    edges = torch.cumsum(w.double(), 0)
    edges[-1] = 1.0
    return torch.searchsorted(edges, u, right=True).clamp(max=n - 1)


@dataclass
class Population:
    """The search's state over one sampling run: log-weights and each sample's last reward."""

    log_w: Tensor  # (N,) float64
    last: Tensor  # (N,) float64, the reward at the lineage's last resampling step (0 before the first)
    resampled: list[int] = field(default_factory=list)  # the steps it resampled at


@dataclass(frozen=True)
class SMC:
    """When and how the sampler's population is searched (see the module docstring)."""

    reward: Reward
    steps: tuple[int, ...]  # the sampler steps (0-based) at which to reweight
    beta: float = 1.0
    cap: float = 0.25
    ess: float = 0.5
    moves: Langevin = Langevin(steps=1, size=0.5)
    eta: float = 0.0  # the sampler step after a resampling takes this much of the ancestral noise (1: DDPM's posterior)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"SMC needs a finite beta >= 0, got {self.beta}")
        if not 0.0 < self.cap <= 1.0 or not 0.0 <= self.ess <= 1.0:
            raise ValueError(f"SMC needs 0 < cap <= 1 and 0 <= ess <= 1, got cap {self.cap}, ess {self.ess}")
        if not 0.0 <= self.eta <= 1.0:
            raise ValueError(f"SMC needs 0 <= eta <= 1, got {self.eta}")
        if any(s < 0 for s in self.steps):
            raise ValueError(f"SMC steps must be sampler steps >= 0, got {self.steps}")

    def start(self, n: int) -> Population:
        return Population(torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64))

    @torch.no_grad()
    def reweigh(self, pop: Population, i: int, denoised: Tensor, generator: torch.Generator) -> Tensor | None:
        """At sampler step i: update the weights from the estimates (N, D); the ancestor indices (N,)
        when the population is resampled, else None."""
        if i not in self.steps:
            return None
        r = self.reward(denoised).double()
        r = torch.where(torch.isfinite(r), r, torch.full_like(r, -1e9))  # a chain with no finite reward is let go
        pop.log_w = pop.log_w + self.beta * (r - pop.last)
        pop.last = r
        n = len(r)
        if effective_size(pop.log_w) >= self.ess * n:
            return None
        w = torch.softmax(pop.log_w, 0)
        proposal = capped(w, self.cap)
        idx = systematic(proposal, generator)
        pop.log_w = (torch.log(w) - torch.log(proposal))[idx]  # proper weights after a capped proposal
        pop.log_w = pop.log_w - pop.log_w.max()
        pop.last = pop.last[idx]
        pop.resampled.append(i)
        return idx
