"""Sessions: exact round trip, and corrupt files refused with a clear error."""

import json

import numpy as np
import pytest

from gsc.planning.planner import Plan, PlanParams
from gsc.session import Session, SessionError, list_sessions, load, save
from gsc.world import encoding as E
from gsc.world.tasks import TASKS, sample_scene


def make_session(name="demo", with_plan=True) -> Session:
    task = TASKS["hook_reach/1"]
    scene = sample_scene(task, 0)
    K, N = len(task.skeleton), 3
    rng = np.random.default_rng(0)
    arrays = {
        "candidate_actions": rng.uniform(-1, 1, (N, K, 4)).astype(np.float32),
        "candidate_states": rng.uniform(-1, 1, (N, K + 1, E.ROWS, E.F)).astype(np.float32),
        "candidate_scores": rng.uniform(0, 1, (N, K)).astype(np.float32),
        "ranking": np.array([2, 0, 1]),
        "trace": rng.normal(size=(5, N, 100)).astype(np.float32),
        "lineage": np.array([[0, 1, 2], [0, 1, 2], [1, 1, 2], [0, 1, 2], [2, 0, 0]]),
        "check_clear_picks": np.array([1.0, 0.5, 0.0]),
    }
    params = PlanParams(gamma=0.3, constraints=({"kind": "spread_placements", "weight": 1.0},)).to_json()
    return Session(name, scene, task.steps, params, task.name, arrays if with_plan else None)


def test_round_trip(tmp_path):
    s = make_session()
    save(s, tmp_path)
    back = load(tmp_path / "demo")
    assert back.scene == s.scene and back.skeleton == s.skeleton and back.params == s.params and back.task == s.task
    for k, v in s.plan.items():
        assert np.array_equal(back.plan[k], v), k
    assert np.array_equal(back.chosen()[0], s.plan["candidate_actions"][2])
    plan = Plan.from_arrays(back.scene, back.skeleton, PlanParams.from_json(back.params), back.plan, back.checks())
    assert plan.chosen == 2 and PlanParams.from_json(back.params).gamma == 0.3
    assert list(plan.checks) == ["clear_picks"] and np.array_equal(plan.checks["clear_picks"], [1.0, 0.5, 0.0])
    assert np.array_equal(plan.lineage, s.plan["lineage"])
    assert list_sessions(tmp_path) == ["demo"]
    save(make_session("empty", with_plan=False), tmp_path)
    assert load(tmp_path / "empty").plan is None


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda d: (d / "session.json").write_text("{broken"), "not valid JSON"),
        (lambda d: (d / "session.json").write_text(json.dumps({"schema": 7})), "schema 7"),
        (lambda d: _edit(d, lambda j: j["scene"]["objects"][0].__setitem__("kind", "lamp")), "scene.objects"),
        (lambda d: _edit(d, lambda j: j.__setitem__("skeleton", [{"primitive": "pick", "args": ["yellow_box"]}])), "skeleton: step 1"),
        (lambda d: _edit(d, lambda j: j.pop("params")), "missing field 'params'"),
        (lambda d: (d / "trace.npz").unlink(), "arrays are missing"),
        (lambda d: (d / "trace.npz").write_bytes(b"garbage"), "unreadable"),
        (lambda d: np.savez(d / "trace.npz", ranking=np.array([0, 0, 1])), "missing arrays"),
        (lambda d: _edit_arrays(d, check_clear_picks=np.array([1.0, 2.0, 0.0])), "check_clear_picks must hold one fraction"),
        (lambda d: _edit_arrays(d, lineage=np.array([[0, 1, 3]] * 5)), "lineage must be whole candidate indices"),
        (lambda d: _edit_arrays(d, lineage=np.zeros((4, 3), dtype=int)), "lineage must be whole candidate indices"),
        (lambda d: _edit_arrays(d, lineage=np.zeros((5, 3))), "lineage must be whole candidate indices"),
    ],
)
def test_corrupt_sessions_are_refused(tmp_path, damage, message):
    save(make_session(), tmp_path)
    damage(tmp_path / "demo")
    with pytest.raises(SessionError, match=message):
        load(tmp_path / "demo")


def test_object_arrays_are_not_unpickled(tmp_path):
    save(make_session(), tmp_path)
    np.savez(tmp_path / "demo" / "trace.npz", ranking=np.array([object()], dtype=object))
    with pytest.raises(SessionError, match="unreadable"):
        load(tmp_path / "demo")


def _edit(directory, change):
    doc = json.loads((directory / "session.json").read_text())
    change(doc)
    (directory / "session.json").write_text(json.dumps(doc))


def _edit_arrays(directory, **changes):
    with np.load(directory / "trace.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(directory / "trace.npz", **{**arrays, **changes})


def test_a_session_carries_its_task_and_goal_whole(tmp_path):
    from dataclasses import replace

    from gsc.world.tasks import Task

    mine = replace(TASKS["hook_reach/1"], name="mine/reach", goal=("inhand(yellow_box)", "not free(hook)"))
    session = replace(make_session(), task=mine.name, task_spec=mine, goal=("inhand(yellow_box)",))
    loaded = load(save(session, tmp_path))
    assert loaded.task_spec == mine and isinstance(loaded.task_spec, Task) and loaded.goal == ("inhand(yellow_box)",)
    doc = json.loads((tmp_path / "demo" / "session.json").read_text())
    for bad, says in ((dict(doc, task_spec={**doc["task_spec"], "goal": ["holds(hook)"]}), "task_spec.goal\\[0\\]"),
                      (dict(doc, goal=["inhand(green_box)"]), "goal: .*no object named 'green_box'"),
                      (dict(doc, goal="inhand(hook)"), "goal must be a list")):
        (tmp_path / "demo" / "session.json").write_text(json.dumps(bad))
        with pytest.raises(SessionError, match=says):
            load(tmp_path / "demo")
