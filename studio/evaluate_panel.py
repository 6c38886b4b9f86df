"""The Evaluate tab: how often does this work? Trials of the current task with the current planner
settings, run in the background on the project's runner (`gsc.eval.evaluate.run_trial` through
`gsc.runner.LocalRunner`, as `gsc eval` runs them), with a progress bar, the running success rate,
the failures by step and cause as a bar chart, and every trial listed: opening one plans it again
from its seed with the same settings (as `gsc.eval.gamma_examples.replay` does) and simulates it,
so its failure shows in the scene.

Trial i draws its scene with the seed `trial_seed(S, i)` from the seed S in the box (0: the dev
split's trials), exactly as `gsc eval --seed S` does. A task edited in the studio (or loaded from a
file) is written to a task file first and evaluated from it. Each trial is executed once: the rate is
the single-shot one. The run belongs to the server (`Evaluation`), not to a browser: closing the page
neither stops it nor loses it, a browser that opens later sees it, Cancel stops it after the trial
under way. One evaluation runs at a time; the studio stays usable beside it.
"""

from __future__ import annotations

import functools
import itertools
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gsc.eval.evaluate import EvalConfig, EvalError, run_trial, summarise
from gsc.planning.planner import PRESETS, PlanningError, PlanParams
from gsc.runner import LocalRunner
from gsc.world.tasks import HELDOUT, TASKS, TaskError, dumps, sample_scene

from studio import state as S
from studio import task_files
from studio.widgets import new_folder

if TYPE_CHECKING:
    from gsc.models.library import SkillLibrary
    from studio.app import Studio

MAX_TRIALS = 1000
LABEL_CHARS = 60
CHART_WIDTH_IN, CHART_DPI = 4.2, 100


# --- what is evaluated ----------------------------------------------------------------------------


def planner_settings(params: PlanParams) -> tuple[str, dict]:
    """(the preset, the fields over it) that give `params`: its own preset, or the one it differs from least."""
    mine = {k: v for k, v in params.to_json().items() if k != "trace"}

    def over(name: str) -> dict:
        base = PlanParams.preset(name).to_json()
        return {k: v for k, v in mine.items() if v != base[k]}

    preset = min(PRESETS, key=lambda name: (len(over(name)), name != "full"))
    return preset, over(preset)


def task_source(state: S.StudioState, folder: str | Path) -> dict:
    """The EvalConfig fields that name the task on screen: a shipped task as it is by its name, anything
    else (edited, or from a file) as a task file written into `folder`; TaskError when it is no task."""
    source = state.source
    unedited = source is not None and not state.custom and list(state.goal) == list(source.goal)
    if unedited and (source.name in TASKS or source.name in HELDOUT):
        return {"task": source.name}
    task = source if unedited else task_files.to_task(state, task_files.default_name(state), "edited in the studio")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / task_files.file_name(task.name)
    path.write_text(dumps(task))
    return {"task_file": str(path)}


def eval_config(state: S.StudioState, trials: int, seed: int, folder: str | Path, library: "SkillLibrary",
                workers: int = 1) -> EvalConfig:
    """The evaluation of the studio's task and planner settings: `trials` trials drawn from `seed`, each
    executed once, planned with `library` (its folder and precision for worker processes)."""
    if not (isinstance(trials, int) and 1 <= trials <= MAX_TRIALS):
        raise EvalError(f"trials must be a whole number in [1, {MAX_TRIALS}], got {trials!r}")
    if not (isinstance(seed, int) and 0 <= seed < S.SEED_LIMIT):
        raise EvalError(f"the seed must be a whole number in [0, 2^32), got {seed!r}")
    if workers > 1 and library.root is None:
        raise EvalError("these skill models live in this process only (no folder to load them from): run with 1 worker")
    preset, plan = planner_settings(S.plan_params(state))
    return EvalConfig(**task_source(state, folder), preset=preset, plan=plan, trials=trials, seed=seed, workers=workers,
                      best_of=1, models=None if library.root is None else str(library.root), precision=library.precision)


# --- a run ----------------------------------------------------------------------------------------


_SERIALS = itertools.count()


@dataclass
class Evaluation:
    """One evaluation's state: its config and the trials' records as they finish."""

    config: EvalConfig
    serial: int = field(default_factory=_SERIALS.__next__)  # names this run for the panel's caches
    records: dict[int, dict] = field(default_factory=dict)  # trial index -> run_trial's record
    order: list[int] = field(default_factory=list)  # the trials in the order they finished
    status: str = "running"  # "running", "cancelled", "done" or "failed"
    error: str | None = None
    started: float = field(default_factory=time.monotonic)
    seconds: float = 0.0
    cancel: threading.Event = field(default_factory=threading.Event)
    finished: threading.Event = field(default_factory=threading.Event)

    @property
    def done(self) -> int:
        return len(self.records)

    @property
    def succeeded(self) -> int:
        return sum(bool(r["success"]) for r in self.records.values())

    def summary(self) -> dict | None:
        """gsc.eval.evaluate.summarise over the trials finished so far (None before the first)."""
        return summarise([self.records[i] for i in sorted(self.records)], self.config) if self.records else None


