"""`gsc bench plan`: how long a whole plan takes, per task, and where the time goes.

Every task is planned `plans` times in this one process (scenes and noise from the dev split's first
trials, so the plans are those `gsc eval --split dev` makes), with a preset (`full` by default) and
the machine's threads, and the median reported per task: the whole plan and its parts as the
planner times them (`Plan.timings`: sampling, repairs, refine, rollout, Q, checks) and the rounds it
drew. Run it alone: the machine's other work is in every figure.
"""

from __future__ import annotations

import datetime
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from gsc.eval.evaluate import SPLITS, trial_seed
from gsc.eval.machine import cpu_model, git_commit
from gsc.models.library import SkillLibrary
from gsc.planning.planner import PlanParams, plan
from gsc.world.tasks import TASKS, get, sample_scene

PARTS = ("sampling_s", "repairs_s", "refine_s", "rollout_s", "q_s", "checks_s")


@dataclass(frozen=True)
class BenchPlanConfig:
    tasks: tuple[str, ...] = tuple(TASKS)
    plans: int = 5
    threads: int = 2
    preset: str = "full"
    models: str | None = None
    precision: str | None = None

    def __post_init__(self) -> None:
        for task in self.tasks:
            get(task)
        if not (isinstance(self.plans, int) and self.plans >= 1):
            raise ValueError(f"plans must be a whole number >= 1, got {self.plans!r}")
        if not (isinstance(self.threads, int) and self.threads >= 1):
            raise ValueError(f"threads must be a whole number >= 1, got {self.threads!r}")
        PlanParams.preset(self.preset)


def run_bench_plan(config: BenchPlanConfig = BenchPlanConfig(), progress: bool = True) -> dict:
    torch.set_num_threads(config.threads)
    library = SkillLibrary.load(config.models, precision=config.precision)
    params = PlanParams.preset(config.preset)
    plan(sample_scene(TASKS[config.tasks[0]], 0), TASKS[config.tasks[0]].skeleton, params, torch.Generator().manual_seed(0),
         library)  # warm up: the first plan of a process pays for loading and allocation
    report: dict = {"tasks": {}}
    bar = tqdm(total=len(config.tasks) * config.plans, desc="bench plan", file=sys.stderr, disable=not progress)
    for name in config.tasks:
        task = get(name)
        seconds, parts, rounds = [], {k: [] for k in PARTS}, []
        for i in range(config.plans):
            seed = trial_seed(SPLITS["dev"], i)
            scene = sample_scene(task, seed)
            start = time.perf_counter()
            p = plan(scene, task.skeleton, params, torch.Generator().manual_seed(seed), library)
            seconds.append(time.perf_counter() - start)
            for k in PARTS:
                parts[k].append(p.timings.get(k, 0.0))
            rounds.append(p.timings["rounds"])
            bar.update()
        report["tasks"][name] = {"median_s": float(np.median(seconds)), "max_s": float(np.max(seconds)),
                                 "parts_median_s": {k: round(float(np.median(v)), 4) for k, v in parts.items()},
                                 "rounds": rounds, "links": len(task.skeleton)}
    bar.close()
    report["slowest_task"] = max(report["tasks"], key=lambda t: report["tasks"][t]["median_s"])
    report["config"] = {"tasks": list(config.tasks), "plans": config.plans, "threads": torch.get_num_threads(), "preset": config.preset,
                        "params": params.to_json(), "precision": library.precision, "cpu": cpu_model(), "commit": git_commit(),
                        "date": datetime.date.today().isoformat()}
    return report
