"""The one noise schedule (VP, cosine alpha-bar) and the denoiser contract built on it.

Continuous time t in [0, 1]: t = 0 is data, t = 1 is (almost) pure noise. The forward process is

    x_t = alpha_t x0 + sigma_t eps,   alpha_t = sqrt(ab(t)),   sigma_t = sqrt(1 - ab(t)),

with the cosine alpha-bar of Nichol & Dhariwal (2021). ab is clipped to [min_alpha_bar,
max_alpha_bar] so that eps <-> x0 conversions never divide by zero. Training and every sampler
use the same object; sampling starts from N(0, I) at t = 1.

The denoiser contract (`EpsFn`) is a function of (x_t (N, D), t (N,)) returning the predicted
noise eps (N, D); every model, composition and wrapper in `gsc.diffusion` speaks it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

EpsFn = Callable[[Tensor, Tensor], Tensor]  # (x_t (N, D), t (N,)) -> eps (N, D)


def per_sample(v: Tensor, x: Tensor) -> Tensor:
    """Reshape a per-sample quantity (N,) or a scalar so it broadcasts against x (N, ...)."""
    return v.reshape(v.shape + (1,) * (x.dim() - v.dim())) if v.dim() else v


@dataclass(frozen=True)
class CosineSchedule:
    """VP schedule with ab(t) = cos^2((t + s) / (1 + s) * pi / 2) / cos^2(s / (1 + s) * pi / 2)."""

    offset: float = 0.008  # s in Nichol & Dhariwal: keeps sigma small but nonzero near t = 0
    min_alpha_bar: float = 1e-4  # at t = 1: alpha = 0.01, so x_1 is N(0, I) up to 1% of the data
    max_alpha_bar: float = 1.0 - 1e-5  # at t = 0: sigma ~ 3e-3

    def __post_init__(self) -> None:
        if not 0.0 < self.min_alpha_bar < self.max_alpha_bar < 1.0:
            raise ValueError("need 0 < min_alpha_bar < max_alpha_bar < 1")

    def alpha_bar(self, t: Tensor) -> Tensor:
        """ab(t) for t in [0, 1] (any shape), clipped away from 0 and 1."""
        s = self.offset
        f = torch.cos((t + s) / (1.0 + s) * (math.pi / 2)) ** 2 / math.cos(s / (1.0 + s) * math.pi / 2) ** 2
        return f.clamp(self.min_alpha_bar, self.max_alpha_bar)

    def alpha_sigma(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """(alpha_t, sigma_t) = (sqrt(ab), sqrt(1 - ab)), each shaped like t."""
        ab = self.alpha_bar(t)
        return ab.sqrt(), (1.0 - ab).sqrt()

    def noise(self, x0: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        """Forward process: x_t = alpha_t x0 + sigma_t eps. x0, eps (N, D); t (N,)."""
        alpha, sigma = self.alpha_sigma(t)
        return per_sample(alpha, x0) * x0 + per_sample(sigma, x0) * eps

    def denoised(self, x_t: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        """eps -> the denoised estimate x0_hat = (x_t - sigma_t eps) / alpha_t."""
        alpha, sigma = self.alpha_sigma(t)
        return (x_t - per_sample(sigma, x_t) * eps) / per_sample(alpha, x_t)

    def eps(self, x_t: Tensor, t: Tensor, x0: Tensor) -> Tensor:
        """Denoised estimate x0 -> eps = (x_t - alpha_t x0) / sigma_t (inverse of `denoised`)."""
        alpha, sigma = self.alpha_sigma(t)
        return (x_t - per_sample(alpha, x_t) * x0) / per_sample(sigma, x_t)


def time_grid(steps: int, *, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """The decreasing grid 1 = t_0 > t_1 > ... > t_steps = 0 of a sampler with `steps` steps, (steps + 1,)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return torch.linspace(1.0, 0.0, steps + 1, device=device, dtype=dtype)
