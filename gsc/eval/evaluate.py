"""`gsc eval --task T | --task-file F --planner P --preset NAME --split dev|test --trials N --out PATH`.

Trial i draws its scene with seed (S, i) and runs in a fresh PyBullet world, so its result does
not depend on which worker ran it or what ran before. The split names S (`SPLITS`): `dev` is where
the planner is tuned, `test` is run only to report. A plan is executed open loop in the simulator
(gsc.execution.sim); the trial succeeds when every step succeeds and the task's goal predicates
hold at the end.

Planners:
- `gsc`: the GSC planner with a preset (`PlanParams.preset`: `paper` or `full`) and `plan` on top.
  Its top-ranked candidate executed once is the single-shot result (the headline number);
  `best_of` top candidates tried in turn from the same start give best-of-k, reported separately.
- `random_cem`, `policy_cem`: the CEM baselines (gsc.planning.cem); `policy_shooting`: Policy CEM's
  prior alone, no search (their floor).
- `oracle`: the scripted oracle with simulator access (gsc.world.oracle), the upper reference.

With `out`, every finished trial is appended to `OUT.partial.jsonl` as it ends; run again with the
same settings, the trials already there are skipped (a line cut off by a kill is redone) and a
finished result file is taken as it is (more trials extend it, fewer leave it whole), so an
interrupted campaign loses nothing.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gsc.eval.machine import cpu_model, git_commit
from gsc.execution.sim import SimExecutor
from gsc.models.library import DEFAULT_ROOT, SkillLibrary, resolve_precision
from gsc.planning.planner import PlanParams
from gsc.runner import LocalRunner
from gsc.world import predicates as P
from gsc.world.primitives import PRIMITIVES, failure_cause
from gsc.world.sim import TableWorld
from gsc.world.tasks import Task, get, load_task, read_task, sample_scene

PLANNERS = ("gsc", "random_cem", "policy_cem", "policy_shooting", "oracle")
LOOP_MODES = ("replan", "open", "blind")  # gsc.planning.closed_loop.MODES, which comes with the planner
# dev: the trials the planner was developed on. test: drawn on 2026-12-22 from a seed no run had
# used; for reporting only (docs/results/README.md).
SPLITS = {"dev": 0, "test": 20261222}


class EvalError(ValueError):
    """Settings or files an evaluation cannot use, said in one line."""


@dataclass(frozen=True)
class EvalConfig:
    task: str | None = None  # one of the ten tasks or of the held-out suite, by name ...
    task_file: str | None = None  # ... or a task file
    planner: str = "gsc"
    preset: str = "full"  # gsc: PlanParams.preset, `plan` on top
    split: str | None = None  # "dev" or "test" (its seed, SPLITS); default: dev, unless `seed` is given
    trials: int = 100
    workers: int = 1
    seed: int | None = None
    out: str | None = None
    best_of: int = 5
    plan: dict = field(default_factory=dict)  # PlanParams fields over the preset, for gsc
    cem: dict = field(default_factory=dict)  # CEMParams fields for the CEM planners
    models: str | None = None
    precision: str | None = None  # the score networks' ("fp32" or "bf16"; default: the library's default)
    closed_loop: str | None = None  # "replan" (execute-monitor-replan), or its baselines "open" and "blind", gsc only
    perturb_after: int | None = None  # the perturbation protocol: displace an object after this step (1-based)

    def __post_init__(self):
        if self.task_file is not None:
            task = load_task(self.task_file)  # read and checked: a malformed file fails here
            if self.task is not None and self.task != task.name:
                raise EvalError(f"--task {self.task} and --task-file {self.task_file} (task {task.name}) name two tasks")
            object.__setattr__(self, "task", task.name)
        elif self.task is None:
            raise EvalError("give a task (its name) or a task file")
        else:
            get(self.task)
        if self.split is not None and self.split not in SPLITS:
            raise EvalError(f"unknown split {self.split!r} (known: {', '.join(SPLITS)})")
        if self.split is not None and self.seed is not None and self.seed != SPLITS[self.split]:
            raise EvalError(f"the {self.split} split is seed {SPLITS[self.split]}: give a split or a seed, not both")
        if self.seed is None:
            object.__setattr__(self, "seed", SPLITS[self.split or "dev"])
        if self.split is None:
            object.__setattr__(self, "split", next((name for name, s in SPLITS.items() if s == self.seed), None))
        if self.planner not in PLANNERS:
            raise EvalError(f"unknown planner {self.planner!r} (known: {', '.join(PLANNERS)})")
        if self.closed_loop not in (None, *LOOP_MODES) or (self.closed_loop and self.planner != "gsc"):
            raise EvalError(f"closed_loop is one of {', '.join(LOOP_MODES)}, with the gsc planner")
        for name in ("trials", "workers", "best_of"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise EvalError(f"{name} must be a whole number >= 1, got {getattr(self, name)!r}")
        if self.perturb_after is not None and not 1 <= self.perturb_after <= len(self.task_spec().skeleton):
            raise EvalError(f"perturb_after must name a step of the skeleton (1 to {len(self.task_spec().skeleton)})")
        resolve_precision(self.precision)  # a bad name fails here, before any worker starts
        self.params()
        self.cem_params()

    def task_spec(self) -> Task:
        return read_task(self.task_file) if self.task_file else get(self.task)

    def params(self) -> PlanParams:
        """The GSC planner's settings: the preset with `plan` on top (PlanningError naming what is wrong)."""
        return PlanParams.preset(self.preset, **self.plan)

    def cem_params(self):
        from gsc.planning.cem import CEMParams

        try:
            return CEMParams(prior="random" if self.planner == "random_cem" else "policy", **self.cem)
        except (TypeError, ValueError) as e:
            raise EvalError(f"bad CEM parameters: {e}") from None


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


