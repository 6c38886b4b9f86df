"""The toy domain and a small run of the toy figure pipeline."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.toy.domain import (BOTTOM, GOAL, LAYOUT, POINT, START, TOP, ToyChainView, action_between, push_transitions,
                            reach_transitions, step)
from gsc.toy.figure import FIXED_GOAL, FIXED_START, ToyConfig, run_toy
from gsc.toy.model import TrainConfig
from gsc.toy.plot import draw_toy_figure

SMALL = ToyConfig(
    transitions=2048, train=TrainConfig(steps=2000), samples=400, steps=32, gamma_sweep=(0.0,)
)
TINY = dataclasses.replace(SMALL, transitions=256, train=TrainConfig(steps=20), samples=40, steps=4)


@given(
    s=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    d=st.tuples(st.floats(0.05, 2), st.floats(-3.1, 3.1)),
)
@settings(max_examples=50, deadline=None)
def test_action_between_inverts_the_dynamics(s, d):
    s0 = torch.tensor([s], dtype=torch.float64)
    s1 = s0 + d[0] * torch.tensor([[torch.cos(torch.tensor(d[1])), torch.sin(torch.tensor(d[1]))]], dtype=torch.float64)
    a = action_between(s0, s1)
    torch.testing.assert_close(step(s0, a), s1)
    assert a[0, 0] == pytest.approx(d[0], rel=1e-6)


def test_skill_data_goes_where_the_paper_says_and_theta_never_wraps():
    g = torch.Generator().manual_seed(0)
    reach, push = reach_transitions(2000, g), push_transitions(2000, g)
    assert START.contains(reach[:, :2]).all() and (TOP.contains(reach[:, 4:]) | BOTTOM.contains(reach[:, 4:])).all()
    assert 0.4 < TOP.contains(reach[:, 4:]).double().mean() < 0.6
    assert BOTTOM.contains(push[:, :2]).all() and GOAL.contains(push[:, 4:]).all()
    for data in (reach, push):
        assert data[:, 3].abs().max() < 1.2  # theta, far from the +-pi seam
        torch.testing.assert_close(step(data[:, :2], data[:, 2:4]), data[:, 4:])


def test_the_chain_view_reads_states_and_names_mistakes():
    x0 = torch.arange(2 * LAYOUT.dim, dtype=torch.float32).reshape(2, LAYOUT.dim)
    view = ToyChainView(x0, LAYOUT)
    assert view.num_nodes == 3 and view.place_steps() == []
    torch.testing.assert_close(view.position(-1, POINT), x0[:, 8:10])
    with pytest.raises(ValueError, match="box"):
        view.position(0, "box")
    with pytest.raises(ValueError, match="place steps"):
        view.placement(1)


def test_a_small_run_meets_the_figure_targets():
    result = run_toy(SMALL)
    m = result.metrics
    assert m["bottom_circle_fraction"] >= 0.9, m
    assert m["left_half_with_guidance"] >= 0.9, m
    assert 0.3 <= m["left_half_without_guidance"] <= 0.7, m
    assert m["dynamics_error"] < 0.1, m
    assert m["gamma_sweep"]["0.0"]["top"] > 0.3, m  # gamma = 0 is the rollout: half go to the top circle
    for name in "cde":
        assert torch.equal(LAYOUT.state(result.panels[name], 0), torch.tensor([FIXED_START]).expand(SMALL.samples, 2))
    assert torch.equal(LAYOUT.state(result.panels["e"], -1), torch.tensor([FIXED_GOAL]).expand(SMALL.samples, 2))


def test_the_pipeline_is_seeded_and_draws_its_figure(tmp_path):
    a, b = run_toy(TINY), run_toy(TINY)
    assert all(torch.equal(a.panels[k], b.panels[k]) for k in a.panels)
    assert not torch.equal(a.panels["b"], run_toy(dataclasses.replace(TINY, seed=1)).panels["b"])
    png = tmp_path / "toy.png"
    draw_toy_figure(a, str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
