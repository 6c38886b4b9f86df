"""A skill's diffusion model behind the chain's link-model contract, and the known-value masks it learns.

`SkillModel.eps(x, t, parts, known)` turns the network's v-prediction into eps on the schedule the
model was trained with. States are in the skill's own row order, normalised (gsc.world.encoding);
actions are the primitive's normalised parameters.

Known masks (what is given clean at sampling time): the static features (size and kind) of every
occupied row and the whole of every empty row always; then, by training mode, nothing more
(the joint), the whole of s (the first link of a chain, conditioned on the start state), the rows
the skill leaves alone in both s and s' (a later link, whose untouched objects are copies of the
start state), or a random subset of rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gsc.diffusion.schedule import CosineSchedule
from gsc.models.dit import JOINT, S_IN, S_OUT, ScoreNet
from gsc.world import encoding as E

MODES = ("joint", "given_s", "untouched", "random_rows")
MODE_WEIGHTS = (0.3, 0.3, 0.25, 0.15)
PART_WEIGHTS = (0.6, 0.2, 0.2)  # joint, marginal of s, marginal of s'


@dataclass
class SkillModel:
    """The link model of one skill: a trained ScoreNet (EMA weights) on its schedule."""

    skill: str
    net: ScoreNet
    schedule: CosineSchedule
    moves: tuple[int, ...]  # the skill's arguments whose rows change (the end effector always does)
    precision: torch.dtype = torch.float32  # the network's weights and compute (bf16: converted in place)

    def __post_init__(self):
        self.net.to(self.precision)

    def eps(self, x: Tensor, t: Tensor, parts: Tensor, known: Tensor | None = None) -> Tensor:
        """x (M, W) [s_in, a, s_out], t (M,), parts (M,), known (M, W) bool -> eps (M, W) in x's dtype.
        The schedule's arithmetic stays in x's precision; only the network runs in `precision`."""
        v = self.net(x.to(self.precision), t, parts, known).to(x.dtype)
        alpha, sigma = self.schedule.alpha_sigma(t)
        return sigma[:, None] * x + alpha[:, None] * v  # eps = sigma x_t + alpha v


def always_known(occupied: Tensor) -> Tensor:
    """(..., R, F) bool for rows marked occupied (..., R): what a state is given whatever its poses,
    the static features of occupied rows and the whole of empty ones."""
    known = torch.zeros((*occupied.shape, E.F), dtype=torch.bool, device=occupied.device)
    known[..., list(E.STATIC_FEATURES)] = True
    known |= ~occupied[..., None]
    return known


def occupied_rows(states: Tensor) -> Tensor:
    """(..., R) bool of normalised states (..., R, F): the rows with some kind flag set."""
    return states[..., list(E.KIND_FEATURE.values())].abs().sum(-1) > 0


def static_known(states: Tensor) -> Tensor:
    """Always-known dims of normalised states (..., R, F), the occupied rows read off their kind flags."""
    return always_known(occupied_rows(states))


def untouched_rows(states: Tensor, moves: tuple[int, ...]) -> Tensor:
    """Occupied rows other than the end effector and the moved arguments (..., R) bool."""
    occupied = occupied_rows(states)
    rows = torch.ones(states.shape[-2], dtype=torch.bool, device=states.device)
    rows[0] = False
    for i in moves:
        rows[1 + i] = False
    return occupied & rows


def training_masks(s: Tensor, s2: Tensor, moves: tuple[int, ...], generator: torch.Generator) -> tuple[Tensor, Tensor]:
    """(parts (M,), known (M, W)) drawn for a batch of normalised (s, s') (M, R, F)."""
    M, R, F = s.shape
    parts = torch.multinomial(torch.tensor(PART_WEIGHTS), M, replacement=True, generator=generator)
    mode = torch.multinomial(torch.tensor(MODE_WEIGHTS), M, replacement=True, generator=generator)
    ks, ks2 = static_known(s), static_known(s2)  # (M, R, F)
    given_s = (mode == 1)[:, None, None]
    ks = ks | given_s
    untouched = untouched_rows(s, moves)[:, :, None] & (mode == 2)[:, None, None]
    ks, ks2 = ks | untouched, ks2 | untouched
    random_rows = (torch.rand(M, R, 1, generator=generator) < 0.3) & (mode == 3)[:, None, None]
    ks = ks | (random_rows & (torch.rand(M, 1, 1, generator=generator) < 0.5))
    ks2 = ks2 | (random_rows & ~(torch.rand(M, 1, 1, generator=generator) < 0.5))
    ka = torch.zeros(M, 4, dtype=torch.bool)
    known = torch.cat([ks.reshape(M, -1), ka, ks2.reshape(M, -1)], dim=-1)
    # a marginal never conditions on its own part wholesale: drop the given-s mode for the s marginal
    known[:, : R * F] &= ~((parts == S_IN) & (mode == 1))[:, None] | static_known(s).reshape(M, -1)
    return parts, known


def loss_weights(parts: Tensor, known: Tensor, state_dim: int, action_dim: int) -> Tensor:
    """Per-element weights (M, W): each present part's unknown dims share one third of the loss, so the
    four action dims count as much as a whole state (the reference code let them vanish)."""
    M, W = known.shape
    S, A = state_dim, action_dim
    col = torch.arange(W)
    groups = [col < S, (col >= S) & (col < S + A), col >= S + A]
    present = [(parts == JOINT) | (parts == S_IN), parts == JOINT, (parts == JOINT) | (parts == S_OUT)]
    w = torch.zeros(M, W)
    for g, p in zip(groups, present):
        mask = (~known) & g[None] & p[:, None]  # (M, W)
        count = mask.sum(-1, keepdim=True).clamp(min=1)
        w = w + mask / count
    return w / w.sum(-1, keepdim=True).clamp(min=1e-9)
