"""Runners: the same data and results on every backend and worker count, a killed worker's task
redone exactly once, windowing and early stop, errors raised, Ray optional.

The Ray cases run on one local instance (`ray.init(num_cpus=2)`) and skip, saying why, when Ray
is not installed. The helpers below are module functions, so that spawned processes can import
them (they get this process's `sys.path`; Ray workers get them by value). This module imports Ray
and the collection and evaluation code only where they are used, so that a worker importing it
for a helper starts quickly.
"""

import functools
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from gsc.runner import LocalRunner, make_runner

HAVE_RAY = importlib.util.find_spec("ray") is not None  # without importing it: spawned workers import this module
NO_RAY = 'ray is not installed (pip install -e ".[ray]")'
ROOT = Path(__file__).resolve().parents[1]

COLLECT = dict(skill="pick", successes=5, shard_size=3, seed=7)
EVAL = dict(task="hook_reach/1", planner="oracle", trials=3, seed=5)


@pytest.fixture(scope="module")
def ray_instance():
    if not HAVE_RAY:
        pytest.skip(NO_RAY)
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False)  # always a fresh local instance, never a cluster
    # Ray workers get the driver's directory on their path, not pytest's: ship this module's helpers by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


@pytest.fixture(params=["local", pytest.param("ray", marks=pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY))])
def runner(request):
    """Two workers on each backend; the Ray runner joins the module's instance."""
    if request.param == "local":
        yield LocalRunner(2)
        return
    request.getfixturevalue("ray_instance")
    from gsc.ray_runner import RayRunner

    r = RayRunner(2, address="local")
    yield r
    r.close()
    assert not r.started  # it joined the instance, so it leaves it running for the others


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny collection and the oracle evaluation in this process, one item after the other."""
    from gsc.data.collect import CollectConfig, collect
    from gsc.eval.evaluate import EvalConfig, evaluate

    root = tmp_path_factory.mktemp("reference")
    config = CollectConfig(out=str(root / "data"), **COLLECT)
    summary = collect(config, progress=False, runner=LocalRunner(1))
    report = evaluate(EvalConfig(out=str(root / "eval.json"), **EVAL), progress=False, runner=LocalRunner(1))
    return config, summary, report


# --- helpers run by the workers -------------------------------------------------------------------


def _first_time(marker) -> bool:
    """True for the one attempt that creates the marker file (atomically), False for every later one."""
    try:
        with open(marker, "x"):
            return True
    except FileExistsError:
        return False


def _square_or_die(job):
    """i * i, but the first attempt at item `victim` kills its own worker process."""
    marker, victim, i = job
    if i == victim and _first_time(marker):
        os._exit(1)
    return i * i


def _die_once(fn, marker, job):
    """fn(job), but the first attempt at shard 1 dies halfway through writing it."""
    from gsc.data.dataset import shard_path

    config, k = job
    if k == 1 and _first_time(marker):
        path = shard_path(config.directory, k)
        path.with_name(path.name + f".tmp{os.getpid()}.npz").write_bytes(b"PK\x03\x04 half a shard")
        os._exit(1)
    return fn(job)


def _slow(job):
    """Marks its start and its end, a little apart."""
    directory, i = job
    Path(directory, f"start_{i}").touch()
    time.sleep(0.3)
    Path(directory, f"end_{i}").touch()
    return i


def _pid_then_wait(job):
    """Writes this worker's process id, then outlives any test."""
    directory, i = job
    Path(directory, f"pid_{i}").write_text(str(os.getpid()))
    time.sleep(600)


