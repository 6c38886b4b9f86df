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

The skeleton fixes everything but the numbers: which rectangles there are, what poses each (a place
action, a stroked row of the chain's states, the scene) and which pairs are compared at each place.
`Clearance` works that out once (`ChainProblem.clearance`); a call then poses all of them and
measures every pair of every place in one batch (`Pairs`), which is what lets the refinement take its
steps quickly.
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


def signed_distance(points: Tensor, centre: Tensor, yaw: Tensor, half: Tensor) -> Tensor:
    """Signed distance (negative inside) of points (..., 2) to the rectangles with centres (..., 2),
    yaws (...) and half extents (..., 2), all broadcast together."""
    local = _rotate(-yaw, points - centre)
    q = local.abs() - half
    return torch.linalg.vector_norm(q.clamp(min=0.0) + 1e-12, dim=-1) + q.max(-1).values.clamp(max=0.0)


class Posed:
    """A `Layout`'s rectangles posed for N candidates: centres (N, I, 2) and yaws (N, I); their
    boundary points are posed on demand, only those asked for."""

    def __init__(self, layout: "Layout", centre: Tensor, yaw: Tensor):
        self.layout, self.centre, self.yaw, self.half = layout, centre, yaw, layout.half

    def points(self, index: Tensor | None = None) -> Tensor:
        """The boundary points `index` (...) of the layout's flat list (default: all), (N, ..., 2)."""
        owner, local = (self.layout.owner, self.layout.points) if index is None else (self.layout.owner[index], self.layout.points[index])
        return self.centre[:, owner] + _rotate(self.yaw[:, owner], local)

    def points_each(self, index: Tensor) -> Tensor:
        """Candidate n's points index[n] (N, G) -> (N, G, 2)."""
        owner, local = self.layout.owner[index], self.layout.points[index]
        centre = self.centre.gather(1, owner[..., None].expand(*owner.shape, 2))
        return centre + _rotate(self.yaw.gather(1, owner), local)

    def distance_to(self, points: Tensor, rect: Tensor) -> Tensor:
        """points (N, ..., 2) measured against the rectangles `rect` (...) -> (N, ...)."""
        return signed_distance(points, self.centre[:, rect], self.yaw[:, rect], self.half[rect])


class Layout:
    """Rectangles of fixed shape, each carried by one of S pose sources (an xy and a yaw per candidate):
    the parts' centres, yaws and half extents in their sources' frames, and their boundary points, flat
    (rectangle i's are points[first[i] : first[i] + counts[i]])."""

    def __init__(self, parts: list[Part], sources: list[int]):
        self.source = torch.tensor(sources, dtype=torch.long)
        self.centre = torch.stack([p.centre for p in parts])  # (I, 2)
        self.yaw = torch.tensor([p.yaw for p in parts])  # (I,)
        self.half = torch.stack([p.half for p in parts])  # (I, 2)
        self.counts = [len(p.points) for p in parts]
        self.first = np.concatenate([[0], np.cumsum(self.counts)[:-1]]).astype(int)
        self.points = torch.tensor(np.concatenate([p.points for p in parts]), dtype=torch.float32)  # (points, 2)
        self.owner = torch.repeat_interleave(torch.arange(len(parts)), torch.tensor(self.counts))

    def pose(self, xy: Tensor, yaw: Tensor) -> Posed:
        """The rectangles where their sources' xy (N, S, 2) and yaws (N, S) put them."""
        s_xy, s_yaw = xy[:, self.source], yaw[:, self.source]
        return Posed(self, s_xy + _rotate(s_yaw, self.centre.expand_as(s_xy)), s_yaw + self.yaw)

    def point_indices(self, i: int) -> list[int]:
        return list(range(self.first[i], self.first[i] + self.counts[i]))


class Pairs:
    """The distance between each of a list of pairs (a, b) of a `Layout`'s rectangles (negative: they
    overlap): the least signed distance from a's boundary points and centre to b and from b's to a,
    exact when they are apart, since the closest points of two convex polygons include a corner of one.

    Of each pair's points only the nearest one carries a gradient, so every point is measured without
    autograd (in fused in-place arithmetic: only which point is nearest is read from it) and then the
    nearest ones are posed and measured again by `signed_distance`: the values and gradient of
    differentiating the whole comparison, without its backward pass over every point."""

    def __init__(self, layout: Layout, pairs: list[tuple[int, int]]):
        sources = [i for a, b in pairs for i in (a, b)]  # segment 2j: a's points to b; 2j + 1: b's to a
        self.rect = torch.tensor([i for a, b in pairs for i in (b, a)], dtype=torch.long)  # (G,)
        self.point = torch.tensor([p for i in sources for p in layout.point_indices(i)], dtype=torch.long)  # (Q,)
        counts = torch.tensor([layout.counts[i] for i in sources], dtype=torch.long)
        self.segment = torch.repeat_interleave(torch.arange(len(sources)), counts)  # (Q,)
        self.start = torch.cumsum(counts, 0) - counts  # (G,) each segment's first entry
        self._rect_of = self.rect[self.segment]  # (Q,)
        self._half = layout.half[self._rect_of].unbind(-1)  # (Q,) x 2

    def __call__(self, posed: Posed) -> Tensor:
        """(N, pairs)."""
        G, Q = len(self.rect), len(self.point)
        with torch.no_grad():
            d = self._rough(posed)  # (N, Q)
            n = d.shape[0]
            segment = self.segment.expand(n, Q)
            least = d.new_full((n, G), math.inf).scatter_reduce_(1, segment, d, "amin")
            first = torch.where(d == least.gather(1, segment), torch.arange(Q), Q)
            at = torch.full((n, G), Q).scatter_reduce_(1, segment, first, "amin")  # each segment's first nearest point
            at = torch.where(at < Q, at, self.start)  # (a NaN point matches nothing: its segment's first)
        d = posed.distance_to(posed.points_each(self.point[at]), self.rect)  # (N, G)
        return torch.minimum(d[:, 0::2], d[:, 1::2])

    def _rough(self, posed: Posed) -> Tensor:
        """Every entry's signed distance (N, Q), as `signed_distance` computes it up to rounding."""
        yaw = posed.yaw.index_select(1, self._rect_of)
        c, s = yaw.cos(), yaw.sin()
        centre = posed.centre.index_select(1, self._rect_of)
        dx, dy = (posed.points().index_select(1, self.point) - centre).unbind(-1)
        qx = (c * dx + s * dy).abs_().sub_(self._half[0])
        qy = (c * dy - s * dx).abs_().sub_(self._half[1])
        inner = torch.maximum(qx, qy).clamp_(max=0.0)
        return qx.clamp_(min=0.0).square_().add_(qy.clamp_(min=0.0).square_()).sqrt_().add_(inner)


class Clearance:
    """`place_clearance` for one scene and skeleton, its structure worked out once: what is posed by
    which place action, by the chain's states or by the scene, which pairs are compared at each place
    and at what levels; a call then poses every rectangle of every place at once and measures every
    pair in one batch (the refinement calls it at each of its steps)."""

    def __init__(self, scene: Scene, skeleton):
        self.places = [k for k, s in enumerate(skeleton) if s.primitive == "place"]
        if not self.places:
            return  # nothing to measure: a call gives (N, 0) twice
        self._structure(scene, skeleton)
        place, pick = PRIMITIVES["place"], PRIMITIVES["pick"]
        self._place_range = _range(torch.tensor(place.low), torch.tensor(place.high))
        self._pick_range = _range(torch.tensor(pick.low), torch.tensor(pick.high))
        ranges = [place.footprint_range(scene, skeleton[k].args[1]) for k in self.places]
        frames = [place.target_frame(scene, skeleton[k].args[1]) for k in self.places]
        self._footprint_low = torch.tensor([[x0, y0] for (x0, _), (y0, _) in ranges])  # (P, 2)
        self._footprint_span = torch.tensor([[x1 - x0, y1 - y0] for (x0, x1), (y0, y1) in ranges])
        self._frame_yaw = torch.tensor([f.yaw for f in frames])
        self._frame_xy = torch.tensor(np.array([f.position[:2] for f in frames]), dtype=torch.float32)
        held = [self._held_tool(scene) if pick is None else torch.zeros(4) for pick in self._picks]
        self._held = torch.stack(held) if held else torch.zeros(0, 4)  # the tool in the object's frame where no pick comes first
        self._fixed_xy = torch.tensor(np.array([o.pose.position[:2] for o in self._fixed]).reshape(-1, 2), dtype=torch.float32)
        self._fixed_yaw = torch.tensor([o.pose.yaw for o in self._fixed])
        self._state_range = _range(*(torch.tensor(E.NORMALISATION[k], dtype=torch.float32) for k in ("low", "high")))
        targets = [scene.get(skeleton[k].args[1]) for k in self.places]
        objects = [scene.get(skeleton[k].args[0]) for k in self.places]
        self._top = torch.tensor([P.top_z(t) for t in targets])
        self._bottom = torch.tensor([O.bottom_offset(o.kind, o.size) for o in objects])
        self._picked = torch.tensor([k is not None for k in self._picks], dtype=torch.bool)
        self._pick_steps = [k if k is not None else 0 for k in self._picks] if any(k is not None for k in self._picks) else None
        node, row, sym = zip(*self._moved_rows) if self._moved_rows else ((), (), ())
        self._moved_index = (torch.tensor(node, dtype=torch.long), torch.tensor(row, dtype=torch.long), torch.tensor(sym, dtype=torch.float32))

    def _structure(self, scene: Scene, skeleton) -> None:
        """Walk the skeleton as `place_clearance`'s geometry reads it: every rectangle and its pose
        source, the pairs compared at each place with their levels, the racks placed onto."""
        order, n_places = E.canonical_order(scene), len(self.places)
        moved: dict[tuple[int, int], int] = {}  # (state node, row) -> its index among the moved rows
        fixed: dict[str, int] = {}
        self._moved_rows: list[tuple[int, int, int]] = []  # (state node, row, symmetry)
        self._fixed: list[SceneObject] = []
        index: dict[tuple, int] = {}  # (id of the part, its source) -> rectangle
        parts, sources = [], []

        def rectangle(part: Part, source: tuple) -> int:
            key = (id(part), source)
            if key not in index:
                index[key] = len(parts)
                parts.append(part)
                sources.append(source)
            return index[key]

        def fixed_source(o: SceneObject) -> tuple:
            fixed.setdefault(o.name, len(fixed))
            if len(self._fixed) < len(fixed):
                self._fixed.append(o)
            return ("scene", fixed[o.name])

        rest = {o.name: _Rest(bottom=P.bottom_z(o)) for o in scene.objects}
        pick_of: dict[str, int] = {}
        self._picks: list[int | None] = []
        pairs, place_of, hand, low, top, racks = [], [], [], [], [], []
        for k, step in enumerate(skeleton):
            if step.primitive == "pick":
                pick_of[step.args[0]] = k
            elif step.primitive == "place":
                p, (obj, target) = len(self._picks), step.args
                o, t = scene.get(obj), scene.get(target)
                self._picks.append(pick_of.get(obj))
                body = [rectangle(part, ("placed", p)) for part in local_parts(o)]
                descending = [(i, False, P.top_z(t)) for i in body] + [(rectangle(part, ("tool", p)), True, z) for part, z in _hand()]
                obstacles = []
                for other in scene.objects:
                    if other.name in (obj, target):
                        continue
                    r = rest[other.name]
                    if r.placed_by is not None:
                        source = ("placed", r.placed_by)
                    elif r.moved:
                        key = (k, 1 + order.index(other.name))
                        if key not in moved:
                            moved[key] = len(self._moved_rows)
                            self._moved_rows.append((*key, O.symmetry(other.kind)))
                        source = ("moved", moved[key])
                    else:
                        source = fixed_source(other)
                    level = r.bottom + O.bottom_offset(other.kind, other.size) + O.top_offset(other.kind, other.size)
                    obstacles += [(rectangle(part, source), level) for part in local_parts(other)]
                for a, is_hand, lowest in descending:
                    for b, level in obstacles:
                        pairs.append((a, b))
                        place_of.append(p)
                        hand.append(is_hand)
                        low.append(lowest)
                        top.append(level)
                if t.kind == "rack":
                    racks.append((p, rectangle(local_parts(t)[0], fixed_source(t)), body))
                rest[obj] = _Rest(placed_by=p, bottom=P.top_z(t))
            for i in PRIMITIVES[step.primitive].moves:
                if step.primitive not in ("pick", "place"):
                    rest[step.args[i]] = _Rest(moved=True, bottom=0.0)
        start = {"placed": 0, "tool": n_places, "moved": 2 * n_places, "scene": 2 * n_places + len(self._moved_rows)}
        self._layout = Layout(parts, [start[kind] + i for kind, i in sources])
        self._pairs = Pairs(self._layout, pairs)
        self._pair_place = torch.tensor(place_of, dtype=torch.long)
        self._pair_hand = torch.tensor(hand, dtype=torch.bool)
        self._pair_low, self._pair_top = torch.tensor(low), torch.tensor(top)
        by_place = [[j for j, q in enumerate(place_of) if q == p] for p in range(n_places)]
        width = max([len(js) for js in by_place] + [1])  # each place's pairs, padded with the +inf after the last
        self._room_index = torch.tensor([js + [len(pairs)] * (width - len(js)) for js in by_place], dtype=torch.long).reshape(n_places, width)
        self._inside_index = torch.full((n_places,), len(racks), dtype=torch.long)  # +inf off a rack
        self._racks = bool(racks)
        if racks:
            points = [[q for i in body for q in self._layout.point_indices(i)] for _, _, body in racks]
            longest = max(map(len, points))
            self._rack_points = torch.tensor([q + [q[0]] * (longest - len(q)) for q in points], dtype=torch.long)  # (racks, points)
            self._rack_rect = torch.tensor([[r] for _, r, _ in racks], dtype=torch.long)
            self._inside_index[[p for p, _, _ in racks]] = torch.arange(len(racks))

    @staticmethod
    def _held_tool(scene: Scene) -> Tensor:
        tool = scene.grasp.offset.inverse()
        return torch.tensor([*tool.position, heading(tool.orientation)], dtype=torch.float32)

    def __call__(self, actions: Tensor, states: Tensor) -> tuple[Tensor, Tensor]:
        """`place_clearance` of these actions (N, K, 4) and states (N, K + 1, rows, F), both normalised."""
        n, n_places = actions.shape[0], len(self.places)
        if not n_places:
            return actions.new_zeros(n, 0), actions.new_zeros(n, 0)
        xy, z, yaw = self._placed(actions[:, self.places])
        tool_xy, tool_z, tool_yaw = self._tools(actions, xy, z, yaw)
        moved_xy, moved_yaw = self._moved(states)
        posed = self._layout.pose(torch.cat([xy, tool_xy, moved_xy, self._fixed_xy.expand(n, -1, 2)], 1),
                                  torch.cat([yaw, tool_yaw, moved_yaw, self._fixed_yaw.expand(n, -1)], 1))
        inf = xy.new_full((n, 1), math.inf)
        room = inf.expand(n, n_places)
        if len(self._pair_place):
            lowest = torch.where(self._pair_hand, tool_z[:, self._pair_place] + self._pair_low, self._pair_low)
            d = self._pairs(posed)
            d = torch.where(self._pair_top > lowest, d, torch.full_like(d, math.inf))  # only what stands at the level
            room = torch.cat([d, inf], 1)[:, self._room_index].min(-1).values
        inside = inf.expand(n, n_places)
        if self._racks:
            depth = -posed.distance_to(posed.points(self._rack_points), self._rack_rect).max(-1).values  # (N, racks)
            inside = torch.cat([depth, inf], 1)[:, self._inside_index]
        return room, inside

    def _placed(self, a: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Where each place action (N, P, 4) puts its object's origin: xy (N, P, 2), z (N, P), yaw (N, P)
        (`Place.object_pose` in torch, not clipped: a denoised estimate past the range keeps the
        gradient that brings it back; the target as the scene has it, no primitive moves a rack)."""
        u, v, z, yaw = _from_unit(a, *self._place_range).unbind(-1)
        local = _from_unit(torch.stack([u, v], -1), self._footprint_low, self._footprint_span)
        xy = _rotate(self._frame_yaw, local) + self._frame_xy
        return xy, self._top + z + self._bottom, yaw + self._frame_yaw

    def _tools(self, actions: Tensor, xy: Tensor, z: Tensor, yaw: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Where the tool is at each place: xy (N, P, 2), z (N, P) (no gradient: it sets the levels),
        yaw (N, P). It sits on the object where the pick before put it, or the scene's grasp of an
        object held from the start; that stays as drawn: the room is made by where the object goes."""
        g = self._held.expand(actions.shape[0], -1, -1)
        if self._pick_steps is not None:
            grasps = _from_unit(actions[:, self._pick_steps].detach(), *self._pick_range)
            g = torch.where(self._picked[:, None], grasps, g)
        return xy + _rotate(yaw, g[..., :2]), (z + g[..., 2]).detach(), yaw + g[..., 3]

    def _moved(self, states: Tensor) -> tuple[Tensor, Tensor]:
        """xy (N, M, 2) and yaw (N, M) of the rows a stroke moved, where the chain's states put them."""
        node, row, sym = self._moved_index
        physical = _from_unit(states[:, node, row], *self._state_range)  # (N, M, F)
        return physical[..., E.XY], torch.atan2(physical[..., E.SIN_YAW], physical[..., E.COS_YAW]) / sym


def _range(low: Tensor, high: Tensor) -> tuple[Tensor, Tensor]:
    """(low, high - low): what `_from_unit` takes."""
    return low, high - low


def _from_unit(x: Tensor, low: Tensor, span: Tensor) -> Tensor:
    """Normalised values in [-1, 1] to physical ones, not clipped (as `Primitive.scale` and the state
    normalisation, but a denoised estimate past the range keeps the gradient that brings it back)."""
    return low + (x + 1.0) / 2.0 * span


class _Rest:
    """Where an object is before a step: posed by a place step's action, by the scene, or by the chain."""

    def __init__(self, placed_by: int | None = None, moved: bool = False, bottom: float = 0.0):
        self.placed_by, self.moved, self.bottom = placed_by, moved, bottom


def place_clearance(scene: Scene, skeleton, actions: Tensor, states: Tensor) -> tuple[Tensor, Tensor]:
    """At each place of the chain, (N, places) each: the least distance (m) from what comes down to
    what stands at its level (+inf where nothing does), and how far inside the edges of a rack's
    top the object stays (negative: it overhangs; +inf on the table). actions (N, K, 4)
    normalised, states (N, K + 1, rows, F) normalised, canonical order: differentiable in both."""
    return Clearance(scene, skeleton)(actions, states)
