"""`python -m gsc.eval.bench_runner`: data-collection throughput of the runner backends, in one run.

One short collection (`shards` shards of `shard_size` pick episodes, seed 0) runs with 1 and 2
workers on the local backend and on a local Ray instance, `repeats` times each, from cold (a fresh
pool or a fresh Ray instance, a fresh directory, so every run does all the work). The setups take
turns, so a change in the machine's load hits them alike.

- `transitions_per_s`: transitions written over the wall time from the first submission to the
  last result, the best of the repeats (all of them in `all_transitions_per_s`). Worker start-up
  (spawning processes, imports, PyBullet) is inside it, as a user sees it; `first_result_s` shows
  how much went before the first shard came back. One local worker runs in this process (no
  start-up). Ray's own start (`ray.init`) is timed apart, as `ray_start_s`.
- `speedup_2_over_1` per backend, and `same_shards`: whether every run wrote the same arrays (one
  digest over all shards), as the runners promise for the same seed.

The figures compare only within one run on one machine; `load_average_before` records how busy it
was (on a shared two-core machine, two workers cannot double anything; Ray also runs its workers
at niceness 15, so they give way to other work).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gsc.data.collect import CollectConfig, collect_shard
from gsc.data.dataset import shard_path
from gsc.runner import LocalRunner


@dataclass(frozen=True)
class BenchRunnerConfig:
    skill: str = "pick"
    shards: int = 12
    shard_size: int = 4
    seed: int = 0
    workers: tuple[int, ...] = (1, 2)
    repeats: int = 3


def _digest(directory: Path, shards: int) -> str:
    h = hashlib.sha256()
    for k in range(shards):
        with np.load(shard_path(directory, k), allow_pickle=False) as z:
            for key in sorted(z.files):
                h.update(key.encode())
                h.update(z[key].tobytes())
    return h.hexdigest()[:16]


def _cold_run(backend: str, workers: int, config: BenchRunnerConfig, root: Path) -> dict:
    """One collection from cold: a fresh pool, or a fresh Ray instance shut down after it."""
    if backend == "local":
        return _collect(LocalRunner(workers), config, root)
    from gsc.ray_runner import RayRunner

    runner = RayRunner(workers, address="local")
    start = time.perf_counter()
    runner.connect()
    ray_start = round(time.perf_counter() - start, 2)
    try:
        return {**_collect(runner, config, root), "ray_start_s": ray_start}
    finally:
        runner.close()


def _collect(runner, config: BenchRunnerConfig, root: Path) -> dict:
    job = CollectConfig(skill=config.skill, successes=1, shard_size=config.shard_size, seed=config.seed, out=str(root))
    job.directory.mkdir(parents=True)  # empty: collect_shard reads back a shard that exists
    items = [(job, k) for k in range(config.shards)]
    transitions, first = 0, None
    start = time.perf_counter()
    for _, (n, _ok) in runner.run(collect_shard, items):
        transitions += n
        first = first or time.perf_counter() - start
    seconds = time.perf_counter() - start
    return {"transitions": transitions, "seconds": round(seconds, 2), "first_result_s": round(first, 2),
            "transitions_per_s": round(transitions / seconds, 2), "digest": _digest(job.directory, config.shards)}


def run_bench(config: BenchRunnerConfig, echo=print) -> dict:
    report: dict = {"config": asdict(config), "cpus": os.cpu_count(), "load_average_before": [round(v, 2) for v in os.getloadavg()],
                    "python": platform.python_version(), "runs": []}
    try:
        import ray

        report["ray"] = ray.__version__
    except ImportError:
        report["ray"] = None
    setups = [(backend, workers) for backend in ("local", "ray") for workers in config.workers]
    if report["ray"] is None:
        report["runs"] += [{"backend": "ray", "workers": w, "skipped": 'ray is not installed (pip install -e ".[ray]")'} for w in config.workers]
        setups = [s for s in setups if s[0] == "local"]
    tries: dict[tuple[str, int], list[dict]] = {s: [] for s in setups}
    with tempfile.TemporaryDirectory(prefix="bench_runner_") as tmp:
        for r in range(config.repeats):  # round robin, so a change in the machine's load hits every setup alike
            for backend, workers in setups:
                run = _cold_run(backend, workers, config, Path(tmp) / f"{backend}_{workers}_{r}")
                echo(f"{backend} x{workers} (repeat {r + 1}): {run['transitions_per_s']} transitions/s "
                     f"({run['transitions']} in {run['seconds']} s)")
                tries[backend, workers].append(run)
    for (backend, workers), runs in tries.items():
        best = max(runs, key=lambda run: run["transitions_per_s"])
        digests = {run["digest"] for run in runs}
        report["runs"].append({"backend": backend, "workers": workers, **best, "digest": digests.pop() if len(digests) == 1 else "differs",
                               "all_transitions_per_s": [run["transitions_per_s"] for run in runs]})
    done = [r for r in report["runs"] if "digest" in r]
    report["same_shards"] = len({r["digest"] for r in done}) == 1
    report["speedup_2_over_1"] = {}
    for backend in ("local", "ray"):
        by_workers = {r["workers"]: r["transitions_per_s"] for r in done if r["backend"] == backend}
        if 1 in by_workers and 2 in by_workers:
            report["speedup_2_over_1"][backend] = round(by_workers[2] / by_workers[1], 2)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gsc.eval.bench_runner", description=__doc__.splitlines()[0])
    parser.add_argument("--shards", type=int, default=BenchRunnerConfig.shards)
    parser.add_argument("--shard-size", type=int, default=BenchRunnerConfig.shard_size)
    parser.add_argument("--seed", type=int, default=BenchRunnerConfig.seed)
    parser.add_argument("--repeats", type=int, default=BenchRunnerConfig.repeats)
    parser.add_argument("--json", default=None, help="also write the report here")
    args = parser.parse_args(argv)
    report = run_bench(BenchRunnerConfig(shards=args.shards, shard_size=args.shard_size, seed=args.seed, repeats=args.repeats),
                       echo=lambda line: print(line, file=sys.stderr))
    text = json.dumps(report, indent=1)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0 if report["same_shards"] else 1


if __name__ == "__main__":
    sys.exit(main())
