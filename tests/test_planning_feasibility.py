"""Candidate ranking's physical check: boxes interpenetrating at a predicted state."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.planning.feasibility import box_penetration, physically_possible
from gsc.planning.planner import rank
from gsc.world import encoding as E
from gsc.world.tasks import TASKS, sample_scene


def _two_boxes(first, second):
    """A normalised (1, 1, ROWS, F) state holding two boxes given as (x, y, z, yaw, sx, sy, sz)."""
    state = np.full((E.ROWS, E.F), np.nan)
    for r, (x, y, z, yaw, sx, sy, sz) in zip((2, 3), (first, second)):
        state[r] = 0.0
        state[r, :5] = (x, y, z, math.cos(2 * yaw), math.sin(2 * yaw))
        state[r, 7:10] = (sx, sy, sz)
        state[r, E.KIND_FEATURE["box"]] = 1.0
    return E.normalize(state)[None, None]


sizes = st.floats(0.03, 0.1)
yaws = st.floats(-math.pi, math.pi)


@settings(max_examples=60, deadline=None)
@given(sizes, sizes, sizes, sizes, yaws, yaws, st.floats(0.002, 0.05))
def test_apart_is_possible_and_overlap_is_not(ax, ay, bx, by, yaw_a, yaw_b, gap):
    a = (0.5, 0.0, 0.04, yaw_a, ax, ay, 0.08)
    reach = 0.5 * math.hypot(ax, ay) + 0.5 * math.hypot(bx, by)  # circumscribed circles apart: surely disjoint
    far = _two_boxes(a, (0.5 + reach + gap, 0.0, 0.04, yaw_b, bx, by, 0.08))
    assert box_penetration(far)[0] < 1e-6
    inside = _two_boxes(a, (0.5 + 0.2 * min(ax, ay), 0.0, 0.04, yaw_b, bx, by, 0.08))
    assert box_penetration(inside)[0] > 0.005 and not physically_possible(inside)[0]
    swapped = _two_boxes((0.5 + 0.2 * min(ax, ay), 0.0, 0.04, yaw_b, bx, by, 0.08), a)
    assert abs(box_penetration(swapped)[0] - box_penetration(inside)[0]) < 1e-6


def test_a_box_above_another_is_not_inside_it():
    stacked = _two_boxes((0.5, 0.0, 0.04, 0.0, 0.06, 0.06, 0.08), (0.5, 0.0, 0.21, 0.0, 0.06, 0.06, 0.08))
    assert physically_possible(stacked)[0]


def test_sampled_task_scenes_are_possible_and_impossible_chains_rank_last():
    for name in ("constrained_packing/3", "rearrangement_push/3"):
        s = E.normalize(E.encode(sample_scene(TASKS[name], 0)))
        assert physically_possible(np.stack([s, s])[None])[0], name
    good = _two_boxes((0.5, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08), (0.7, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08))
    bad = _two_boxes((0.5, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08), (0.51, 0.0, 0.04, 0.0, 0.05, 0.05, 0.08))
    states = np.concatenate([bad, good])  # the impossible chain has the higher Q
    assert list(rank(np.array([[0.99], [0.5]]), states)) == [1, 0]
