"""Background work: one job at a time (a plan, a simulation, a robot run), cancellable.

`Jobs.start` runs `work(job)` on a daemon thread and `done(job)` after it, on the same thread;
a second start while one runs raises `Busy` with a message naming the running job, so two plans
never interleave. `run_plan` is the planning job itself: the planner with a callback that records
every sampler step's denoised chain (known parts applied) for the live player and raises
`Cancelled` once Cancel is pressed.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from gsc.models.library import SkillLibrary
from gsc.planning.planner import Plan, PlanParams, plan
from gsc.planning.problem import build
from gsc.world.scene import Scene


log = logging.getLogger(__name__)


class Busy(RuntimeError):
    """Another job is running."""


class Cancelled(Exception):
    """Raised inside a job when Cancel was pressed."""


@dataclass
class Job:
    name: str
    client: object = None  # the browser that started it (notifications go there)
    cancel: threading.Event = field(default_factory=threading.Event)
    result: object = None
    error: BaseException | None = None
    cancelled: bool = False
    working: bool = True  # False once `work` has returned (while `done` reports it)
    finished: threading.Event = field(default_factory=threading.Event)

    def check(self) -> None:
        if self.cancel.is_set():
            raise Cancelled


class Jobs:
    def __init__(self):
        self._lock = threading.Lock()
        self.current: Job | None = None

    @property
    def busy(self) -> str | None:
        """The name of the job at work, if any (a job reporting its end no longer counts)."""
        job = self.current
        return job.name if job is not None and job.working else None

    def start(self, name: str, work: Callable[[Job], object], done: Callable[[Job], None], client=None) -> Job:
        with self._lock:
            if self.current is not None:
                raise Busy(f"{self.current.name} is already running: wait for it to finish or cancel it")
            job = self.current = Job(name, client)

        def run() -> None:
            try:
                job.result = work(job)
            except Cancelled:
                job.cancelled = True
            except Exception as e:  # reported by done(), never raised on the worker thread
                job.error = e
            job.working = False
            try:
                done(job)
            except Exception as e:
                log.exception("studio job %r: reporting its end failed", name)
                job.error = job.error or e
            finally:
                with self._lock:
                    self.current = None
                job.finished.set()

        threading.Thread(target=run, name=f"studio-{name}", daemon=True).start()
        return job

    def cancel(self) -> bool:
        job = self.current
        if job is None:
            return False
        job.cancel.set()
        return True

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the running job (if any) to finish; False on timeout."""
        job = self.current
        return job.finished.wait(timeout) if job is not None else True


def run_plan(
    scene: Scene,
    skeleton,
    params: PlanParams,
    seed: int,
    library: SkillLibrary,
    on_step: Callable[[int, int, np.ndarray], None],
    job: Job,
) -> Plan:
    """Plan with the trace on; `on_step(i, steps, denoised (N, D))` at every sampler step."""
    params = replace(params, trace=True)
    problem = build(scene, skeleton, params.link_gammas(len(tuple(skeleton))))
    steps = params.num_steps

    def callback(info: dict) -> None:
        job.check()
        frame = problem.known.project(info["denoised"].detach()).numpy().astype(np.float32)
        on_step(int(info["i"]), steps, frame)

    return plan(scene, skeleton, params, torch.Generator().manual_seed(int(seed)), library, callback)
