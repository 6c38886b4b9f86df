"""Samplers: free functions with one signature over an `EpsFn` and a `CosineSchedule`.

    sample_*(eps_fn, x_T, schedule, steps=..., generator=None, callback=None, *, corrector=None, search=None) -> x_0 (N, D)

All three share one step: from the noise level (alpha, sigma) at t_i to (alpha', sigma') at
t_{i+1}, given a data estimate d,

    x' = alpha' d + sqrt(sigma'^2 - c^2) (x - alpha d) / sigma + c z,   z ~ N(0, I),

with c = eta (sigma' / sigma) sqrt(1 - (alpha / alpha')^2). eta = 0 is DDIM (deterministic; it is
also first-order DPM-Solver++), eta = 1 is the ancestral DDPM posterior q(x' | x, x0 = d).
DPM-Solver++ 2M keeps eta = 0 and replaces d by a second-order multistep extrapolation of the
last two denoised estimates (Lu et al. 2022, Algorithm 2). The last step goes to the clean level
(alpha', sigma') = (1, 0), so every sampler returns the final data estimate.

`callback`, when given, receives {"x": x_t (N, D), "i": step, "t": float, "denoised": (N, D)} at
every step, before the update, and "ancestors" (N,), the indices the population was resampled from
there, or None. `corrector` adds Langevin MCMC steps between the steps (use it for composed chains);
`search` (gsc.diffusion.smc.SMC) reweights and resamples the N samples as a population at its steps
(the step after a resampling takes at least the search's eta);
`generator` is needed by the ancestral sampler, the corrector and the search.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from gsc.diffusion.schedule import CosineSchedule, EpsFn, time_grid

if TYPE_CHECKING:
    from gsc.diffusion.smc import SMC

Callback = Callable[[dict], None]
# (step i, denoised (N, D), previous denoised or None, log-SNR lambda at every grid point) -> d (N, D)
Estimate = Callable[[int, Tensor, Tensor | None, Tensor], Tensor]


@dataclass(frozen=True)
class Langevin:
    """Langevin corrector steps after every step but the last, at the level just reached.

    Each is x <- x + (delta / 2) score + sqrt(delta) z with score = -eps / sigma_t and
    delta = size * sigma_t^2. The reverse process only transports correctly when the score is that
    of one diffused distribution; a composed score (a sum of noised scores, Du et al. 2023) is
    not, and these MCMC steps let the samples settle into each level's composed density.
    """

    steps: int = 4
    size: float = 1.0  # delta = sigma_t^2: the largest step that keeps each level's noise scale

    def __post_init__(self) -> None:
        if self.steps < 0 or not 0.0 < self.size <= 1.0:
            raise ValueError("Langevin needs steps >= 0 and 0 < size <= 1")


def _levels(schedule: CosineSchedule, grid: Tensor) -> tuple[Tensor, Tensor]:
    """(alpha, sigma) at every grid point, the last (t = 0) replaced by the clean level (1, 0)."""
    alpha, sigma = schedule.alpha_sigma(grid)
    alpha[-1], sigma[-1] = 1.0, 0.0
    return alpha, sigma


def _first_order(i: int, denoised: Tensor, previous: Tensor | None, lam: Tensor) -> Tensor:
    return denoised


def _second_order_multistep(i: int, denoised: Tensor, previous: Tensor | None, lam: Tensor) -> Tensor:
    """DPM-Solver++ 2M: D = (1 + 1/2r) x0_i - (1/2r) x0_{i-1}, r = h_{i-1} / h_i.

    First order on the first step, on the last (to the clean level, h = inf) and where a step does
    not move in log-SNR (h = 0, where the schedule's clipping makes ab flat near t = 1).
    """
    if previous is None:
        return denoised
    h_prev, h = lam[i] - lam[i - 1], lam[i + 1] - lam[i]
    if not (h_prev > 0 and 0 < h < torch.inf):
        return denoised
    return denoised + (denoised - previous) * (h / (2.0 * h_prev))


def _integrate(
    eps_fn: EpsFn,
    x: Tensor,
    schedule: CosineSchedule,
    steps: int,
    estimate: Estimate,
    eta: float,
    generator: torch.Generator | None,
    callback: Callback | None,
    corrector: Langevin | None,
    search: SMC | None = None,
) -> Tensor:
    if (eta > 0 or corrector is not None or search is not None) and generator is None:
        raise ValueError("a stochastic sampler needs a torch.Generator (randomness is an argument)")
    grid = time_grid(steps, device=x.device, dtype=x.dtype)  # (steps + 1,)
    alpha, sigma = _levels(schedule, grid)
    lam = torch.log(alpha / sigma)  # log-SNR, +inf at the clean end
    previous = None
    population = search.start(x.shape[0]) if search is not None else None
    for i in range(steps):
        t = grid[i].expand(x.shape[0])  # (N,)
        eps = eps_fn(x, t)  # (N, D)
        denoised = schedule.denoised(x, t, eps)  # (N, D)
        ancestors = search.reweigh(population, i, denoised, generator) if search is not None else None
        step_eta = eta
        if ancestors is not None:  # resampled: the copies are moved apart at this level and seen again, or parted by this step
            x, previous = x[ancestors], None  # the multistep history is not the moved copies'; a first-order step
            x = _langevin_steps(eps_fn, x, t, sigma[i], search.moves, generator, eps[ancestors])
            eps = eps_fn(x, t) if search.moves.steps else eps[ancestors]
            denoised = schedule.denoised(x, t, eps)
            step_eta = max(eta, search.eta)
        if callback is not None:
            callback({"x": x, "i": i, "t": float(grid[i]), "denoised": denoised, "ancestors": ancestors})
        d = estimate(i, denoised, previous, lam)
        a, s, a_next, s_next = alpha[i], sigma[i], alpha[i + 1], sigma[i + 1]
        c = step_eta * (s_next / s) * (1.0 - (a / a_next) ** 2).clamp(min=0.0).sqrt()  # ancestral noise std
        x = a_next * d + (s_next**2 - c**2).clamp(min=0.0).sqrt() * (x - a * d) / s
        if step_eta > 0:
            x = x + c * _noise(x, generator)
        if corrector is not None and i + 1 < steps:
            x = _langevin_steps(eps_fn, x, grid[i + 1].expand(x.shape[0]), s_next, corrector, generator)
        previous = denoised
    return x


def _langevin_steps(eps_fn: EpsFn, x: Tensor, t: Tensor, sigma: Tensor, langevin: Langevin, generator: torch.Generator,
                    eps: Tensor | None = None) -> Tensor:
    """`langevin.steps` Langevin steps at the level (t, sigma); `eps`, where given, is eps_fn(x, t) already."""
    for _ in range(langevin.steps):
        eps = eps_fn(x, t) if eps is None else eps
        x = x - (langevin.size / 2) * sigma * eps + langevin.size**0.5 * sigma * _noise(x, generator)
        eps = None
    return x


def _noise(x: Tensor, generator: torch.Generator) -> Tensor:
    return torch.randn(x.shape, generator=generator, device=x.device, dtype=x.dtype)


def sample_ancestral(
    eps_fn: EpsFn,
    x_T: Tensor,
    schedule: CosineSchedule,
    steps: int = 128,
    generator: torch.Generator | None = None,
    callback: Callback | None = None,
    *,
    corrector: Langevin | None = None,
    search: SMC | None = None,
) -> Tensor:
    """Ancestral DDPM sampling (DDIM with eta = 1); needs `generator` for the per-step noise."""
    return _integrate(eps_fn, x_T, schedule, steps, _first_order, 1.0, generator, callback, corrector, search)


def sample_ddim(
    eps_fn: EpsFn,
    x_T: Tensor,
    schedule: CosineSchedule,
    steps: int = 64,
    generator: torch.Generator | None = None,
    callback: Callback | None = None,
    *,
    corrector: Langevin | None = None,
    search: SMC | None = None,
) -> Tensor:
    """Deterministic DDIM (eta = 0), the first-order solver of the probability-flow ODE."""
    return _integrate(eps_fn, x_T, schedule, steps, _first_order, 0.0, generator, callback, corrector, search)


def sample_dpmpp_2m(
    eps_fn: EpsFn,
    x_T: Tensor,
    schedule: CosineSchedule,
    steps: int = 20,
    generator: torch.Generator | None = None,
    callback: Callback | None = None,
    *,
    corrector: Langevin | None = None,
    search: SMC | None = None,
) -> Tensor:
    """DPM-Solver++ 2M (deterministic, second-order multistep); the default fast sampler, 10-20 steps."""
    return _integrate(eps_fn, x_T, schedule, steps, _second_order_multistep, 0.0, generator, callback, corrector, search)


Sampler = Callable[..., Tensor]
SAMPLERS: dict[str, Sampler] = {
    "ancestral": sample_ancestral,
    "ddim": sample_ddim,
    "dpmpp_2m": sample_dpmpp_2m,
}
