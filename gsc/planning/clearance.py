"""How much room the hand has at each place of a chain, as a differentiable function of the chain.

`feasibility.place_room` ranks finished candidates by whether the hand letting go keeps clear of
the neighbours; this is the same geometry in torch, so that the clear_places constraint
(`gsc.planning.constraints.ClearPlaces`) can move the places towards room for the hand, by
guidance or by refining the drawn actions (`gsc.planning.repairs.refine_actions`), instead of
hoping that one of the candidates has it. It also says how far inside a rack's edges each placed
object stays: room made by pushing a box over the edge is no room.

At place step k the descending parts are the placed object's solid parts, the open fingers and the
hand's body (`gsc.world.primitives.pick.hand_levels`), posed from the chain's actions: the place
action says where the object goes (`Place.object_pose`), the pick of it before says where the tool
sits on it. The obstacles are the other objects at the level of those parts: an object a place
earlier in the chain set down sits where that place's action says, one that no step has moved
where the scene has it, one a stroke moved where the chain's state before step k puts it. A pair
counts when the obstacle's top is above the part's lowest point, as in `P.nearest` (the levels
here: an object resting on its support's top, the tool where the pick held it; the ranking's walk
uses the release height too, so the two can differ by a few millimetres at a level's edge).

Distances between two oriented rectangles are the least signed distance from points on either's
boundary (its corners and points at most `SPACING` apart) and its centre to the other: exact when
they are apart, since the closest points of two convex polygons include a corner of one, and
negative when they overlap (the centre keeps a gradient that separates two rectangles on top of
each other).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from torch import Tensor

from gsc.world import encoding as E
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.poses import Pose, heading
from gsc.world.primitives import PRIMITIVES
from gsc.world.primitives.pick import hand_levels
from gsc.world.scene import Scene, SceneObject

SPACING = 0.01  # m, between boundary points


class Part:
    """A solid rectangle of an object, in the object's frame: centre, yaw, half extents and points
    on its boundary (its own axes) with its centre."""

    def __init__(self, rect):
        self.centre = torch.tensor(rect.center, dtype=torch.float32)
        self.yaw = float(rect.yaw)
        self.half = torch.tensor(rect.half, dtype=torch.float32)
        hx, hy = rect.half
        nx, ny = max(1, math.ceil(2 * hx / SPACING)), max(1, math.ceil(2 * hy / SPACING))
        u = np.linspace(-1.0, 1.0, nx + 1)[:, None] * [hx, 0.0]
        v = np.linspace(-1.0, 1.0, ny + 1)[:, None] * [0.0, hy]
        edges = [u + [0.0, hy], u - [0.0, hy], v + [hx, 0.0], v - [hx, 0.0], np.zeros((1, 2))]
        self.points = np.concatenate(edges)  # (B, 2)


def local_parts(o: SceneObject) -> tuple[Part, ...]:
    """The object's solid parts (`P.shapes`) in its own frame."""
    return _parts_of(o.kind, tuple(o.size))


@functools.cache
def _parts_of(kind: str, size: tuple) -> tuple[Part, ...]:
    return tuple(Part(r) for r in P.local_shapes(kind, size))


@functools.cache
def _hand() -> tuple[tuple[Part, float], ...]:
    """The hand's parts in the tool's frame, each with its lowest z (`hand_levels`)."""
    return tuple((Part(rect), low) for rect, low, _ in hand_levels(Pose()))


