"""The GSC planner: `plan(scene, skeleton, params, generator) -> Plan`.

N candidate chains are sampled at once: the composed score of the skeleton's skill models
(joint scores minus the gamma-mixed marginals at every shared state, gsc.diffusion.chain), with
the known parts (gsc.planning.problem) given to the models clean and held by `Known`, and the
constraints' gradient added with weight alpha (gsc.diffusion.guidance); with `start_guidance`
w > 0 the eps is pushed w times further from the same chain's eps given only the static features
(classifier-free guidance on the start state: samples that follow where things are more closely).
Three steps then work on the drawn actions: `grasps_on_handle` (on by default) moves hook grasps
onto the handle's axis, `places_from_states` (on by default) sets the action of each place whose
object a later step uses from where the chain's next state has it (those links were drawn against
that state), and `refine` (off by default) moves the places' actions up the constraints
(clear_places: room for the hand), the placed objects' states following (gsc.planning.repairs).

Candidates are ranked first by how many physical checks they pass (gsc.planning.feasibility:
predicted states with no two solid parts inside each other, up to the first stroke when the
rollout below is there to check the rest, box grasps that fit, picks, places and strokes that
keep clear of the neighbours), then by the product over links of Q(s, s') on those states; with
`rollout_check` (the default) the candidates' actions are also rolled out through the learned
dynamics models (gsc.planning.rollout): the rollout's feasibility counts as one more check, so
does the fraction of the strokes whose effect it shows (a pushed box under the rack), it says
where strokes leave things for the clearance checks, and Q along it multiplies in. That catches
chains whose predicted states the actions would not produce (`rank`). With `search` (the `search`
preset) the candidates are searched as a population while they are sampled: at those sampler steps
each is weighed by what the ranking reads of its denoised estimate and the population is resampled
(`population_search`, gsc.diffusion.smc). With `rounds` above one,
another batch of candidates is drawn while none drawn so far passes every check; a search searches
the first batch only, and a batch drawn after it found nothing is drawn plain: its population has
gathered where nothing passes, and an independent batch is what is still unexplored. The Plan keeps
all of them, each one's checks, and, when asked, the trace: the denoised estimate of every node
at every sampler step.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np
import torch

from gsc.diffusion.chain import compose_chain
from gsc.diffusion.guidance import free_guided, guided
from gsc.diffusion.samplers import Langevin, sample_ancestral, sample_dpmpp_2m
from gsc.diffusion.smc import SMC
from gsc.models.library import SkillLibrary
from gsc.planning.constraints import Constraint, compile_constraints
from gsc.planning.check_pool import checks_in_parts
from gsc.planning.feasibility import all_passed, rank
from gsc.planning.problem import ChainProblem, TableChainView, build
from gsc.planning.repairs import grasps_on_handle, places_from_states, refine_actions
from gsc.planning.rollout import rollout
from gsc.planning.search import log_potential, search_steps
from gsc.world import encoding as E
from gsc.world.scene import Scene
from gsc.world.skeleton import Skeleton

SAMPLERS = {"ancestral": sample_ancestral, "fast": sample_dpmpp_2m}
# fast: 10 steps did as well as 20 in every skill's models check (docs/results/models_check.json)
DEFAULT_STEPS = {"ancestral": 128, "fast": 10}


class PlanningError(ValueError):
    pass


CLEAR_PLACES = {"kind": "clear_places", "weight": 100.0}  # room for the hand where each place lets go
SEARCH_MOVE_SIZE = 0.5  # the search's Langevin step, in units of the level's variance (tested in tests/test_diffusion_smc.py)


@dataclass(frozen=True)
class PlanParams:
    """The planner's settings; the defaults are the `full` preset (`PRESETS`)."""

    gamma: float = 0.5
    gammas: tuple[float, ...] | None = None  # per link; overrides gamma where given
    alpha: float = 0.0  # weight of the constraints' guidance while sampling
    constraints: tuple[dict, ...] = (CLEAR_PLACES,)
    sampler: str = "fast"  # "fast" (DPM-Solver++ 2M) or "ancestral" (the paper's)
    steps: int | None = None  # default: 10 fast, 128 ancestral
    corrector: int = 0  # Langevin steps per noise level
    search: int = 0  # sampler steps at which the candidates are reweighted and resampled as a population (0: none)
    search_moves: int = 1  # Langevin steps after each resampling, to part the copies (0: the step after it is ancestral)
    start_guidance: float = 0.0  # classifier-free guidance on the start state, its weight w (0: none)
    candidates: int = 16
    rounds: int = 3  # draw up to this many batches of `candidates`, stopping at one with a chain that passes every check
    rank_checks: bool = True  # rank first by the physical checks (`feasibility.rank`), then by Q; off: by Q alone
    rollout_check: bool = True  # rank also by Q along the actions' rollout through the dynamics models
    refine: int = 200  # gradient steps on the sampled actions towards the constraints (`refine_actions`; 0: none)
    places_from_states: bool = True  # set the action of a place whose object is used again from the chain's next state
    grasps_on_handle: bool = True  # move every hook grasp onto the handle's axis (`Pick.on_handle`)
    trace: bool = False

    def __post_init__(self):
        for f in fields(self):
            value, kind = getattr(self, f.name), _KINDS.get(f.name)
            if kind is not None and not _is(value, kind):
                raise PlanningError(f"{f.name} must be {_KIND_NAMES[kind]}, got {value!r}")
        if self.sampler not in SAMPLERS:
            raise PlanningError(f"sampler must be one of {sorted(SAMPLERS)}, got {self.sampler!r}")
        if self.candidates < 1:
            raise PlanningError(f"candidates must be at least 1, got {self.candidates}")
        if not 1 <= self.rounds <= 100:
            raise PlanningError(f"rounds must be a whole number in [1, 100], got {self.rounds!r}")
        if self.steps is not None and not 1 <= self.steps <= 1024:
            raise PlanningError(f"steps must lie in [1, 1024], got {self.steps}")
        if not 0 <= self.refine <= 10000:
            raise PlanningError(f"refine must be a whole number of steps in [0, 10000], got {self.refine!r}")
        if not 0 <= self.corrector <= 64:
            raise PlanningError(f"corrector must be a whole number of steps in [0, 64], got {self.corrector!r}")
        if not 0 <= self.search <= self.num_steps:
            raise PlanningError(f"search must be a whole number of sampler steps in [0, {self.num_steps}], got {self.search!r}")
        if not 0 <= self.search_moves <= 16:
            raise PlanningError(f"search_moves must be a whole number of steps in [0, 16], got {self.search_moves!r}")
        for g in (self.gamma, *(self.gammas or ())):
            if not (_is(g, float) and 0.0 <= g <= 1.0):
                raise PlanningError(f"gamma must lie in [0, 1], got {g}")
        for name in ("alpha", "start_guidance"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise PlanningError(f"{name} must be a finite number >= 0, got {value}")
        for i, spec in enumerate(self.constraints):
            try:
                Constraint.from_json(spec)  # a malformed spec fails here, naming the field
            except ValueError as e:
                raise PlanningError(f"constraints[{i}]: {e}") from None

    @property
    def num_steps(self) -> int:
        return self.steps or DEFAULT_STEPS[self.sampler]

    def link_gammas(self, links: int) -> list[float]:
        given = list(self.gammas or ())
        if len(given) > links:
            raise PlanningError(f"{len(given)} gammas for {links} links")
        return given + [self.gamma] * (links - len(given))

    @staticmethod
    def preset(name: str, **overrides) -> "PlanParams":
        """The preset `name` (`PRESETS`) with `overrides` (PlanParams fields, JSON values allowed) on top."""
        if name not in PRESETS:
            raise PlanningError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
        return PlanParams.from_json({**PRESETS[name], **overrides})

    def preset_name(self) -> str:
        """The preset these settings are (the trace aside), or "custom"."""
        mine = {k: v for k, v in self.to_json().items() if k != "trace"}
        for name in PRESETS:
            if {k: v for k, v in PlanParams.preset(name).to_json().items() if k != "trace"} == mine:
                return name
        return "custom"

    def to_json(self) -> dict:
        d = asdict(self)
        d["gammas"] = None if self.gammas is None else list(self.gammas)
        d["constraints"] = [dict(c) for c in self.constraints]
        return d

    @staticmethod
    def from_json(data: dict) -> "PlanParams":
        if not isinstance(data, dict):
            raise PlanningError(f"plan parameters must be a JSON object, got {data!r}")
        known = [f.name for f in fields(PlanParams)]
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise PlanningError(f"unknown plan parameter(s) {', '.join(map(repr, unknown))} (known: {', '.join(known)})")
        d = dict(data)
        gammas, constraints = d.get("gammas"), d.get("constraints", PlanParams.constraints)
        if gammas is not None:
            if not isinstance(gammas, (list, tuple)):
                raise PlanningError(f"gammas must be a list of numbers in [0, 1], got {gammas!r}")
            d["gammas"] = tuple(gammas)
        if not isinstance(constraints, (list, tuple)) or not all(isinstance(c, dict) for c in constraints):
            raise PlanningError(f"constraints must be a list of constraint objects, got {constraints!r}")
        d["constraints"] = tuple(dict(c) for c in constraints)
        return PlanParams(**d)


_KINDS = {"gamma": float, "alpha": float, "start_guidance": float, "sampler": str, "steps": (int, type(None)), "corrector": int,
          "search": int, "search_moves": int,
          "candidates": int, "rounds": int, "refine": int, "rank_checks": bool, "rollout_check": bool,
          "places_from_states": bool, "grasps_on_handle": bool, "trace": bool}
_KIND_NAMES = {float: "a number", str: "a string", int: "a whole number", bool: "true or false",
               (int, type(None)): "a whole number or null"}


def _is(value, kind) -> bool:
    """JSON-typed: a bool is no number here, an int is a float."""
    if isinstance(value, bool) or isinstance(value, np.bool_):
        return kind is bool
    if kind is float:
        return isinstance(value, (int, float, np.integer, np.floating))
    if kind is int:
        return isinstance(value, (int, np.integer))
    return isinstance(value, kind)


# The planners a result names. `paper`: the method as published (the composed chain with gamma,
# guidance only by the constraints given, candidates ranked by the product of Q along the chain).
# `full`: the paper's method with the physical checks, repairs, refinement and rounds (the defaults).
# `search`: `full` with the candidates searched as a population inside the sampler (gsc.diffusion.smc).
PRESETS: dict[str, dict] = {
    "paper": {"alpha": 1.0, "constraints": [], "candidates": 16, "rounds": 1, "rank_checks": False, "rollout_check": False,
              "refine": 0, "places_from_states": False, "grasps_on_handle": False},
    "full": {},
    "search": {"search": 3, "search_moves": 0},
}
PRESET_NOTES = {
    "paper": "the published method: chained scores with gamma, guidance by the given constraints, ranked by Q alone",
    "full": "the paper's method plus physical checks, rollout ranking, grasp and place repair, place refinement, up to 3 rounds",
    "search": "full, with the first batch's candidates reweighted by what the ranking reads and resampled at 3 of the 10"
              " sampler steps (SMC), the copies parted by the next step's noise",
}


@dataclass
class Plan:
    scene: Scene
    skeleton: Skeleton
    params: PlanParams  # (a CEM baseline's plan carries its CEMParams)
    actions: np.ndarray  # (K, 4) normalised parameters of the chosen candidate
    states: np.ndarray  # (K + 1, R, F) its predicted states, canonical order, normalised
    scores: np.ndarray  # (K,) Q(s, s') per link
    candidate_actions: np.ndarray  # (N, K, 4)
    candidate_states: np.ndarray  # (N, K + 1, R, F)
    candidate_scores: np.ndarray  # (N, K)
    ranking: np.ndarray  # (N,) candidate indices, best first
    trace: np.ndarray | None = None  # (steps, N, D) denoised chain at every step, when asked
    seconds: float = 0.0
    timings: dict = field(default_factory=dict)
    checks: dict[str, np.ndarray] | None = None  # name -> (N,) fraction of each physical check passed, per candidate
    lineage: np.ndarray | None = None  # (steps, N) with the trace of a search: the candidate at the step before each came from

    @property
    def score(self) -> float:
        return float(np.prod(self.scores))

    @property
    def chosen(self) -> int:
        return int(self.ranking[0])

    def candidate(self, rank: int) -> "Plan":
        """The plan of the candidate ranked `rank` (0 = best)."""
        i = int(self.ranking[rank])
        return replace(self, actions=self.candidate_actions[i], states=self.candidate_states[i],
                       scores=self.candidate_scores[i], ranking=np.concatenate([[i], np.delete(self.ranking, rank)]))

    @staticmethod
    def from_arrays(scene: Scene, skeleton: Skeleton, params: PlanParams, arrays: dict, checks: dict | None = None) -> "Plan":
        """A Plan rebuilt from its saved arrays and checks (gsc.session)."""
        ranking = np.asarray(arrays["ranking"])
        i = int(ranking[0])
        cand_a, cand_s, cand_q = (np.asarray(arrays[k]) for k in ("candidate_actions", "candidate_states", "candidate_scores"))
        return Plan(scene, skeleton, params, cand_a[i], cand_s[i], cand_q[i], cand_a, cand_s, cand_q, ranking, arrays.get("trace"),
                    checks=checks, lineage=arrays.get("lineage"))

    def predicted_scene(self, k: int) -> Scene:
        """The predicted state after step k (0: the start) as a Scene."""
        return E.decode(self.states[k], self.scene)


def sample_chain(problem: ChainProblem, params: PlanParams, generator: torch.Generator, library: SkillLibrary,
                 record=None, timings: dict | None = None) -> torch.Tensor:
    """`params.candidates` denoised chains for the problem, (N, D), known parts exact; with
    `params.search`, searched as a population (`population_search`)."""
    missing = sorted({s.primitive for s in problem.skeleton} - set(library.models))
    if missing:
        raise PlanningError(f"no skill model for {missing}")
    chain = compose_chain(library.models, problem.links, E.STATE_DIM, 4, known=problem.known)
    schedule = library.models[problem.skeleton[0].primitive].schedule
    if params.start_guidance:
        bare = compose_chain(library.models, problem.links, E.STATE_DIM, 4, known=problem.bare_known())
        chain = free_guided(chain, bare, params.start_guidance)
    eps_fn = chain
    guiding = bool(params.constraints) and params.alpha > 0
    if guiding:
        log_h = compile_constraints(params.constraints, lambda x0: TableChainView(problem, x0))
        eps_fn = guided(problem.known.wrap(chain, schedule), schedule, log_h, params.alpha)
    eps_fn = problem.known.wrap(eps_fn, schedule)
    x_T = torch.randn(params.candidates, problem.layout.dim, generator=generator)
    corrector = Langevin(params.corrector) if params.corrector else None
    search = population_search(problem, params, library, {} if timings is None else timings)
    with torch.inference_mode(not guiding):
        x0 = SAMPLERS[params.sampler](eps_fn, x_T, schedule, params.num_steps, generator, record, corrector=corrector,
                                      search=search)
    return problem.known.project(x0.detach()).clamp(-1.0, 1.0)


def population_search(problem: ChainProblem, params: PlanParams, library: SkillLibrary, timings: dict) -> SMC | None:
    """The SMC search of `params.search` sampler steps: each chain weighed by what the ranking reads of
    its denoised estimate, repaired as drawn chains are (`gsc.planning.search.log_potential`); the time
    it takes is added to `timings["search_s"]`."""
    if not params.search:
        return None

    def reward(denoised: torch.Tensor) -> torch.Tensor:
        with _timed(timings, "search_s"):
            x0 = _repaired(problem, params, problem.known.project(denoised.detach()).clamp(-1.0, 1.0))
            assessed = _assess(problem, x0, library, params.rollout_check, params.rank_checks, {})
            return torch.as_tensor(log_potential(assessed))

    return SMC(reward, search_steps(params.num_steps, params.search), moves=Langevin(params.search_moves, SEARCH_MOVE_SIZE),
               eta=0.0 if params.search_moves else 1.0)


def plan(
    scene: Scene,
    skeleton,
    params: PlanParams | None = None,
    generator: torch.Generator | None = None,
    library: SkillLibrary | None = None,
    callback=None,
) -> Plan:
    """Sample `params.candidates` chains for `skeleton` from `scene` and rank them (the `full` preset
    unless told otherwise)."""
    start_time = time.perf_counter()
    params = params or PlanParams()
    library = library or SkillLibrary.load()
    generator = generator or torch.Generator().manual_seed(0)
    problem = build(scene, skeleton, params.link_gammas(len(tuple(skeleton))))
    frames: list[list[np.ndarray]] = []  # per round, per sampler step
    lineages: list[list[np.ndarray]] = []  # per round, per sampler step: where each candidate came from

    def record(info: dict) -> None:
        if params.trace:
            frames[-1].append(problem.known.project(info["denoised"]).detach().numpy().astype(np.float32))
            n, ancestors = info["denoised"].shape[0], info.get("ancestors")
            lineages[-1].append(np.arange(n) if ancestors is None else ancestors.numpy())
        if callback is not None:
            callback(info)

    timings = {"sampling_s": 0.0}
    batches = []
    checked = params.rank_checks or params.rounds > 1  # the checks are read only to rank or to stop drawing
    for r in range(params.rounds):
        frames.append([])
        lineages.append([])
        x0 = _draw(problem, params if r == 0 else replace(params, search=0), generator, library, record, timings)
        batches.append(_assess(problem, x0, library, params.rollout_check, checked, timings))
        if all_passed(batches[-1]["checks"]).any():
            break
    timings["rounds"] = len(batches)
    actions, states, scores = (np.concatenate([b[k] for b in batches]) for k in ("actions", "states", "scores"))
    checks = {name: np.concatenate([b["checks"][name] for b in batches]) for name in batches[0]["checks"]} if checked else None
    r_scores = np.concatenate([b["rollout_scores"] for b in batches]) if params.rollout_check else None
    ranking = rank(scores, checks if params.rank_checks else None, r_scores)
    best = ranking[0]
    return Plan(
        scene, problem.skeleton, params, actions[best], states[best], scores[best], actions, states, scores, ranking,
        np.concatenate([np.stack(f) for f in frames], axis=1) if params.trace else None, time.perf_counter() - start_time,
        timings, checks, _lineage(lineages, params.candidates) if params.trace and params.search else None,
    )


def _lineage(lineages: list[list[np.ndarray]], n: int) -> np.ndarray:
    """The rounds' lineages (per round, per step, (N,)) as one (steps, rounds N), each round's indices
    shifted to where its candidates sit."""
    return np.concatenate([np.stack(steps) + r * n for r, steps in enumerate(lineages)], axis=1)


@contextlib.contextmanager
def _timed(timings: dict, key: str):
    """Add the time the block takes to `timings[key]` (seconds)."""
    start = time.perf_counter()
    try:
        yield
    finally:
        timings[key] = timings.get(key, 0.0) + time.perf_counter() - start


def _draw(problem: ChainProblem, params: PlanParams, generator: torch.Generator, library: SkillLibrary, record,
          timings: dict) -> torch.Tensor:
    """One batch of `params.candidates` chains: sampled, then (as asked) their hook grasps put on the
    handle, their places set from the states and refined; the time each part took is added to `timings`."""
    with _timed(timings, "sampling_s"):
        x0 = sample_chain(problem, params, generator, library, record, timings)
    with _timed(timings, "repairs_s"):
        x0 = _repaired(problem, params, x0)
    if params.refine and params.constraints:
        with _timed(timings, "refine_s"):
            seen = rollout(problem, library, problem.layout.actions(x0))[0] if params.rollout_check else None
            log_h = compile_constraints(params.constraints, lambda x: TableChainView(problem, x))
            x0 = refine_actions(problem, x0, log_h, params.refine, seen)
    return x0


def _repaired(problem: ChainProblem, params: PlanParams, x0: torch.Tensor) -> torch.Tensor:
    """The chains (N, D) with the repairs `params` asks for: hook grasps on the handle, places from the states."""
    if params.grasps_on_handle:
        x0 = grasps_on_handle(problem, x0)
    if params.places_from_states:
        x0 = places_from_states(problem, x0)
    return x0


def _assess(problem: ChainProblem, x0: torch.Tensor, library: SkillLibrary, rollout_check: bool, checked: bool,
            timings: dict) -> dict:
    """What ranking reads of a batch of chains (N, D): their actions, states and Q scores, the rollout's
    Q scores (when asked) and, when `checked`, every physical check (`candidate_checks`, on as many
    processes as torch has threads; else none); the time each part took is added to `timings`."""
    N, K = x0.shape[0], problem.num_links
    states = problem.layout.states(x0).numpy().reshape(N, K + 1, E.ROWS, E.F)
    action_tensor = problem.layout.actions(x0)
    actions = action_tensor.numpy()
    r_states = r_scores = None
    if rollout_check:  # where a pull or push leaves things is the dynamics model's to say (docs/history.md)
        with _timed(timings, "rollout_s"):
            r_states, r_scores = rollout(problem, library, action_tensor)
            r_states, r_scores = r_states.numpy().reshape(N, K + 1, E.ROWS, E.F), r_scores.numpy()
    with _timed(timings, "q_s"):
        scores = score_candidates(problem, x0, library)
    with _timed(timings, "checks_s"):
        checks = (checks_in_parts(problem.skeleton, problem.scene, actions, states, r_states, torch.get_num_threads())
                  if checked else {})
    return {"actions": actions, "states": states, "scores": scores, "rollout_scores": r_scores, "checks": checks}


@torch.no_grad()
def score_candidates(problem: ChainProblem, x0: torch.Tensor, library: SkillLibrary) -> np.ndarray:
    """Q(s, s') of every link of every candidate, (N, K)."""
    out = []
    for k, step in enumerate(problem.skeleton, start=1):
        s, s2 = problem.skill_states(x0, k)
        out.append(library.classifiers[step.primitive](s, s2))
    return torch.stack(out, dim=1).numpy()
