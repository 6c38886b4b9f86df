"""Known values: the one masking helper that holds parts of a sample fixed (inpainting).

`Known(values, mask).wrap(eps_fn, schedule)` returns an `EpsFn` whose denoised estimate has the
known dims replaced by the known values at every step (eps -> x0, overwrite, x0 -> eps). The
known dims of x_t then follow the forward process around the known values, which is what the
network expects to see; `Known.apply` overwrites them once more after the sampling loop so they
come out exactly equal. This is how the start state and static features are held fixed.

`ties` (optional, (D,) group ids) says which unknown dims are one variable seen twice (an object
a skill leaves alone has the same pose before and after it): `project` replaces each group by its
mean in the denoised estimate, so the sample stays on that subspace.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gsc.diffusion.schedule import CosineSchedule, EpsFn


@dataclass(frozen=True)
class Known:
    values: Tensor  # broadcastable to (N, D)
    mask: Tensor  # bool, (D,) or (N, D): True where the value is known
    ties: Tensor | None = None  # long (D,): dims with the same id are one variable

    def __post_init__(self) -> None:
        if self.mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor, got {self.mask.dtype}")
        if self.ties is not None and (self.ties.dtype != torch.long or self.ties.shape != self.mask.shape[-1:]):
            raise ValueError(f"ties must be a long tensor of shape ({self.mask.shape[-1]},)")

    def apply(self, x: Tensor) -> Tensor:
        """x (N, D) with the known dims overwritten by the known values."""
        return torch.where(self.mask.to(x.device), self.values.to(device=x.device, dtype=x.dtype), x)

    def project(self, x: Tensor) -> Tensor:
        """x (N, D) with every tied group replaced by its mean, then the known dims overwritten."""
        if self.ties is None:
            return self.apply(x)
        ties = self.ties.to(x.device)
        groups = int(ties.max()) + 1
        sums = torch.zeros(x.shape[0], groups, dtype=x.dtype, device=x.device).index_add_(1, ties, x)
        counts = torch.zeros(groups, dtype=x.dtype, device=x.device).index_add_(0, ties, torch.ones_like(ties, dtype=x.dtype))
        return self.apply((sums / counts)[:, ties])

    def wrap(self, eps_fn: EpsFn, schedule: CosineSchedule) -> EpsFn:
        """An EpsFn whose denoised estimate carries the known values and the ties (`project`)."""

        def eps(x_t: Tensor, t: Tensor) -> Tensor:
            x0 = schedule.denoised(x_t, t, eps_fn(x_t, t))  # (N, D)
            return schedule.eps(x_t, t, self.project(x0))

        return eps

    def union(self, other: Known) -> Known:
        """Both sets of known dims; where both know a dim, `other`'s value wins."""
        ties = other.ties if other.ties is not None else self.ties
        return Known(torch.where(other.mask, other.values, self.values), self.mask | other.mask, ties)