def _rotate(yaw: Tensor, v: Tensor) -> Tensor:
    """Rotate (..., 2) vectors by (...) yaws (broadcast)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    return torch.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


class Rects:
    """M rectangles in the world per candidate: centres (N, M, 2), yaws (N, M), half extents (M, 2),
    boundary points (N, M, B, 2) (the shorter lists padded with their own first point)."""

    def __init__(self, posed: list[tuple[Part, Tensor, Tensor]]):
        """posed: (part, its object's xy (N, 2), its object's yaw (N,)) for each rectangle."""
        width = max(len(part.points) for part, _, _ in posed)
        pad = [np.concatenate([p.points, np.repeat(p.points[:1], width - len(p.points), 0)]) for p, _, _ in posed]
        xy = torch.stack([xy for _, xy, _ in posed], 1)  # (N, M, 2)
        yaw = torch.stack([yaw for _, _, yaw in posed], 1)  # (N, M)
        offset = torch.stack([p.centre for p, _, _ in posed])  # (M, 2)
        self.centre = xy + _rotate(yaw, offset.expand_as(xy))
        self.yaw = yaw + torch.tensor([p.yaw for p, _, _ in posed])
        self.half = torch.stack([p.half for p, _, _ in posed])
        self.points = self.centre[:, :, None] + _rotate(self.yaw[:, :, None], torch.tensor(np.stack(pad), dtype=torch.float32))

    def signed_distance(self, points: Tensor) -> Tensor:
        """(N, P, 2) world points -> (N, P, M) signed distance to each rectangle (negative inside)."""
        return self.paired_distance(points[:, :, None])

    def paired_distance(self, points: Tensor) -> Tensor:
        """(N, P, M, 2) world points, those at [:, :, m] measured against rectangle m, -> (N, P, M)
        (a size-1 third dim is measured against every rectangle)."""
        local = _rotate(-self.yaw[:, None], points - self.centre[:, None])  # (N, P, M, 2)
        q = local.abs() - self.half
        return torch.linalg.vector_norm(q.clamp(min=0.0) + 1e-12, dim=-1) + q.max(-1).values.clamp(max=0.0)

    @property
    def requires_grad(self) -> bool:
        return self.points.requires_grad or self.half.requires_grad


def distances(a: Rects, b: Rects) -> Tensor:
    """(N, Ma, Mb) distance between every rectangle of a and every one of b (negative: they overlap).

    Of each pair's boundary points only the nearest one carries a gradient, so every point is
    measured without autograd and, when a gradient is wanted, the nearest ones again with it: the
    same values and gradient as differentiating the whole comparison, without its backward pass
    over every point (most of the refinement's time)."""
    n, ma, pa, _ = a.points.shape
    mb, pb = b.points.shape[1:3]
    with torch.no_grad():
        near_a = b.signed_distance(a.points.reshape(n, ma * pa, 2)).reshape(n, ma, pa, mb).min(2)  # (N, Ma, Mb)
        near_b = a.signed_distance(b.points.reshape(n, mb * pb, 2)).reshape(n, mb, pb, ma).min(2)  # (N, Mb, Ma)
    if torch.is_grad_enabled() and (a.requires_grad or b.requires_grad):
        a_to_b = b.paired_distance(_nearest(a.points, near_a.indices))
        b_to_a = a.paired_distance(_nearest(b.points, near_b.indices))
    else:
        a_to_b, b_to_a = near_a.values, near_b.values
    return torch.minimum(a_to_b, b_to_a.transpose(1, 2))


def _nearest(points: Tensor, index: Tensor) -> Tensor:
    """Boundary points (N, M, B, 2) picked by index (N, M, M') -> (N, M, M', 2)."""
    return points.gather(2, index[..., None].expand(*index.shape, 2))


def _scale(primitive: str, a: Tensor) -> Tensor:
    """Normalised actions (N, 4) -> physical values, as `Primitive.scale` but not clipped: a
    denoised estimate past the range keeps the gradient that brings it back."""
    prim = PRIMITIVES[primitive]
    low, high = torch.tensor(prim.low, dtype=a.dtype), torch.tensor(prim.high, dtype=a.dtype)
    return low + (a + 1.0) / 2.0 * (high - low)


def placed_pose(scene: Scene, obj: str, target: str, action: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Where a place action (N, 4) normalised puts the object's origin: xy (N, 2), z (N,), yaw (N,)
    (`Place.object_pose` in torch; the target as the scene has it, no primitive moves a rack)."""
    place = PRIMITIVES["place"]
    (x0, x1), (y0, y1) = place.footprint_range(scene, target)
    u, v, z, yaw = _scale("place", action).unbind(-1)
    local = torch.stack([x0 + (u + 1.0) / 2.0 * (x1 - x0), y0 + (v + 1.0) / 2.0 * (y1 - y0)], -1)
    frame = place.target_frame(scene, target)
    xy = _rotate(torch.tensor(frame.yaw), local) + torch.tensor(frame.position[:2], dtype=local.dtype)
    o = scene.get(obj)
    return xy, P.top_z(scene.get(target)) + z + O.bottom_offset(o.kind, o.size), yaw + frame.yaw


def tool_in_object(scene: Scene, obj: str, pick_action: Tensor | None, n: int) -> tuple[Tensor, Tensor, Tensor]:
    """Where the tool sits in the object's frame: xy (N, 2), z (N,), yaw (N,); from the pick action
    (N, 4) normalised, or without one from the scene's grasp of the held object). Constant: the
    room is made by where the object goes, not by grasping it elsewhere."""
    if pick_action is not None:
        x, y, z, yaw = _scale("pick", pick_action.detach()).unbind(-1)
        return torch.stack([x, y], -1), z, yaw
    tool = scene.grasp.offset.inverse()
    p = torch.tensor(tool.position, dtype=torch.float32)
    return p[:2].expand(n, 2), p[2].expand(n), torch.tensor(heading(tool.orientation)).expand(n)


class _Rest:
    """Where an object is before a step: posed by a place step's action, by the scene, or by the chain."""

    def __init__(self, placed_by: int | None = None, moved: bool = False, bottom: float = 0.0):
        self.placed_by, self.moved, self.bottom = placed_by, moved, bottom


def place_clearance(scene: Scene, skeleton, actions: Tensor, states: Tensor) -> tuple[Tensor, Tensor]:
    """At each place of the chain, (N, places) each: the least distance (m) from what comes down to
    what stands at its level (+inf where nothing does), and how far inside the edges of a rack's
    top the object stays (negative: it overhangs; +inf on the table). actions (N, K, 4)
    normalised, states (N, K + 1, rows, F) normalised, canonical order: differentiable in both."""
    n = actions.shape[0]
    order = E.canonical_order(scene)
    low, high = (torch.tensor(E.NORMALISATION[k], dtype=states.dtype) for k in ("low", "high"))
    physical = low + (states + 1.0) / 2.0 * (high - low)
    rest = {o.name: _Rest(bottom=P.bottom_z(o)) for o in scene.objects}
    pick_of: dict[str, int] = {}
    placed: dict[int, tuple[Tensor, Tensor, Tensor]] = {}  # place step -> where its action puts its object
    out = []
    for k, step in enumerate(skeleton):
        if step.primitive == "pick":
            pick_of[step.args[0]] = k
        elif step.primitive == "place":
            placed[k] = placed_pose(scene, *step.args, actions[:, k])
            out.append(_one_place(scene, skeleton, actions, physical, rest, pick_of, placed, k, order, n))
            obj, target = step.args
            rest[obj] = _Rest(placed_by=k, bottom=P.top_z(scene.get(target)))
        for i in PRIMITIVES[step.primitive].moves:
            if step.primitive not in ("pick", "place"):
                rest[step.args[i]] = _Rest(moved=True, bottom=0.0)
    if not out:
        return actions.new_zeros(n, 0), actions.new_zeros(n, 0)
    room, inside = zip(*out)
    return torch.stack(room, -1), torch.stack(inside, -1)


def _pose_at(physical, placed, rest: _Rest, o: SceneObject, k: int, order) -> tuple[Tensor, Tensor]:
    n = physical.shape[0]
    if rest.placed_by is not None:
        xy, _, yaw = placed[rest.placed_by]
        return xy, yaw
    if rest.moved:
        row = physical[:, k, 1 + order.index(o.name)]
        angle = torch.atan2(row[:, E.SIN_YAW], row[:, E.COS_YAW]) / O.symmetry(o.kind)
        return row[:, E.XY], angle
    return torch.tensor(o.pose.position[:2], dtype=torch.float32).expand(n, 2), torch.tensor(o.pose.yaw).expand(n)


def _one_place(scene, skeleton, actions, physical, rest, pick_of, placed, k, order, n) -> tuple[Tensor, Tensor]:
    obj, target = skeleton[k].args
    o, t = scene.get(obj), scene.get(target)
    xy, z, yaw = placed[k]
    g_xy, g_z, g_yaw = tool_in_object(scene, obj, actions[:, pick_of[obj]] if obj in pick_of else None, n)
    tool_xy, tool_yaw, tool_z = xy + _rotate(yaw, g_xy), yaw + g_yaw, (z + g_z).detach()
    body = [(p, xy, yaw) for p in local_parts(o)]
    descending = Rects(body + [(part, tool_xy, tool_yaw) for part, _ in _hand()])
    lowest = torch.stack([torch.full((n,), P.top_z(t))] * len(body) + [tool_z + low for _, low in _hand()], 1)  # (N, M)
    inside = torch.full((n,), math.inf)
    if t.kind == "rack":
        rack = Rects([(part, torch.tensor(t.pose.position[:2], dtype=xy.dtype).expand(n, 2), torch.tensor(t.pose.yaw).expand(n))
                      for part in local_parts(t)])
        inside = -rack.signed_distance(descending.points[:, : len(body)].reshape(n, -1, 2)).max(1).values[:, 0]
    posed, tops = [], []
    for other in scene.objects:
        if other.name in (obj, target):
            continue
        r = rest[other.name]
        o_xy, o_yaw = _pose_at(physical, placed, r, other, k, order)
        for part in local_parts(other):
            posed.append((part, o_xy, o_yaw))
            tops.append(r.bottom + O.bottom_offset(other.kind, other.size) + O.top_offset(other.kind, other.size))
    if not posed:
        return torch.full((n,), math.inf), inside
    d = distances(descending, Rects(posed))  # (N, M, obstacles)
    at_level = torch.tensor(tops)[None, None] > lowest[:, :, None]
    return torch.where(at_level, d, torch.full_like(d, math.inf)).flatten(1).min(1).values, inside
