"""Sessions: a planning problem and its plan, saved as `sessions/NAME/session.json` + `trace.npz`.

`session.json` (schema-versioned) holds the scene, the skeleton, the plan parameters (gamma,
alpha, constraints, sampler, ...), the task it came from if any (its name, and the task itself, so a
task from a file comes back whole), the goal, and the chosen plan (actions, per-step scores); `trace.npz` holds the arrays (every candidate's actions, states and scores, the
ranking, the denoising trace when recorded and a search's lineage), read with `allow_pickle=False`. Loading checks
everything and raises `SessionError` naming what is wrong, so a corrupt file never replaces a
good state half-way.
"""

from __future__ import annotations

import json
import re
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsc.world import encoding as E
from gsc.world import predicates as P
from gsc.world.scene import Scene, SceneError
from gsc.world.tasks import Task, TaskError
from gsc.world.skeleton import Skeleton, SkeletonError, parse, to_json, validate

SCHEMA = 1
ARRAYS = ("candidate_actions", "candidate_states", "candidate_scores", "ranking")
CHECK = "check_"  # + a physical check's name: that check per candidate (N,), where the plan has them
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class SessionError(ValueError):
    pass


@dataclass
class Session:
    name: str
    scene: Scene
    skeleton: Skeleton
    params: dict  # PlanParams.to_json()
    task: str | None = None
    plan: dict[str, np.ndarray] | None = None  # ARRAYS (+ "trace"), as in gsc.planning.planner.Plan
    created: float = field(default_factory=time.time)
    task_spec: Task | None = None  # the task itself, where it came from one
    goal: tuple[str, ...] | None = None  # the goal predicates the problem is solved for

    def checks(self) -> dict[str, np.ndarray] | None:
        """The plan's physical checks per candidate by name, or None where it has none saved."""
        found = {k.removeprefix(CHECK): v for k, v in (self.plan or {}).items() if k.startswith(CHECK)}
        return found or None

    def chosen(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(actions (K, 4), scores (K,)) of the chosen candidate, or None before planning."""
        if self.plan is None:
            return None
        i = int(self.plan["ranking"][0])
        return self.plan["candidate_actions"][i], self.plan["candidate_scores"][i]


def from_plan(name: str, plan, task: str | None = None, task_spec: Task | None = None, goal=None) -> Session:
    """A Session of a gsc.planning.planner.Plan."""
    arrays = {k: getattr(plan, k) for k in ARRAYS}
    if plan.trace is not None:
        arrays["trace"] = plan.trace
    if plan.lineage is not None:
        arrays["lineage"] = plan.lineage
    arrays.update({CHECK + name: values for name, values in (plan.checks or {}).items()})
    return Session(name, plan.scene, plan.skeleton, plan.params.to_json(), task, arrays, task_spec=task_spec,
                   goal=None if goal is None else tuple(goal))


def check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise SessionError(f"session name {name!r}: use letters, digits, '_', '-' or '.', up to 64 characters")
    return name


def save(session: Session, root: str | Path = "sessions") -> Path:
    directory = Path(root) / check_name(session.name)
    directory.mkdir(parents=True, exist_ok=True)
    doc = {
        "schema": SCHEMA,
        "name": session.name,
        "created": session.created,
        "task": session.task,
        "scene": session.scene.to_json(),
        "skeleton": to_json(session.skeleton),
        "params": session.params,
        "task_spec": None if session.task_spec is None else session.task_spec.to_json(),
        "goal": None if session.goal is None else list(session.goal),
        "plan": None,
    }
    if session.plan is not None:
        actions, scores = session.chosen()
        doc["plan"] = {"actions": actions.tolist(), "scores": scores.tolist(), "candidates": int(len(session.plan["ranking"]))}
        tmp = directory / "trace.tmp.npz"
        np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in session.plan.items()})
        tmp.replace(directory / "trace.npz")
    tmp = directory / "session.tmp.json"
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(directory / "session.json")
    return directory


def load(path: str | Path) -> Session:
    """Read `path` (a session folder or its session.json); everything is checked before returning."""
    path = Path(path)
    directory = path if path.is_dir() else path.parent
    doc_path = directory / "session.json"
    try:
        doc = json.loads(doc_path.read_text())
    except FileNotFoundError:
        raise SessionError(f"{doc_path}: no such session") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SessionError(f"{doc_path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise SessionError(f"{doc_path}: expected a JSON object")
    if doc.get("schema") != SCHEMA:
        raise SessionError(f"{doc_path}: schema {doc.get('schema')!r} is not supported (this code reads {SCHEMA})")
    for key in ("name", "scene", "skeleton", "params"):
        if key not in doc:
            raise SessionError(f"{doc_path}: missing field {key!r}")
    try:
        scene = Scene.from_json(doc["scene"])
    except SceneError as e:
        raise SessionError(f"{doc_path}: scene.{e}") from None
    try:
        skeleton = parse(doc["skeleton"])
        validate(skeleton, scene)
    except SkeletonError as e:
        raise SessionError(f"{doc_path}: skeleton: {e}") from None
    if not isinstance(doc["params"], dict):
        raise SessionError(f"{doc_path}: params must be an object")
    try:
        spec = None if doc.get("task_spec") is None else Task.from_json(doc["task_spec"], "task_spec")
    except TaskError as e:
        raise SessionError(f"{doc_path}: {e}") from None
    goal = doc.get("goal")
    if goal is not None:
        if not isinstance(goal, list) or not all(isinstance(a, str) for a in goal):
            raise SessionError(f"{doc_path}: goal must be a list of predicates")
        try:
            P.failing(scene, goal)  # names predicates and objects the scene has
        except ValueError as e:
            raise SessionError(f"{doc_path}: goal: {e}") from None
    plan = _load_arrays(directory, doc, len(skeleton)) if doc.get("plan") is not None else None
    return Session(check_name(str(doc["name"])), scene, skeleton, doc["params"], doc.get("task"), plan, float(doc.get("created", 0.0)),
                   spec, None if goal is None else tuple(goal))


def _load_arrays(directory: Path, doc: dict, K: int) -> dict[str, np.ndarray]:
    path = directory / "trace.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise SessionError(f"{path}: the session has a plan but its arrays are missing") from None
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise SessionError(f"{path}: unreadable ({e})") from None
    missing = [k for k in ARRAYS if k not in arrays]
    if missing:
        raise SessionError(f"{path}: missing arrays {missing}")
    N = len(arrays["ranking"])
    expected = {"candidate_actions": (N, K, 4), "candidate_states": (N, K + 1, E.ROWS, E.F), "candidate_scores": (N, K), "ranking": (N,)}
    for k, shape in expected.items():
        if arrays[k].shape != shape:
            raise SessionError(f"{path}: {k} has shape {arrays[k].shape}, expected {shape}")
        if not np.all(np.isfinite(arrays[k])):
            raise SessionError(f"{path}: {k} holds non-finite values")
    if sorted(arrays["ranking"].tolist()) != list(range(N)):
        raise SessionError(f"{path}: ranking is not a permutation of the candidates")
    for k in (k for k in arrays if k.startswith(CHECK)):
        if arrays[k].shape != (N,) or not np.all((arrays[k] >= 0.0) & (arrays[k] <= 1.0)):
            raise SessionError(f"{path}: {k} must hold one fraction in [0, 1] per candidate ({N}), got shape {arrays[k].shape}")
    if "trace" in arrays and (arrays["trace"].ndim != 3 or arrays["trace"].shape[1] != N):
        raise SessionError(f"{path}: trace has shape {arrays['trace'].shape}, expected (steps, {N}, D)")
    if "lineage" in arrays:
        steps = arrays["trace"].shape[0] if "trace" in arrays else None
        lineage = arrays["lineage"]
        if (lineage.ndim != 2 or lineage.shape[1] != N or lineage.shape[0] != steps or lineage.dtype.kind not in "iu"
                or not np.all((lineage >= 0) & (lineage < N))):
            raise SessionError(f"{path}: lineage must be whole candidate indices in [0, {N}) of shape (trace steps, {N}), "
                               f"got {lineage.dtype} {lineage.shape}")
    return arrays


def list_sessions(root: str | Path = "sessions") -> list[str]:
    root = Path(root)
    return sorted(p.parent.name for p in root.glob("*/session.json")) if root.is_dir() else []
