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
from gsc.world import predicates as P
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.skeleton import SkeletonError, Step, validate
from gsc.world.tasks import HELDOUT, TASKS, Task

from studio.chain import ChainSpec, parse_ranks
from studio.failures import Failure


@dataclass
class ConstraintEntry:
    spec: dict  # the JSON spec as edited
    error: str | None = None  # why it cannot be used, or None


_TRACES = itertools.count()
SEED_LIMIT = 2**32  # seeds are 32-bit: an evaluation's trial seeds (gsc.eval.evaluate.trial_seed) are too


@dataclass
class Trace:
    """What the player plays: denoised chains per sampler step (noise to clean), growing while sampling runs."""

    spec: ChainSpec
    frames: list[np.ndarray]  # each (N, D), in sampler order; a finished plan's last frame is its clean result
    ranking: np.ndarray | None = None  # candidate indices best first, once the plan is ranked
    lineage: np.ndarray | None = None  # (steps, N) a search's: the candidate at the step before each came from
    live: bool = True
    serial: int = field(default_factory=lambda: next(_TRACES))  # names this trace for caches (ids get reused)


@dataclass
class StudioState:
    scene: Scene
    source: Task | None  # the task the scene, skeleton and goal came from (None: a custom problem)
    seed: int  # the scene's sampling seed
    skeleton: list[Step]
    goal: list[str] = field(default_factory=list)  # the goal predicates as edited ("on(yellow_box, rack)")
    custom: bool = False  # the skeleton was edited away from the task's
    params: PlanParams = field(default_factory=PlanParams)  # the Parameters tab; constraints as the entries below when they parse
    sampler_seed: int = 0  # drives the sampler's noise (not a planner parameter)
    constraints: list[ConstraintEntry] = field(default_factory=list)  # the constraints as edited, with their errors
    known: dict[str, Task] = field(default_factory=lambda: {**TASKS, **HELDOUT})  # the tasks by name (task files loaded added)
    plan: Plan | None = None
    rank: int = 0  # which candidate (by rank) is the chosen plan
    trace: Trace | None = None
    shown: str = "1-4"  # ranks the player shows
    step: int = 0  # the player's sampler step
    start_scene: Scene | None = None  # the scene before the last simulation, to go back to
    focus: int | None = None  # the one step of the chain the player draws (None: every step)
    failure: Failure | None = None  # the step the last run failed at, drawn in the scene

    @property
    def task(self) -> str | None:
        return self.source.name if self.source is not None else None


def resized(values: list[float], n: int, fill: float) -> list[float]:
    return list(values[:n]) + [fill] * max(0, n - len(values))


def new_state(task: Task, seed: int, scene: Scene, params: PlanParams | None = None) -> StudioState:
    """A state on `task`'s scene (drawn with `seed`), its skeleton and goal, planning with `params` (the full preset)."""
    state = StudioState(scene=scene, source=task, seed=seed, skeleton=list(task.steps), goal=list(task.goal))
    state.known[task.name] = task
    apply_params(state, params or PlanParams())
    return state


# --- task and skeleton ----------------------------------------------------------------------------


def select_task(state: StudioState, task: Task, seed: int, scene: Scene) -> None:
    """Switch to `task` with the scene sampled by `seed` (already settled by the caller)."""
    state.source, state.seed, state.scene = task, int(seed), scene
    state.known[task.name] = task
    state.skeleton, state.goal, state.custom = list(task.steps), list(task.goal), False
    state.start_scene = None
    skeleton_changed(state)


def known_task(state: StudioState, name: str) -> Task:
    if name not in state.known:
        raise KeyError(f"unknown task {name!r} (known: {', '.join(state.known)}; or load a task file)")
    return state.known[name]


def set_scene(state: StudioState, scene: Scene) -> None:
    state.scene = scene


def skeleton_changed(state: StudioState) -> None:
    """Per-link gammas follow the skeleton's length."""
    p = state.params
    if p.gammas is not None and len(p.gammas) != len(state.skeleton):
        state.params = dataclasses.replace(p, gammas=tuple(resized(list(p.gammas), len(state.skeleton), p.gamma)))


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


def pick_args(options: list[list[str]], args) -> tuple[str, ...]:
    """One value per argument: the given one where it is offered and not taken yet, else the first free option."""
    chosen: list[str] = []
    for i, opts in enumerate(options):
        want = args[i] if i < len(args) else None
        free = [o for o in opts if o not in chosen]
        chosen.append(want if want in free else (free[0] if free else (opts[0] if opts else "")))
    return tuple(chosen)


