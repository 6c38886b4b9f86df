"""Skeletons: sequences of (primitive, argument objects), checked symbolically against a scene."""

from __future__ import annotations

import re
from dataclasses import dataclass

from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.symbolic import SymbolicState

_STEP = re.compile(r"^\s*([a-z_]+)\s*\(([^)]*)\)\s*$")


@dataclass(frozen=True)
class Step:
    primitive: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.primitive}({', '.join(self.args)})"

    @staticmethod
    def parse(text: str) -> "Step":
        m = _STEP.match(text)
        if not m:
            raise SkeletonError(None, f"{text!r} is not a step like 'pick(hook)' or 'place(hook, table)'")
        return Step(m.group(1), tuple(a.strip() for a in m.group(2).split(",") if a.strip()))


Skeleton = tuple[Step, ...]


class SkeletonError(ValueError):
    """A skeleton that cannot run; `index` is the first offending step (0-based) or None."""

    def __init__(self, index: int | None, message: str):
        where = "" if index is None else f"step {index + 1}: "
        super().__init__(where + message)
        self.index, self.reason = index, message


def parse(steps) -> Skeleton:
    """A skeleton from strings ('pick(hook)'), (primitive, args) pairs, dicts or Steps."""
    out = []
    for i, s in enumerate(steps):
        try:
            if isinstance(s, Step):
                out.append(s)
            elif isinstance(s, str):
                out.append(Step.parse(s))
            elif isinstance(s, dict):
                out.append(Step(str(s["primitive"]), tuple(str(a) for a in s["args"])))
            else:
                prim, args = s
                out.append(Step(str(prim), tuple(str(a) for a in args)))
        except SkeletonError as e:
            raise SkeletonError(i, str(e)) from None
        except (KeyError, TypeError, ValueError):
            raise SkeletonError(i, f"cannot read {s!r} as a step") from None
    return tuple(out)


def to_json(skeleton: Skeleton) -> list[dict]:
    return [{"primitive": s.primitive, "args": list(s.args)} for s in skeleton]


def validate(skeleton, scene: Scene) -> list[SymbolicState]:
    """Check every step's arguments and symbolic preconditions in order.

    Returns the symbolic state before each step and after the last; raises SkeletonError naming
    the first offending step and why.
    """
    skeleton = parse(skeleton)
    if not skeleton:
        raise SkeletonError(None, "the skeleton is empty")
    state = SymbolicState.of(scene)
    states = [state]
    for i, step in enumerate(skeleton):
        prim = PRIMITIVES.get(step.primitive)
        if prim is None:
            raise SkeletonError(i, f"unknown primitive {step.primitive!r} (known: {', '.join(PRIMITIVES)})")
        reason = prim.check_args(state.kinds, step.args) or prim.symbolic_check(state, step.args)
        if reason:
            raise SkeletonError(i, f"{step}: {reason}")
        state = prim.symbolic_apply(state, step.args)
        states.append(state)
    return states
