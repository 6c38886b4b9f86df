"""`gsc eval --task T --planner P --trials N --workers W --seed S --out PATH`.

Trial i draws its scene with seed (S, i) and runs in a fresh PyBullet world, so its result does
not depend on which worker ran it or what ran before. A plan is executed open loop in the
simulator (gsc.execution.sim); the trial succeeds when every step succeeds and the task's goal
predicates hold at the end.

Planners:
- `gsc`: the GSC planner. Its top-ranked candidate executed once is the single-shot result (the
  headline number); `best_of` top candidates tried in turn from the same start give best-of-k,
  reported separately.
- `random_cem`, `policy_cem`: the CEM baselines (gsc.planning.cem).
- `oracle`: the scripted oracle with simulator access (gsc.world.oracle), the upper reference.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gsc.execution.sim import SimExecutor
from gsc.models.library import SkillLibrary, resolve_precision
from gsc.runner import LocalRunner
from gsc.world import predicates as P
from gsc.world.primitives import PRIMITIVES, failure_cause
from gsc.world.sim import TableWorld
from gsc.world.tasks import get, sample_scene

PLANNERS = ("gsc", "random_cem", "policy_cem", "oracle")
LOOP_MODES = ("replan", "open", "blind")  # gsc.planning.closed_loop.MODES, which comes with the planner


@dataclass(frozen=True)
class EvalConfig:
    task: str
    planner: str = "gsc"
    trials: int = 100
    workers: int = 1
    seed: int = 0
    out: str | None = None
    best_of: int = 5
    plan: dict = field(default_factory=dict)  # PlanParams fields for gsc
    cem: dict = field(default_factory=dict)  # CEMParams fields for the CEM planners
    models: str | None = None
    precision: str | None = None  # the score networks' ("fp32" or "bf16"; default: the library's default)
    closed_loop: str | None = None  # "replan" (execute-monitor-replan), or its baselines "open" and "blind", gsc only
    perturb_after: int | None = None  # the perturbation protocol: displace an object after this step (1-based)

    def __post_init__(self):
        get(self.task)
        if self.planner not in PLANNERS:
            raise ValueError(f"unknown planner {self.planner!r} (known: {', '.join(PLANNERS)})")
        if self.closed_loop not in (None, *LOOP_MODES) or (self.closed_loop and self.planner != "gsc"):
            raise ValueError(f"closed_loop is one of {', '.join(LOOP_MODES)}, with the gsc planner")
        if self.trials < 1 or self.workers < 1 or self.best_of < 1:
            raise ValueError("trials, workers and best_of must be positive")
        resolve_precision(self.precision)  # a bad name fails here, before any worker starts


_LIBRARIES: dict = {}


def task_library(config: EvalConfig, task) -> SkillLibrary:
    """The skill models a task needs, at the config's precision (loaded once per worker process)."""
    key = (config.models, tuple(sorted({step.primitive for step in task.steps})), config.precision)
    if key not in _LIBRARIES:
        torch.set_num_threads(1)
        _LIBRARIES[key] = SkillLibrary.load(*key)
    return _LIBRARIES[key]


def trial_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0])


def _execute(world: TableWorld, task, scene, skeleton, actions, predicted=None) -> dict:
    """Run a plan's actions; with `predicted` (the Plan they come from) also say how far its
    predicted states were from the ones reached (`prediction_errors`) and whether its predicted end
    meets the goal."""
    result = SimExecutor(world).run(scene, skeleton, actions)
    goal_failures = P.failing(result.scene, task.goal) if result.success else []
    failure = result.first_failure
    out = {
        "success": bool(result.success and not goal_failures),
        "failed_step": None if failure is None else failure.index + 1,
        "failed_primitive": None if failure is None else failure.step.primitive,
        "reason": (failure.reason if failure else ("goal not met: " + ", ".join(goal_failures) if goal_failures else "")),
    }
    if predicted is not None:
        out["prediction_error_cm"] = prediction_errors(predicted, result.reports)
        out["predicted_goal"] = not P.failing(predicted.predicted_scene(len(predicted.skeleton)), task.goal)
    return out


def prediction_errors(plan, reports) -> list[float]:
    """For each step that succeeded, how far (cm, seen from above) the plan's predicted state put the
    objects the step moves from where they came to rest: the chain's consistency with its actions."""
    errors = []
    for r in reports:
        if r.status != "succeeded" or r.scene is None:
            break
        predicted = plan.predicted_scene(r.index + 1)
        moved = [r.step.args[i] for i in PRIMITIVES[r.step.primitive].moves]
        errors.append(round(100 * max(float(np.hypot(*np.subtract(r.scene.get(o).pose.position[:2], predicted.get(o).pose.position[:2])))
                                      for o in moved), 2))
    return errors


