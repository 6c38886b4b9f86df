"""Predicates on hand-built scenes, at and around their thresholds."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.world import footprint as F
from gsc.world import predicates as P
from gsc.world.poses import Pose, from_axis_angle
from gsc.world.scene import Grasp, Scene, make_object, resting_pose


def box(name, x, y, yaw=0.0, z=None):
    o = make_object(name, Pose.from_xyz_yaw(x, y, 0.0, yaw))
    h = o.size[2] / 2 if z is None else z
    return make_object(name, Pose.from_xyz_yaw(x, y, h, yaw))


def rack(x, y, yaw=0.0):
    return make_object("rack", resting_pose("rack", None, x, y, yaw))


def on_rack(name, r, dx=0.0, dy=0.0, lift=0.0):
    o = make_object(name, Pose())
    return make_object(name, Pose.from_xyz_yaw(r.pose.position[0] + dx, r.pose.position[1] + dy, 0.16 + o.size[2] / 2 + lift, 0.0))


def test_on_table_and_on_rack():
    r = rack(0.55, 0.2)
    s = Scene((r, on_rack("blue_box", r), box("red_box", 0.5, -0.2)))
    assert P.holds(s, "on(blue_box, rack)") and P.holds(s, "on(red_box, table)")
    assert not P.holds(s, "on(red_box, rack)") and not P.holds(s, "on(blue_box, table)")
    assert P.holds(s, "on(rack, table)")
    # within 4 cm above still counts as resting on it; more does not
    assert P.on(Scene((r, on_rack("blue_box", r, lift=0.035))), "blue_box", "rack")
    assert not P.on(Scene((r, on_rack("blue_box", r, lift=0.05))), "blue_box", "rack")
    # hanging over the edge with no overlap is not on it
    assert not P.on(Scene((r, on_rack("blue_box", r, dx=0.2))), "blue_box", "rack")


def test_upright_threshold():
    for angle, expected in ((math.radians(7.0), True), (math.radians(10.0), False)):
        o = make_object("blue_box", Pose.make((0.5, 0.0, 0.05), from_axis_angle((1, 0, 0), angle)))
        assert P.upright(Scene((o,)), "blue_box") is expected


def test_under_rack():
    r = rack(0.75, 0.0)
    assert P.holds(Scene((r, box("yellow_box", 0.75, 0.0))), "under(yellow_box, rack)")
    assert not P.holds(Scene((r, box("yellow_box", 0.5, 0.0))), "under(yellow_box, rack)")
    assert not P.holds(Scene((r, on_rack("yellow_box", r))), "under(yellow_box, rack)")


def test_workspace_zones():
    s = Scene((box("red_box", 0.5, 0.0), box("blue_box", 0.72, 0.1), box("cyan_box", 0.35, 0.3)))
    assert P.holds(s, "inworkspace(red_box)") and not P.holds(s, "beyondworkspace(red_box)")
    assert P.holds(s, "beyondworkspace(blue_box)") and not P.holds(s, "inworkspace(blue_box)")
    assert not P.holds(s, "inworkspace(cyan_box)") and not P.holds(s, "beyondworkspace(cyan_box)")  # too close in x


def test_free_clearances():
    # boxes 4 cm apart are not free, 6 cm apart are
    near = Scene((box("blue_box", 0.5, 0.0), box("cyan_box", 0.5, 0.025 + 0.04 + 0.025)))
    far = Scene((box("blue_box", 0.5, 0.0), box("cyan_box", 0.5, 0.025 + 0.06 + 0.025)))
    assert not P.free(near, "blue_box") and P.free(far, "blue_box")
    # a rack needs 10 cm: 8 cm is too close
    r = rack(0.55, 0.0)
    close = Scene((r, box("blue_box", 0.55, 0.16 + 0.08 + 0.025)))
    assert not P.free(close, "blue_box") and not P.free(close, "rack")
    # something resting on a box makes it not free; resting on the rack does not
    loaded = Scene((r, on_rack("blue_box", r), on_rack("yellow_box", r, dy=0.1)))
    assert P.free(loaded, "blue_box") and not P.free(loaded, "rack")


def test_free_measures_the_hooks_bars_not_its_bounding_box():
    hook = make_object("hook", Pose.from_xyz_yaw(0.5, 0.0, 0.02, 0.0))
    inside_the_l = box("blue_box", 0.5, 0.01)  # in the empty corner of the L, 6 cm from both bars
    assert P.free(Scene((hook, inside_the_l)), "hook")
    assert not P.free(Scene((hook, box("blue_box", 0.5, -0.09 + 0.02 + 0.025 + 0.02))), "hook")


def test_nonblocking_and_infront():
    r = rack(0.78, 0.0)
    s = Scene((r, box("yellow_box", 0.6, 0.0), box("blue_box", 0.45, 0.0), box("red_box", 0.45, 0.35)))
    assert P.holds(s, "infront(yellow_box, rack)") and P.holds(s, "infront(blue_box, rack)")
    assert not P.holds(s, "infront(red_box, rack)")
    assert not P.holds(s, "nonblocking(yellow_box, blue_box)")  # on the line to yellow
    assert P.holds(s, "nonblocking(yellow_box, red_box)")


def test_inhand_and_parse_errors():
    s = Scene((box("red_box", 0.5, 0.0),), grasp=Grasp("red_box", Pose()))
    assert P.holds(s, "inhand(red_box)") and P.holds(s, "not on(red_box, table)")
    for bad, msg in (("on(red_box)", "takes 2"), ("levitating(red_box)", "unknown predicate"), ("on red_box", "not a predicate"),
                     ("on(red_box, sofa)", "no object named")):
        with pytest.raises(ValueError, match=msg):
            P.holds(s, bad)


rects = st.builds(F.Rect, st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
                  st.tuples(st.floats(0.005, 0.2), st.floats(0.005, 0.2)), st.floats(-math.pi, math.pi))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(rects, rects), max_size=40))
def test_the_nearest_distance_is_the_smallest_of_all_pairs(pairs):
    assert F.nearest(pairs) == min((F.distance(a, b) for a, b in pairs), default=math.inf)


offsets = st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), min_size=1, max_size=12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(rects, offsets, rects), max_size=8), st.lists(st.tuples(rects, rects), max_size=6))
def test_a_sweep_measures_as_the_rectangles_made_at_each_of_its_points(swept, still):
    """Exactly: the same corners, so the same least distance as the Rects built point by point."""
    pairs = [(F.Sweep.along(r, path), other) for r, path, other in swept] + still
    pointwise = [(F.Rect((float(dx + r.center[0]), float(dy + r.center[1])), r.half, r.yaw), other)
                 for r, path, other in swept for dx, dy in path] + still
    assert F.nearest(pairs) == F.nearest(pointwise) == min((F.distance(a, b) for a, b in pointwise), default=math.inf)


def test_two_sweeps_are_measured_point_by_point_and_must_have_as_many_points():
    r = F.Rect((0.0, 0.0), (0.05, 0.05))
    a = F.Sweep.along(r, [(0.0, 0.0), (0.3, 0.0)])
    b = F.Sweep.along(r, [(0.3, 0.0), (0.0, 0.0)])  # the two pass each other
    assert F.nearest([(a, b)]) == pytest.approx(0.2)  # at either end 0.3 apart, less the two halves
    with pytest.raises(ValueError, match="as many points"):
        F.nearest([(a, F.Sweep.along(r, [(0.0, 0.0)] * 3))])


def _boundary(r: F.Rect, n: int = 200) -> np.ndarray:
    c = r.corners()
    u = np.linspace(0.0, 1.0, n)[:, None, None]
    return (c + u * (np.roll(c, -1, axis=0) - c)).reshape(-1, 2)  # (n 4, 2) points on the four edges


@settings(max_examples=100, deadline=None)
@given(rects, rects)
def test_rectangle_distance_and_overlap_agree_with_dense_boundary_points(a, b):
    """Against a reference that knows nothing of separating axes: the closest pair of points on
    the two boundaries, sampled densely (its spacing bounds the error), and whether a centre lies
    inside the other rectangle."""
    pa, pb = _boundary(a), _boundary(b)
    sampled = np.sqrt(((pa[:, None] - pb[None]) ** 2).sum(-1)).min()
    spacing = 2 * max(*a.half, *b.half) / 199
    d = F.distance(a, b)
    if a.contains(b.center) or b.contains(a.center):
        assert F.overlap(a, b) and d == 0.0
    if F.overlap(a, b):  # then the boundaries cross, or one rectangle holds the other
        assert d == 0.0 and (sampled <= spacing or a.contains(b.center) or b.contains(a.center))
    else:
        assert sampled - spacing <= d <= sampled + 1e-9


def test_shapes_of_an_object_whose_fields_do_not_hash_are_measured_all_the_same():
    hashable = box("red_box", 0.5, 0.1)
    unhashable = make_object("red_box", Pose(np.array(hashable.pose.position), hashable.pose.orientation))
    assert P.shapes(unhashable) == P.shapes(hashable) and P.shapes(hashable) is P.shapes(hashable)
