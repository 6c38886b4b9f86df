"""Tasks as data: the paper's ten (`assets/tasks/*.json`), the held-out skeleton suite
(`assets/tasks/heldout/*.json`), and any other task file, with a seeded scene sampler.

A task names its objects with the region each is drawn from, the predicates a sampled scene must
satisfy (rejection sampling draws until they all hold), the skeleton, and the goal predicates that
decide success after execution. `load_task` reads a file and refuses a malformed one with a
`TaskError` that names the file and the field; `check_task` also draws a scene and validates the
skeleton on it, so a task whose initial predicates no scene meets is refused before anything runs.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.layout import REGIONS, RACK_REGIONS, SamplingError, sample_layout
from gsc.world.scene import Scene
from gsc.world.skeleton import Skeleton, SkeletonError, parse, validate

TASK_ROOT = Path(__file__).resolve().parents[2] / "assets" / "tasks"
FIELDS = ("name", "description", "objects", "initial", "skeleton", "goal")
_NAME = re.compile(r"^[a-z0-9][a-z0-9_\-]*(/[a-z0-9_\-]+)*$")


class TaskError(ValueError):
    """A task that cannot be used, naming where (file and field) and why."""


@dataclass(frozen=True)
class Task:
    name: str
    description: str
    objects: tuple[tuple[str, str], ...]  # (object, region), placed in this order
    initial: tuple[str, ...]
    skeleton: tuple[str, ...]
    goal: tuple[str, ...]

    @property
    def steps(self) -> Skeleton:
        return parse(self.skeleton)

    def to_json(self) -> dict:
        return {"name": self.name, "description": self.description,
                "objects": [{"name": o, "region": r} for o, r in self.objects],
                "initial": list(self.initial), "skeleton": list(self.skeleton), "goal": list(self.goal)}

    @staticmethod
    def from_json(data, where: str = "task") -> "Task":
        """A Task from its JSON object; TaskError naming `where` and the field for anything malformed."""
        if not isinstance(data, dict):
            raise TaskError(f"{where}: expected a JSON object with the fields {', '.join(FIELDS)}")
        unknown = sorted(set(data) - set(FIELDS))
        if unknown:
            raise TaskError(f"{where}: unknown field(s) {', '.join(map(repr, unknown))} (known: {', '.join(FIELDS)})")
        missing = [k for k in FIELDS if k not in data and k != "description"]
        if missing:
            raise TaskError(f"{where}: missing field(s) {', '.join(map(repr, missing))}")
        name, description = data["name"], data.get("description", "")
        if not isinstance(name, str) or not _NAME.match(name):
            raise TaskError(f"{where}.name: {name!r} is not a task name (lower-case letters, digits, '_', '-', parts joined by '/')")
        if not isinstance(description, str):
            raise TaskError(f"{where}.description: must be a string")
        objects = _objects(data["objects"], f"{where}.objects")
        names = {o for o, _ in objects} | {O.TABLE}
        initial = _atoms(data["initial"], names, f"{where}.initial")
        goal = _atoms(data["goal"], names, f"{where}.goal")
        skeleton = _skeleton(data["skeleton"], names, f"{where}.skeleton")
        return Task(name, description, objects, initial, skeleton, goal)


def _strings(value, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise TaskError(f"{where}: must be a list of strings")
    return value


def _objects(value, where: str) -> tuple[tuple[str, str], ...]:
    if not isinstance(value, list) or not value:
        raise TaskError(f"{where}: must be a non-empty list of {{\"name\": ..., \"region\": ...}}")
    out: list[tuple[str, str]] = []
    for i, entry in enumerate(value):
        at = f"{where}[{i}]"
        if not isinstance(entry, dict) or set(entry) != {"name", "region"}:
            raise TaskError(f"{at}: must be an object with exactly the fields 'name' and 'region'")
        name, region = entry["name"], entry["region"]
        try:
            O.catalogue_kind(name)
        except (KeyError, TypeError):
            raise TaskError(f"{at}.name: unknown object {name!r} (known: {', '.join(O.catalogue_names())})") from None
        if name in (o for o, _ in out):
            raise TaskError(f"{at}.name: {name!r} is listed twice")
        if region not in REGIONS:
            raise TaskError(f"{at}.region: unknown region {region!r} (known: {', '.join(REGIONS)})")
        if region in RACK_REGIONS and not any(O.catalogue_kind(o) == "rack" for o, _ in out):
            raise TaskError(f"{at}.region: {region!r} needs the rack listed before {name!r}")
        out.append((name, region))
    return tuple(out)


def _atoms(value, names: set[str], where: str) -> tuple[str, ...]:
    atoms = _strings(value, where)
    for i, atom in enumerate(atoms):
        try:
            _, _, args = P.parse(atom)
        except ValueError as e:
            raise TaskError(f"{where}[{i}]: {e}") from None
        for a in args:
            if a not in names:
                raise TaskError(f"{where}[{i}]: {atom!r} names {a!r}, which is not one of the task's objects")
    return tuple(atoms)


def _skeleton(value, names: set[str], where: str) -> tuple[str, ...]:
    steps = _strings(value, where)
    if not steps:
        raise TaskError(f"{where}: the skeleton is empty")
    try:
        parsed = parse(steps)
    except SkeletonError as e:
        raise TaskError(f"{where}[{e.index}]: {e.reason}") from None
    for i, step in enumerate(parsed):
        for a in step.args:
            if a not in names:
                raise TaskError(f"{where}[{i}]: {step} names {a!r}, which is not one of the task's objects")
    return tuple(str(s) for s in parsed)


def dumps(task: Task) -> str:
    """The task file's text: one line per field, one per object (diffs stay readable)."""
    doc = task.to_json()
    lines = []
    for key in FIELDS:
        if key == "objects":
            inner = ",\n".join(f"  {json.dumps(o)}" for o in doc[key])
            lines.append(f' "{key}": [\n{inner}\n ]')
        else:
            lines.append(f' "{key}": {json.dumps(doc[key])}')
    return "{\n" + ",\n".join(lines) + "\n}\n"


