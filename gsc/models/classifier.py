"""The success classifiers, trained on successes and failures alike.

- Q(s, s') (`SuccessClassifier`): the probability that a skill succeeded, given the state before
  and after it; the network sees s, s' and s' - s flattened (the change is what success is mostly
  about). The GSC planner ranks its chains by it.
- Q(s, a) (`ActionClassifier`): the probability that the skill succeeds when action a is taken at
  state s, STAP's critic, which the CEM baselines score their candidates by.

States are the normalised, skill-ordered rows, actions the normalised parameters.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from gsc.models.mlp import mlp


@dataclass(frozen=True)
class ClassifierConfig:
    state_dim: int = 8 * 17
    hidden: int = 256
    layers: int = 3
    dropout: float = 0.1

    def to_json(self) -> dict:
        return asdict(self)


class SuccessClassifier(nn.Module):
    def __init__(self, cfg: ClassifierConfig = ClassifierConfig()):
        super().__init__()
        self.cfg = cfg
        self.mlp = mlp(3 * cfg.state_dim, cfg.hidden, cfg.layers, 1, cfg.dropout)

    def logits(self, s: Tensor, s2: Tensor) -> Tensor:
        """s, s' (N, S) -> logit (N,)."""
        return self.mlp(torch.cat([s, s2, s2 - s], dim=-1)).squeeze(-1)

    def forward(self, s: Tensor, s2: Tensor) -> Tensor:
        """Q(s, s') in [0, 1], (N,)."""
        return torch.sigmoid(self.logits(s, s2))


@dataclass(frozen=True)
class ActionClassifierConfig:
    state_dim: int = 8 * 17
    action_dim: int = 4
    hidden: int = 256
    layers: int = 3
    dropout: float = 0.1

    def to_json(self) -> dict:
        return asdict(self)


class ActionClassifier(nn.Module):
    def __init__(self, cfg: ActionClassifierConfig = ActionClassifierConfig()):
        super().__init__()
        self.cfg = cfg
        self.mlp = mlp(cfg.state_dim + cfg.action_dim, cfg.hidden, cfg.layers, 1, cfg.dropout)

    def logits(self, s: Tensor, a: Tensor) -> Tensor:
        """s (N, S), a (N, A) -> logit (N,)."""
        return self.mlp(torch.cat([s, a], dim=-1)).squeeze(-1)

    def forward(self, s: Tensor, a: Tensor) -> Tensor:
        """Q(s, a) in [0, 1], (N,)."""
        return torch.sigmoid(self.logits(s, a))


def auroc(scores: Tensor, labels: Tensor) -> float:
    """Area under the ROC curve (the probability a random success scores above a random failure)."""
    scores, labels = scores.float().cpu(), labels.bool().cpu()
    pos, neg = scores[labels], scores[~labels]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    ranks = torch.empty(len(scores))
    order = torch.argsort(scores)
    ranks[order] = torch.arange(1, len(scores) + 1, dtype=torch.float32)
    for value in torch.unique(scores):  # ties share their mean rank
        tie = scores == value
        if tie.sum() > 1:
            ranks[tie] = ranks[tie].mean()
    return float((ranks[labels].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))
