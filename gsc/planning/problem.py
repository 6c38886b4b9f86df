"""From a scene and a skeleton to the chain the sampler works on.

The chain is [s0, a1, s1, ..., aK, sK] with every state in canonical row order (end effector,
table, the scene's objects; see gsc.world.encoding), normalised. Link k is skill k's model,
seeing its window through the skill's row order (`perm`). What is known, derived from the skills'
semantics and never from row numbers written by hand: all of s0; in every later state, the static
features (size, kind) of every occupied row and the whole of every empty row; and the rows of
objects that no step so far has moved, copied from s0 (a skill moves the end effector and the
arguments its primitive names in `moves`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gsc.diffusion.chain import ChainLayout, Link
from gsc.diffusion.known import Known
from gsc.models.skill import always_known
from gsc.planning.clearance import Clearance
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.skeleton import Skeleton, parse, validate

A = 4  # every primitive has four parameters
_LOW = torch.tensor(E.NORMALISATION["low"], dtype=torch.float32)
_HIGH = torch.tensor(E.NORMALISATION["high"], dtype=torch.float32)


def row_dims(rows: np.ndarray) -> np.ndarray:
    """A row permutation (R,) -> the matching permutation of flattened state dims (R F,)."""
    return (np.asarray(rows)[:, None] * E.F + np.arange(E.F)[None, :]).reshape(-1)


@dataclass
class ChainProblem:
    scene: Scene
    skeleton: Skeleton
    layout: ChainLayout
    links: list[Link]
    perms: list[np.ndarray]  # row order of each link (R,)
    known: Known  # values (D,), mask (D,)
    start: np.ndarray  # s0 normalised, canonical (R, F)
    moved: list[set[int]]  # rows moved by some step up to node k, for k = 0..K

    @property
    def num_links(self) -> int:
        return len(self.skeleton)

    @functools.cached_property
    def clearance(self) -> Clearance:
        """The hand's room at each place as a function of the chain's actions and states (built once,
        outside inference mode whatever the caller's: its constants are then fit for autograd later)."""
        with torch.inference_mode(False):
            return Clearance(self.scene, self.skeleton)

    def row_of(self, obj: str) -> int:
        return 1 + E.canonical_order(self.scene).index(obj)

    def rows_moved_by(self, k: int) -> set[int]:
        """The rows step k (1-based) moves: the end effector and its primitive's moved arguments."""
        return _moved_rows(self.scene, self.skeleton[k - 1])

    def bare_known(self) -> Known:
        """`known` less the start state: only the static features of occupied rows and the empty rows,
        in every state (what classifier-free guidance on the start state contrasts with)."""
        K = self.num_links
        statics = always_known(torch.as_tensor(E.occupied(self.scene))).reshape(1, -1).expand(K + 1, -1)
        mask = self.layout.join(statics, torch.zeros(K, A, dtype=torch.bool))
        return Known(self.known.values, self.known.mask & mask, self.known.ties)

    def left_alone(self, k: int) -> np.ndarray:
        """(R,) bool: the occupied rows that step k (1-based) does not move."""
        return _left_alone(self.scene, self.skeleton[k - 1])

    def skill_states(self, x: Tensor, k: int) -> tuple[Tensor, Tensor]:
        """Link k's (s, s') in its skill's order, flattened (N, S) each."""
        dims = torch.as_tensor(row_dims(self.perms[k - 1]))
        return self.layout.state(x, k - 1)[:, dims], self.layout.state(x, k)[:, dims]


def build(scene: Scene, skeleton, gammas, start: np.ndarray | None = None) -> ChainProblem:
    """The chain for `skeleton` from `scene`; `gammas` one per link (the last one is unused).

    `start` (R, F), when given, replaces the scene's own encoding as s0 (a predicted state, as the
    CEM baselines' policy prior uses); the skeleton is then not checked against the scene.
    """
    steps = parse(skeleton)
    if start is None:
        validate(steps, scene)
    K = len(steps)
    layout = ChainLayout(E.STATE_DIM, A, K)
    start = (E.normalize(E.encode(scene)) if start is None else np.asarray(start)).astype(np.float32)  # (R, F)
    occupied = E.occupied(scene)
    perms, links, moved = [], [], [set()]
    for k, step in enumerate(steps):
        rows = E.permutation(scene, step.args)
        perms.append(rows)
        links.append(Link(step.primitive, torch.as_tensor(row_dims(rows)), float(gammas[k])))
        moved.append(moved[-1] | _moved_rows(scene, step))
    values = torch.zeros(layout.dim)
    mask = torch.zeros(layout.dim, dtype=torch.bool)
    flat = torch.as_tensor(start.reshape(-1))
    for k in range(K + 1):
        sl = layout.state_slice(k)
        node = always_known(torch.as_tensor(occupied))
        for r in range(E.ROWS):
            if occupied[r] and r not in moved[k]:
                node[r] = True
        values[sl] = flat
        mask[sl] = node.reshape(-1)
    return ChainProblem(scene, steps, layout, links, perms, Known(values, mask, _ties(layout, steps, scene)), start, moved)


def _moved_rows(scene: Scene, step) -> set[int]:
    """The rows a step moves: the end effector and the arguments its primitive moves."""
    order = E.canonical_order(scene)
    return {0} | {1 + order.index(step.args[i]) for i in PRIMITIVES[step.primitive].moves}


def _left_alone(scene: Scene, step) -> np.ndarray:
    rows = E.occupied(scene).copy()
    rows[list(_moved_rows(scene, step))] = False
    return rows


def _ties(layout: ChainLayout, steps, scene: Scene) -> torch.Tensor:
    """Group ids over the chain's dims: an object a step does not move keeps its row across that step."""
    ties = torch.arange(layout.dim)
    for k, step in enumerate(steps):
        before, after = ties[layout.state_slice(k)].view(E.ROWS, E.F), ties[layout.state_slice(k + 1)].view(E.ROWS, E.F)
        rows = torch.as_tensor(_left_alone(scene, step))
        after[rows] = before[rows]
    return ties


class TableChainView:
    """The constraint library's view of a denoised chain (gsc.diffusion.constraints.ChainView), with
    the hand's room at each place that the table world's kinds read (gsc.planning.constraints)."""

    def __init__(self, problem: ChainProblem, x0: Tensor):
        self.problem, self.x0 = problem, x0
        self.num_nodes = problem.num_links + 1

    def position(self, node: int, obj: str) -> Tensor:
        """World xyz (m) of obj at state node `node` (negative: from the end), (N, 3)."""
        row = self.problem.row_of(obj)
        state = self.problem.layout.state(self.x0, node)  # (N, S)
        v = state.reshape(-1, E.ROWS, E.F)[:, row, E.POSITION]
        return _LOW[E.POSITION] + (v + 1.0) / 2.0 * (_HIGH[E.POSITION] - _LOW[E.POSITION])

    def place_steps(self) -> list[int]:
        return [k + 1 for k, s in enumerate(self.problem.skeleton) if s.primitive == "place"]

    def place_clearance(self) -> tuple[Tensor, Tensor]:
        """(N, places) each, in the order of `place_steps`: the hand's room at each place step and how
        far inside a rack's edges its object stays (m; gsc.planning.clearance)."""
        layout = self.problem.layout
        states = layout.states(self.x0).reshape(self.x0.shape[0], self.num_nodes, E.ROWS, E.F)
        return self.problem.clearance(layout.actions(self.x0), states)

    def placement(self, step: int) -> Tensor:
        """xy where place step `step` (1-based link number) puts its object: its position after the step."""
        obj = self.problem.skeleton[step - 1].args[0]
        return self.position(step, obj)[:, :2]
