"""The four parameterised primitives: pick, place, pull, push."""

from gsc.world.primitives.base import Outcome, Primitive, PrimitiveError, failure_cause
from gsc.world.primitives.hook import HookStroke, Pull, Push
from gsc.world.primitives.pick import Pick
from gsc.world.primitives.place import Place

PRIMITIVES: dict[str, Primitive] = {p.name: p for p in (Pick(), Place(), Pull(), Push())}
STROKES = tuple(name for name, p in PRIMITIVES.items() if isinstance(p, HookStroke))  # the hook strokes: pull, push


def get(name: str) -> Primitive:
    try:
        return PRIMITIVES[name]
    except KeyError:
        raise PrimitiveError(f"unknown primitive {name!r} (known: {', '.join(PRIMITIVES)})") from None


__all__ = ["PRIMITIVES", "STROKES", "Outcome", "Primitive", "PrimitiveError", "failure_cause", "get"]
