"""Known values: the one masking helper that holds parts of a sample fixed (inpainting).

`Known(values, mask).wrap(eps_fn, schedule)` returns an `EpsFn` whose denoised estimate has the
known dims replaced by the known values at every step (eps -> x0, overwrite, x0 -> eps). The
known dims of x_t then follow the forward process around the known values, which is what the
network expects to see; `Known.apply` overwrites them once more after the sampling loop so they
come out exactly equal. This is how the start state and static features are held fixed.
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

    def __post_init__(self) -> None:
        if self.mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor, got {self.mask.dtype}")

    def apply(self, x: Tensor) -> Tensor:
        """x (N, D) with the known dims overwritten by the known values."""
        return torch.where(self.mask.to(x.device), self.values.to(device=x.device, dtype=x.dtype), x)

    def wrap(self, eps_fn: EpsFn, schedule: CosineSchedule) -> EpsFn:
        """An EpsFn whose denoised estimate carries the known values in the known dims."""

        def eps(x_t: Tensor, t: Tensor) -> Tensor:
            x0 = schedule.denoised(x_t, t, eps_fn(x_t, t))  # (N, D)
            return schedule.eps(x_t, t, self.apply(x0))

        return eps

    def union(self, other: Known) -> Known:
        """Both sets of known dims; where both know a dim, `other`'s value wins."""
        return Known(torch.where(other.mask, other.values, self.values), self.mask | other.mask)
