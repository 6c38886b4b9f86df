"""Rectangle geometry in its three forms agrees: the scalar `Rect` (the predicates), the batched
numpy arrays of the candidate checks (from encoded states) and the torch twin of the clear_places
constraint."""

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.planning.clearance import Part, Rects, distances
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


@settings(max_examples=60, deadline=None)
@given(pairs)
def test_the_torch_distance_agrees_with_the_scalar_one(ps):
    origin = (torch.zeros(1, 2), torch.zeros(1))  # each rectangle a part of an object at the world's origin
    a, b = zip(*ps)
    d = distances(Rects([(Part(r), *origin) for r in a]), Rects([(Part(r), *origin) for r in b]))[0]  # (Ma, Mb)
    for k, (ra, rb) in enumerate(ps):
        exact = F.distance(ra, rb)
        if exact > 1e-6:
            assert abs(float(d[k, k]) - exact) < 1e-5  # float32
        elif F.overlap(ra, rb):
            assert float(d[k, k]) <= 1e-5


def _dense_distances(a: Rects, b: Rects) -> torch.Tensor:
    """`distances` differentiated through every boundary point (how it was computed before)."""
    n, ma, pa, _ = a.points.shape
    mb, pb = b.points.shape[1:3]
    a_to_b = b.signed_distance(a.points.reshape(n, ma * pa, 2)).reshape(n, ma, pa, mb).min(2).values
    b_to_a = a.signed_distance(b.points.reshape(n, mb * pb, 2)).reshape(n, mb, pb, ma).min(2).values
    return torch.minimum(a_to_b, b_to_a.transpose(1, 2))


@settings(max_examples=30, deadline=None)
@given(pairs, st.integers(0, 2**16))
def test_distances_have_the_values_and_gradient_of_the_whole_comparison(ps, seed):
    """Only the nearest points are differentiated; nothing else may change."""
    a, b = zip(*ps)
    g = torch.Generator().manual_seed(seed)
    poses = [(torch.rand(3, 2, generator=g) - 0.5).requires_grad_(True), (torch.rand(3, generator=g) * 6.0).requires_grad_(True)]

    def measured(fn):
        ra = Rects([(Part(r), poses[0], poses[1]) for r in a])
        rb = Rects([(Part(r), torch.zeros(3, 2), torch.zeros(3)) for r in b])
        d = fn(ra, rb)
        return (d, *torch.autograd.grad(d.flatten(1).min(1).values.sum(), poses))

    for got, want in zip(measured(distances), measured(_dense_distances)):
        torch.testing.assert_close(got, want, rtol=0.0, atol=0.0)
    with torch.no_grad():
        ra = Rects([(Part(r), poses[0], poses[1]) for r in a])
        rb = Rects([(Part(r), torch.zeros(3, 2), torch.zeros(3)) for r in b])
        torch.testing.assert_close(distances(ra, rb), _dense_distances(ra, rb), rtol=0.0, atol=0.0)
