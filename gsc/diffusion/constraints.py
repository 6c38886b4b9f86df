"""Constraint library: serialisable specs compiled into a differentiable log h of the denoised chain.

A spec is a frozen dataclass with a `kind`; `to_json()` gives a plain dict with a "kind" field and
`Constraint.from_json(d)` parses one back (unknown kind, a missing, unknown or malformed field ->
ValueError naming it). Specs never see the flat chain: they read it through a *chain view* that
the caller supplies (the table world and the toy each implement one), built from the denoised
chain x0 (N, D):

    view.position(node, obj) -> (N, dims)   physical coordinates of obj at state node `node`
    view.placement(step)     -> (N, 2)      xy where place step `step` puts its object
    view.place_steps()       -> list[int]   the chain's place steps
    view.num_nodes                          number of state nodes

Kinds that read more of a world than this (the table world's clear_places) are defined with that
world's view (gsc.planning.constraints) and join the one registry of kinds when it is imported.

Every log-likelihood is per sample, (N,), smooth (softplus hinges of width `softness`, in the
view's units), 0 or close to it where the constraint holds and falling linearly with the size of
the violation, scaled by `weight`; so gradients exist exactly where they are needed.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar, Protocol

import torch
import torch.nn.functional as F
from torch import Tensor

from gsc.diffusion.guidance import LogLikelihood


class ChainView(Protocol):
    num_nodes: int

    def position(self, node: int, obj: str) -> Tensor: ...

    def placement(self, step: int) -> Tensor: ...

    def place_steps(self) -> list[int]: ...


ViewFactory = Callable[[Tensor], ChainView]  # denoised chain x0 (N, D) -> its view


def hinge(z: Tensor, softness: float) -> Tensor:
    """A smooth max(z, 0): softness * softplus(z / softness)."""
    return softness * F.softplus(z / softness)


def _length(v: Tensor) -> Tensor:
    """|v| over the last dim with a finite gradient at 0."""
    return (v.pow(2).sum(-1) + 1e-12).sqrt()


def _fail(kind: str, field: str, why: str) -> ValueError:
    return ValueError(f"constraint {kind!r}: field {field!r} {why}")


def _parse(kind: str, field: str, hint: object, value: object) -> object:
    """Check and convert one JSON value against a field's type hint (int, float, str, tuples, | None)."""
    if isinstance(hint, types.UnionType):
        if value is None and type(None) in hint.__args__:
            return None
        (hint,) = [h for h in hint.__args__ if h is not type(None)]
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, (list, tuple)):
            raise _fail(kind, field, f"must be a list, got {value!r}")
        (item,) = {h for h in typing.get_args(hint) if h is not Ellipsis}
        return tuple(_parse(kind, field, item, v) for v in value)
    ok = {
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
        str: isinstance(value, str),
    }[hint]
    if not ok:
        raise _fail(kind, field, f"must be {hint.__name__}, got {value!r}")
    return float(value) if hint is float else value


@dataclass(frozen=True)
class Constraint:
    """Base of all constraint specs: JSON (de)serialisation and the registry of kinds."""

    kind: ClassVar[str] = ""
    registry: ClassVar[dict[str, type[Constraint]]] = {}

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "kind" in cls.__dict__:  # a concrete kind, not a shared base
            Constraint.registry[cls.kind] = cls

    def to_json(self) -> dict:
        out: dict = {"kind": self.kind}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_json(cls, data: Mapping) -> Constraint:
        if not isinstance(data, Mapping):
            raise ValueError(f"a constraint spec must be a dict, got {data!r}")
        kind = data.get("kind")
        if kind not in Constraint.registry or (cls is not Constraint and kind != cls.kind):
            expected = sorted(Constraint.registry) if cls is Constraint else [cls.kind]
            raise ValueError(f"constraint field 'kind' must be one of {expected}, got {kind!r}")
        spec = Constraint.registry[kind]
        hints = typing.get_type_hints(spec)
        fields = {f.name: f for f in dataclasses.fields(spec)}
        unknown = sorted(set(data) - set(fields) - {"kind"})
        if unknown:
            raise _fail(kind, unknown[0], f"is not a field of {kind} (fields: {sorted(fields)})")
        values = {}
        for name, f in fields.items():
            if name in data:
                values[name] = _parse(kind, name, hints[name], data[name])
            elif f.default is dataclasses.MISSING:
                raise _fail(kind, name, "is missing")
        return spec(**values)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # lists handed in by Python callers become tuples
            if isinstance(getattr(self, f.name), list):
                object.__setattr__(self, f.name, tuple(getattr(self, f.name)))
        self._require(getattr(self, "weight") >= 0.0, "weight", "must be >= 0")
        if hasattr(self, "softness"):
            self._require(getattr(self, "softness") > 0.0, "softness", "must be > 0")
        self.validate()

    def validate(self) -> None:
        """Kind-specific checks; raise through `_require` so the message names the field."""

    def log_likelihood(self, view: ChainView) -> Tensor:  # (N,)
        raise TypeError(f"{type(self).__name__} is not a constraint kind")

    def _require(self, ok: bool, field: str, why: str) -> None:
        if not ok:
            raise _fail(self.kind, field, why)

    def _check_box(self, low: tuple[float, ...], high: tuple[float, ...], dims: int | None = None) -> None:
        self._require(len(low) in (2, 3) and (dims is None or len(low) == dims), "low", "must have 2 (xy) or 3 (xyz) values matching the dims")
        self._require(len(high) == len(low), "high", f"must have {len(low)} values like low")
        self._require(all(lo < hi for lo, hi in zip(low, high)), "high", "must be above low in every dim")


