"""Random-agent data collection: `gsc collect --skill S --successes N --workers W --out DIR --seed S`.

Episodes are grouped into shards of `shard_size`. Shard k of a skill is fully determined by
(seed, skill, k): its scenes come from `skill_scenes` (1-4 boxes, hook, rack, chosen at random,
meeting the skill's preconditions, the robot waiting at a random spot), its actions are 90%
heuristic plus N(0, 0.05) noise and 10% uniform, each executed with physics; every transition is
kept, failures included, with its arguments, object order, variant, failure reason and episode
number; the shard also names its skill and (seed, k). A worker writes its shard atomically
(`shard_00007.npz`), so an interrupted run resumes where it stopped and loses nothing but the
shards in flight. The dataset is the shortest prefix of shards 0..K-1 holding at least N
successes, so the same seed gives the same data whatever the number of workers.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gsc.data.dataset import MAX_ARGS, SHARD_GLOB, shard_path, read_shard_successes
from gsc.runner import LocalRunner
from gsc.world import encoding as E
from gsc.world.primitives import PRIMITIVES
from gsc.world.sim import TableWorld
from gsc.world.skill_scenes import SKILL_VARIANTS, sample_skill_scene

VARIANT_WEIGHTS = {"pick_box": 0.7, "pick_hook": 0.3, "place_table": 0.5, "place_rack": 0.5, "pull": 1.0, "push": 1.0}
SKILL_IDS = {"pick": 0, "place": 1, "pull": 2, "push": 3}


@dataclass(frozen=True)
class CollectConfig:
    skill: str
    successes: int = 5000
    workers: int = 1
    out: str = "data"
    seed: int = 0
    shard_size: int = 50

    def __post_init__(self):
        if self.skill not in SKILL_VARIANTS:
            raise ValueError(f"unknown skill {self.skill!r} (known: {', '.join(SKILL_VARIANTS)})")
        if self.successes < 1 or self.shard_size < 1 or self.workers < 1:
            raise ValueError("successes, shard_size and workers must be positive")

    @property
    def directory(self) -> Path:
        return Path(self.out) / self.skill


def collect_shard(job: tuple[CollectConfig, int]) -> tuple[int, int]:
    """Collect and write shard k; returns (transitions, successes)."""
    config, k = job
    path = shard_path(config.directory, k)
    if path.exists():
        return read_shard_successes(path, config.skill)
    with TableWorld() as world:  # a fresh world per shard: physics leaves traces between episodes
        rows = _collect_episodes(config, k, world)
    arrays = _arrays(rows, config, k)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)  # a shard is either whole or absent
    return len(arrays["success"]), int(arrays["success"].sum())


def _collect_episodes(config: CollectConfig, k: int, world: TableWorld) -> dict[str, list]:
    rng = np.random.default_rng([config.seed, SKILL_IDS[config.skill], k])
    variants = SKILL_VARIANTS[config.skill]
    weights = np.array([VARIANT_WEIGHTS[v] for v in variants])
    prim = PRIMITIVES[config.skill]
    rows: dict[str, list] = {key: [] for key in ("state", "next_state", "action", "success", "perm", "args", "variant", "reason", "episode")}
    for i in range(config.shard_size):
        variant = str(rng.choice(variants, p=weights / weights.sum()))
        ss = sample_skill_scene(variant, world, rng)
        params = prim.sample(ss.scene, ss.args, rng)
        out = prim.execute(world, ss.scene, ss.args, params)
        rows["state"].append(E.encode(ss.scene))
        rows["next_state"].append(E.encode(out.scene))
        rows["action"].append(params)
        rows["success"].append(out.success)
        rows["perm"].append(E.permutation(ss.scene, ss.args))
        rows["args"].append(list(ss.args) + [""] * (MAX_ARGS - len(ss.args)))
        rows["variant"].append(variant)
        rows["reason"].append(out.reason[:120])
        rows["episode"].append(k * config.shard_size + i)
    return rows


def _arrays(rows: dict, config: CollectConfig, k: int) -> dict[str, np.ndarray]:
    return {
        "state": np.array(rows["state"], dtype=np.float32),
        "next_state": np.array(rows["next_state"], dtype=np.float32),
        "action": np.array(rows["action"], dtype=np.float32),
        "success": np.array(rows["success"], dtype=bool),
        "perm": np.array(rows["perm"], dtype=np.int8),
        "args": np.array(rows["args"], dtype="<U16"),
        "variant": np.array(rows["variant"], dtype="<U12"),
        "reason": np.array(rows["reason"], dtype="<U120"),
        "episode": np.array(rows["episode"], dtype=np.int64),
        "seed": np.array([config.seed, k], dtype=np.int64),
        "skill": np.array(config.skill),
    }


def collect(config: CollectConfig, progress: bool = True, runner=None) -> dict:
    """Collect until shards 0..K-1 hold `config.successes` successes; returns a summary."""
    config.directory.mkdir(parents=True, exist_ok=True)
    (config.directory / "collect.json").write_text(json.dumps(asdict(config), indent=1) + "\n")
    for stale in config.directory.glob("*.tmp*.npz"):
        stale.unlink()
    runner = runner or LocalRunner(config.workers)
    done: dict[int, tuple[int, int]] = {}
    bar = tqdm(total=config.successes, desc=f"collect {config.skill}", unit="ok", file=sys.stderr, disable=not progress)
    start = time.perf_counter()

    def prefix() -> tuple[int, int, int]:
        """(shards, transitions, successes) of the contiguous finished prefix."""
        k, n, ok = 0, 0, 0
        while k in done and ok < config.successes:
            n, ok, k = n + done[k][0], ok + done[k][1], k + 1
        return k, n, ok

    def shards():
        k = 0
        while prefix()[2] < config.successes:
            yield (config, k)
            k += 1

    for (_, k), result in runner.run(collect_shard, shards()):
        done[k] = result
        shards_done, n, ok = prefix()
        all_n = sum(v[0] for v in done.values())
        all_ok = sum(v[1] for v in done.values())
        bar.n = min(ok, config.successes)
        bar.set_postfix(transitions_per_s=f"{all_n / (time.perf_counter() - start):.1f}", success_ratio=f"{all_ok / max(all_n, 1):.2f}")
        bar.refresh()
        if ok >= config.successes:
            break
    bar.close()
    shards_done, n, ok = prefix()
    summary = {"skill": config.skill, "shards": shards_done, "transitions": n, "successes": ok, "failures": n - ok,
               "seconds": time.perf_counter() - start}
    (config.directory / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


__all__ = ["CollectConfig", "collect", "collect_shard", "SHARD_GLOB"]
