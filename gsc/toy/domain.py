"""The paper's 2-D toy domain: point states, (r, theta) actions, four state regions, two skills.

A state is a point s = (x, y); an action a = (r, theta) moves it to s' = s + r (cos theta, sin theta).
The layout (the paper's figure has no coordinates, so these are ours): a red start square on the
left, two circles in the middle (top and bottom), a green goal square on the right.

- skill "reach" moves points from the red square into either circle (like "pick hook", the
  precondition of both "pull" and "push");
- skill "push" moves points from the bottom circle into the green square.

Transitions are sampled with s and s' uniform in their regions and a = (|s' - s|, atan2(s' - s)).
Every transition of both skills moves rightwards, so theta stays inside (-1.2, 1.2) rad and the
model can see theta as a plain number: it never wraps around +-pi.

A link vector is [s (2), a (2), s' (2)]; a chain is [s0, a1, s1, a2, s2] (gsc.diffusion.chain).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gsc.diffusion.chain import ChainLayout
from gsc.diffusion.constraints import InsideRegion

STATE_DIM, ACTION_DIM = 2, 2
POINT = "point"  # the one object of the toy


@dataclass(frozen=True)
class Square:
    center: tuple[float, float]
    half: float

    def sample(self, n: int, generator: torch.Generator) -> Tensor:
        return torch.tensor(self.center) + self.half * (2 * torch.rand(n, 2, generator=generator) - 1)  # (n, 2)

    def contains(self, p: Tensor) -> Tensor:
        return ((p - torch.tensor(self.center)).abs() <= self.half).all(-1)  # (n,) bool

    def corners(self) -> tuple[tuple[float, float], tuple[float, float]]:
        (cx, cy), h = self.center, self.half
        return (cx - h, cy - h), (cx + h, cy + h)


@dataclass(frozen=True)
class Disk:
    center: tuple[float, float]
    radius: float

    def sample(self, n: int, generator: torch.Generator) -> Tensor:
        r = self.radius * torch.rand(n, generator=generator).sqrt()
        phi = 2 * torch.pi * torch.rand(n, generator=generator)
        return torch.tensor(self.center) + r[:, None] * torch.stack([phi.cos(), phi.sin()], -1)  # (n, 2)

    def contains(self, p: Tensor) -> Tensor:
        return (p - torch.tensor(self.center)).norm(dim=-1) <= self.radius  # (n,) bool


START = Square((-1.0, 0.0), 0.2)
TOP = Disk((0.0, 0.7), 0.25)
BOTTOM = Disk((0.0, -0.7), 0.25)
GOAL = Square((1.0, 0.0), 0.2)
LAYOUT = ChainLayout(STATE_DIM, ACTION_DIM, 2)  # [s0, a1, s1, a2, s2]
# the left half of the goal square, where panel (d) of the toy figure guides the chain's last state
GOAL_LEFT_HALF = InsideRegion(node=-1, obj=POINT, low=GOAL.corners()[0], high=(GOAL.center[0], GOAL.corners()[1][1]))


def action_between(s: Tensor, s_next: Tensor) -> Tensor:
    """The action (r, theta) taking s to s_next, (n, 2)."""
    d = s_next - s
    return torch.stack([d.norm(dim=-1), torch.atan2(d[:, 1], d[:, 0])], -1)


def step(s: Tensor, a: Tensor) -> Tensor:
    """The dynamics: s' = s + r (cos theta, sin theta), (n, 2)."""
    return s + a[:, :1] * torch.stack([a[:, 1].cos(), a[:, 1].sin()], -1)


def reach_transitions(n: int, generator: torch.Generator) -> Tensor:
    """Skill 1: red square -> either circle (half each), as [s, a, s'] (n, 6)."""
    s = START.sample(n, generator)
    top = torch.rand(n, generator=generator) < 0.5
    s_next = torch.where(top[:, None], TOP.sample(n, generator), BOTTOM.sample(n, generator))
    return torch.cat([s, action_between(s, s_next), s_next], -1)


def push_transitions(n: int, generator: torch.Generator) -> Tensor:
    """Skill 2: bottom circle -> green square, as [s, a, s'] (n, 6)."""
    s = BOTTOM.sample(n, generator)
    s_next = GOAL.sample(n, generator)
    return torch.cat([s, action_between(s, s_next), s_next], -1)


SKILLS = {"reach": reach_transitions, "push": push_transitions}


def dynamics_error(layout: ChainLayout, x: Tensor) -> Tensor:
    """|s_{k-1} + r_k (cos, sin)(theta_k) - s_k| for every sample and link, (N, K)."""
    states, actions = layout.states(x), layout.actions(x)  # (N, K + 1, 2), (N, K, 2)
    pred = torch.stack([step(states[:, k], actions[:, k]) for k in range(layout.num_links)], 1)
    return (pred - states[:, 1:]).norm(dim=-1)


@dataclass(frozen=True)
class ToyChainView:
    """The chain view constraints read (gsc.diffusion.constraints): one object, "point"; no place steps."""

    x0: Tensor  # (N, D) denoised chain
    layout: ChainLayout

    @property
    def num_nodes(self) -> int:
        return self.layout.num_states

    def position(self, node: int, obj: str) -> Tensor:
        if obj != POINT:
            raise ValueError(f"the toy has one object, {POINT!r}; got {obj!r}")
        return self.layout.state(self.x0, node)  # (N, 2)

    def place_steps(self) -> list[int]:
        return []

    def placement(self, step: int) -> Tensor:
        raise ValueError(f"the toy has no place steps (asked for step {step})")
