"""The one executor interface: run a plan's steps on some backend, one at a time.

An executor takes the scene the plan starts from, the skeleton and each step's normalised
parameters, and runs step after step: it compiles each step's motion script from the scene it
believes is current (what the simulator or perception says after the previous step), runs it,
reports progress, and stops at once when `stop` is set. It never raises for a failed step: the
outcome says what happened; it raises `ExecutionError` only for what prevents running at all
(no connection, an unsafe waypoint refused before motion, a robot error).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from gsc.world.scene import Scene
from gsc.world.sim import TableWorld
from gsc.world.skeleton import Step


class ExecutionError(RuntimeError):
    """Execution could not start or continue (safety refusal, lost connection, robot error).

    `result` holds what ran before the error (None when nothing did); `recover` names what the
    operator can do about it, in words (None when nothing but fixing the input helps).
    """

    def __init__(self, message: str, *, result: "ExecutionResult | None" = None, recover: str | None = None):
        super().__init__(message)
        self.result = result
        self.recover = recover


class SafetyRefusal(ExecutionError):
    """Refused before anything moved: a waypoint outside the workspace, or a failed dry run."""


class ConnectionLost(ExecutionError):
    """The robot stopped answering (or never answered): connect again before anything else."""


class RobotError(ExecutionError):
    """The robot reported an error (a reflex, a rejected command); `recover` says how to clear it."""


@dataclass(frozen=True)
class StepReport:
    index: int  # 0-based step number
    step: Step
    status: str  # "running" | "succeeded" | "failed" | "stopped"
    reason: str = ""  # why it failed or stopped
    scene: Scene | None = None  # the world after the step, when known
    contact: tuple[float, float, float] | None = None  # where a collision the reason names happened, when the backend knows


@dataclass
class ExecutionResult:
    success: bool
    reports: list[StepReport] = field(default_factory=list)  # the final report of every step that ran
    scene: Scene | None = None  # the world at the end
    stopped: bool = False

    @property
    def first_failure(self) -> StepReport | None:
        return next((r for r in self.reports if r.status != "succeeded"), None)


Progress = Callable[[StepReport], None]


class OwnsWorld:
    """A PyBullet `TableWorld` given to an executor, or made on first use and then closed by it."""

    def _keep_world(self, world: TableWorld | None) -> None:
        self._world = world
        self._own_world = world is None

    @property
    def world(self) -> TableWorld:
        if self._world is None:
            self._world = TableWorld()
        return self._world

    def _close_world(self) -> None:
        if self._own_world and self._world is not None:
            self._world.close()
            self._world = None


class Executor(Protocol):
    name: str

    def run(
        self,
        scene: Scene,
        skeleton: Sequence[Step],
        actions: np.ndarray,  # (K, 4) normalised parameters
        progress: Progress | None = None,
        stop: threading.Event | None = None,
    ) -> ExecutionResult: ...
