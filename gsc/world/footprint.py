"""Oriented rectangles in the table plane: object footprints and the geometry of the predicates.

The one numpy implementation of rectangle geometry: `Rect` is the scalar form; `axes`, `corners`,
`separation` and `nearest` work on arrays of rectangles at once (the planner's checks measure
thousands), and a `Sweep` is one rectangle at every point of a path (a stroke's parts).
`gsc.planning.clearance` is the torch twin of `distance`, for gradients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


_SIGNS = np.array([(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)])  # the corners' order, counter-clockwise
TOUCHING = 1e-12  # m: projections this close count as apart (rectangles that touch do not overlap)


def axes(yaw) -> np.ndarray:
    """The local x and y axes (rows) in world coordinates of rectangles turned by `yaw` (...): (..., 2, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def to_world(local, centre, axes) -> np.ndarray:
    """Points (..., 2) in frames at `centre` (..., 2) with `axes` (..., 2, 2) -> world coordinates."""
    return centre + local[..., :1] * axes[..., 0, :] + local[..., 1:] * axes[..., 1, :]


def corners(centre, half, axes) -> np.ndarray:
    """The corners (..., 4, 2), counter-clockwise, of rectangles with centres (..., 2), half extents
    (..., 2) along their own axes and `axes` (..., 2, 2)."""
    return to_world(_SIGNS * half[..., None, :], centre[..., None, :], axes[..., None, :, :])


@dataclass(frozen=True)
class Rect:
    center: tuple[float, float]
    half: tuple[float, float]  # half extents along the rectangle's own axes
    yaw: float = 0.0

    def axes(self) -> np.ndarray:
        return self._axes.copy()

    def corners(self) -> np.ndarray:
        return self._corners.copy()

    # a rectangle is measured many times over (a candidate's checks meet each footprint dozens of
    # times): its axes and corners are worked out once, and the methods above hand out copies

    @cached_property
    def _axes(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s], [-s, c]])  # rows: the local x and y axes in world coordinates

    @cached_property
    def _corners(self) -> np.ndarray:
        return corners(np.asarray(self.center, dtype=float), np.asarray(self.half, dtype=float), self._axes)

    def inflate(self, margin: float) -> "Rect":
        return Rect(self.center, (max(self.half[0] + margin, 0.0), max(self.half[1] + margin, 0.0)), self.yaw)

    def local(self, point) -> np.ndarray:
        return self._axes @ (np.asarray(point, dtype=float) - np.asarray(self.center))

    def contains(self, point, margin: float = 0.0) -> bool:
        lx, ly = self.local(point)
        return abs(lx) <= self.half[0] + margin and abs(ly) <= self.half[1] + margin

    def extent_along(self, direction) -> float:
        """Half the rectangle's width measured along a unit direction (its support function)."""
        d = self._axes @ np.asarray(direction, dtype=float)
        return abs(d[0]) * self.half[0] + abs(d[1]) * self.half[1]

    @property
    def area(self) -> float:
        return 4.0 * self.half[0] * self.half[1]


def _projections(ca: np.ndarray, axes_a: np.ndarray, cb: np.ndarray, axes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corners (..., 4, 2) of pairs of rectangles projected onto the pair's four axes (their
    `axes` (..., 2, 2) each): (..., axes, corners) for either rectangle."""
    both = np.concatenate([axes_a, axes_b], axis=-2)  # (..., 4, 2)
    return np.einsum("...ck,...ak->...ac", ca, both), np.einsum("...ck,...ak->...ac", cb, both)


def _separated(ca: np.ndarray, axes_a: np.ndarray, cb: np.ndarray, axes_b: np.ndarray) -> np.ndarray:
    """Separating axis test of pairs of rectangles, corners (..., 4, 2) and axes (..., 2, 2) each:
    (...) True where one of the four axes separates the pair."""
    pa, pb = _projections(ca, axes_a, cb, axes_b)
    return ((pa.max(-1) <= pb.min(-1) + TOUCHING) | (pb.max(-1) <= pa.min(-1) + TOUCHING)).any(-1)


def separation(ca: np.ndarray, axes_a: np.ndarray, cb: np.ndarray, axes_b: np.ndarray) -> np.ndarray:
    """The widest gap between pairs of rectangles' projections onto any of their four axes (m; corners
    (..., 4, 2) and axes (..., 2, 2) each): (...), > 0 where they are apart (a lower bound on their
    distance), else minus how deep they overlap along the axis where they overlap least."""
    pa, pb = _projections(ca, axes_a, cb, axes_b)
    return np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1)).max(-1)


def overlap(a: Rect, b: Rect) -> bool:
    """Do the two rectangles share interior points (separating axis test)."""
    return not _separated(a._corners[None], a._axes[None], b._corners[None], b._axes[None])[0]


def closer_than(a: Rect, b: Rect, gap: float) -> bool:
    """distance(a, b) < gap, with a quick exit when the circumscribed circles are far apart."""
    centres = math.dist(a.center, b.center)
    if centres - math.hypot(*a.half) - math.hypot(*b.half) >= gap:
        return False
    return distance(a, b) < gap


def _points_to_polygon(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Smallest distance from any of `points` (..., n, 2) to the boundary of the polygon `corners`
    (..., m, 2), for every leading index: (...)."""
    a = corners
    ab = np.roll(corners, -1, axis=-2) - a  # (..., m, 2) edges
    ap = points[..., :, None, :] - a[..., None, :, :]  # (..., n, m, 2)
    t = np.clip(np.einsum("...nmk,...mk->...nm", ap, ab) / np.einsum("...mk,...mk->...m", ab, ab)[..., None, :], 0.0, 1.0)
    return np.sqrt(((ap - t[..., None] * ab[..., None, :, :]) ** 2).sum(-1)).min((-2, -1))


