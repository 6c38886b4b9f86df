"""Task files from the studio: the problem on screen as a `gsc.world.tasks.Task` (its objects with the
regions they are drawn from, initial predicates, skeleton, goal), written with `dumps`, and task files
read back through the library's own checks, so the studio writes only files that `--task-file` takes.

Files go to a folder the studio is given, never into the shipped `assets/`.
"""

from __future__ import annotations

from pathlib import Path

from gsc.world.scene import Scene
from gsc.world.tasks import HELDOUT, TASK_ROOT, TASKS, Task, TaskError, check_task, dumps, read_task

from studio import state as S

ASSETS = TASK_ROOT.parent
CUSTOM_REGION = "workspace"  # where the objects of a scene that came from no task are drawn


def file_name(task_name: str) -> str:
    """The file a task is saved as: 'hook_reach/1' -> 'hook_reach_1.json' (as the shipped ones)."""
    return task_name.replace("/", "_") + ".json"


def default_name(state: S.StudioState) -> str:
    """A name that does not shadow a shipped task: the task's own for a task from a file, else under custom/."""
    if state.task is None:
        return "custom/task"
    return state.task if state.task not in TASKS and state.task not in HELDOUT else f"custom/{state.task}"


def to_task(state: S.StudioState, name: str, description: str = "") -> Task:
    """The problem as a Task (fields checked by the library); TaskError saying what keeps it from being one."""
    ok, message, _ = S.skeleton_status(state)
    if not ok:
        raise TaskError(f"the skeleton is not valid, so the task cannot be saved: {message}")
    ok, message = S.goal_status(state)
    if not ok:
        raise TaskError(f"the goal cannot be saved: {message}")
    source = state.source
    regions = dict(source.objects) if source is not None else {}
    order = [o for o, _ in source.objects if state.scene.has(o)] if source is not None else []
    order += [n for n in state.scene.names if n not in order]
    doc = {"name": name, "description": description,
           "objects": [{"name": n, "region": regions.get(n, CUSTOM_REGION)} for n in order],
           "initial": S.initial_predicates(state), "skeleton": [str(s) for s in state.skeleton], "goal": list(state.goal)}
    return Task.from_json(doc, where=f"task {name!r}")


def save(state: S.StudioState, name: str, root: str | Path, description: str = "") -> Path:
    """Write the problem as `root/<file_name(name)>` once the library would load it (a scene drawn with the
    state's seed, the skeleton valid on it); TaskError and nothing written otherwise."""
    root = Path(root)
    if root.resolve().is_relative_to(ASSETS.resolve()):
        raise TaskError(f"{root}: the shipped files under {ASSETS} are not written from the studio; give it another tasks folder")
    task = to_task(state, name, description)
    check_task(task, state.seed, where=f"task {name!r}")
    root.mkdir(parents=True, exist_ok=True)
    path = root / file_name(name)
    path.write_text(dumps(task))
    return path


def read(path: str | Path, seed: int) -> tuple[Task, Scene]:
    """The task in the file and its scene drawn with `seed`, checked as `--task-file` checks it; TaskError naming the file."""
    task = read_task(path)
    return task, check_task(task, seed, where=str(path))


def list_files(root: str | Path) -> list[str]:
    """The task files in `root`, by file name."""
    root = Path(root)
    return sorted(p.name for p in root.glob("*.json")) if root.is_dir() else []
