"""The simulation executor: runs a plan's steps with physics in a PyBullet `TableWorld`.

Each step is `PRIMITIVES[step.primitive].execute(world, scene, step.args, params)` from the scene
the previous step left, exactly what data collection and planning evaluate. While a step runs the
world calls an observer every `frame_every` physics steps: it hands the world to `on_frame` (the
studio animates the robot from it) and checks the stop event, so Stop interrupts a motion in the
middle rather than at the end of the step.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import numpy as np

from gsc.execution.base import ExecutionError, ExecutionResult, OwnsWorld, Progress, StepReport
from gsc.world.primitives import PRIMITIVES, Outcome, PrimitiveError
from gsc.world.scene import Scene
from gsc.world.sim import TableWorld
from gsc.world.skeleton import Step


class _Stopped(Exception):
    """Raised inside the physics loop when the stop event is set."""


def check_plan(skeleton: Sequence[Step], actions) -> np.ndarray:
    """The actions as a (K, 4) float array for a K-step skeleton, or ExecutionError."""
    a = np.asarray(actions, dtype=float)
    if a.ndim != 2 or a.shape != (len(skeleton), 4):
        raise ExecutionError(f"actions have shape {a.shape}, expected ({len(skeleton)}, 4) for a {len(skeleton)}-step skeleton")
    if not np.all(np.isfinite(a)):
        raise ExecutionError("actions hold non-finite values")
    for i, step in enumerate(skeleton):
        if step.primitive not in PRIMITIVES:
            raise ExecutionError(f"step {i + 1}: unknown primitive {step.primitive!r} (known: {', '.join(PRIMITIVES)})")
    return a


class SimExecutor(OwnsWorld):
    name = "sim"

    def __init__(
        self,
        world: TableWorld | None = None,
        on_frame: Callable[[TableWorld], None] | None = None,
        frame_every: int = 8,
    ):
        self._keep_world(world)
        self.on_frame = on_frame
        self.frame_every = max(1, int(frame_every))
        self.outcomes: list[Outcome] = []  # of the last run, one per step that ran (scripts and records)

    def close(self) -> None:
        self._close_world()

    def run(
        self,
        scene: Scene,
        skeleton: Sequence[Step],
        actions: np.ndarray,
        progress: Progress | None = None,
        stop: threading.Event | None = None,
    ) -> ExecutionResult:
        actions = check_plan(skeleton, actions)
        stop = stop or threading.Event()
        world = self.world
        self.outcomes = []
        result = ExecutionResult(success=False, scene=scene)

        def observe(w: TableWorld) -> None:
            if self.on_frame is not None:
                self.on_frame(w)
            if stop.is_set():
                raise _Stopped

        world.watch(observe, self.frame_every)
        try:
            for i, step in enumerate(skeleton):
                if stop.is_set():
                    result.stopped = True
                    break
                _report(progress, StepReport(i, step, "running", scene=scene))
                try:
                    out = PRIMITIVES[step.primitive].execute(world, scene, step.args, actions[i])
                except _Stopped:
                    scene = world.read()
                    report = StepReport(i, step, "stopped", "stopped by the operator during the motion", scene)
                    result.reports.append(report)
                    result.stopped = True
                    _report(progress, report)
                    break
                except PrimitiveError as e:
                    out = Outcome(False, str(e), scene)
                self.outcomes.append(out)
                scene = out.scene
                report = StepReport(i, step, "succeeded" if out.success else "failed", out.reason, scene, out.contact)
                result.reports.append(report)
                _report(progress, report)
                if not out.success:
                    break
            else:
                result.success = True
        finally:
            world.watch(None)
        result.scene = scene
        return result


def _report(progress: Progress | None, report: StepReport) -> None:
    if progress is not None:
        progress(report)


def heuristic_actions(world: TableWorld, scene: Scene, skeleton: Sequence[Step], seed: int = 0) -> np.ndarray:
    """Each step's heuristic action, from the scene the previous step leaves in simulation: a plan that
    needs no model (for demonstrations and for testing the executors). (K, 4), normalised."""
    actions = []
    for step in skeleton:
        prim = PRIMITIVES[step.primitive]
        actions.append(prim.heuristic(scene, step.args, np.random.default_rng(seed)))
        scene = prim.execute(world, scene, step.args, actions[-1]).scene
    return np.array(actions)
