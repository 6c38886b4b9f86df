"""Rectangle geometry in its three forms agrees: the scalar `Rect` (the predicates), the batched
numpy arrays of the candidate checks (from encoded states) and the torch twin of the clear_places
constraint."""

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.planning.clearance import Layout, Pairs, Part
from gsc.planning.feasibility import penetration
from gsc.world import encoding as E
from gsc.world import footprint as F
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object

rects = st.builds(F.Rect, st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
                  st.tuples(st.floats(0.005, 0.2), st.floats(0.005, 0.2)), st.floats(-math.pi, math.pi))
pairs = st.lists(st.tuples(rects, rects), min_size=1, max_size=20)


def _arrays(rs: list[F.Rect]) -> tuple[np.ndarray, np.ndarray]:
    """Corners (n, 4, 2) and axes (n, 2, 2) of the rectangles, by the batched functions."""
    axes = F.axes(np.array([r.yaw for r in rs]))
    return F.corners(np.array([r.center for r in rs]), np.array([r.half for r in rs]), axes), axes


@settings(max_examples=60, deadline=None)
@given(pairs)
def test_batched_corners_and_separation_agree_with_each_rectangle(ps):
    a, b = zip(*ps)
    (ca, xa), (cb, xb) = _arrays(a), _arrays(b)
    np.testing.assert_allclose(ca, [r.corners() for r in a], atol=1e-12)
    gap = F.separation(ca, xa, cb, xb)
    for g, (ra, rb) in zip(gap, ps):
        if abs(g) > 1e-9:  # clear of the tolerance that touching rectangles meet
            assert F.overlap(ra, rb) == (g < 0.0)
        assert g <= F.distance(ra, rb) + 1e-9  # a separating axis's gap is a lower bound on the distance


@settings(max_examples=60, deadline=None)
@given(st.floats(0.3, 0.7), st.floats(-0.3, 0.3), st.floats(-math.pi, math.pi),
       st.floats(0.3, 0.7), st.floats(-0.3, 0.3), st.floats(-math.pi, math.pi))
def test_penetration_of_an_encoded_state_agrees_with_the_predicates(bx, by, byaw, hx, hy, hyaw):
    """The checks read rectangles from a state's rows; the predicates from the scene's objects."""
    box = make_object("red_box", Pose.from_xyz_yaw(bx, by, 0.02, byaw))
    hook = make_object("hook", Pose.from_xyz_yaw(hx, hy, 0.02, hyaw))
    depth = float(penetration(E.normalize(E.encode(Scene((box, hook))))[None, None])[0])
    if abs(depth) > 1e-6:
        assert P.overlaps(box, hook) == (depth > 0.0)
    if depth < 0.0:
        assert -depth <= P.clearance(box, hook) + 1e-6


def _posed(ps, poses=None):
    """The pairs' rectangles as one layout: a's carried by source 0 (poses, or the origin), b's by source 1 at the origin."""
    a, b = zip(*ps)
    layout = Layout([Part(r) for r in a] + [Part(r) for r in b], [0] * len(a) + [1] * len(b))
    xy, yaw = poses if poses is not None else (torch.zeros(1, 2), torch.zeros(1))
    n = xy.shape[0]
    posed = layout.pose(torch.stack([xy, torch.zeros(n, 2)], 1), torch.stack([yaw, torch.zeros(n)], 1))
    return layout, posed, [(k, len(a) + k) for k in range(len(a))]


@settings(max_examples=60, deadline=None)
@given(pairs)
def test_the_torch_distance_agrees_with_the_scalar_one(ps):
    layout, posed, index = _posed(ps)
    d = Pairs(layout, index)(posed)[0]  # (pairs,)
    for k, (ra, rb) in enumerate(ps):
        exact = F.distance(ra, rb)
        if exact > 1e-6:
            assert abs(float(d[k]) - exact) < 1e-5  # float32
        elif F.overlap(ra, rb):
            assert float(d[k]) <= 1e-5


def _every_point(layout, posed, index) -> torch.Tensor:
    """(N, pairs, points): every boundary point of each pair's two rectangles measured against the
    other, differentiated (what `Pairs` gives the least of, differentiating only the nearest)."""
    out = []
    for a, b in index:
        pa, pb = (torch.tensor(layout.point_indices(i)) for i in (a, b))
        out.append(torch.cat([posed.distance_to(posed.points(pa), torch.full_like(pa, b)),
                              posed.distance_to(posed.points(pb), torch.full_like(pb, a))], 1))
    width = max(o.shape[1] for o in out)
    return torch.stack([torch.cat([o, o[:, :1].expand(-1, width - o.shape[1])], 1) for o in out], 1)


@settings(max_examples=30, deadline=None)
@given(pairs, st.integers(0, 2**16))
def test_pairs_have_the_values_and_gradient_of_the_whole_comparison(ps, seed):
    """Only the nearest points are differentiated, found by a rougher pass: the least distance is
    the whole comparison's and so is its gradient, wherever one point is the nearest by a margin."""
    g = torch.Generator().manual_seed(seed)
    poses = [(torch.rand(3, 2, generator=g) - 0.5).requires_grad_(True), (torch.rand(3, generator=g) * 6.0).requires_grad_(True)]
    layout, posed, index = _posed(ps, poses)
    got = Pairs(layout, index)(posed)
    every = _every_point(layout, posed, index)
    want = every.min(-1).values
    torch.testing.assert_close(got, want, rtol=0.0, atol=2e-6)
    least = want.detach()[..., None]
    # (N, pairs): one point the nearest (else either's gradient is one; float32 ties them exactly at a corner's edge)
    clear = (every < least + 1e-5).sum(-1) == 1
    for a, b in zip(torch.autograd.grad(got[clear].sum(), poses, retain_graph=True), torch.autograd.grad(want[clear].sum(), poses)):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4)  # (a corner to a corner ties both ways: float32 apart)
    with torch.no_grad():
        torch.testing.assert_close(Pairs(layout, index)(layout.pose(*_sources(poses))), want.detach(), rtol=0.0, atol=2e-6)


def _sources(poses):
    xy, yaw = poses
    n = xy.shape[0]
    return torch.stack([xy, torch.zeros(n, 2)], 1), torch.stack([yaw, torch.zeros(n)], 1)
