"""Task files: the ten and the held-out suite load from assets/tasks, a file round-trips, and each
malformed file is refused naming the file and the field."""

import json

import pytest

from gsc.world import objects as O
from gsc.world.skeleton import parse
from gsc.world.tasks import HELDOUT, TASKS, Task, TaskError, check_task, dumps, load_task, read_task


def test_a_task_file_round_trips(tmp_path):
    for task in (*TASKS.values(), *HELDOUT.values()):
        path = tmp_path / "t.json"
        path.write_text(dumps(task))
        assert load_task(path) == task == Task.from_json(json.loads(dumps(task)))


def signature(task):
    kinds = {"table": "table", **{n: O.catalogue_kind(n) for n, _ in task.objects}}
    steps = [f"{s.primitive}({','.join(kinds[a] for a in s.args)})" for s in parse(task.skeleton)]
    return set(zip(steps, steps[1:]))


def test_the_held_out_suite_chains_skills_in_ways_the_ten_tasks_never_do():
    seen = set().union(*(signature(t) for t in TASKS.values()))
    assert len(HELDOUT) >= 6 and not set(HELDOUT) & set(TASKS)
    for task in HELDOUT.values():
        assert 3 <= len(task.skeleton) <= 8
        assert signature(task) - seen, f"{task.name}: every pair of consecutive steps is in the ten tasks"
        check_task(task)  # a scene is drawn and the skeleton validates on it


GOOD = json.loads(dumps(TASKS["hook_reach/1"]))


@pytest.mark.parametrize("change, where", [
    ({"goal": ["holding(yellow_box)"]}, r"\.goal\[0\]: .*unknown predicate 'holding'"),
    ({"initial": ["free(hook, rack)"]}, r"\.initial\[0\]: .*free takes 1 argument"),
    ({"goal": ["inhand(green_box)"]}, r"\.goal\[0\]: .*'green_box', which is not one of the task's objects"),
    ({"objects": [{"name": "hook", "region": "moon"}]}, r"\.objects\[0\]\.region: unknown region 'moon'"),
    ({"objects": [{"name": "green_box", "region": "workspace"}]}, r"\.objects\[0\]\.name: unknown object 'green_box'"),
    ({"objects": [{"name": "blue_box", "region": "on_rack"}]}, r"\.objects\[0\]\.region: 'on_rack' needs the rack"),
    ({"skeleton": ["pick(hook)", "grab(yellow_box)"]}, r"\.skeleton\[1\]: unknown primitive 'grab'"),
    ({"skeleton": ["pick(hook)", "pull yellow"]}, r"\.skeleton\[1\]: .*is not a step"),
    ({"skeleton": ["pick(yellow_box)"]}, r"\.skeleton\[0\]: .*out of the workspace"),
    ({"initial": ["inworkspace(yellow_box)", "beyondworkspace(yellow_box)"]}, r"\.initial: no scene met the initial predicates"),
    ({"colour": "red"}, r": unknown field\(s\) 'colour'"),
    ({"name": "Hook Reach!"}, r"\.name: 'Hook Reach!' is not a task name"),
])
def test_a_malformed_task_file_is_refused_naming_the_field(tmp_path, change, where):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**GOOD, **change}))
    with pytest.raises(TaskError, match=str(path).replace(".", r"\.") + where):
        load_task(path)


def test_unreadable_task_files_are_named(tmp_path):
    with pytest.raises(TaskError, match="no such task file"):
        read_task(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{\"name\": ")
    with pytest.raises(TaskError, match="broken.json: not valid JSON"):
        read_task(tmp_path / "broken.json")
    (tmp_path / "list.json").write_text("[]")
    with pytest.raises(TaskError, match="list.json: expected a JSON object"):
        read_task(tmp_path / "list.json")