def make_step(scene: Scene, primitive: str, args=()) -> Step:
    """A step of `primitive` keeping the given args where they still fit, else the first that does."""
    if primitive not in PRIMITIVES:
        raise KeyError(f"unknown primitive {primitive!r} (known: {', '.join(PRIMITIVES)})")
    return Step(primitive, pick_args(arg_options(scene, primitive), args))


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


def _source(state: StudioState, what: str) -> Task:
    if state.source is None:
        raise KeyError(f"this problem came from no task: there is no {what} to go back to")
    return state.source


def reset_skeleton(state: StudioState) -> None:
    """Back to the task's own skeleton (the scene stays as it is)."""
    state.skeleton, state.custom = list(_source(state, "skeleton").steps), False
    skeleton_changed(state)


# --- goal and predicates --------------------------------------------------------------------------


def predicate_arity(name: str) -> int:
    return P.PREDICATES[name].__code__.co_argcount - 1


def goal_options(scene: Scene, predicate: str) -> list[list[str]]:
    """The objects each argument of `predicate` may name: the scene's objects, and the table after the first."""
    names = list(scene.names)
    return [names if j == 0 else [*names, O.TABLE] for j in range(predicate_arity(predicate))]


def make_goal(scene: Scene, predicate: str, args=(), negated: bool = False) -> str:
    """A goal atom of `predicate` keeping the given args where they still fit, else the first that do."""
    if predicate not in P.PREDICATES:
        raise KeyError(f"unknown predicate {predicate!r} (known: {', '.join(P.PREDICATES)})")
    atom = f"{predicate}({', '.join(pick_args(goal_options(scene, predicate), args))})"
    return f"not {atom}" if negated else atom


def add_goal(state: StudioState, predicate: str = "on") -> None:
    state.goal.append(make_goal(state.scene, predicate))


def set_goal(state: StudioState, index: int, predicate: str, args, negated: bool = False) -> None:
    state.goal[index] = make_goal(state.scene, predicate, tuple(args), negated)


def remove_goal(state: StudioState, index: int) -> None:
    del state.goal[index]


def reset_goal(state: StudioState) -> None:
    state.goal = list(_source(state, "goal").goal)


def atom_status(scene: Scene, atom: str) -> tuple[str | None, bool | None]:
    """(why the atom cannot be judged on this scene or None, whether it holds now or None)."""
    try:
        _, _, args = P.parse(atom)
        twice = [a for a in args if args.count(a) > 1]
        if twice:
            return f"{atom!r} names {twice[0]!r} twice", None
        return None, P.holds(scene, atom)
    except ValueError as e:
        return str(e), None


def goal_status(state: StudioState) -> tuple[bool, str]:
    """(usable, message) for the goal as a whole, checked live like the skeleton."""
    if not state.goal:
        return False, "no goal predicates: add one (success is judged by them)"
    for i, atom in enumerate(state.goal):
        error, _ = atom_status(state.scene, atom)
        if error:
            return False, f"goal {i + 1}: {error}"
    held = sum(atom_status(state.scene, a)[1] for a in state.goal)
    return True, f"{len(state.goal)} predicate{'s' if len(state.goal) != 1 else ''}, {held} holding now"


def scene_relations(scene: Scene) -> list[str]:
    """What holds between the scene's objects now: in hand, on another object or the table's rack, under the rack."""
    out = [f"inhand({scene.held})"] if scene.held else []
    for a in scene.names:
        for b in scene.names:
            if a != b and P.on(scene, a, b):
                out.append(f"on({a}, {b})")
            if a != b and scene.get(b).kind == "rack" and P.under(scene, a, b):
                out.append(f"under({a}, {b})")
    return out


def initial_predicates(state: StudioState) -> list[str]:
    """The initial predicates a saved task carries: its task's, or for a custom scene the workspace and
    clearance predicates that hold now (each object drawn from the workspace)."""
    if state.source is not None:
        return [a for a in state.source.initial if all(state.scene.has(x) for x in P.parse(a)[2])]
    return [atom for name in state.scene.names for atom in (f"inworkspace({name})", f"free({name})")
            if P.holds(state.scene, atom)]