def _stat(pid: int) -> list[str] | None:
    """A process's /proc stat fields after its name (state, parent id, ...); None once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None


def _children() -> list[int]:
    """The process ids whose parent is this process, from /proc."""
    me = str(os.getpid())
    pids = (int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit())
    return [pid for pid in pids if (fields := _stat(pid)) is not None and fields[1] == me]


def _written_pids(directory: str) -> list[int]:
    """The process ids `_pid_then_wait` has written so far (a file just created may still be empty)."""
    return [int(text) for text in (p.read_text() for p in Path(directory).glob("pid_*")) if text]


def _reap_every_child(within_s: float) -> None:
    """Waits for every child of this process, SIGKILLing those still running after `within_s`."""
    deadline = time.monotonic() + within_s
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            if time.monotonic() > deadline:
                for child in _children():
                    os.kill(child, signal.SIGKILL)
            time.sleep(0.2)


def _kill_a_parent_and_watch(directory: str) -> None:
    """Run as a process of its own: starts a parent running two local workers, SIGKILLs it once
    both run, and prints (JSON) how many workers there were and how many outlived it by 30 s.

    It makes itself a child subreaper, so the orphaned workers (and the parent's resource
    tracker) are handed to it, not to whatever runs the tests, and it reaps every one of them
    before it exits: a CI harness that waits on any child would otherwise take an orphan's exit
    status for its own job's."""
    import ctypes

    if ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) != 0:  # PR_SET_CHILD_SUBREAPER
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_CHILD_SUBREAPER) failed")
    here = str(Path(__file__).parent)
    script = (f"import sys; sys.path.insert(0, {here!r}); from test_runner import _pid_then_wait; from gsc.runner import "
              f"LocalRunner; list(LocalRunner(2).run(_pid_then_wait, [({directory!r}, i) for i in range(2)]))")
    parent = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 120
    while len(workers := _written_pids(directory)) < 2 and parent.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    alive_before = sum(map(_alive, workers))
    parent.kill()  # SIGKILL: no chance to shut its pool down
    parent.wait()
    deadline = time.monotonic() + 30
    while any(map(_alive, workers)) and time.monotonic() < deadline:  # adopted, they are zombies once they exit
        time.sleep(0.2)
    survivors = [w for w in workers if _alive(w)]
    _reap_every_child(within_s=30)  # the resource tracker ends once the workers' ends of its pipe close
    print(json.dumps({"workers": len(workers), "alive_before": alive_before, "survivors": len(survivors)}))


def _alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] != "Z"  # a zombie has exited


def _fail_on_three(job):
    directory, i = job
    with open(Path(directory, f"attempts_{i}"), "a") as f:
        f.write("x")
    if i == 3:
        raise ValueError("item 3 is bad")
    return i


class _KillOnce:
    """A runner running every item through `_die_once`, so one worker dies mid-shard."""

    def __init__(self, runner, marker):
        self.runner, self.marker = runner, str(marker)

    def run(self, fn, items, window=None):
        return self.runner.run(functools.partial(_die_once, fn, self.marker), items, window)


# --- checks -------------------------------------------------------------------------------------


def _shards(directory: Path) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for path in sorted(directory.glob("shard_?????.npz")):
        with np.load(path, allow_pickle=False) as z:
            out[path.name] = {key: z[key] for key in z.files}
    return out


def assert_same_collection(reference, config, summary):
    from gsc.data.dataset import TransitionDataset, shard_path

    ref_config, ref_summary, _ = reference
    drop = lambda s: {k: v for k, v in s.items() if k != "seconds"}  # noqa: E731
    assert drop(summary) == drop(ref_summary)
    ref, got = _shards(ref_config.directory), _shards(config.directory)
    prefix = {shard_path(config.directory, k).name for k in range(ref_summary["shards"])}
    assert prefix <= ref.keys() and prefix <= got.keys()
    # every shard either run wrote, in the prefix or in flight past it, holds the same bytes
    for name in ref.keys() & got.keys():
        assert ref[name].keys() == got[name].keys(), name
        for key, a in ref[name].items():
            b = got[name][key]
            assert (a.dtype, a.shape) == (b.dtype, b.shape) and a.tobytes() == b.tobytes(), (name, key)
    n = ref_summary["successes"]
    assert TransitionDataset.load(config.out, "pick", successes=n).digest() == TransitionDataset.load(ref_config.out, "pick", successes=n).digest()


def _without_timings(report: dict) -> dict:
    trials = [{k: v for k, v in r.items() if k != "planning_s"} for r in report["trials"]]
    summary = {k: v for k, v in report["summary"].items() if k != "planning_s_mean"}
    config = {k: v for k, v in report["config"].items() if k not in ("out", "workers")}
    return {"trials": trials, "summary": summary, "config": config}


# --- tests --------------------------------------------------------------------------------------


def test_collection_is_the_same_on_every_backend(reference, runner, tmp_path):
    from gsc.data.collect import CollectConfig, collect

    config = CollectConfig(out=str(tmp_path), **COLLECT)
    assert_same_collection(reference, config, collect(config, progress=False, runner=runner))


def test_evaluation_is_the_same_on_every_backend(reference, runner, tmp_path):
    from gsc.eval.evaluate import EvalConfig, evaluate

    out = tmp_path / "eval.json"
    report = evaluate(EvalConfig(out=str(out), **EVAL), progress=False, runner=runner)
    expected = _without_timings(reference[2])
    assert [r["trial"] for r in report["trials"]] == list(range(EVAL["trials"]))
    assert _without_timings(report) == expected
    assert _without_timings(json.loads(out.read_text())) == expected


