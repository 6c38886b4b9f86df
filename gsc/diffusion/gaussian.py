"""Analytic Gaussian denoisers: the exact eps for x0 ~ N(mu, C), for testing samplers and chains.

Under the forward process x_t = alpha x0 + sigma eps, x_t ~ N(alpha mu, alpha^2 C + sigma^2 I), so
the exact score is -(alpha^2 C + sigma^2 I)^{-1} (x_t - alpha mu) and the exact
eps = -sigma * score = sigma (alpha^2 C + sigma^2 I)^{-1} (x_t - alpha mu).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gsc.diffusion.chain import JOINT, S_IN, S_OUT
from gsc.diffusion.schedule import CosineSchedule, EpsFn


@dataclass(frozen=True)
class Gaussian:
    mean: Tensor  # (D,)
    cov: Tensor  # (D, D), symmetric positive semi-definite

    def marginal(self, dims: Tensor) -> Gaussian:
        return Gaussian(self.mean[dims], self.cov[dims][:, dims])

    def eps(self, x_t: Tensor, t: Tensor, schedule: CosineSchedule) -> Tensor:
        """Exact eps at (x_t (N, D), t (N,))."""
        lam, U = torch.linalg.eigh(self.cov.to(x_t.dtype))  # C = U diag(lam) U^T
        alpha, sigma = schedule.alpha_sigma(t)  # (N,)
        y = (x_t - alpha[:, None] * self.mean.to(x_t.dtype)) @ U  # (N, D) in the eigenbasis
        y = y / (alpha[:, None] ** 2 * lam.clamp(min=0.0) + sigma[:, None] ** 2)
        return sigma[:, None] * (y @ U.T)

    def eps_fn(self, schedule: CosineSchedule) -> EpsFn:
        """This Gaussian as an EpsFn."""
        return lambda x_t, t: self.eps(x_t, t, schedule)


@dataclass(frozen=True)
class GaussianLink:
    """A link model whose joint over [s_in, a, s_out] is a Gaussian; marginals are exact."""

    joint: Gaussian  # over W = 2S + A dims
    state_dim: int
    action_dim: int
    schedule: CosineSchedule

    def eps(self, x: Tensor, t: Tensor, parts: Tensor) -> Tensor:
        S, A = self.state_dim, self.action_dim
        s_in, s_out = torch.arange(S), S + A + torch.arange(S)
        out = torch.where((parts == JOINT)[:, None], self.joint.eps(x, t, self.schedule), 0.0)  # (M, W)
        for part, dims in ((S_IN, s_in), (S_OUT, s_out)):
            e = self.joint.marginal(dims).eps(x[:, dims], t, self.schedule)  # (M, S)
            out[:, dims] = torch.where((parts == part)[:, None], e, out[:, dims])
        return out
