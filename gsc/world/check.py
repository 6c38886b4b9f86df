"""`gsc world check`: primitive success, task sampling, oracle success and physics speed, measured.

- primitives: the heuristic action (no noise) of each variant on `seeds` scenes drawn by
  `skill_scenes` (they meet the primitive's preconditions; hook strokes get a clear corridor);
- tasks: `valid_scenes` is the fraction of `seeds` seeds whose sampled scene meets the initial
  predicates, passes skeleton validation and stays put when simulated for half a second;
  `oracle_success` the oracle's success over `oracle_seeds` seeds;
- primitives_per_second: primitive executions (reset, physics, judgement) per second of wall time
  in this one process, so on one core.

`CheckConfig.tasks` picks the tasks by name (all ten by default), `task_files` adds tasks from files,
and `primitives` says whether the primitives are measured too (`gsc world check --tasks T` and
`--task-file F` check only those tasks).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from gsc.world import predicates as P
from gsc.world.oracle import solve
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.sim import TableWorld
from gsc.world.skeleton import SkeletonError, validate
from gsc.world.skill_scenes import VARIANTS, sample_skill_scene
from gsc.world.layout import SamplingError
from gsc.world.tasks import TASKS, get, load_task, sample_scene

SETTLE_S = 0.5
SETTLE_TOLERANCE = (0.01, np.radians(2.0))


@dataclass(frozen=True)
class CheckConfig:
    seeds: int = 100
    oracle_seeds: int = 20
    seed: int = 0
    tasks: tuple[str, ...] | None = None  # the tasks to check by name (the ten or the held-out suite; default: all ten)
    task_files: tuple[str, ...] = ()  # ... and these task files
    primitives: bool = True  # also measure the primitives


def scene_stays_put(world: TableWorld, scene: Scene) -> bool:
    world.reset(scene)
    world.settle(SETTLE_S)
    after = world.read()
    return all(
        d <= SETTLE_TOLERANCE[0] and a <= SETTLE_TOLERANCE[1]
        for d, a in (o.pose.distance(after.get(o.name).pose) for o in scene.objects)
    )


def run_check(config: CheckConfig = CheckConfig(), progress: bool = True) -> dict:
    named = TASKS if config.tasks is None and not config.task_files else (config.tasks or ())
    tasks = {name: get(name) for name in named}  # an unknown name fails here ...
    tasks.update({t.name: t for t in map(load_task, config.task_files)})  # ... and a malformed file
    variants = VARIANTS if config.primitives else ()
    bar = tqdm(total=len(variants) * config.seeds + len(tasks) * (config.seeds + config.oracle_seeds),
               desc="world check", file=sys.stderr, disable=not progress)
    report: dict = {"primitives": {}, "tasks": {}}
    executions, seconds = 0, 0.0
    with TableWorld() as world:
        for i, variant in enumerate(variants):
            rng = np.random.default_rng([config.seed, i])
            successes = 0
            for _ in range(config.seeds):
                ss = sample_skill_scene(variant, world, rng)
                prim = PRIMITIVES[ss.primitive]
                params = prim.heuristic(ss.scene, ss.args, rng)
                start = time.perf_counter()
                out = prim.execute(world, ss.scene, ss.args, params)
                seconds += time.perf_counter() - start
                executions += 1
                successes += out.success
                bar.update()
            report["primitives"][variant] = successes / config.seeds
        for name, task in tasks.items():
            valid = 0
            for seed in range(config.seeds):
                try:
                    scene = sample_scene(task, seed)
                    validate(task.skeleton, scene)
                    valid += not P.failing(scene, task.initial) and scene_stays_put(world, scene)
                except (SamplingError, SkeletonError):
                    pass
                bar.update()
            solved = 0
            for seed in range(config.oracle_seeds):
                try:
                    scene = sample_scene(task, seed)
                except SamplingError:  # no scene to solve: counts as unsolved (valid_scenes says why)
                    bar.update()
                    continue
                start = time.perf_counter()
                result = solve(scene, task.skeleton, task.goal, world, np.random.default_rng([config.seed, seed]))
                seconds += time.perf_counter() - start
                executions += result.executions
                solved += result.success
                bar.update()
            report["tasks"][name] = {"valid_scenes": valid / config.seeds, "oracle_success": solved / config.oracle_seeds}
    bar.close()
    report["primitives_per_second"] = executions / seconds if seconds else None
    report["config"] = {"seeds": config.seeds, "oracle_seeds": config.oracle_seeds, "seed": config.seed, "tasks": list(tasks),
                        "task_files": list(config.task_files), "primitives": config.primitives}
    return report
