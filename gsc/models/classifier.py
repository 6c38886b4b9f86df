"""Q(s, s'): the probability that a skill succeeded, given the state before and after it.

Inputs are the normalised, skill-ordered states; the network sees s, s' and s' - s flattened
(the change is what success is mostly about). Trained on successes and failures alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn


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
        dims = [3 * cfg.state_dim] + [cfg.hidden] * cfg.layers
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.SiLU(), nn.Dropout(cfg.dropout)]
        self.mlp = nn.Sequential(*layers, nn.Linear(cfg.hidden, 1))

    def logits(self, s: Tensor, s2: Tensor) -> Tensor:
        """s, s' (N, S) -> logit (N,)."""
        return self.mlp(torch.cat([s, s2, s2 - s], dim=-1)).squeeze(-1)

    def forward(self, s: Tensor, s2: Tensor) -> Tensor:
        """Q(s, s') in [0, 1], (N,)."""
        return torch.sigmoid(self.logits(s, s2))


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
