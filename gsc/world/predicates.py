"""Symbolic predicates over a `Scene`, with the thresholds of REFERENCE.md section 1.

Each predicate is a plain function of a scene and object names. `PREDICATES` maps the names
used in task files (`"on(yellow_box, rack)"`) to them, and `holds` evaluates such a string.
"""

from __future__ import annotations

import functools
import math
import re

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world.poses import Pose, up_vector
from gsc.world.scene import Scene, SceneObject

UPRIGHT_COS = 0.99  # |body z . world z|
ON_GAP = 0.04  # a's bottom at most this far above b's top
ON_SINK = 0.01  # ... and at most this far below it (contact tolerance)
FREE_GAP = {"box": 0.05, "hook": 0.05, "rack": 0.10}  # clearance from another object of this kind
NONBLOCKING_MARGIN = 0.15  # half the width of the corridor a hook stroke to the target sweeps ...
NONBLOCKING_BEYOND = 0.20  # ... which reaches this far past the target (the head goes behind it)


def footprint(o: SceneObject) -> F.Rect:
    """The object's bounding rectangle seen from above."""
    x, y, _ = o.pose.position
    return F.Rect((x, y), (o.size[0] / 2, o.size[1] / 2), o.pose.yaw)


def shapes(o: SceneObject) -> tuple[F.Rect, ...]:
    """The object's solid parts seen from above: the hook's handle and head bars (its bounding box is
    mostly empty), the footprint for everything else. Clearances are measured between these. Kept
    for the objects last asked about: the checks meet the same ones in every candidate."""
    try:
        return _kept_shapes(o)
    except TypeError:  # fields that do not hash (an array for a position)
        return _shapes(o)


def _shapes(o: SceneObject) -> tuple[F.Rect, ...]:
    if o.kind != "hook":
        return (footprint(o),)
    yaw = o.pose.yaw
    out = []
    for part in O.parts(o.kind, o.size):
        centre = o.pose.transform(part.pose.position)[:2]
        length = part.size[2] / 2
        along_x = abs(part.pose.position[1] - O.HOOK_HANDLE_Y) < 1e-9  # the handle runs along x
        half = (length, O.HOOK_RADIUS) if along_x else (O.HOOK_RADIUS, length)
        out.append(F.Rect((float(centre[0]), float(centre[1])), half, yaw))
    return tuple(out)


_kept_shapes = functools.lru_cache(maxsize=4096)(_shapes)


@functools.cache
def local_shapes(kind: str, size: tuple) -> tuple[F.Rect, ...]:
    """The `shapes` of an object of this kind and size in its own frame."""
    return shapes(SceneObject(kind, kind, size, Pose()))


def over_table(rect: F.Rect) -> bool:
    """A footprint (or solid part) seen from above lies within the table top."""
    c = rect.corners()
    (x0, x1), (y0, y1) = O.TABLE_X, O.TABLE_Y
    return bool(c[:, 0].min() >= x0 and c[:, 0].max() <= x1 and c[:, 1].min() >= y0 and c[:, 1].max() <= y1)


def legs(o: SceneObject) -> list[F.Rect]:
    """A rack's legs seen from above (what a hook and a box pushed in under it can hit)."""
    out = []
    for part in O.parts(o.kind, o.size)[1:] if o.kind == "rack" else ():
        centre = o.pose.transform(part.pose.position)[:2]
        out.append(F.Rect((float(centre[0]), float(centre[1])), (part.size[0] / 2, part.size[1] / 2), o.pose.yaw))
    return out


def distance_to(rect: F.Rect, o: SceneObject) -> float:
    """The distance from a footprint to an object's solid parts seen from above (0 when they overlap)."""
    return min(F.distance(rect, q) for q in shapes(o))


def nearest(levels, objects) -> float:
    """The smallest distance seen from above from moving parts, each (footprint, lowest z, highest
    z), to the objects that share their heights (inf when none does)."""
    solid = [(shapes(o), bottom_z(o), top_z(o)) for o in objects]
    return F.nearest([(rect, part) for rect, low, high in levels for parts, bottom, top in solid
                      if top > low and bottom < high for part in parts])


def clearance(a: SceneObject, b: SceneObject) -> float:
    """The distance between two objects' solid parts seen from above (0 when they overlap)."""
    return min(distance_to(p, b) for p in shapes(a))


def overlaps(a: SceneObject, b: SceneObject) -> bool:
    """Do the two objects' solid parts overlap seen from above."""
    return any(F.overlap(p, q) for p in shapes(a) for q in shapes(b))


def closer_than(a: SceneObject, b: SceneObject, gap: float) -> bool:
    return any(F.closer_than(p, q, gap) for p in shapes(a) for q in shapes(b))


def distance_to_segment(o: SceneObject, p, q) -> float:
    return min(F.segment_distance(p, q, r) for r in shapes(o))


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
    return upright(scene, a) and -ON_SINK <= gap <= ON_GAP and overlaps(oa, ob)


def under(scene: Scene, a: str, rack: str) -> bool:
    oa, orack = scene.get(a), scene.get(rack)
    below = top_z(oa) <= orack.pose.position[2] - O.RACK_TOP_THICKNESS + 0.005
    return not inhand(scene, a) and below and overlaps(oa, orack)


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
        if closer_than(oa, ob, gap):
            return False
    return True


def nonblocking(scene: Scene, target: str, obstacle: str) -> bool:
    """`obstacle` stays out of the way to `target`: the line from the robot's base to a point a
    little beyond `target` keeps 0.15 m from its footprint (the corridor a hook stroke sweeps)."""
    t = np.array(scene.get(target).pose.position[:2])
    end = t * (1.0 + NONBLOCKING_BEYOND / max(float(np.linalg.norm(t)), 1e-9))
    return distance_to_segment(scene.get(obstacle), (0.0, 0.0), end) > NONBLOCKING_MARGIN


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
