"""The studio's state, one dataclass, and the plain functions the panels call on it.

Nothing here knows about viser: every GUI callback reads its handles' values and calls one of
these functions (tested without a browser), then the panels redraw from the state.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import typing
from dataclasses import dataclass, field

import numpy as np

from gsc.planning.constraints import Constraint
from gsc.planning.planner import DEFAULT_STEPS, Plan, PlanningError, PlanParams
from gsc.planning.problem import TableChainView, build
from gsc.world import objects as O
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.skeleton import SkeletonError, Step, validate
from gsc.world.tasks import TASKS

from studio.chain import ChainSpec, parse_ranks


@dataclass
class Settings:
    """The Parameters panel: what `PlanParams` is built from (the seed drives the sampler's noise)."""

    gamma: float = 0.5
    per_link: bool = False
    gammas: list[float] = field(default_factory=list)  # one per link, used when per_link
    alpha: float = 1.0
    sampler: str = "fast"
    steps: int = DEFAULT_STEPS["fast"]
    candidates: int = 32
    rounds: int = 1  # batches of candidates drawn at most, until one passes every check (PlanParams.rounds)
    corrector: int = 0
    start_guidance: float = 0.0  # classifier-free guidance on the start state (PlanParams.start_guidance)
    refine: int = 0  # Adam steps on the drawn actions towards the constraints (PlanParams.refine)
    places_from_states: bool = True  # PlanParams.places_from_states
    seed: int = 0


@dataclass
class ConstraintEntry:
    spec: dict  # the JSON spec as edited
    error: str | None = None  # why it cannot be used, or None


_TRACES = itertools.count()


@dataclass
class Trace:
    """What the player plays: denoised chains per sampler step (noise to clean), growing while sampling runs."""

    spec: ChainSpec
    frames: list[np.ndarray]  # each (N, D), in sampler order; a finished plan's last frame is its clean result
    ranking: np.ndarray | None = None  # candidate indices best first, once the plan is ranked
    live: bool = True
    serial: int = field(default_factory=lambda: next(_TRACES))  # names this trace for caches (ids get reused)


@dataclass
class StudioState:
    scene: Scene
    task: str | None  # the task the scene and skeleton came from (None: a custom problem)
    seed: int  # the scene's sampling seed
    skeleton: list[Step]
    custom: bool = False  # the skeleton was edited away from the task's
    settings: Settings = field(default_factory=Settings)
    constraints: list[ConstraintEntry] = field(default_factory=list)
    plan: Plan | None = None
    rank: int = 0  # which candidate (by rank) is the chosen plan
    trace: Trace | None = None
    shown: str = "1-4"  # ranks the player shows
    step: int = 0  # the player's sampler step
    start_scene: Scene | None = None  # the scene before the last simulation, to go back to

    def __post_init__(self):
        self.settings.gammas = resized(self.settings.gammas, len(self.skeleton), self.settings.gamma)


def resized(values: list[float], n: int, fill: float) -> list[float]:
    return list(values[:n]) + [fill] * max(0, n - len(values))


def new_state(task: str, seed: int, scene: Scene) -> StudioState:
    return StudioState(scene=scene, task=task, seed=seed, skeleton=list(TASKS[task].steps))


# --- task and skeleton ----------------------------------------------------------------------------


def select_task(state: StudioState, task: str, seed: int, scene: Scene) -> None:
    """Switch to `task` with the scene sampled by `seed` (already settled by the caller)."""
    if task not in TASKS:
        raise KeyError(f"unknown task {task!r}")
    state.task, state.seed, state.scene = task, int(seed), scene
    state.skeleton, state.custom = list(TASKS[task].steps), False
    state.start_scene = None
    skeleton_changed(state)


def set_scene(state: StudioState, scene: Scene) -> None:
    state.scene = scene


def skeleton_changed(state: StudioState) -> None:
    state.settings.gammas = resized(state.settings.gammas, len(state.skeleton), state.settings.gamma)


def skeleton_status(state: StudioState) -> tuple[bool, str, int | None]:
    """(valid, message, index of the first bad step or None), from the validator."""
    try:
        validate(state.skeleton, state.scene)
    except SkeletonError as e:
        return False, str(e), e.index
    n = len(state.skeleton)
    return True, f"{n} step{'s' if n != 1 else ''}, valid for this scene", None


def arg_options(scene: Scene, primitive: str) -> list[list[str]]:
    """The objects each argument of `primitive` may name (by kind), the table included."""
    kinds = {O.TABLE: "table", **{o.name: o.kind for o in scene.objects}}
    return [[n for n, k in kinds.items() if k in allowed] for allowed in PRIMITIVES[primitive].arg_kinds]


def make_step(scene: Scene, primitive: str, args=()) -> Step:
    """A step of `primitive` keeping the given args where they still fit, else the first that does."""
    if primitive not in PRIMITIVES:
        raise KeyError(f"unknown primitive {primitive!r} (known: {', '.join(PRIMITIVES)})")
    options = arg_options(scene, primitive)
    chosen: list[str] = []
    for i, opts in enumerate(options):
        want = args[i] if i < len(args) else None
        free = [o for o in opts if o not in chosen]
        chosen.append(want if want in free else (free[0] if free else (opts[0] if opts else "")))
    return Step(primitive, tuple(chosen))


def _edited(state: StudioState) -> None:
    state.custom = True
    skeleton_changed(state)


def add_step(state: StudioState, primitive: str = "pick", after: int | None = None) -> None:
    at = len(state.skeleton) if after is None else after + 1
    state.skeleton.insert(at, make_step(state.scene, primitive))
    _edited(state)


def remove_step(state: StudioState, index: int) -> None:
    del state.skeleton[index]
    _edited(state)


def move_step(state: StudioState, index: int, delta: int) -> None:
    j = index + delta
    if 0 <= j < len(state.skeleton):
        state.skeleton[index], state.skeleton[j] = state.skeleton[j], state.skeleton[index]
        _edited(state)


def set_step(state: StudioState, index: int, primitive: str, args) -> None:
    state.skeleton[index] = make_step(state.scene, primitive, tuple(args))
    _edited(state)


def reset_skeleton(state: StudioState) -> None:
    """Back to the task's own skeleton (the scene stays as it is)."""
    if state.task is None:
        raise KeyError("this problem came from no task: there is no skeleton to go back to")
    state.skeleton, state.custom = list(TASKS[state.task].steps), False
    skeleton_changed(state)


# --- parameters -----------------------------------------------------------------------------------


def set_sampler(state: StudioState, sampler: str) -> None:
    """Switching the sampler also moves the step count to that sampler's default."""
    if sampler not in DEFAULT_STEPS:
        raise PlanningError(f"sampler must be one of {sorted(DEFAULT_STEPS)}, got {sampler!r}")
    state.settings.sampler, state.settings.steps = sampler, DEFAULT_STEPS[sampler]


def plan_params(state: StudioState) -> PlanParams:
    """The planner's parameters from the panels; PlanningError naming what is wrong."""
    s = state.settings
    bad = [(i, c.error) for i, c in enumerate(state.constraints) if c.error]
    if bad:
        i, why = bad[0]
        raise PlanningError(f"constraint {i + 1}: {why}")
    gammas = tuple(s.gammas[: len(state.skeleton)]) if s.per_link else None
    return PlanParams(
        gamma=float(s.gamma), gammas=gammas, alpha=float(s.alpha), constraints=tuple(dict(c.spec) for c in state.constraints),
        sampler=s.sampler, steps=int(s.steps), corrector=int(s.corrector), candidates=int(s.candidates), rounds=int(s.rounds),
        refine=int(s.refine), start_guidance=float(s.start_guidance),
        places_from_states=bool(s.places_from_states), trace=True,
    )


def apply_params(state: StudioState, params: PlanParams) -> None:
    """Fill the panels from saved parameters (a session)."""
    K = len(state.skeleton)
    state.settings = Settings(
        gamma=params.gamma, per_link=params.gammas is not None, gammas=resized(list(params.gammas or ()), K, params.gamma),
        alpha=params.alpha, sampler=params.sampler, steps=params.num_steps, candidates=params.candidates,
        rounds=params.rounds, corrector=params.corrector, start_guidance=params.start_guidance, refine=params.refine,
        places_from_states=params.places_from_states, seed=state.settings.seed,
    )
    state.constraints = [ConstraintEntry(dict(c)) for c in params.constraints]
    recheck_constraints(state)


# --- constraints ----------------------------------------------------------------------------------

CONSTRAINT_KINDS = tuple(sorted(Constraint.registry))


def constraint_fields(kind: str) -> list[tuple[str, object]]:
    """(name, type hint) of a constraint kind's fields, in declaration order."""
    spec = Constraint.registry[kind]
    hints = typing.get_type_hints(spec)
    return [(f.name, hints[f.name]) for f in dataclasses.fields(spec)]


def default_constraint(kind: str, scene: Scene, skeleton) -> dict:
    """A sensible starting spec of `kind` for this scene and skeleton."""
    names = list(scene.names)
    last_args = [a for s in skeleton for a in s.args if a != O.TABLE]
    obj = last_args[-1] if last_args else (names[0] if names else O.TABLE)
    x, y = (scene.get(obj).pose.position[:2] if scene.has(obj) and obj != O.TABLE else (0.5, 0.0))
    if kind == "spread_placements":
        return {"kind": kind, "weight": 1.0}
    if kind == "clear_places":
        return {"kind": kind, "min_distance": 0.03, "weight": 100.0}
    if kind == "inside_region":
        return {"kind": kind, "node": -1, "obj": obj, "low": [0.40, -0.15], "high": [0.60, 0.15], "weight": 1.0}
    if kind == "keep_away":
        other = next((n for n in names if n != obj), None)
        if other is None:
            return {"kind": kind, "node": -1, "obj": obj, "min_distance": 0.1, "low": [0.45, -0.05], "high": [0.55, 0.05]}
        return {"kind": kind, "node": -1, "obj": obj, "other": other, "min_distance": 0.15, "weight": 1.0}
    if kind == "pin":
        return {"kind": kind, "node": -1, "obj": obj, "value": [round(float(x), 3), round(float(y), 3)], "scale": 0.02, "weight": 1.0}
    raise KeyError(f"unknown constraint kind {kind!r} (known: {', '.join(CONSTRAINT_KINDS)})")


def check_constraint(spec: dict, scene: Scene, skeleton) -> str | None:
    """Why the spec cannot be used with this scene and skeleton, or None: the library's own parse
    (naming the field), the objects and nodes it names, and one evaluation on the known start."""
    try:
        c = Constraint.from_json(spec)
    except ValueError as e:
        return str(e)
    for key in ("obj", "other"):
        name = getattr(c, key, None)
        if name is not None and name not in scene.names:
            return f"field {key!r}: no object named {name!r} in the scene"
    try:
        problem = build(scene, skeleton, [0.5] * len(skeleton))
    except (SkeletonError, ValueError) as e:
        return f"the skeleton is not valid ({e})"
    node = getattr(c, "node", None)
    K = problem.num_links
    if node is not None and not -(K + 1) <= node <= K:
        return f"field 'node': {node} is not a state of this {K}-step chain (0..{K}, or negative from the end)"
    try:
        c.log_likelihood(TableChainView(problem, problem.known.values[None]))
    except (ValueError, IndexError) as e:
        return str(e)
    return None


def recheck_constraints(state: StudioState) -> None:
    for c in state.constraints:
        c.error = check_constraint(c.spec, state.scene, state.skeleton) if state.skeleton else "the skeleton is empty"


def add_constraint(state: StudioState, kind: str) -> ConstraintEntry:
    entry = ConstraintEntry(default_constraint(kind, state.scene, state.skeleton))
    state.constraints.append(entry)
    recheck_constraints(state)
    return entry


def remove_constraint(state: StudioState, index: int) -> None:
    del state.constraints[index]


def field_text(value) -> str:
    """A field's value as the text the constraint panel shows."""
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        return ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def parse_field_text(hint, text: str):
    """Text typed into a constraint field -> the JSON value for its type hint (empty: None where allowed)."""
    text = text.strip()
    optional = isinstance(hint, type(int | None)) and type(None) in typing.get_args(hint)
    if optional:
        if text == "":
            return None
        (hint,) = [h for h in typing.get_args(hint) if h is not type(None)]
    if typing.get_origin(hint) is tuple:
        (item,) = {h for h in typing.get_args(hint) if h is not Ellipsis}
        return [parse_field_text(item, t) for t in text.split(",") if t.strip()]
    if hint is int:
        return int(text)
    if hint is float:
        v = float(text)
        if not math.isfinite(v):
            raise ValueError(f"{text!r} is not a finite number")
        return v
    return text


def set_constraint_field(state: StudioState, index: int, name: str, text: str) -> None:
    """Set one field from its text; a value that does not parse is kept as the error of the entry."""
    entry = state.constraints[index]
    hints = dict(constraint_fields(entry.spec["kind"]))
    try:
        value = parse_field_text(hints[name], text)
    except ValueError:
        entry.error = f"field {name!r}: {text!r} is not a valid {field_text_kind(hints[name])}"
        return
    if value is None:
        entry.spec.pop(name, None)
    else:
        entry.spec[name] = value
    entry.error = check_constraint(entry.spec, state.scene, state.skeleton)


def field_text_kind(hint) -> str:
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple or any(typing.get_origin(a) is tuple for a in args):
        return "list of numbers like 0.4, -0.2"
    if int in (hint, *args):
        return "whole number"
    return "number"


# --- plan and player ------------------------------------------------------------------------------


def finish_plan(state: StudioState, plan: Plan) -> None:
    """Keep a finished plan; the player gets its trace plus the clean result as the last frame."""
    spec = ChainSpec.of(plan.scene, plan.skeleton)
    frames = list(plan.trace) if plan.trace is not None else []
    frames.append(spec.flat(plan.candidate_states, plan.candidate_actions))
    state.plan, state.rank = plan, 0
    state.trace = Trace(spec, frames, np.asarray(plan.ranking), live=False)
    state.step = len(frames) - 1


def shown_candidates(state: StudioState) -> list[int]:
    """Candidate indices the player draws: the shown ranks mapped through the ranking (while sampling
    runs there is no ranking yet: the first candidates)."""
    trace = state.trace
    if trace is None or not trace.frames:
        return []
    n = trace.frames[0].shape[0]
    try:
        ranks = parse_ranks(state.shown, n)
    except ValueError:  # more ranks than this plan has candidates: those it has (at least the best)
        try:
            ranks = [r for r in parse_ranks(state.shown, 1 << 20) if r < n] or [0]
        except ValueError:
            ranks = [0]
    return [int(trace.ranking[r]) for r in ranks] if trace.ranking is not None else ranks


def chosen(state: StudioState) -> Plan:
    """The chosen candidate as a plan; PlanningError before there is one."""
    if state.plan is None:
        raise PlanningError("there is no plan yet: press Plan first")
    return state.plan.candidate(state.rank)


def candidate_rows(plan: Plan, limit: int = 8) -> list[tuple[int, int, float, list[float], list[str] | None]]:
    """(rank, candidate index, product of Q, Q per step, the physical checks it does not pass in
    full or None where the plan does not say) of the best `limit` candidates."""
    rows = []
    for r, i in enumerate(plan.ranking[:limit]):
        q = plan.candidate_scores[int(i)]
        failed = None if plan.checks is None else [name for name, v in plan.checks.items() if v[int(i)] < 1.0]
        rows.append((r, int(i), float(np.prod(q)), [float(v) for v in q], failed))
    return rows
