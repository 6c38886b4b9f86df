"""The CEM baselines (as in STAP): search over action sequences scored through learned dynamics.

A candidate is the skeleton's K actions (K x 4, in [-1, 1]). It is rolled out from the start
state through each skill's learned dynamics model (gsc.planning.rollout: what the skeleton says
stays put stays put, as in the GSC chain), and scored by
the product over steps of Q(s, s') on the rollout. Each of `iterations` rounds samples
`population` candidates from a Gaussian (clipped to [-1, 1]), keeps the `elites` best and refits
the mean and std to them; the best candidate seen is returned.

- Random CEM starts from mean 0, std 1.0.
- Policy CEM starts from the policies' actions with std 0.3. Its policy is the skill model's
  conditional action sample (the diffusion model given the state, one candidate), chained through
  the dynamics model from the start state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from gsc.models.library import SkillLibrary
from gsc.planning.planner import Plan, PlanParams, sample_chain
from gsc.planning.problem import ChainProblem, build
from gsc.planning.rollout import advance, rollout
from gsc.world import encoding as E
from gsc.world.scene import Scene


@dataclass(frozen=True)
class CEMParams:
    prior: str = "random"  # "random" or "policy"
    iterations: int = 10
    elites: int = 10
    population_per_dim: int | None = None  # STAP's population: this times the total action dimension ...
    population: int = 10_000  # ... or this many when population_per_dim is None
    batch: int = 20_000  # rollouts per forward pass

    def size(self, dims: int) -> int:
        return self.population if self.population_per_dim is None else self.population_per_dim * dims

    @property
    def initial_std(self) -> float:
        return 1.0 if self.prior == "random" else 0.3


@torch.no_grad()
def policy_actions(scene: Scene, problem: ChainProblem, library: SkillLibrary, generator: torch.Generator) -> torch.Tensor:
    """The policies' action sequence: each skill model's conditional sample given the state, chained
    through the dynamics models from the start state, (K, 4)."""
    s = torch.as_tensor(problem.start.reshape(1, -1))
    actions = []
    for k, step in enumerate(problem.skeleton, start=1):
        one = build(scene, [step], [0.5], start=s.numpy().reshape(E.ROWS, E.F))
        x0 = sample_chain(one, PlanParams(candidates=1), generator, library)
        a = one.layout.action(x0, 1)  # (1, 4)
        actions.append(a[0])
        s, _ = advance(problem, library, s, k, a)
    return torch.stack(actions)


def cem_plan(
    scene: Scene, skeleton, params: CEMParams = CEMParams(), generator: torch.Generator | None = None, library: SkillLibrary | None = None
) -> Plan:
    start_time = time.perf_counter()
    library = library or SkillLibrary.load()
    generator = generator or torch.Generator().manual_seed(0)
    problem = build(scene, skeleton, [0.5] * len(tuple(skeleton)))
    K = problem.num_links
    P = params.size(4 * K)
    if params.prior == "policy":
        mean = policy_actions(scene, problem, library, generator)
    else:
        mean = torch.zeros(K, 4)
    std = torch.full((K, 4), params.initial_std)
    best_actions, best_score = mean.clone(), -1.0
    for _ in range(params.iterations):
        candidates = (mean + std * torch.randn(P, K, 4, generator=generator)).clamp(-1.0, 1.0)
        scores = torch.cat([rollout(problem, library, candidates[i : i + params.batch])[1].prod(-1)
                            for i in range(0, P, params.batch)])
        order = torch.argsort(scores, descending=True)
        elite = candidates[order[: params.elites]]
        if float(scores[order[0]]) > best_score:
            best_score, best_actions = float(scores[order[0]]), candidates[order[0]].clone()
        mean, std = elite.mean(0), elite.std(0).clamp(min=1e-3)
    states, q = rollout(problem, library, best_actions[None])
    states = states.numpy().reshape(1, K + 1, E.ROWS, E.F)
    actions, q = best_actions.numpy()[None], q.numpy()
    return Plan(scene, problem.skeleton, params, actions[0], states[0], q[0], actions, states, q,
                np.array([0]), None, time.perf_counter() - start_time, {"population": P})
