"""What the planner does to drawn chains before ranking them: hook grasps put on the handle's axis,
places set from the chain's states, places refined up the constraints with the placed objects'
states following. Each takes and returns the chains (N, D) of a `ChainProblem`; the numbers behind
them are in docs/history.md."""

from __future__ import annotations

import numpy as np
import torch

from gsc.planning.feasibility import walk
from gsc.planning.problem import ChainProblem
from gsc.threads import torch_threads
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES, STROKES

REFINE_RATE = 0.02  # Adam's step on the normalised actions
REFINE_THREADS = 1  # the refinement's tensors are small: a second thread only waits on the first (docs/history.md)


def grasps_on_handle(problem: ChainProblem, x0: torch.Tensor) -> torch.Tensor:
    """The chains with every pick of a hook moved onto the handle's axis (`Pick.on_handle`): there the
    hook ends up in the hand where the plan's later steps take it to be."""
    pick = PRIMITIVES["pick"]
    actions = problem.layout.actions(x0).clone()  # (N, K, A)
    for k, step in enumerate(problem.skeleton):
        if step.primitive == "pick" and problem.scene.get(step.args[0]).kind == "hook":
            for n in range(x0.shape[0]):
                moved = pick.unscale(pick.on_handle(pick.scale(actions[n, k].numpy())))
                actions[n, k] = torch.as_tensor(np.clip(moved, -1.0, 1.0), dtype=actions.dtype)
    return problem.layout.join(problem.layout.states(x0), actions)


def places_from_states(problem: ChainProblem, x0: torch.Tensor) -> torch.Tensor:
    """The chains with the action of every place whose object a later step acts on again (picks,
    pulls, pushes) replaced by the one that sets it down where the chain's state after the place
    has it (its release height kept): those later links were drawn against that state, so the plan
    then does what they expect. Places of objects nothing touches again keep their drawn action:
    taken from the states too they did worse (the hook's state after its place is drawn against
    where the chain puts a pulled box, which is off)."""
    place = PRIMITIVES["place"]
    actions = problem.layout.actions(x0).clone()  # (N, K, A)
    states = problem.layout.states(x0).numpy().reshape(x0.shape[0], -1, E.ROWS, E.F)
    for k, step in enumerate(problem.skeleton):
        if step.primitive != "place" or not any(step.args[0] in later.args for later in problem.skeleton[k + 1 :]):
            continue
        obj, target = step.args
        for n in range(x0.shape[0]):
            pose = E.decode_pose(states[n, k + 1], problem.scene, obj)
            z = place.scale(actions[n, k].numpy())[2]
            actions[n, k] = torch.as_tensor(place.params_for(problem.scene, obj, target, pose, z), dtype=actions.dtype)
    return problem.layout.join(problem.layout.states(x0), actions)


def settle_places(problem: ChainProblem, actions: np.ndarray, states: np.ndarray) -> np.ndarray:
    """The states (N, K + 1, rows, F) with every placed object's pose where its place's action puts
    it, from the state after the place until a later step moves it again."""
    out = states.copy()
    for n in range(actions.shape[0]):
        for k, step, _, after, _ in walk(problem.skeleton, problem.scene, actions[n], states[n]):
            if step.primitive != "place":
                continue
            row = problem.row_of(step.args[0])
            pose = E.normalize(E.encode(after))[row, list(E.POSE_FEATURES)]
            until = next((m for m in range(k + 1, len(problem.skeleton)) if row in problem.rows_moved_by(m + 1)), len(problem.skeleton))
            out[n, k + 1 : until + 1, row][:, list(E.POSE_FEATURES)] = pose  # a view, then its pose columns
    return out


def refine_actions(problem: ChainProblem, x0: torch.Tensor, log_h, steps: int, seen: torch.Tensor | None = None) -> torch.Tensor:
    """The sampled chains with their actions moved `steps` Adam steps up log h, the states left as
    they are but for where the places now put their objects (`settle_places`). log h reads the
    chain's own states, or `seen` (N, K + 1, S) where given: the rollout of the drawn actions,
    which says where a pull left the box that the hook is then set down beside.

    Guidance bends the sampler's path and so must stay gentle; once the chain is drawn its actions
    can be moved straight up the constraint. Only constraints that read actions move anything here
    (clear_places: where each place sets its object down and how it turns it; the picks stay as
    drawn, and so does a place of an object that a later pull or push strokes: the stroke's length
    was drawn for where the chain has it)."""
    with torch_threads(min(REFINE_THREADS, torch.get_num_threads())):  # the same results: its ops reduce within a thread
        return _refine(problem, x0, log_h, steps, seen)


def _refine(problem: ChainProblem, x0: torch.Tensor, log_h, steps: int, seen: torch.Tensor | None) -> torch.Tensor:
    """`refine_actions` on the threads it was given."""
    actions = problem.layout.actions(x0).clone().requires_grad_(True)
    states = problem.layout.states(x0)
    read = states if seen is None else seen
    skeleton = problem.skeleton
    kept = [k for k, step in enumerate(skeleton) if step.primitive == "place"
            and any(later.primitive in STROKES and later.args[0] == step.args[0] for later in skeleton[k + 1 :])]
    optimiser = torch.optim.Adam([actions], lr=REFINE_RATE)
    for i in range(steps):
        optimiser.zero_grad()
        loss = -log_h(problem.layout.join(read, actions)).sum()
        if not loss.requires_grad:  # no constraint reads these actions (a chain without places): nothing moves
            return x0
        loss.backward()
        actions.grad[:, kept] = 0.0  # Adam's moments stay zero there: those actions do not move
        if i == 0 and not actions.grad.any():
            break  # nothing the constraints read may move: every step would leave every action as it is
        optimiser.step()
    refined = actions.detach().clamp(-1.0, 1.0)
    settled = settle_places(problem, refined.numpy(), states.numpy().reshape(x0.shape[0], -1, E.ROWS, E.F))
    return problem.layout.join(torch.as_tensor(settled.reshape(states.shape)), refined)
