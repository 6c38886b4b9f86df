"""Symbolic predicates over a `Scene`, with the thresholds of REFERENCE.md section 1.

Each predicate is a plain function of a scene and object names. `PREDICATES` maps the names
used in task files (`"on(yellow_box, rack)"`) to them, and `holds` evaluates such a string.
"""

from __future__ import annotations

import math
import re

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world.poses import up_vector
from gsc.world.scene import Scene, SceneObject

UPRIGHT_COS = 0.99  # |body z . world z|
ON_GAP = 0.04  # a's bottom at most this far above b's top
ON_SINK = 0.01  # ... and at most this far below it (contact tolerance)
FREE_GAP = {"box": 0.05, "hook": 0.05, "rack": 0.10}  # clearance from another object of this kind
NONBLOCKING_MARGIN = 0.03


def footprint(o: SceneObject) -> F.Rect:
    x, y, _ = o.pose.position
    return F.Rect((x, y), (o.size[0] / 2, o.size[1] / 2), o.pose.yaw)


def radius(o: SceneObject) -> float:
    return math.hypot(o.pose.position[0], o.pose.position[1])


def bottom_z(o: SceneObject) -> float:
    return o.pose.position[2] - O.bottom_offset(o.kind, o.size)


def top_z(o: SceneObject) -> float:
    return o.pose.position[2] + O.top_offset(o.kind, o.size)


# --- the predicates -----------------------------------------------------------------------------


def inhand(scene: Scene, a: str) -> bool:
    return scene.held == a


def upright(scene: Scene, a: str) -> bool:
    return abs(float(up_vector(scene.get(a).pose.orientation)[2])) >= UPRIGHT_COS


def on(scene: Scene, a: str, b: str) -> bool:
    if inhand(scene, a) or a == b:
        return False
    oa, ob = scene.get(a), scene.get(b)
    gap = bottom_z(oa) - top_z(ob)
    return upright(scene, a) and -ON_SINK <= gap <= ON_GAP and F.overlap(footprint(oa), footprint(ob))


def under(scene: Scene, a: str, rack: str) -> bool:
    oa, orack = scene.get(a), scene.get(rack)
    below = top_z(oa) <= orack.pose.position[2] - O.RACK_TOP_THICKNESS + 0.005
    return not inhand(scene, a) and below and F.overlap(footprint(oa), footprint(orack))


def inworkspace(scene: Scene, a: str) -> bool:
    o = scene.get(a)
    return o.pose.position[0] >= O.WORKSPACE_X_MIN and radius(o) < O.WORKSPACE_RADIUS


def beyondworkspace(scene: Scene, a: str) -> bool:
    return radius(scene.get(a)) >= O.WORKSPACE_RADIUS


def free(scene: Scene, a: str) -> bool:
    """Nothing rests on a, and no other object comes closer than the clearance for their kinds."""
    oa = scene.get(a)
    for ob in scene.objects:
        if ob.name == a or inhand(scene, ob.name):
            continue
        if on(scene, ob.name, a):
            return False
        if on(scene, a, ob.name):
            continue  # resting on something is support, not crowding
        gap = max(FREE_GAP[oa.kind], FREE_GAP[ob.kind])
        if F.closer_than(footprint(oa), footprint(ob), gap):
            return False
    return True


def nonblocking(scene: Scene, target: str, obstacle: str) -> bool:
    """The straight line from the robot's base to `target` misses `obstacle` (inflated)."""
    t = scene.get(target).pose.position
    rect = footprint(scene.get(obstacle)).inflate(NONBLOCKING_MARGIN)
    return F.segment_distance((0.0, 0.0), (t[0], t[1]), rect) > 0.0


def infront(scene: Scene, a: str, b: str) -> bool:
    """a is between the base and b, on the ray from the base through a that meets b's footprint.

    So pushing a straight away from the base can bring it under b (the push's geometry).
    """
    oa, ob = scene.get(a), scene.get(b)
    if radius(oa) >= radius(ob):
        return False
    rb = footprint(ob)
    direction = np.array(oa.pose.position[:2]) / max(radius(oa), 1e-9)
    inset = rb.inflate(-footprint(oa).extent_along((-direction[1], direction[0])))
    return F.ray_hits((0.0, 0.0), oa.pose.position[:2], inset) and not F.overlap(footprint(oa), rb)


PREDICATES = {
    "inhand": inhand,
    "upright": upright,
    "on": on,
    "under": under,
    "inworkspace": inworkspace,
    "beyondworkspace": beyondworkspace,
    "free": free,
    "nonblocking": nonblocking,
    "infront": infront,
}
_ATOM = re.compile(r"^\s*(not\s+)?([a-z]+)\(([^)]*)\)\s*$")


def parse(atom: str) -> tuple[bool, str, tuple[str, ...]]:
    """`"not on(a, b)"` -> (negated, name, args); a clear ValueError for anything else."""
    m = _ATOM.match(atom)
    if not m:
        raise ValueError(f"{atom!r} is not a predicate like 'on(a, b)' or 'not free(a)'")
    negated, name, args = bool(m.group(1)), m.group(2), tuple(s.strip() for s in m.group(3).split(",") if s.strip())
    if name not in PREDICATES:
        raise ValueError(f"{atom!r}: unknown predicate {name!r} (known: {', '.join(PREDICATES)})")
    arity = PREDICATES[name].__code__.co_argcount - 1
    if len(args) != arity:
        raise ValueError(f"{atom!r}: {name} takes {arity} argument(s), got {len(args)}")
    return negated, name, args


def holds(scene: Scene, atom: str) -> bool:
    negated, name, args = parse(atom)
    for a in args:
        if not scene.has(a):
            raise ValueError(f"{atom!r}: no object named {a!r} in the scene")
    return PREDICATES[name](scene, *args) != negated


def failing(scene: Scene, atoms) -> list[str]:
    """The atoms that do not hold in the scene."""
    return [a for a in atoms if not holds(scene, a)]
