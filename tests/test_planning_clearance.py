"""The hand's room at each place, in torch: the same numbers as the ranking's check, and a gradient
that the clear_places constraint can follow; the table world's constraint kinds."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.planning.constraints import ClearPlaces, Constraint, compile_constraints
from gsc.eval.evaluate import trial_seed
from gsc.planning.clearance import place_clearance
from gsc.planning.feasibility import place_room
from gsc.planning.problem import TableChainView, build
from gsc.world import encoding as E
from gsc.world.skeleton import parse
from gsc.world.tasks import TASKS, sample_scene

TASK = TASKS["constrained_packing/1"]  # three places onto a rack that already holds a box
SCENE = sample_scene(TASK, trial_seed(0, 1))
SKELETON = parse(TASK.skeleton)


def _actions(seed: int, n: int = 4) -> np.ndarray:
    """Random normalised actions (n, K, 4): released at the target's top (z = 0) and grasped above
    the object's middle, where the ranking's walk and the torch geometry put the parts at one level."""
    a = np.random.default_rng(seed).uniform(-1.0, 1.0, (n, len(SKELETON), 4))
    for k, step in enumerate(SKELETON):
        a[:, k, 2] = -1.0 if step.primitive == "place" else np.abs(a[:, k, 2])
    return a.astype(np.float32)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_torch_room_is_the_rankings_room(seed):
    actions = _actions(seed)
    states = np.zeros((actions.shape[0], len(SKELETON) + 1, E.ROWS, E.F), dtype=np.float32)  # no strokes: unread
    exact = place_room(SKELETON, SCENE, actions, states)
    room = place_clearance(SCENE, SKELETON, torch.tensor(actions), torch.tensor(states))[0].numpy()
    apart = exact > 1e-6
    np.testing.assert_allclose(room[apart], exact[apart], atol=2e-4)
    assert np.all(room[~apart] <= 2e-4)  # touching or overlapping: the torch room says so too


def test_following_the_constraint_makes_room_for_the_hand():
    problem = build(SCENE, SKELETON, [0.5] * len(SKELETON))
    actions = torch.tensor(_actions(0, n=1))
    places = [k for k, s in enumerate(SKELETON) if s.primitive == "place"]
    picks = [k for k, s in enumerate(SKELETON) if s.primitive == "pick"]
    actions[:, picks] = torch.tensor([0.0, 0.0, 0.5, -0.5])  # grasped at the middle, fingers across the y side
    actions[:, places, :2] *= 0.3  # every box set down near the rack's centre, on the blue box or another
    states = torch.zeros(1, len(SKELETON) + 1, E.STATE_DIM)
    x0 = problem.layout.join(states, actions).requires_grad_(True)
    log_h = compile_constraints([ClearPlaces(min_distance=0.03)], lambda x: TableChainView(problem, x))
    before = TableChainView(problem, x0).place_clearance()[0].min().item()
    optimiser = torch.optim.Adam([x0], lr=0.1)  # at 0.02 one place stays stuck over the tall blue box (-2.7 cm)
    for _ in range(600):
        optimiser.zero_grad()
        (-log_h(x0).sum()).backward()
        optimiser.step()
    room, inside = TableChainView(problem, x0.detach()).place_clearance()
    assert before < 0.0 and room.min().item() > 0.02 and inside.min().item() > 0.005
    exact = place_room(SKELETON, SCENE, problem.layout.actions(x0.detach()).numpy(),
                       problem.layout.states(x0.detach()).reshape(1, -1, E.ROWS, E.F).numpy())
    assert exact.min() > 0.015  # the ranking's own check agrees the places are now clear


def test_a_chain_without_the_hand_geometry_is_refused():
    class PointView:
        num_nodes = 2

        def place_steps(self):
            return [1, 2]

    with pytest.raises(TypeError, match="clear_places"):
        ClearPlaces().log_likelihood(PointView())


@pytest.mark.parametrize("spec", [ClearPlaces(), ClearPlaces(min_distance=0.02, steps=(2, 4), weight=50.0)], ids=str)
def test_clear_places_round_trips_through_json(spec):
    data = json.loads(json.dumps(spec.to_json()))
    assert Constraint.from_json(data) == spec and ClearPlaces.from_json(data) == spec


def test_a_malformed_clear_places_names_the_field():
    with pytest.raises(ValueError, match="'min_distance'"):
        Constraint.from_json({"kind": "clear_places", "min_distance": 0})


def test_the_one_registry_holds_every_kind_once_the_planning_constraints_are_imported():
    code = "import gsc.planning.constraints as c; print(' '.join(sorted(c.Constraint.registry)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["clear_places", "inside_region", "keep_away", "pin", "spread_placements"]


def test_a_problems_clearance_built_under_inference_mode_still_differentiates():
    problem = build(SCENE, SKELETON, [0.5] * len(SKELETON))
    actions, states = torch.tensor(_actions(3)), torch.zeros(4, len(SKELETON) + 1, E.ROWS, E.F)
    with torch.inference_mode():
        first = problem.clearance(actions, states)[0]  # the first use builds it
    moving = actions.clone().requires_grad_(True)
    room = problem.clearance(moving, states)[0]
    torch.testing.assert_close(room.detach(), first, rtol=0.0, atol=0.0)
    finite = torch.isfinite(room)
    room[finite].sum().backward()
    assert moving.grad.abs().sum() > 0.0
