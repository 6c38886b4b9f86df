"""Presets: the paper's method and the full planner as named settings, and ranking by Q alone."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gsc.planning.feasibility import rank
from gsc.planning.planner import PRESETS, PlanningError, PlanParams
from gsc.planning.search import Q_FLOOR, log_potential, search_steps
from gsc.session import Session, load, save
from gsc.world.tasks import TASKS, sample_scene


def test_the_full_preset_is_the_default_and_the_paper_preset_turns_every_addition_off():
    assert PlanParams() == PlanParams.preset("full") and PlanParams().preset_name() == "full"
    paper = PlanParams.preset("paper")
    assert paper.preset_name() == "paper"
    assert (paper.rank_checks, paper.rollout_check, paper.refine, paper.rounds, paper.places_from_states, paper.grasps_on_handle,
            paper.constraints) == (False, False, 0, 1, False, False, ())
    assert paper.candidates == PlanParams().candidates  # the same draws: the difference is the method
    assert PlanParams.preset("paper", gamma=0.25).preset_name() == "custom"
    assert PlanParams.preset("paper", candidates=4).candidates == 4
    assert set(PRESETS) == {"paper", "full", "search"}
    with pytest.raises(PlanningError, match="unknown preset 'best'"):
        PlanParams.preset("best")


@pytest.mark.parametrize("bad, why", [
    ({"gama": 0.3}, "unknown plan parameter\\(s\\) 'gama'"),
    ({"gamma": 3}, "gamma must lie in \\[0, 1\\]"),
    ({"candidates": "16"}, "candidates must be a whole number"),
    ({"rank_checks": 1}, "rank_checks must be true or false"),
    ({"steps": 2.5}, "steps must be a whole number or null"),
    ({"constraints": {"kind": "clear_places"}}, "constraints must be a list"),
    ({"constraints": [{"kind": "nope"}]}, "nope"),
])
def test_bad_plan_parameters_are_refused_naming_the_field(bad, why):
    with pytest.raises(PlanningError, match=why):
        PlanParams.from_json(bad)


def test_without_the_checks_candidates_rank_by_the_product_of_q_alone():
    scores = np.array([[0.9, 0.9], [0.99, 0.99], [0.5, 0.99]])
    checks = {"possible": np.array([1.0, 0.0, 1.0]), "clear_places": np.array([1.0, 0.0, 0.5])}
    assert rank(scores, checks).tolist() == [0, 2, 1]  # the checks first
    assert rank(scores, None).tolist() == [1, 0, 2]  # Q alone: the paper's ranking
    rollout = np.array([[1.0], [0.1], [1.0]])
    assert rank(scores, None, rollout).tolist() == [0, 2, 1]


def test_a_preset_and_every_field_survive_a_session_save_and_load(tmp_path):
    task = TASKS["hook_reach/1"]
    for params in (PlanParams.preset("paper"), PlanParams.preset("full", rank_checks=False, rollout_check=False,
                                                                     grasps_on_handle=False, gammas=(0.1, 0.2, 0.3, 0.4))):
        save(Session("p", sample_scene(task, 0), task.steps, params.to_json(), task.name), tmp_path)
        assert PlanParams.from_json(load(tmp_path / "p").params) == params


def test_the_search_preset_is_full_with_the_population_search_on():
    search = PlanParams.preset("search")
    assert search.preset_name() == "search" and search.search > 0
    assert replace(search, search=0, search_moves=PlanParams().search_moves) == PlanParams.preset("full")
    assert search.search_moves == 0  # its copies are parted by the sampler's next step, at no network call


@given(steps=st.integers(1, 64), levels=st.integers(0, 64))
def test_search_steps_lie_between_the_first_estimates_worth_reading_and_the_step_before_the_last(steps, levels):
    chosen = search_steps(steps, levels)
    assert list(chosen) == sorted(set(chosen)) and len(chosen) <= max(levels, 0)
    assert (levels == 0) == (chosen == ())
    assert all(0 <= i <= max(steps - 2, 0) for i in chosen)


def test_a_passed_check_outweighs_q_above_the_floor_of_its_weight():
    q = np.array([[0.99, 0.99], [0.2, 0.5]])
    checks = {"possible": np.array([0.0, 1.0])}
    potential = log_potential({"scores": q, "rollout_scores": None, "checks": checks})
    assert potential[1] > potential[0]
    assert np.isclose(potential[0], np.log(0.99) * 2)
    rolled = log_potential({"scores": q, "rollout_scores": np.array([[1.0, 1.0], [0.0, 1.0]]), "checks": checks})
    assert np.isclose(rolled[1], potential[1] + np.log(Q_FLOOR))  # Q of 0 counts as the floor