@dataclass(frozen=True)
class SpreadPlacements(Constraint):
    """Maximise the xy distance between the placements of the chosen place steps (default: all).

    Without `margin`, log h = weight * mean pairwise distance (the paper's packing constraint);
    with it, only pairs closer than `margin` are pushed apart (a hinge per pair).
    """

    kind: ClassVar[str] = "spread_placements"
    steps: tuple[int, ...] | None = None
    margin: float | None = None
    weight: float = 1.0
    softness: float = 0.01

    def validate(self) -> None:
        self._require(self.steps is None or len(set(self.steps)) == len(self.steps), "steps", "must not repeat a step")
        self._require(self.margin is None or self.margin > 0.0, "margin", "must be > 0")

    def log_likelihood(self, view: ChainView) -> Tensor:
        available = view.place_steps()
        steps = list(available if self.steps is None else self.steps)
        self._require(set(steps) <= set(available), "steps", f"names {steps}, but the place steps are {available}")
        if len(steps) < 2:
            raise _fail(self.kind, "steps", f"needs at least two place steps, got {steps}")
        p = torch.stack([view.placement(k) for k in steps], dim=1)  # (N, n, 2)
        i, j = torch.triu_indices(len(steps), len(steps), offset=1)
        d = _length(p[:, i] - p[:, j])  # (N, pairs)
        if self.margin is None:
            return self.weight * d.mean(-1)
        return -self.weight * hinge(self.margin - d, self.softness).sum(-1)


@dataclass(frozen=True)
class _ObjectAtNode(Constraint):
    """A constraint on one object's position at one state node (negative: from the end)."""

    node: int
    obj: str

    def _position(self, view: ChainView, dims: int) -> Tensor:
        return view.position(self.node, self.obj)[:, :dims]  # (N, dims)


@dataclass(frozen=True)
class InsideRegion(_ObjectAtNode):
    """obj at state node `node` ends inside the axis-aligned box [low, high] (xy, or xyz)."""

    kind: ClassVar[str] = "inside_region"
    low: tuple[float, ...]
    high: tuple[float, ...]
    weight: float = 1.0
    softness: float = 0.01

    def validate(self) -> None:
        self._check_box(self.low, self.high)

    def log_likelihood(self, view: ChainView) -> Tensor:
        p = self._position(view, len(self.low))
        low, high = p.new_tensor(self.low), p.new_tensor(self.high)
        return -self.weight * (hinge(low - p, self.softness) + hinge(p - high, self.softness)).sum(-1)


@dataclass(frozen=True)
class KeepAway(_ObjectAtNode):
    """obj at `node` keeps at least `min_distance` from a box [low, high] or from object `other`.

    Distances are over the first `dims` coordinates (2 = xy, 3 = xyz); the distance to the box is
    its signed distance (negative inside), so an object inside the box is pushed out too.
    """

    kind: ClassVar[str] = "keep_away"
    min_distance: float
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None
    other: str | None = None
    dims: int = 2
    weight: float = 1.0
    softness: float = 0.01

    def validate(self) -> None:
        self._require(self.min_distance > 0.0, "min_distance", "must be > 0")
        self._require(self.dims in (2, 3), "dims", "must be 2 (xy) or 3 (xyz)")
        has_box = self.low is not None or self.high is not None
        self._require(has_box != (self.other is not None), "other", "needs exactly one of a region (low, high) or another object")
        if has_box:
            self._require(self.low is not None, "low", "is needed with high")
            self._require(self.high is not None, "high", "is needed with low")
            self._check_box(self.low, self.high, self.dims)

    def log_likelihood(self, view: ChainView) -> Tensor:
        p = self._position(view, self.dims)
        if self.other is not None:
            d = _length(p - view.position(self.node, self.other)[:, : self.dims])  # (N,)
        else:
            low, high = p.new_tensor(self.low), p.new_tensor(self.high)
            u = (p - (low + high) / 2).abs() - (high - low) / 2  # (N, dims): > 0 outside in that dim
            d = _length(u.clamp(min=0.0)) + u.max(-1).values.clamp(max=0.0)  # signed distance to the box
        return -self.weight * hinge(self.min_distance - d, self.softness)


@dataclass(frozen=True)
class Pin(_ObjectAtNode):
    """obj's position at `node` pinned to `value`: log h = -weight |p - value|^2 / (2 scale^2)."""

    kind: ClassVar[str] = "pin"
    value: tuple[float, ...]
    scale: float = 0.01
    weight: float = 1.0

    def validate(self) -> None:
        self._require(self.scale > 0.0, "scale", "must be > 0")
        self._require(len(self.value) in (2, 3), "value", "must have 2 (xy) or 3 (xyz) values")

    def log_likelihood(self, view: ChainView) -> Tensor:
        p = self._position(view, len(self.value))
        return -self.weight * (p - p.new_tensor(self.value)).pow(2).sum(-1) / (2 * self.scale**2)


def compile_constraints(specs: Sequence[Constraint | Mapping], view_factory: ViewFactory) -> LogLikelihood:
    """The summed log h of `specs` (specs or their JSON dicts) as a function of the denoised chain."""
    parsed = [s if isinstance(s, Constraint) else Constraint.from_json(s) for s in specs]

    def log_likelihood(x0: Tensor) -> Tensor:
        view = view_factory(x0)
        total = x0.new_zeros(x0.shape[0])  # (N,)
        for spec in parsed:
            total = total + spec.log_likelihood(view)
        return total

    return log_likelihood
