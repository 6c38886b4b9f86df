"""`gsc bench planners`: the planners' seconds per plan, side by side in one run on this machine.

Each planner (`gsc_<preset>` for a GSC preset, `policy_cem`, `random_cem`, `policy_shooting`: the
names the result files use) plans the same scenes of one task (default constrained_packing/3, eight links;
the dev split's first trials, as `gsc eval --split dev` draws them) in this one process, after one
warm-up plan each; the planners take turns scene by scene, so a slow spell on a shared machine
falls on all of them. Reported: each planner's mean and median seconds per plan, and the ratios of
every other planner's mean to each GSC preset's (`cem_over_gsc_full` is Policy CEM's over full).
"""

from __future__ import annotations

import datetime
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from gsc.eval.evaluate import SPLITS, EvalConfig, make_plan, trial_seed
from gsc.eval.machine import cpu_model, git_commit
from gsc.models.library import SkillLibrary
from gsc.world.tasks import get, sample_scene

BASELINES = ("policy_cem", "random_cem", "policy_shooting")
SHORT = {"policy_cem": "cem"}  # the ratio names: cem_over_gsc_full


@dataclass(frozen=True)
class BenchPlannersConfig:
    task: str = "constrained_packing/3"
    planners: tuple[str, ...] = ("gsc_full", "gsc_paper", "policy_cem")
    plans: int = 3
    threads: int = 2
    cem: dict = field(default_factory=dict)  # CEMParams fields, as `gsc eval --cem`
    models: str | None = None
    precision: str | None = None

    def __post_init__(self) -> None:
        get(self.task)
        if not self.planners or len(set(self.planners)) != len(self.planners):
            raise ValueError(f"planners must be distinct names, got {list(self.planners)}")
        for name in self.planners:
            self.eval_config(name)
        for key in ("plans", "threads"):
            if not (isinstance(getattr(self, key), int) and getattr(self, key) >= 1):
                raise ValueError(f"{key} must be a whole number >= 1, got {getattr(self, key)!r}")

    def eval_config(self, label: str) -> EvalConfig:
        """The evaluation settings a planner label stands for (a ValueError naming what is wrong)."""
        if label.startswith("gsc_"):
            return EvalConfig(task=self.task, planner="gsc", preset=label[len("gsc_"):], precision=self.precision)
        if label not in BASELINES:
            raise ValueError(f"unknown planner {label!r} (known: gsc_PRESET, {', '.join(BASELINES)})")
        return EvalConfig(task=self.task, planner=label, cem=self.cem, precision=self.precision)


def run_bench_planners(config: BenchPlannersConfig = BenchPlannersConfig(), progress: bool = True) -> dict:
    torch.set_num_threads(config.threads)
    task = get(config.task)
    library = SkillLibrary.load(config.models, precision=config.precision)
    configs = {label: config.eval_config(label) for label in config.planners}
    warm = sample_scene(task, 0)
    for c in configs.values():  # the first plan of each pays for loading and allocation
        make_plan(c, task, warm, torch.Generator().manual_seed(0), library)
    seconds: dict[str, list[float]] = {label: [] for label in configs}
    bar = tqdm(total=config.plans * len(configs), desc="bench planners", file=sys.stderr, disable=not progress)
    for i in range(config.plans):
        seed = trial_seed(SPLITS["dev"], i)
        scene = sample_scene(task, seed)
        for label, c in configs.items():
            start = time.perf_counter()
            make_plan(c, task, scene, torch.Generator().manual_seed(seed), library)
            seconds[label].append(time.perf_counter() - start)
            bar.update()
    bar.close()
    mean = {label: float(np.mean(v)) for label, v in seconds.items()}
    ratios = {f"{SHORT.get(a, a)}_over_{b}": mean[a] / mean[b] for a in mean for b in mean if b.startswith("gsc_") and a != b}
    return {"task": config.task, "links": len(task.skeleton),
            "planners": {label: {"mean_s": mean[label], "median_s": float(np.median(v)), "seconds": [round(x, 3) for x in v]}
                         for label, v in seconds.items()},
            "ratios": ratios,
            "config": {"plans": config.plans, "threads": torch.get_num_threads(),
                       "params": {label: c.params().to_json() if c.planner == "gsc" else asdict(c.cem_params()) for label, c in configs.items()},
                       "precision": library.precision, "cpu": cpu_model(), "commit": git_commit(),
                       "date": datetime.date.today().isoformat()}}
