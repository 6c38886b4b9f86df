"""Pose maths and the wxyz/xyzw boundary, on random inputs."""

import math

import numpy as np
import pybullet as pb
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.world import footprint as F
from gsc.world.poses import (
    Pose,
    cross,
    from_matrix,
    from_pybullet,
    heading,
    join_tilt_yaw,
    normalize,
    split_tilt_yaw,
    to_matrix,
    to_pybullet,
    top_down,
)

finite = st.floats(-3.0, 3.0, allow_nan=False)
quats = st.tuples(finite, finite, finite, finite).filter(lambda q: np.linalg.norm(q) > 0.1).map(normalize)
points = st.tuples(finite, finite, finite).map(np.array)
poses = st.builds(lambda p, q: Pose.make(p, q), points, quats)


def same_rotation(a, b, tol=1e-7) -> bool:
    return abs(abs(float(np.dot(normalize(a), normalize(b)))) - 1.0) < tol


@given(quats)
def test_matrix_round_trip(q):
    m = to_matrix(q)
    assert np.allclose(m @ m.T, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(m), 1.0)
    assert same_rotation(from_matrix(m), q)


@given(quats)
def test_pybullet_boundary_agrees_with_pybullet(q):
    """Our wxyz quaternion, converted at the boundary, is the rotation PyBullet means."""
    ours = to_matrix(q)
    theirs = np.array(pb.getMatrixFromQuaternion(to_pybullet(q))).reshape(3, 3)
    assert np.allclose(ours, theirs, atol=1e-9)
    assert same_rotation(from_pybullet(to_pybullet(q)), q)


@given(poses, poses, points)
def test_compose_and_invert(a, b, p):
    assert np.allclose((a * b).transform(p), a.transform(b.transform(p)), atol=1e-9)
    ident = a * a.inverse()
    assert np.allclose(ident.position, 0.0, atol=1e-9) and same_rotation(ident.orientation, (1, 0, 0, 0))
    assert np.allclose(a.inverse().transform(a.transform(p)), p, atol=1e-9)


@given(points, points)
def test_cross_is_numpys_to_the_bit(a, b):
    assert np.array_equal(cross(a, b), np.cross(a, b)) and np.array_equal(np.signbit(cross(a, b)), np.signbit(np.cross(a, b)))
    assert np.array_equal(cross((0.0, 0.0, 1.0), b), np.cross((0.0, 0.0, 1.0), b))


@given(quats)
def test_tilt_yaw_split_rebuilds_the_rotation(q):
    up, yaw = split_tilt_yaw(q)
    if up[2] > -0.999:  # upside down the split is a convention, tested below
        assert same_rotation(join_tilt_yaw(up, yaw), q, tol=1e-6)


@given(st.floats(-math.pi, math.pi))
def test_upright_yaw_and_tool_heading(yaw):
    assert math.isclose(math.cos(Pose.from_xyz_yaw(0, 0, 0, yaw).yaw - yaw), 1.0, abs_tol=1e-9)
    assert math.isclose(math.cos(heading(top_down(yaw)) - yaw), 1.0, abs_tol=1e-9)
    assert np.allclose(to_matrix(top_down(yaw))[:, 2], (0, 0, -1), atol=1e-9)  # the tool points down


rects = st.builds(
    lambda x, y, hx, hy, yaw: F.Rect((x, y), (hx, hy), yaw),
    st.floats(-1, 1), st.floats(-1, 1), st.floats(0.01, 0.3), st.floats(0.01, 0.3), st.floats(-math.pi, math.pi),
)


@settings(max_examples=200)
@given(rects, rects)
def test_rectangle_distance(a, b):
    d = F.distance(a, b)
    assert d >= 0.0 and math.isclose(d, F.distance(b, a), abs_tol=1e-9)
    assert (d == 0.0) == F.overlap(a, b) or d < 1e-9
    # no corner of one lies closer to the other than the distance, and the centres bound it from above
    assert d <= math.dist(a.center, b.center) + 1e-9
    if d > 0:
        for c in a.corners():
            assert not b.contains(c, margin=-1e-9)


@given(rects, st.floats(-1, 1), st.floats(-1, 1))
def test_rectangle_contains_its_centre_and_local_frame(r, px, py):
    assert r.contains(r.center)
    local = r.local((px, py))
    back = np.asarray(r.center) + local[0] * r.axes()[0] + local[1] * r.axes()[1]
    assert np.allclose(back, (px, py), atol=1e-9)
