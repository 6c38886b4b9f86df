"""The small MLP stack the classifiers and the dynamics models share: Linear + SiLU (+ Dropout) per
hidden layer, then a Linear head."""

from __future__ import annotations

from torch import nn


def mlp(inputs: int, hidden: int, layers: int, outputs: int, dropout: float | None = None) -> nn.Sequential:
    """`layers` hidden layers of width `hidden`; a Dropout after each activation where `dropout` is given."""
    dims = [inputs] + [hidden] * layers
    modules: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        modules += [nn.Linear(a, b), nn.SiLU()] + ([nn.Dropout(dropout)] if dropout is not None else [])
    return nn.Sequential(*modules, nn.Linear(hidden, outputs))