def progress_text(ev: Evaluation) -> str:
    """The run in a line or two: the rate so far, how far it is, and how it ended."""
    c, n = ev.config, ev.done
    what = f"**{c.task}**, preset **{c.preset}**" + (f" with {', '.join(sorted(c.plan))}" if c.plan else "")
    head = f"{what}; seed {c.seed}" + (f" (the {c.split} split)" if c.split else "")
    if n == 0:
        rate = "no trial finished yet"
    else:
        mean = np.mean([r["planning_s"] for r in ev.records.values()])
        rate = f"**{ev.succeeded} / {n}** succeeded: **{100 * ev.succeeded / n:.0f} %** (single shot; planning {mean:.1f} s a trial)"
    end = {"running": f"running: {n} of {c.trials} trials done",
           "cancelled": f"cancelled after {n} of {c.trials} trials",
           "done": f"done: {c.trials} trials in {ev.seconds:.0f} s",
           "failed": f"stopped by an error: {ev.error}"}[ev.status]
    return f"{head}\n\n{rate}\n\n*{end}.*"


def failure_counts(ev: Evaluation) -> dict[str, int]:
    """Failed trials by step and cause ("step 2 pull: collided with rack during the approach"), most first."""
    summary = ev.summary()
    return dict(summary["failures"]) if summary else {}


def trial_label(i: int, record: dict) -> str:
    """A trial as its button says it: number, outcome, where and why it failed, its seed."""
    if record["success"]:
        text = f"#{i + 1} ✓ (seed {record['seed']})"
    else:
        where = f"step {record['failed_step']} {record['failed_primitive']}: " if record.get("failed_step") else ""
        text = f"#{i + 1} ✗ {where}{record['reason']}"
    return text if len(text) <= LABEL_CHARS else text[: LABEL_CHARS - 1] + "…"


def failure_chart(counts: dict[str, int], trials: int) -> np.ndarray:
    """The failures by step and cause as a horizontal bar chart, an RGB image (H, W, 3) uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    labels = [k if len(k) <= 46 else k[:45] + "…" for k in counts] or ["no failures"]
    values = list(counts.values()) or [0]
    fig = Figure(figsize=(CHART_WIDTH_IN, 0.9 + 0.32 * len(labels)), dpi=CHART_DPI)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    y = np.arange(len(labels))[::-1]
    ax.barh(y, values, color="#d64541", height=0.6)
    ax.set_yticks(y, labels, fontsize=7)
    ax.set_xlim(0, max(1, max(values)) * 1.15)
    ax.set_xlabel(f"failed trials (of {trials})", fontsize=8)
    ax.tick_params(axis="x", labelsize=7)
    ax.xaxis.get_major_locator().set_params(integer=True)
    for yi, v in zip(y, values):
        ax.text(v, yi, f" {v}", va="center", fontsize=7)
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout(pad=0.4)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


# --- the controller -------------------------------------------------------------------------------


class Evaluator:
    """Starts, cancels and reports the studio's evaluation, and opens its trials (as `Runs` does for the Run tab)."""

    def __init__(self, studio: "Studio"):
        self.studio = studio
        self.current: Evaluation | None = None
        self._folder = tempfile.TemporaryDirectory(prefix="gsc-studio-eval-")
        self._thread: threading.Thread | None = None

    def start(self, trials: int, seed: int, workers: int = 1, client=None) -> Evaluation | None:
        st = self.studio
        with st.lock:
            if self.current is not None and self.current.status == "running":
                st.notify(client, "Evaluation refused", "an evaluation is already running: wait for it or cancel it", error=True)
                return None
            try:
                config = eval_config(st.state, trials, seed, Path(self._folder.name) / f"run{time.monotonic_ns()}",
                                     st.library, workers)
            except (EvalError, PlanningError, TaskError) as e:
                st.notify(client, "Cannot evaluate", str(e), error=True)
                return None
            ev = self.current = Evaluation(config)
            fn = functools.partial(run_trial, library=st.library) if workers == 1 else run_trial
            self._thread = threading.Thread(target=self._work, args=(ev, fn, client), name="studio-evaluation", daemon=True)
            self._thread.start()
            self._changed()
            return ev

    def _work(self, ev: Evaluation, fn, client) -> None:
        results = LocalRunner(ev.config.workers).run(fn, ((ev.config, i) for i in range(ev.config.trials)))
        try:
            for (_, i), record in results:
                with self.studio.lock:
                    ev.records[i] = record
                    ev.order.append(i)
                    self._changed()
                if ev.cancel.is_set():
                    break
        except Exception as e:  # reported in the panel and to the browser that started it
            ev.error = f"{type(e).__name__}: {e}"
        finally:
            results.close()
        with self.studio.lock:
            ev.seconds = time.monotonic() - ev.started
            ev.status = "failed" if ev.error else ("cancelled" if ev.done < ev.config.trials else "done")
            rate = f"{ev.succeeded} / {ev.done} succeeded" if ev.done else "no trial finished"
            self.studio.notify(client, f"Evaluation {ev.status}", ev.error or f"{ev.config.task}: {rate}.", error=bool(ev.error))
            self._changed()
        ev.finished.set()

    def _changed(self) -> None:
        st = self.studio
        with st.lock, st.quiet:
            st.evaluate_panel.refresh()

    def cancel(self) -> None:
        """Stop the running evaluation after the trial under way (the trials done stay listed)."""
        if self.current is not None:
            self.current.cancel.set()

    def open_trial(self, i: int, client=None):
        """Plan trial `i` again from its seed with the run's settings, on the scene it drew, then simulate it."""
        st = self.studio
        ev = self.current
        if ev is None or i not in ev.records:
            st.notify(client, "No such trial", f"trial {i + 1} has not finished", error=True)
            return None
        record = ev.records[i]
        task = ev.config.task_spec()
        job = st.replay(task, record["seed"], sample_scene(task, record["seed"]), ev.config.params(), client)
        if job is not None:
            threading.Thread(target=self._simulate_after, args=(job, client), name="studio-trial", daemon=True).start()
        return job

    def _simulate_after(self, job, client) -> None:
        job.finished.wait()
        st = self.studio
        with st.lock:
            if job.error is None and not job.cancelled and st.state.plan is job.result:
                st.runs.simulate(client)

    def close(self) -> None:
        self.cancel()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        self._folder.cleanup()


