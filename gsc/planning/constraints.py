"""The constraint kinds the table world plans with: the library's (gsc.diffusion.constraints) and
its own, which read the hand's geometry through `TableChainView`. Importing this module puts the
table world's kinds in the one registry of kinds beside the library's, so `Constraint.from_json`
(and `compile_constraints`) imported from here find every kind.

Beyond the library's chain view, a table chain's view measures

    view.place_clearance() -> (N, places) x 2  the hand's room at each place step, and how far inside
                                            its target's edges the object stays (m)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torch import Tensor

from gsc.diffusion.constraints import ChainView, Constraint, compile_constraints, hinge
from gsc.planning.problem import TableChainView

EDGE_FACTOR = 10.0  # an overhang costs this many times a tight hand: making room by pushing one box out would otherwise pay for every later place


@dataclass(frozen=True)
class ClearPlaces(Constraint):
    """Every place (or those of `steps`) sets its object down with room for the hand: what comes
    down (the object, the open fingers, the hand's body) keeps `min_distance` from what stands at
    its level, and the object stays `edge_margin` inside a rack's edges (making room by pushing it
    over the edge is no room). Two hinges per place on the view's `place_clearance`
    (gsc.planning.clearance)."""

    kind: ClassVar[str] = "clear_places"
    min_distance: float = 0.03
    edge_margin: float = 0.01
    steps: tuple[int, ...] | None = None
    weight: float = 100.0
    softness: float = 0.005

    def validate(self) -> None:
        self._require(self.min_distance > 0.0, "min_distance", "must be > 0")
        self._require(self.edge_margin >= 0.0, "edge_margin", "must be >= 0")

    def log_likelihood(self, view: ChainView) -> Tensor:
        if not isinstance(view, TableChainView):
            raise TypeError(f"constraint {self.kind!r} needs a chain whose view measures the hand's room (the table world's)")
        available = view.place_steps()
        steps = available if self.steps is None else list(self.steps)
        self._require(set(steps) <= set(available), "steps", f"names {steps}, but the place steps are {available}")
        chosen = [available.index(k) for k in steps]
        room, inside = (v[:, chosen] for v in view.place_clearance())  # (N, chosen places) each
        hinges = hinge(self.min_distance - room, self.softness) + EDGE_FACTOR * hinge(self.edge_margin - inside, self.softness)
        return -self.weight * hinges.sum(-1)


__all__ = ["ClearPlaces", "Constraint", "compile_constraints"]  # the planner and the studio read the registry through these