def test_a_killed_worker_has_its_task_redone_exactly_once(runner, tmp_path):
    marker = tmp_path / "killed"
    results = list(runner.run(_square_or_die, [(str(marker), 2, i) for i in range(6)]))
    assert marker.exists()  # the worker running item 2 did die
    assert Counter(item[2] for item, _ in results) == Counter(range(6))
    assert all(result == item[2] ** 2 for item, result in results)


def test_a_worker_killed_with_no_retries_left_raises(runner, tmp_path):
    from concurrent.futures.process import BrokenProcessPool

    crashed: tuple[type, ...] = (BrokenProcessPool,)
    if HAVE_RAY:
        from ray.exceptions import WorkerCrashedError

        crashed += (WorkerCrashedError,)
    with pytest.raises(crashed):
        for _ in type(runner)(2, max_retries=0).run(_square_or_die, [(str(tmp_path / "killed"), 2, i) for i in range(6)]):
            pass


def test_a_worker_killed_mid_shard_leaves_the_same_dataset(reference, runner, tmp_path):
    from gsc.data.collect import CollectConfig, collect

    marker = tmp_path / "killed"
    config = CollectConfig(out=str(tmp_path / "data"), **COLLECT)
    summary = collect(config, progress=False, runner=_KillOnce(runner, marker))
    assert marker.exists()
    assert_same_collection(reference, config, summary)
    # the dead worker's half-written file is only ever a temporary, never a shard; the next run clears it
    assert list(config.directory.glob("shard_00001.npz.tmp*.npz"))
    assert collect(config, progress=False, runner=runner)["transitions"] == summary["transitions"]
    assert not list(config.directory.glob("*.tmp*.npz"))


def test_window_bounds_in_flight_and_stopping_early_finishes_it(runner, tmp_path):
    pulled = []

    def items():
        for i in range(50):
            pulled.append(i)
            yield str(tmp_path), i

    results = runner.run(_slow, items(), window=2)
    item, result = next(results)
    assert result == item[1] and len(pulled) == 2  # the second item was pulled, the third waits for a free slot
    results.close()
    started = {p.name.split("_")[1] for p in tmp_path.glob("start_*")}
    ended = {p.name.split("_")[1] for p in tmp_path.glob("end_*")}
    assert started == ended == {"0", "1"}  # what was in flight finished; nothing else started
    assert len(pulled) == 2


def test_an_error_in_the_work_is_raised_not_retried(runner, tmp_path):
    with pytest.raises(ValueError, match="item 3 is bad"):
        for _ in runner.run(_fail_on_three, [(str(tmp_path), i) for i in range(6)]):
            pass
    assert (tmp_path / "attempts_3").read_text() == "x"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a child subreaper (prctl) and /proc are Linux's")
def test_local_workers_exit_when_their_parent_is_killed(tmp_path):
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); from test_runner import _kill_a_parent_and_watch; "
            f"_kill_a_parent_and_watch({str(tmp_path)!r})")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["workers"] == seen["alive_before"] == 2, "the workers never started"
    assert seen["survivors"] == 0, "a worker outlived its parent"


def test_one_local_worker_runs_in_this_process():
    results = list(LocalRunner(1).run(lambda i: (i, os.getpid()), range(3)))  # a lambda: nothing is pickled
    assert results == [(i, (i, os.getpid())) for i in range(3)]


def test_the_ray_runner_says_how_to_install_ray(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if it were not installed
    from gsc.ray_runner import RayRunner

    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        RayRunner(2, address="local")
    assert isinstance(make_runner(2), LocalRunner) and make_runner(3).workers == 3
    with pytest.raises(ImportError, match="the Ray backend needs Ray"):
        make_runner(2, ray="local")


@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_gsc_eval_with_ray_local_starts_its_own_instance_and_matches(reference, tmp_path):
    out = tmp_path / "eval.json"
    args = ["eval", "--task", EVAL["task"], "--planner", "oracle", "--trials", str(EVAL["trials"]), "--seed", str(EVAL["seed"]),
            "--workers", "2", "--ray", "local", "--out", str(out)]
    # the runner starts a Ray instance of its own (it stops when the process exits)
    code = ("import ray, sys\nfrom gsc.cli import main\nassert not ray.is_initialized()\ncode = main(sys.argv[1:])\n"
            "assert ray.is_initialized()\nsys.exit(code)")
    done = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert _without_timings(json.loads(out.read_text())) == _without_timings(reference[2])