# --- the panel ------------------------------------------------------------------------------------


class EvaluatePanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        self.about = gui.add_markdown("")
        self.trials = gui.add_number("Trials", 10, min=1, max=MAX_TRIALS, step=1)
        self.seed = gui.add_number("Seed", 0, min=0, max=S.SEED_LIMIT - 1, step=1,
                                   hint="Trial i draws its scene from (seed, i), as gsc eval --seed does; 0 is the dev split")
        self.workers = gui.add_number("Workers", 1, min=1, max=16, step=1, hint="Processes running trials (1: in the studio's)")
        self.run = gui.add_button("Evaluate", hint="Run the trials in the background; the studio stays usable")
        self.stop = gui.add_button("Cancel evaluation", color="gray", disabled=True, hint="Stops after the trial under way")
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.status = gui.add_markdown("*No evaluation yet.*")
        self.chart = gui.add_image(failure_chart({}, 0), label="Failures by step and cause", format="png", visible=False)
        self._parent = gui.add_folder("Trials (open one to replay it)")
        self._folder = None
        self.buttons: dict[int, object] = {}  # trial -> its button, of the run `_listing`
        self._listing: int | None = None
        self._chart_key: tuple | None = None

        ev = studio.evaluator
        self.run.on_click(on(lambda e: ev.start(int(self.trials.value), int(self.seed.value), int(self.workers.value), e.client)))
        self.stop.on_click(on(lambda e: ev.cancel()))

    def refresh(self) -> None:
        st = self.studio.state
        try:
            preset, plan = planner_settings(S.plan_params(st))
            settings = f"preset **{preset}**" + (f" with {', '.join(sorted(plan))} changed" if plan else "")
        except PlanningError as e:
            settings = f"settings that cannot plan ({e})"
        self.about.content = (f"Trials of **{st.task or 'the custom task'}**{' as edited' if st.custom else ''} with {settings}: "
                              "each draws its own scene, plans and is simulated once.")
        ev = self.studio.evaluator.current
        running = ev is not None and ev.status == "running"
        self.run.disabled, self.stop.disabled = running, not running
        if ev is None:
            return
        self.progress.value = 100.0 * ev.done / ev.config.trials
        self.progress.animated = running
        self.status.content = progress_text(ev)
        counts = failure_counts(ev)
        key = (ev.serial, tuple(counts.items()), ev.done)
        if key != self._chart_key and ev.done:
            self.chart.image, self.chart.visible = failure_chart(counts, ev.done), True
            self._chart_key = key
        self._list_trials(ev)

    def _list_trials(self, ev: Evaluation) -> None:
        gui = self.studio.server.gui
        if self._listing != ev.serial:
            self._folder = new_folder(gui, self._parent, self._folder)
            self.buttons, self._listing = {}, ev.serial
        with self._folder:
            for i in ev.order[len(self.buttons):]:
                button = gui.add_button(trial_label(i, ev.records[i]), color="green" if ev.records[i]["success"] else "red")
                button.on_click(self.studio.quiet.wrap(lambda e, i=i: self.studio.evaluator.open_trial(i, e.client)))
                self.buttons[i] = button
