"""The physical checks over several processes (gsc.planning.check_pool): the same values as one call,
however the candidates are split, and a worker that dies loses nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from gsc.planning import check_pool
from gsc.planning.check_pool import checks_in_parts
from gsc.planning.feasibility import candidate_checks
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES
from gsc.world.skeleton import parse
from gsc.world.tasks import TASKS, sample_scene
from test_runner import _alive  # a zombie is not alive


def _candidates(n: int, seed: int = 0):
    """n random candidates of rearrangement_push/2 (picks, places and a push), with a rollout's states."""
    task = TASKS["rearrangement_push/2"]
    scene, skeleton = sample_scene(task, seed), parse(task.skeleton)
    rng = np.random.default_rng(seed)
    K = len(skeleton)
    actions = rng.uniform(-1, 1, (n, K, len(PRIMITIVES["pick"].param_names)))
    start = E.normalize(E.encode(scene))
    states = np.repeat(start[None, None], K + 1, axis=1).repeat(n, axis=0)
    noisy = [np.where(np.isnan(states), states, states + rng.normal(0, 0.05, states.shape)) for _ in range(2)]
    return skeleton, scene, actions, noisy[0], noisy[1]


def _assert_same(got: dict, want: dict) -> None:
    assert list(got) == list(want)
    for name in want:
        assert got[name].dtype == want[name].dtype
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


@pytest.mark.parametrize("n, processes", [(13, 2), (13, 3), (16, 2), (5, 2), (9, 1)])
def test_checks_in_parts_equal_one_call_value_for_value(n, processes):
    skeleton, scene, actions, states, rolled = _candidates(n)
    for rollout in (None, rolled):
        want = candidate_checks(skeleton, scene, actions, states, rollout)
        _assert_same(checks_in_parts(skeleton, scene, actions, states, rollout, processes), want)
    assert len({tuple(v) for v in want.values()}) > 1  # the candidates differ, and the checks see it


def test_a_worker_that_dies_loses_no_candidate_and_is_replaced(monkeypatch):
    skeleton, scene, actions, states, rolled = _candidates(12, seed=1)
    want = candidate_checks(skeleton, scene, actions, states, rolled)
    _assert_same(checks_in_parts(skeleton, scene, actions, states, rolled, 2), want)
    first = check_pool._workers[0]
    first.kill()
    first.wait()
    _assert_same(checks_in_parts(skeleton, scene, actions, states, rolled, 2), want)  # by a fresh worker
    assert check_pool._workers[0] is not first
    # a worker that dies holding a part: the call checks every candidate itself
    dying = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.buffer.read(1)"], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE)
    monkeypatch.setattr(check_pool, "_workers", [dying])
    _assert_same(checks_in_parts(skeleton, scene, actions, states, rolled, 2), want)
    assert check_pool._workers == [] and dying.poll() is not None


def test_an_error_met_in_a_worker_is_raised_to_the_caller_and_the_workers_stay_in_step():
    skeleton, scene, actions, states, rolled = _candidates(8)
    with pytest.raises(KeyError):
        checks_in_parts(skeleton, scene.replace(objects=scene.objects[:1]), actions, states, rolled, 2)
    want = candidate_checks(skeleton, scene, actions, states, rolled)
    _assert_same(checks_in_parts(skeleton, scene, actions, states, rolled, 2), want)


def test_the_workers_end_with_the_process_that_started_them(tmp_path):
    """A planner's process killed outright leaves no worker behind."""
    script = tmp_path / "plan.py"
    script.write_text(
        "import sys, time\n"
        "sys.path.insert(0, %r)\n"
        "from test_planning_check_pool import _candidates\n"
        "from gsc.planning import check_pool\n"
        "check_pool.checks_in_parts(*_candidates(8), processes=2)\n"
        "print(*[w.pid for w in check_pool._workers], flush=True)\n"
        "time.sleep(60)\n" % os.path.dirname(__file__))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    workers = [int(p) for p in proc.stdout.readline().split()]
    assert workers and all(_alive(p) for p in workers)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 20
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(p) for p in workers)