def run_trial(job: tuple[EvalConfig, int], library: SkillLibrary | None = None) -> dict:
    """One trial. `library`: the skill models to plan with, for a caller that holds them already (the
    studio, running trials in its own process); by default the config's, loaded once per process."""
    config, i = job
    task = config.task_spec()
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
        library = library or task_library(config, task)
        generator = torch.Generator().manual_seed(seed)
        if config.closed_loop:
            return {**record, **_closed_loop_trial(config, task, scene, world, library, generator, seed, start)}
        p = make_plan(config, task, scene, generator, library)
        record["planning_s"] = time.perf_counter() - start
        record["scores"] = [float(v) for v in p.scores]
        record["score"] = p.score
        record.update(_execute(world, task, scene, p.skeleton, p.actions, p))
        if config.planner == "gsc":
            record["chosen_checks"] = chosen_checks(p)
            attempts = [record["success"]]
            for rank in range(1, min(config.best_of, len(p.ranking))):
                if any(attempts):
                    break
                attempts.append(_execute(world, task, scene, p.skeleton, p.candidate(rank).actions)["success"])
            record["best_of_k_success"] = bool(any(attempts))
            record["attempts"] = len(attempts)
            record["candidate_scores"] = [float(np.prod(p.candidate_scores[j])) for j in p.ranking]
    return record


def make_plan(config: EvalConfig, task, scene, generator: torch.Generator, library: SkillLibrary):
    """The config's planner (not the oracle) run on the scene: GSC with its preset, or a CEM baseline."""
    if config.planner == "gsc":
        from gsc.planning.planner import plan

        return plan(scene, task.skeleton, config.params(), generator, library)
    from gsc.planning.cem import cem_plan, policy_shooting

    baseline = policy_shooting if config.planner == "policy_shooting" else cem_plan
    return baseline(scene, task.skeleton, config.cem_params(), generator, library)


