"""A learned dynamics model per skill, s' = f(s, a): what the CEM baselines roll out (as in STAP).

An MLP on the normalised, skill-ordered state and the normalised action, predicting the change
of state; trained on every transition, failures included (a baseline must also foresee them).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from gsc.models.mlp import mlp


@dataclass(frozen=True)
class DynamicsConfig:
    state_dim: int = 8 * 17
    action_dim: int = 4
    hidden: int = 256
    layers: int = 3

    def to_json(self) -> dict:
        return asdict(self)


class DynamicsModel(nn.Module):
    def __init__(self, cfg: DynamicsConfig = DynamicsConfig()):
        super().__init__()
        self.cfg = cfg
        self.mlp = mlp(cfg.state_dim + cfg.action_dim, cfg.hidden, cfg.layers, cfg.state_dim)

    def forward(self, s: Tensor, a: Tensor) -> Tensor:
        """s (N, S) normalised, a (N, A) -> predicted s' (N, S), clipped into [-1, 1]."""
        return (s + self.mlp(torch.cat([s, a], dim=-1))).clamp(-1.0, 1.0)