def read_task(path: str | Path) -> Task:
    """The task in the file at `path` (fields checked, nothing sampled); TaskError naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise TaskError(f"{path}: no such task file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise TaskError(f"{path}: unreadable ({e})") from None
    except json.JSONDecodeError as e:
        raise TaskError(f"{path}: not valid JSON ({e})") from None
    return Task.from_json(data, str(path))


def check_task(task: Task, seed: int = 0, where: str | None = None) -> Scene:
    """A scene of the task drawn with `seed`, the skeleton validated on it; TaskError where the initial
    predicates cannot be met or the skeleton cannot run from them."""
    where = where or task.name
    try:
        scene = sample_scene(task, seed)
    except SamplingError as e:
        raise TaskError(f"{where}.initial: no scene met the initial predicates and regions ({e})") from None
    try:
        validate(task.skeleton, scene)
    except SkeletonError as e:
        at = f"[{e.index}]" if e.index is not None else ""
        raise TaskError(f"{where}.skeleton{at}: {e.reason}") from None
    return scene


def load_task(path: str | Path) -> Task:
    """A task file read and checked (`read_task`, then `check_task`): what `--task-file` takes."""
    task = read_task(path)
    check_task(task, where=str(path))
    return task


def _load_dir(directory: Path) -> dict[str, Task]:
    tasks = [read_task(p) for p in sorted(directory.glob("*.json"))]
    return {t.name: t for t in tasks}


_ORDER = ("hook_reach", "constrained_packing", "rearrangement_push")  # the paper's order of the ten
TASKS: dict[str, Task] = dict(sorted(_load_dir(TASK_ROOT).items(), key=lambda kv: (_ORDER.index(kv[0].split("/")[0]), kv[0])))
HELDOUT: dict[str, Task] = _load_dir(TASK_ROOT / "heldout")


def get(name: str) -> Task:
    """One of the ten tasks or of the held-out suite, by name."""
    task = TASKS.get(name) or HELDOUT.get(name)
    if task is None:
        raise TaskError(f"unknown task {name!r} (known: {', '.join([*TASKS, *HELDOUT])}; or give a task file)")
    return task


def sample_scene(task: Task | str, seed: int) -> Scene:
    """A scene for the task drawn with `seed`, meeting all its initial predicates (rejection sampling)."""
    task = get(task) if isinstance(task, str) else task
    return sample_layout(task.objects, task.initial, np.random.default_rng(seed), label=f"scene for {task.name} (seed {seed})")