def run_trial(job: tuple[EvalConfig, int]) -> dict:
    config, i = job
    task = get(config.task)
    seed = trial_seed(config.seed, i)
    scene = sample_scene(task, seed)
    record: dict = {"trial": i, "seed": seed}
    with TableWorld() as world:
        start = time.perf_counter()
        if config.planner == "oracle":
            from gsc.world.oracle import solve

            result = solve(scene, task.skeleton, task.goal, world, np.random.default_rng(seed))
            record.update(success=result.success, planning_s=time.perf_counter() - start, executions=result.executions,
                          failed_step=None, failed_primitive=None,
                          reason="" if result.success else ("goal not met: " + ", ".join(result.goal_failures) if result.goal_failures else "no step sequence found"))
            return record
        library = task_library(config, task)
        generator = torch.Generator().manual_seed(seed)
        if config.closed_loop:
            return {**record, **_closed_loop_trial(config, task, scene, world, library, generator, seed, start)}
        if config.planner == "gsc":
            from gsc.planning.planner import PlanParams, plan

            p = plan(scene, task.skeleton, PlanParams(**config.plan), generator, library)
        else:
            from gsc.planning.cem import CEMParams, cem_plan

            prior = "random" if config.planner == "random_cem" else "policy"
            p = cem_plan(scene, task.skeleton, CEMParams(prior=prior, **config.cem), generator, library)
        record["planning_s"] = time.perf_counter() - start
        record["scores"] = [float(v) for v in p.scores]
        record["score"] = p.score
        record.update(_execute(world, task, scene, p.skeleton, p.actions, p if config.planner == "gsc" else None))
        if config.planner == "gsc":
            attempts = [record["success"]]
            for rank in range(1, min(config.best_of, len(p.ranking))):
                if any(attempts):
                    break
                attempts.append(_execute(world, task, scene, p.skeleton, p.candidate(rank).actions)["success"])
            record["best_of_k_success"] = bool(any(attempts))
            record["attempts"] = len(attempts)
            record["candidate_scores"] = [float(np.prod(p.candidate_scores[j])) for j in p.ranking]
    return record


def _closed_loop_trial(config: EvalConfig, task, scene, world, library, generator, seed: int, start: float) -> dict:
    from gsc.planning.closed_loop import displace_after, run_closed_loop
    from gsc.planning.planner import PlanParams

    perturb = None
    if config.perturb_after is not None:
        perturb = displace_after(config.perturb_after - 1, np.random.default_rng([seed, 99]))
    result = run_closed_loop(world, scene, task.skeleton, task.goal, PlanParams(**config.plan), library, generator,
                             perturb=perturb, mode=config.closed_loop)
    last = result.events[-1] if result.events else None
    failed = next((e for e in result.events if not e.success), None)
    return {
        "success": result.success,
        "planning_s": time.perf_counter() - start,
        "replans": result.replans,
        "goal_reached_at": None if result.goal_reached_at is None else result.goal_reached_at + 1,  # 1-based; the run ended there
        "events": [{"step": e.step + 1, "primitive": e.primitive, "success": e.success, "q": e.q,
                    "replan_from": None if e.replan_from is None else e.replan_from + 1, "why": e.why} for e in result.events],
        "failed_step": None if result.success or failed is None else failed.step + 1,
        "failed_primitive": None if result.success or failed is None else failed.primitive,
        "reason": "" if result.success else (last.why if last and last.why else
                                             ("goal not met: " + ", ".join(result.goal_failures) if result.goal_failures else "a step failed")),
    }


def summarise(records: list[dict], config: EvalConfig) -> dict:
    n = len(records)
    out = {"task": config.task, "planner": config.planner, "trials": n,
           "success": sum(r["success"] for r in records) / n,
           "planning_s_mean": float(np.mean([r["planning_s"] for r in records]))}
    if config.planner == "gsc" and not config.closed_loop:
        out["best_of_k_success"] = sum(r["best_of_k_success"] for r in records) / n
        out["best_of"] = config.best_of
        errors = [np.mean(r["prediction_error_cm"]) for r in records if r["prediction_error_cm"]]
        out["prediction_error_cm_mean"] = float(np.mean(errors)) if errors else None
        out["predicted_goal"] = sum(r["predicted_goal"] for r in records) / n
    if config.closed_loop:
        out["closed_loop"], out["perturb_after"] = config.closed_loop, config.perturb_after
        out["replans_mean"] = float(np.mean([r["replans"] for r in records]))
    failures: dict[str, int] = {}
    for r in records:
        if not r["success"]:
            key = f"step {r['failed_step']} {r['failed_primitive']}: {failure_cause(r['reason'])}" if r["failed_step"] else failure_cause(r["reason"])
            failures[key] = failures.get(key, 0) + 1
    out["failures"] = dict(sorted(failures.items(), key=lambda kv: -kv[1]))
    return out


def evaluate(config: EvalConfig, progress: bool = True, runner=None) -> dict:
    runner = runner or LocalRunner(config.workers)
    records: dict[int, dict] = {}
    bar = tqdm(total=config.trials, desc=f"eval {config.task} {config.planner}", file=sys.stderr, disable=not progress)
    for (_, i), record in runner.run(run_trial, ((config, i) for i in range(config.trials))):
        records[i] = record
        ok = sum(r["success"] for r in records.values())
        bar.update()
        bar.set_postfix(success=f"{ok}/{len(records)}")
    bar.close()
    ordered = [records[i] for i in range(config.trials)]
    recorded = {**asdict(config), "precision": resolve_precision(config.precision)}  # as this machine resolves it
    report = {"config": recorded, "summary": summarise(ordered, config), "trials": ordered}
    if config.out:
        Path(config.out).parent.mkdir(parents=True, exist_ok=True)
        Path(config.out).write_text(json.dumps(report, indent=1) + "\n")
    return report