def chosen_checks(p) -> dict[str, float]:
    """The physical checks of the chosen chain: the plan's own where it ranked by them, else computed
    for that chain alone (on its states, without the rollout), after planning: a diagnostic of what
    the ranking did not look at."""
    if p.checks is not None:
        return {name: float(v[p.chosen]) for name, v in p.checks.items()}
    from gsc.planning.feasibility import candidate_checks

    checks = candidate_checks(p.skeleton, p.scene, p.actions[None], p.states[None])
    return {name: float(v[0]) for name, v in checks.items()}


def _closed_loop_trial(config: EvalConfig, task, scene, world, library, generator, seed: int, start: float) -> dict:
    from gsc.planning.closed_loop import displace_after, run_closed_loop

    perturb = None
    if config.perturb_after is not None:
        perturb = displace_after(config.perturb_after - 1, np.random.default_rng([seed, 99]))
    result = run_closed_loop(world, scene, task.skeleton, task.goal, config.params(), library, generator,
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
    out = {"task": config.task, "planner": config.planner, "preset": config.preset if config.planner == "gsc" else None,
           "split": config.split, "seed": config.seed, "trials": n,
           "success": sum(r["success"] for r in records) / n,
           "planning_s_mean": float(np.mean([r["planning_s"] for r in records]))}
    if config.planner == "gsc" and not config.closed_loop:
        out["best_of_k_success"] = sum(r["best_of_k_success"] for r in records) / n
        out["best_of"] = config.best_of
    if config.planner != "oracle" and not config.closed_loop:  # every planner's plan, diagnosed alike
        out.update(plan_diagnostics(records))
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


def plan_diagnostics(records: list[dict]) -> dict:
    """What the plans predicted beside what happened: the mean predicted success (the product of
    the plan's Q), the mean prediction error (cm) over the steps that ran and per step, and how many
    plans predicted their goal met."""
    n, errors = len(records), [r["prediction_error_cm"] for r in records if r.get("prediction_error_cm")]
    scores = [r["score"] for r in records if "score" in r]  # (records without a plan's score are left out)
    steps = max((len(e) for e in errors), default=0)
    by_step = [[e[k] for e in errors if len(e) > k] for k in range(steps)]
    return {"predicted_success_mean": float(np.mean(scores)) if scores else None,
            "prediction_error_cm_mean": float(np.mean([np.mean(e) for e in errors])) if errors else None,
            "prediction_error_cm_by_step": [round(float(np.mean(v)), 2) for v in by_step],
            "predicted_goal": sum(r.get("predicted_goal", False) for r in records) / n}


def evaluate(config: EvalConfig, progress: bool = True, runner=None) -> dict:
    """Run the config's trials (those not already on disk where `out` is given) and return, and write
    to `out`, the report: config, meta, summary and every trial."""
    runner = runner or LocalRunner(config.workers)
    settings = recorded_config(config)
    out = Path(config.out) if config.out else None
    records, meta = _resume(out, settings) if out else ({}, [])
    todo = [i for i in range(config.trials) if i not in records]
    bar = tqdm(total=config.trials, initial=config.trials - len(todo), desc=f"eval {config.task} {label(config)}",
               file=sys.stderr, disable=not progress)
    if todo:
        here = run_meta(config)
        meta.append(here)
        log = _open_partial(out, settings, here) if out else None
        try:
            for (_, i), record in runner.run(run_trial, ((config, i) for i in todo)):
                records[i] = record
                if log is not None:
                    log.write(json.dumps({"record": record}) + "\n")
                    log.flush()
                    os.fsync(log.fileno())
                ok = sum(records[j]["success"] for j in records if j < config.trials)
                bar.update()
                bar.set_postfix(success=f"{ok}/{len(records)}")
        finally:
            if log is not None:
                log.close()
    bar.close()
    n = config.trials  # trials already on disk beyond those asked for are kept, never dropped
    while n in records:
        n += 1
    ordered = [records[i] for i in range(n)]
    report = {"config": settings, "meta": meta, "summary": summarise(ordered, config), "trials": ordered}
    if out and (todo or partial(out).exists() or not out.exists()):
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(report, indent=1) + "\n")
        tmp.replace(out)
        if len(records) == n:
            partial(out).unlink(missing_ok=True)
    return report


