"""Oriented rectangles in the table plane: object footprints and the geometry of the predicates."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


_SIGNS = np.array([(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)])  # the corners' order, counter-clockwise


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
        ax = self._axes
        hx, hy = self.half
        return np.asarray(self.center, dtype=float) + _SIGNS[:, :1] * hx * ax[0] + _SIGNS[:, 1:] * hy * ax[1]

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


def overlap(a: Rect, b: Rect) -> bool:
    """Do the two rectangles share interior points (separating axis test)."""
    ca, cb = a._corners, b._corners
    for axis in (*a._axes, *b._axes):
        pa, pb = ca @ axis, cb @ axis
        if pa.max() <= pb.min() + 1e-12 or pb.max() <= pa.min() + 1e-12:
            return False
    return True


def closer_than(a: Rect, b: Rect, gap: float) -> bool:
    """distance(a, b) < gap, with a quick exit when the circumscribed circles are far apart."""
    centres = math.dist(a.center, b.center)
    if centres - math.hypot(*a.half) - math.hypot(*b.half) >= gap:
        return False
    return distance(a, b) < gap


def _points_to_polygon(points: np.ndarray, corners: np.ndarray) -> float:
    """Smallest distance from any of `points` (n, 2) to the boundary of the polygon `corners` (m, 2)."""
    a = corners
    ab = np.roll(corners, -1, axis=0) - a  # (m, 2) edges
    ap = points[:, None, :] - a[None, :, :]  # (n, m, 2)
    t = np.clip(np.einsum("nmk,mk->nm", ap, ab) / np.einsum("mk,mk->m", ab, ab), 0.0, 1.0)
    return float(np.sqrt(((ap - t[..., None] * ab) ** 2).sum(-1)).min())


def distance(a: Rect, b: Rect) -> float:
    """Closest distance between two rectangles (0 when they overlap).

    For disjoint convex polygons the closest pair always has a vertex of one of them.
    """
    if overlap(a, b):
        return 0.0
    ca, cb = a._corners, b._corners
    return min(_points_to_polygon(ca, cb), _points_to_polygon(cb, ca))


def nearest(pairs) -> float:
    """The smallest `distance` over pairs of rectangles (inf for none).

    A stroke's sweep makes hundreds of pairs, so they are measured in the order of a lower bound on
    their distance (the gap between their circumscribed circles), and once that bound passes the
    nearest distance found the rest cannot come closer and are not measured: the result is the same."""
    if not pairs:
        return math.inf
    centres = np.array([(a.center, b.center) for a, b in pairs], dtype=float)  # (pairs, 2, 2)
    radii = np.array([(math.hypot(*a.half), math.hypot(*b.half)) for a, b in pairs])
    bound = np.linalg.norm(centres[:, 0] - centres[:, 1], axis=1) - radii.sum(axis=1)
    best = math.inf
    for i in np.argsort(bound, kind="stable"):
        if bound[i] - 1e-9 >= best:  # this pair and every later one are at least this far apart
            break
        best = min(best, distance(*pairs[i]))
    return best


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
    return min(_points_to_polygon(seg, c), _points_to_polygon(c, seg))


def ray_hits(origin, through, r: Rect) -> bool:
    """Does the ray from `origin` through the point `through` (and beyond) meet the rectangle?"""
    o, t = np.asarray(origin, dtype=float), np.asarray(through, dtype=float)
    d = t - o
    n = np.linalg.norm(d)
    if n < 1e-12:
        return r.contains(o)
    far = o + d / n * 10.0
    return segment_distance(o, far, r) == 0.0