def _least(ca: np.ndarray, axes_a: np.ndarray, cb: np.ndarray, axes_b: np.ndarray) -> float:
    """The least `distance` over pairs of rectangles, corners (P, 4, 2) and axes (P, 2, 2) each: 0 as
    soon as the separating axis test finds two overlapping, else the points measured against edges."""
    if not _separated(ca, axes_a, cb, axes_b).all():
        return 0.0
    return float(np.minimum(_points_to_polygon(ca, cb), _points_to_polygon(cb, ca)).min())


def distance(a: Rect, b: Rect) -> float:
    """Closest distance between two rectangles (0 when they overlap).

    For disjoint convex polygons the closest pair always has a vertex of one of them.
    """
    return _least(a._corners[None], a._axes[None], b._corners[None], b._axes[None])


@dataclass(frozen=True)
class Sweep:
    """A rectangle carried along a path without turning: its corners at every point of it (S, 4, 2)
    and its axes (2, 2). A stroke's hook, hand and stroked object are sweeps."""

    corners: np.ndarray
    axes: np.ndarray

    @staticmethod
    def along(rect: Rect, path) -> "Sweep":
        """`rect` moved by each of `path`'s offsets (S, 2): its centre goes to offset + centre, the
        sum a pose's transform makes, so each point's corners are those of the Rect made there."""
        centres = np.asarray(path, dtype=float) + np.asarray(rect.center, dtype=float)
        return Sweep(corners(centres, np.asarray(rect.half, dtype=float), rect._axes), rect._axes)


def _side(shapes, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners (P, 4, 2) and axes (P, 2, 2) of one side of the pairs, a rectangle repeated to the
    `rows` of its pair (a sweep's points against it)."""
    corners = [s.corners if isinstance(s, Sweep) else s._corners[None] for s in shapes]
    axes = np.array([s.axes if isinstance(s, Sweep) else s._axes for s in shapes])
    points = np.array([len(c) for c in corners])
    return np.repeat(np.concatenate(corners), np.repeat(rows // points, points), axis=0), np.repeat(axes, rows, axis=0)


def _points_of(pair) -> int:
    """How many points a pair is measured at: a sweep's, or one for two rectangles."""
    points = {len(s.corners) for s in pair if isinstance(s, Sweep)}
    if len(points) > 1:
        raise ValueError(f"two sweeps are measured point by point: they need as many points, got {sorted(points)}")
    return points.pop() if points else 1


def nearest(pairs) -> float:
    """The smallest `distance` over pairs of rectangles or sweeps (every point of a sweep against
    the other's; inf for none): a stroke makes hundreds of pairs, and they are measured together."""
    if not pairs:
        return math.inf
    a, b = zip(*pairs)
    rows = np.array([_points_of(pair) for pair in pairs])
    return _least(*_side(a, rows), *_side(b, rows))


def _segments_cross(p, q, a, b) -> bool:
    def cross(o, u, v):
        return (u[0] - o[0]) * (v[1] - o[1]) - (u[1] - o[1]) * (v[0] - o[0])

    return cross(a, b, p) * cross(a, b, q) < 0 and cross(p, q, a) * cross(p, q, b) < 0


def segment_distance(p, q, r: Rect) -> float:
    """Closest distance between the segment pq and the rectangle r (0 when they meet)."""
    if r.contains(p) or r.contains(q):
        return 0.0
    c = r.corners()
    if any(_segments_cross(p, q, c[i], c[(i + 1) % 4]) for i in range(4)):
        return 0.0
    seg = np.array([p, q], dtype=float)
    return float(min(_points_to_polygon(seg, c), _points_to_polygon(c, seg)))


def ray_hits(origin, through, r: Rect) -> bool:
    """Does the ray from `origin` through the point `through` (and beyond) meet the rectangle?"""
    o, t = np.asarray(origin, dtype=float), np.asarray(through, dtype=float)
    d = t - o
    n = np.linalg.norm(d)
    if n < 1e-12:
        return r.contains(o)
    far = o + d / n * 10.0
    return segment_distance(o, far, r) == 0.0