def label(config: EvalConfig) -> str:
    """What a result file calls the planner: `gsc_<preset>` for GSC, else the planner's name."""
    return f"gsc_{config.preset}" if config.planner == "gsc" else config.planner


def recorded_config(config: EvalConfig) -> dict:
    """The settings a result file records and a resumed run must match: the config without where it
    is written and how many workers ran it, the precision as this machine resolves it, the planner's
    settings in full, and the task itself."""
    d = {**asdict(config), "precision": resolve_precision(config.precision)}
    for k in ("out", "workers", "trials"):
        d.pop(k)
    if config.planner == "gsc":
        d["params"] = config.params().to_json()
    elif config.planner != "oracle":
        d["cem_params"] = asdict(config.cem_params())
    d["task_spec"] = config.task_spec().to_json()
    return d


def run_meta(config: EvalConfig) -> dict:
    """Where and on what a run ran: the commit, the models' hashes, the CPU, versions, when."""
    return {"commit": git_commit(), "models": models_hashes(config.models), "cpu": cpu_model(), "cores": os.cpu_count(),
            "python": platform.python_version(), "torch": torch.__version__,
            "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def models_hashes(root: str | None) -> dict[str, str]:
    """sha256 (first 16 hex digits) of each checkpoint file under the models root, by skill/part."""
    root = Path(root) if root else DEFAULT_ROOT
    return {f"{p.parent.name}/{p.stem}": hashlib.sha256(p.read_bytes()).hexdigest()[:16] for p in sorted(root.glob("*/*.safetensors"))}


def partial(out: Path) -> Path:
    return out.with_name(out.name + ".partial.jsonl")


def _resume(out: Path, settings: dict) -> tuple[dict[int, dict], list[dict]]:
    """The trials already on disk for these settings (a finished result file, then the partial log)
    and the meta of the runs that made them; EvalError where either was made with other settings."""
    records: dict[int, dict] = {}
    meta: list[dict] = []
    if out.exists():
        try:
            done = json.loads(out.read_text())
            saved = done["config"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as e:
            raise EvalError(f"{out}: exists but is not a result file ({e}); remove it or write elsewhere") from None
        if saved != settings:
            raise EvalError(f"{out}: holds results of other settings ({_difference(saved, settings)}); remove it or write elsewhere")
        records.update({r["trial"]: r for r in done["trials"]})
        meta.extend(done.get("meta", []))
    log = partial(out)
    if log.exists():
        lines = log.read_text().split("\n")
        try:
            head = json.loads(lines[0])
        except json.JSONDecodeError:
            head = None
        if not isinstance(head, dict) or "config" not in head:
            raise EvalError(f"{log}: not a partial result log; remove it")
        if head["config"] != settings:
            raise EvalError(f"{log}: holds trials of other settings ({_difference(head['config'], settings)}); remove it or write elsewhere")
        for line in lines[1:]:  # a line cut off by a kill (no newline after it, or no JSON) is dropped
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "record" in entry:
                records.setdefault(entry["record"]["trial"], entry["record"])
            elif "meta" in entry:
                meta.append(entry["meta"])
    return records, meta


def _open_partial(out: Path, settings: dict, here: dict):
    """The partial log opened for appending (started with the settings if new), this run's meta written."""
    log = partial(out)
    log.parent.mkdir(parents=True, exist_ok=True)
    fresh = not log.exists()
    f = log.open("a")
    if fresh:
        f.write(json.dumps({"config": settings}) + "\n")
    else:
        f.write("\n")  # ends a line a kill may have cut off
    f.write(json.dumps({"meta": here}) + "\n")
    f.flush()
    return f


def _difference(saved: dict, settings: dict) -> str:
    keys = sorted(k for k in set(saved) | set(settings) if saved.get(k) != settings.get(k))
    return ", ".join(f"{k}: {saved.get(k)!r} there, {settings.get(k)!r} here" for k in keys[:3])
