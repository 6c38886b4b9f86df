"""Sessions in the studio: the state to and from `gsc.session` (session.json + trace.npz).

`read` checks everything a session could get wrong before anything is applied (the session
format's own checks, the plan parameters, the trace's width against the chain it claims), and
raises `SessionError`; only then does `apply` touch the state, so a corrupt file leaves the
current state as it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gsc import session as gs
from gsc.planning.planner import Plan, PlanningError, PlanParams
from gsc.session import Session, SessionError

from studio import state as S
from studio.chain import ChainSpec


@dataclass
class Loaded:
    session: Session
    params: PlanParams
    plan: Plan | None


def to_session(state: S.StudioState, name: str) -> Session:
    """The current problem and (chosen) plan as a Session; SessionError when it cannot be saved."""
    gs.check_name(name)
    if state.plan is not None:
        return gs.from_plan(name, S.chosen(state), state.task, state.source, state.goal)  # the chosen candidate first in the ranking
    ok, message, _ = S.skeleton_status(state)
    if not ok:
        raise SessionError(f"the skeleton is not valid, so it cannot be saved: {message}")
    try:
        params = S.plan_params(state)
    except PlanningError as e:
        raise SessionError(f"the parameters cannot be saved: {e}") from None
    return Session(name, state.scene, tuple(state.skeleton), params.to_json(), state.task, None, task_spec=state.source,
                   goal=tuple(state.goal))


def save(state: S.StudioState, name: str, root: str | Path) -> Path:
    return gs.save(to_session(state, name), root)


def read(path: str | Path) -> Loaded:
    """A session with everything checked; SessionError saying what is wrong."""
    session = gs.load(path)
    try:
        params = PlanParams.from_json(session.params)
    except (PlanningError, ValueError) as e:
        raise SessionError(f"{path}: params: {e}") from None
    plan = None
    if session.plan is not None:
        plan = Plan.from_arrays(session.scene, session.skeleton, params, session.plan, session.checks())
        if plan.trace is not None:
            dim = ChainSpec.of(session.scene, session.skeleton).layout.dim
            if plan.trace.shape[2] != dim:
                raise SessionError(f"{path}: trace has chains of width {plan.trace.shape[2]}, the skeleton's chain is {dim} wide")
    return Loaded(session, params, plan)


def apply(state: S.StudioState, loaded: Loaded) -> None:
    """Make the state the loaded session's (scene, skeleton, parameters, constraints, plan, trace), its task
    (the one it carries, else the one the studio knows by its name) and its goal (else the task's)."""
    s = loaded.session
    source = s.task_spec or state.known.get(s.task)
    if source is not None:
        state.known[source.name] = source
    state.scene, state.source, state.skeleton = s.scene, source, list(s.skeleton)
    state.goal = list(s.goal) if s.goal is not None else list(source.goal) if source is not None else []
    state.custom = state.source is None or tuple(s.skeleton) != tuple(state.source.steps)
    state.start_scene, state.focus, state.failure = None, None, None
    S.apply_params(state, loaded.params)
    if loaded.plan is not None:
        S.finish_plan(state, loaded.plan)
    else:
        state.plan, state.trace, state.step, state.rank = None, None, 0, 0


def default_name(state: S.StudioState) -> str:
    base = (state.task or "custom").replace("/", "-")
    return f"{base}_seed{state.seed}"