def predicates_of_interest(state: StudioState) -> list[tuple[str, str, bool | None]]:
    """(group, atom, holds now or None where it cannot be judged): the task's initial predicates, the goal,
    and the relations between objects that hold now."""
    rows = [("initial", a, atom_status(state.scene, a)[1]) for a in initial_predicates(state)]
    rows += [("goal", a, atom_status(state.scene, a)[1]) for a in state.goal]
    rows += [("now", a, True) for a in scene_relations(state.scene)]
    return rows


# --- parameters -----------------------------------------------------------------------------------

PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(PlanParams))


def set_params(state: StudioState, **changes) -> None:
    """Set PlanParams fields by `dataclasses.replace` (the planner's checks apply: PlanningError). Switching
    the sampler moves the steps to its default, and a step count equal to the sampler's default is that default."""
    unknown = sorted(set(changes) - set(PARAM_FIELDS))
    if unknown:
        raise PlanningError(f"unknown plan parameter(s) {', '.join(map(repr, unknown))} (known: {', '.join(PARAM_FIELDS)})")
    if "constraints" in changes:
        return apply_params(state, dataclasses.replace(state.params, **changes))
    if changes.get("sampler", state.params.sampler) != state.params.sampler:
        changes.setdefault("steps", None)
    params = dataclasses.replace(state.params, **changes)
    if params.steps == DEFAULT_STEPS[params.sampler]:
        params = dataclasses.replace(params, steps=None)
    state.params = params


def set_per_link(state: StudioState, on: bool) -> None:
    """Per-link gammas on (each link starts at the global gamma) or off (the global gamma everywhere)."""
    p = state.params
    if on and p.gammas is None:
        state.params = dataclasses.replace(p, gammas=(p.gamma,) * len(state.skeleton))
    elif not on:
        state.params = dataclasses.replace(p, gammas=None)


def set_link_gamma(state: StudioState, k: int, gamma: float) -> None:
    gammas = state.params.link_gammas(len(state.skeleton))
    gammas[k] = gamma
    state.params = dataclasses.replace(state.params, gammas=tuple(gammas))


def set_sampler_seed(state: StudioState, seed: int) -> None:
    if not (isinstance(seed, int) and 0 <= seed < SEED_LIMIT):
        raise PlanningError(f"the sampler seed must be a whole number in [0, 2^32), got {seed!r}")
    state.sampler_seed = seed


def apply_preset(state: StudioState, name: str) -> None:
    """Every field from the preset `name` (PlanParams.preset), the constraints panel included."""
    apply_params(state, PlanParams.preset(name))


def preset_name(state: StudioState) -> str:
    """The preset the Parameters tab holds ("paper", "full"), or "custom" (also while a constraint does not parse)."""
    return "custom" if _unparsed(state) else state.params.preset_name()


def plan_params(state: StudioState) -> PlanParams:
    """The planner's parameters (the trace recorded for the player); PlanningError naming what is wrong."""
    bad = [(i, c.error) for i, c in enumerate(state.constraints) if c.error]
    if bad:
        i, why = bad[0]
        raise PlanningError(f"constraint {i + 1}: {why}")
    return dataclasses.replace(state.params, constraints=tuple(dict(c.spec) for c in state.constraints), trace=True)


def apply_params(state: StudioState, params: PlanParams) -> None:
    """Hold `params` (a preset, a session's) and rebuild the constraint entries from its constraints."""
    state.params = params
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


def _unparsed(state: StudioState) -> bool:
    """Does any constraint entry fail the library's own parse (so the params cannot hold it)?"""
    try:
        for c in state.constraints:
            Constraint.from_json(c.spec)
    except ValueError:
        return True
    return False


def _constraints_changed(state: StudioState) -> None:
    """The params hold the entries' specs whenever they all parse (the scene-dependent checks are the entries')."""
    if not _unparsed(state):
        state.params = dataclasses.replace(state.params, constraints=tuple(dict(c.spec) for c in state.constraints))


def recheck_constraints(state: StudioState) -> None:
    for c in state.constraints:
        c.error = check_constraint(c.spec, state.scene, state.skeleton) if state.skeleton else "the skeleton is empty"
    _constraints_changed(state)


def add_constraint(state: StudioState, kind: str) -> ConstraintEntry:
    entry = ConstraintEntry(default_constraint(kind, state.scene, state.skeleton))
    state.constraints.append(entry)
    recheck_constraints(state)
    return entry


def remove_constraint(state: StudioState, index: int) -> None:
    del state.constraints[index]
    _constraints_changed(state)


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
    _constraints_changed(state)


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
    state.trace = Trace(spec, frames, np.asarray(plan.ranking), plan.lineage, live=False)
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
