"""`candidate_checks` over several processes: the candidates are split into consecutive parts, the
first checked here and each other by a worker process of its own, while the checks (plain Python
and numpy, one core each) would otherwise leave the planner's other cores idle. Every candidate's
checks are its own, so the parts put together are the one call's result, value for value.

A worker is `python -m gsc.planning.check_pool`, started on first use and kept: it reads a part from
its stdin and writes back its checks, and it ends when its stdin closes, so it ends with the process
that started it, however that ended. Where a worker dies, that call's candidates are all checked
here and a fresh worker is started at the next.
"""

from __future__ import annotations

import atexit
import os
import pickle
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

import gsc
from gsc.planning.feasibility import candidate_checks

MIN_PART = 4  # candidates a part: below this the hand-over costs more than the part's checks

_workers: list[subprocess.Popen] = []
_lock = threading.Lock()  # one call at a time talks to the workers


def checks_in_parts(skeleton, scene, actions: np.ndarray, states: np.ndarray, rollout_states: np.ndarray | None = None,
                    processes: int = 1) -> dict[str, np.ndarray]:
    """`candidate_checks` of the N candidates on up to `processes` processes (this one among them)."""
    parts = max(1, min(processes, actions.shape[0] // MIN_PART))
    if parts == 1 or not _lock.acquire(blocking=False):  # another thread has the workers: checked here
        return candidate_checks(skeleton, scene, actions, states, rollout_states)
    try:
        return _in_parts(skeleton, scene, actions, states, rollout_states, parts)
    finally:
        _lock.release()


def _in_parts(skeleton, scene, actions: np.ndarray, states: np.ndarray, rollout_states: np.ndarray | None,
              parts: int) -> dict[str, np.ndarray]:
    n = actions.shape[0]
    edges = np.linspace(0, n, parts + 1).round().astype(int)
    slices = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]

    def args(part: slice) -> tuple:
        return skeleton, scene, actions[part], states[part], None if rollout_states is None else rollout_states[part]

    try:
        workers = _started(parts - 1)
        for worker, part in zip(workers, slices[1:]):
            pickle.dump(args(part), worker.stdin, pickle.HIGHEST_PROTOCOL)
            worker.stdin.flush()
        answers = [_checked(*args(slices[0]))] + [pickle.load(w.stdout) for w in workers]  # all read: none left over
    except (OSError, EOFError, pickle.UnpicklingError):  # a worker died: all checked here, fresh workers next time
        _stop_workers()
        return candidate_checks(skeleton, scene, actions, states, rollout_states)
    for ok, value in answers:
        if not ok:
            raise value  # what a part's checks raised, here or in its worker
    return {name: np.concatenate([value[name] for _, value in answers]) for name in answers[0][1]}


def _checked(*args) -> tuple[bool, object]:
    """(True, the checks) or (False, the error they raised)."""
    try:
        return True, candidate_checks(*args)
    except Exception as error:
        return False, error


def _started(count: int) -> list[subprocess.Popen]:
    """`count` running workers, started where fewer are."""
    _workers[:] = [w for w in _workers if w.poll() is None]
    while len(_workers) < count:
        _workers.append(subprocess.Popen([sys.executable, "-m", "gsc.planning.check_pool"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, env=_worker_env()))
    return _workers[:count]


def _worker_env() -> dict[str, str]:
    """This process's environment with this very gsc first on the workers' import path."""
    root = str(Path(gsc.__file__).resolve().parent.parent)
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}


def _stop_workers() -> None:
    """Every worker ended (its stdin closed; killed where it does not end within 5 s) and reaped."""
    for worker in _workers:
        try:
            worker.stdin.close()
            worker.wait(5)
        except (OSError, subprocess.TimeoutExpired):
            worker.kill()
            worker.wait()
    _workers.clear()


atexit.register(_stop_workers)  # reaped by the process that started them, not left to whatever adopts orphans


def _serve() -> None:
    """A worker's loop: a part's arguments in, (True, its checks) or (False, the error) out, until stdin ends."""
    source, sink = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            args = pickle.load(source)
        except EOFError:
            return
        pickle.dump(_checked(*args), sink, pickle.HIGHEST_PROTOCOL)
        sink.flush()


if __name__ == "__main__":
    _serve()
