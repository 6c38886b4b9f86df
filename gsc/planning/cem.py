"""The CEM baselines (as in STAP): search over action sequences scored through learned dynamics.

A candidate is the skeleton's K actions (K x 4, in [-1, 1]). It is rolled out from the start
state through each skill's learned dynamics model (gsc.planning.rollout: what the skeleton says
stays put stays put, as in the GSC chain) and scored in log space: the sum over steps of log Q,
taken from the classifiers' logits (`log_score`), so that candidates whose Q all round to 1 in
fp32 still rank apart. Q is STAP's critic Q(s, a), each action judged at its predicted state
(`objective="q_sa"`, the default), or Q(s, s') of the predicted next state (`"q_next"`, which
reaches the action only through the dynamics model and approves whatever that model maps to a
success-like state).

The search (`cem_search`) is STAP's loop. Each of `iterations` rounds scores a pool of
`population` candidates: the current mean, the previous round's elites (all kept: STAP's keep
fraction 1.0) and, for the rest, samples from N(mean, std) clipped to [-1, 1]. The `elites` best
of the pool refit the mean and std (std floored at STD_FLOOR); the best candidate ever scored is
returned with its log score.

- Random CEM starts from mean 0, std 1.0.
- Policy CEM starts from the policies' actions with std 0.3, so round 1 scores them as they are.
  Its policy is the skill model's conditional action sample (the diffusion model given the state,
  one candidate), chained through the dynamics model from the start state.
- Policy shooting (`policy_shooting`) is those actions alone, no search: the floor under both.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from gsc.models.library import SkillLibrary
from gsc.planning.planner import Plan, PlanParams, sample_chain
from gsc.planning.problem import ChainProblem, build
from gsc.planning.rollout import advance, rollout
from gsc.world import encoding as E
from gsc.world.scene import Scene

PRIORS = ("random", "policy")
OBJECTIVES = ("q_sa", "q_next")  # Q(s, a) at each predicted state; Q(s, s') of each predicted transition
STD_FLOOR = 1e-3  # the refit std's lower bound: elites that agree still leave the next round something to sample
Objective = Callable[[Tensor], Tensor]  # candidates (N, K, 4) -> log scores (N,), higher is better


def _whole(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


@dataclass(frozen=True)
class CEMParams:
    prior: str = "random"  # one of PRIORS
    iterations: int = 10
    elites: int = 10
    population_per_dim: int | None = None  # STAP's population: this times the total action dimension ...
    population: int = 10_000  # ... or this many when population_per_dim is None
    batch: int = 20_000  # rollouts per forward pass
    objective: str = "q_sa"  # one of OBJECTIVES

    def __post_init__(self):
        if self.prior not in PRIORS:
            raise ValueError(f"prior must be one of {', '.join(PRIORS)}, got {self.prior!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        for name in ("iterations", "elites", "population", "batch", "population_per_dim"):
            value = getattr(self, name)
            if not (_whole(value) or (name == "population_per_dim" and value is None)):
                raise ValueError(f"{name} must be a whole number >= 1, got {value!r}")
        if self.elites > self.size(4):  # the smallest plan: one step
            population = (f"population {self.population}" if self.population_per_dim is None
                          else f"population_per_dim {self.population_per_dim} x 4, a one-step plan's population")
            raise ValueError(f"elites must be at most the {population}, got {self.elites}")

    def size(self, dims: int) -> int:
        return self.population if self.population_per_dim is None else self.population_per_dim * dims

    @property
    def initial_std(self) -> float:
        return 1.0 if self.prior == "random" else 0.3

    @property
    def critic(self) -> bool:
        """Whether candidates are scored by Q(s, a) (else Q(s, s'))."""
        return self.objective == "q_sa"


@dataclass(frozen=True)
class CEMResult:
    actions: Tensor  # (K, 4): the best candidate scored
    score: float  # its log score
    evaluated: int  # candidates scored over all rounds
    round_best: tuple[float, ...]  # the best log score so far, after each round


def log_score(logits: Tensor) -> Tensor:
    """log of the product over steps of Q, from the classifiers' logits (N, K) -> (N,): a sum of
    logsigmoid in float64, which ranks candidates whose Q round to 1 in fp32."""
    return F.logsigmoid(logits.double()).sum(-1)


def cem_search(objective: Objective, mean: Tensor, std: Tensor | float, params: CEMParams,
               generator: torch.Generator) -> CEMResult:
    """STAP's CEM from N(mean, std) over candidates shaped like `mean` (K, 4), within [-1, 1]:
    the candidate `objective` scores highest (module docstring)."""
    population = params.size(mean.numel())
    mean = mean.clamp(-1.0, 1.0)
    std = torch.as_tensor(std, dtype=mean.dtype).expand_as(mean)
    elites = mean[None][:0]  # none before the first round
    best, best_score, round_best = mean, -math.inf, []
    for _ in range(params.iterations):
        pool = (mean + std * torch.randn(population, *mean.shape, generator=generator)).clamp(-1.0, 1.0)
        kept = torch.cat([mean[None], elites])[:population]  # the mean, then the elites best first
        pool[: len(kept)] = kept  # (all of them unless population <= elites)
        scores = objective(pool)
        top = torch.topk(scores, params.elites).indices  # best first
        elites = pool[top]
        if float(scores[top[0]]) > best_score:
            best, best_score = elites[0].clone(), float(scores[top[0]])
        round_best.append(best_score)
        mean = elites.mean(0)
        std = elites.std(0, correction=int(len(elites) > 1)).clamp(min=STD_FLOOR)
    return CEMResult(best, best_score, params.iterations * population, tuple(round_best))


def rollout_objective(problem: ChainProblem, library: SkillLibrary, params: CEMParams) -> Objective:
    """Candidates' log scores along their rollouts through the learned dynamics, by `params.objective`,
    `params.batch` per pass."""
    batch = params.batch

    def objective(candidates: Tensor) -> Tensor:
        return torch.cat([log_score(rollout(problem, library, candidates[i : i + batch], logits=True, critic=params.critic)[1])
                          for i in range(0, len(candidates), batch)])

    return objective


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
    """Random or Policy CEM (`params.prior`): the best candidate the search scored, as a Plan whose
    timings record the population, rounds, candidates scored and the best log score."""
    start_time = time.perf_counter()
    library, generator, problem = _setup(scene, skeleton, generator, library)
    if params.prior == "policy":
        mean = policy_actions(scene, problem, library, generator)
    else:
        mean = torch.zeros(problem.num_links, 4)
    result = cem_search(rollout_objective(problem, library, params), mean, params.initial_std, params, generator)
    info = {"population": params.size(mean.numel()), "iterations": params.iterations, "evaluated": result.evaluated,
            "log_score": result.score, "round_best": list(result.round_best)}
    return _plan(scene, problem, library, params, result.actions, start_time, info)


def policy_shooting(
    scene: Scene, skeleton, params: CEMParams = CEMParams(prior="policy"), generator: torch.Generator | None = None,
    library: SkillLibrary | None = None
) -> Plan:
    """The policies' actions (`policy_actions`) alone, scored but not searched: the CEM baselines' floor."""
    start_time = time.perf_counter()
    library, generator, problem = _setup(scene, skeleton, generator, library)
    actions = policy_actions(scene, problem, library, generator)
    return _plan(scene, problem, library, params, actions, start_time, {"population": 1, "iterations": 0, "evaluated": 1})


def _setup(scene: Scene, skeleton, generator: torch.Generator | None, library: SkillLibrary | None):
    """What a baseline plans with: the library (default: the shipped one), the generator (default:
    seed 0) and the skeleton's problem from the scene."""
    library = library or SkillLibrary.load()
    generator = generator or torch.Generator().manual_seed(0)
    return library, generator, build(scene, skeleton, [0.5] * len(tuple(skeleton)))


def _plan(scene: Scene, problem: ChainProblem, library: SkillLibrary, params: CEMParams, actions: Tensor, start_time: float,
          info: dict) -> Plan:
    """The Plan of one candidate (K, 4): its rollout and Q per step (by `params.objective`); `info`
    (with the rollout's log score unless it has one) as its timings."""
    states, logits = rollout(problem, library, actions[None], logits=True, critic=params.critic)
    states = states.numpy().reshape(1, problem.num_links + 1, E.ROWS, E.F)
    a, q = actions.numpy()[None], torch.sigmoid(logits).numpy()
    info = {"log_score": float(log_score(logits)[0]), **info}
    return Plan(scene, problem.skeleton, params, a[0], states[0], q[0], a, states, q, np.array([0]), None,
                time.perf_counter() - start_time, info)
