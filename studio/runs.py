"""Running the chosen plan: Simulate in PyBullet (animated in the browser) and Send to robot.

`Runs` belongs to a `Studio` and does for the Run tab what the studio does for the others: its
methods take the studio's lock, start background jobs (one at a time, through the studio's `Jobs`)
and redraw. Both backends are `gsc.execution` executors; each simulation runs in a fresh world of its own,
so the studio's world (the scene being edited) is only touched once the run is over. Who may act
on the Run tab is `studio.control`'s rule: the browser that armed the robot, until its run ends.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from gsc.execution.base import StepReport
from gsc.planning.planner import PlanningError
from gsc.world.sim import DT, TableWorld

from studio import state as S
from studio.control import ARMED, NOT_YOURS, Control
from studio.executor_panel import RobotFactory, error_text, franka_backend
from studio.failures import failure_of
from studio.worker import Busy, Job

if TYPE_CHECKING:
    from studio.app import Studio

SIM_DRAW_HZ = 30.0

ExecutorFactory = Callable[[Callable[[TableWorld], None]], object]  # on_frame -> an Executor


class Runs:
    def __init__(self, studio: "Studio", executor_factory: ExecutorFactory | None = None,
                 robot_factory: RobotFactory = franka_backend):
        self.studio = studio
        self._sim_world: TableWorld | None = None
        self.executor_factory = executor_factory or self.sim_executor
        self.robot_factory = robot_factory
        self.robot, self.robot_address, self.robot_armed = None, "", False
        self.control = Control()
        self.robot_speed = 0.2  # the Franka executor's speed factor for the next run
        self.robot_log: list[str] = []
        self._pending_send = False
        self.reports: list[StepReport] = []  # of the last run, one per step (the latest report of each)
        self.sim_speed = 1.0  # x real time; 0: as fast as the simulation runs
        studio.server.on_client_disconnect(self.browser_left)

    def sim_executor(self, on_frame):
        """A simulation in a fresh world, as an evaluation's trial runs: what ran in a PyBullet world
        before changes the details of what runs next, so a plan replays its trial's outcome exactly."""
        from gsc.execution.sim import SimExecutor

        if self._sim_world is not None:
            self._sim_world.close()
        self._sim_world = TableWorld()
        return SimExecutor(world=self._sim_world, on_frame=on_frame, frame_every=8)

    def refresh(self) -> None:
        st = self.studio
        with st.lock, st.quiet:
            st.executor_panel.refresh()
            st.plan_bar.refresh()
            st.look.view.draw(st.look.current())  # (a robot run makes the last Look stale)

    # --- who may act --------------------------------------------------------------------------

    def not_yours(self, client, what: str) -> bool:
        """Refuse a Run-tab action to a browser that does not hold control (telling it, putting back what
        it changed)."""
        if self.control.permits(client):
            return False
        self.studio.notify(client, f"Cannot {what}", NOT_YOURS, error=True)
        self.refresh()
        return True

    def armed_refusal(self) -> str | None:
        """Why the plan, scene and skeleton cannot change now (None: they can)."""
        return ARMED if self.control.held else None

    def set_value(self, name: str, value, client=None) -> None:
        """A Run-tab setting (`sim_speed`, `robot_speed`) from the panel, if this browser may."""
        with self.studio.lock:
            if not self.not_yours(client, "change the run's settings"):
                setattr(self, name, value)

    def browser_left(self, client) -> None:
        """The browser in control went away: an idle armed robot is disarmed (no one else could); a run
        goes on, with Stop open to every browser."""
        with self.studio.lock:
            if self.control.holds(client) and self.studio.jobs.busy != "robot run":
                self.arm(False)
                self.studio.notify(None, "Robot disarmed", f"browser {client.client_id}, which armed it, has left")

    # --- simulation -----------------------------------------------------------------------------

    def simulate(self, client=None) -> Job | None:
        st = self.studio
        with st.lock:
            if self.not_yours(client, "simulate"):
                return None
            try:
                plan = S.chosen(st.state)
            except PlanningError as e:
                st.notify(client, "Cannot simulate", str(e), error=True)
                return None
            try:
                job = st.jobs.start("simulation", lambda j: self._run(j, self.executor_factory(self.animator(plan.scene)), plan),
                                    lambda j: self._done(j, plan), client)
            except Busy as e:
                st.notify(client, "Simulation refused", str(e), error=True)
                return None
            self.reports, st.state.failure = [], None
            st.view.draw(plan.scene)
            st.status = "Simulating the chosen plan..."
            self.refresh()
            return job

    def _run(self, job: Job, executor, plan):
        return executor.run(plan.scene, plan.skeleton, plan.actions, progress=self._on_report, stop=job.cancel)

    def animator(self, scene) -> Callable[[TableWorld], None]:
        """on_frame for the simulation: the robot and objects drawn from the world, paced to real time x speed."""
        st, names = self.studio, scene.names
        clock = {"t0": None, "steps0": 0, "drawn": 0.0}

        def on_frame(world: TableWorld) -> None:
            now = time.perf_counter()
            if clock["t0"] is None:
                clock["t0"], clock["steps0"] = now, world.steps
            if self.sim_speed > 0:
                ahead = (world.steps - clock["steps0"]) * DT / self.sim_speed - (now - clock["t0"])
                if ahead > 0:
                    time.sleep(min(ahead, 0.5))
            if now - clock["drawn"] < 1.0 / SIM_DRAW_HZ:
                return
            clock["drawn"] = now
            with st.lock, st.server.atomic():
                st.view.set_robot(world.robot.joints(), world.robot.width())
                for name in names:
                    st.view.set_pose(name, world.pose(name))

        return on_frame

    def _on_report(self, report: StepReport) -> None:
        with self.studio.lock:
            self.reports = [r for r in self.reports if r.index != report.index] + [report]
            self.refresh()

    def _done(self, job: Job, plan) -> None:
        st = self.studio
        with st.lock:
            what = "Simulation" if job.name == "simulation" else "Robot run"
            result = job.result
            if job.name == "robot run" and self.robot is not None:
                self.robot_armed = bool(getattr(self.robot, "armed", False))  # the Franka executor disarms after a run
            if job.name == "robot run" and not self.robot_armed:
                self.control.release()
            if job.error is not None:
                st.status = f"{what} failed: {error_text(job.error)}"
                st.notify(job.client, f"{what} failed", error_text(job.error), error=True)
            elif result is not None:
                if result.scene is not None and job.name == "simulation":
                    st.state.start_scene = plan.scene
                    st.state.scene = result.scene
                    st.world.reset(result.scene)
                st.state.failure = failure_of(plan, result.reports)
                bad = result.first_failure
                done = "stopped" if result.stopped else ("succeeded" if result.success else f"failed at step {bad.index + 1}: {bad.reason}")
                st.status = f"{what} {done}."
                st.notify(job.client, f"{what} {'done' if result.success else 'ended'}", st.status, error=not result.success)
            st.refresh()

    def stop(self) -> None:
        st = self.studio
        busy = st.jobs.busy
        if busy in ("simulation", "robot run"):
            st.jobs.cancel()
        if self.robot is not None and busy == "robot run":
            try:
                self.robot.stop()
            except Exception as e:
                st.notify(None, "Robot stop", error_text(e), error=True)

    def back_to_start(self, client=None) -> None:
        st = self.studio
        with st.lock:
            if st.refuse_if_busy(client, "reset the scene") or st.state.start_scene is None:
                return
            st.state.scene, st.state.start_scene = st.state.start_scene, None
            st.world.reset(st.state.scene)
            self.reports, st.state.failure = [], None
            st.refresh()

    def show_failure(self, client=None) -> None:
        """The failing step alone in the player (on the clean chain) and the camera on what went wrong."""
        st = self.studio
        with st.lock:
            failure = st.state.failure
            if failure is None:
                return
            st.set_focus(failure.index)
            trace = st.state.trace
            if trace is not None and trace.frames and not trace.live:
                st.show_step(len(trace.frames) - 1)
        st.camera.focus(failure.region(), client)

    # --- the robot ------------------------------------------------------------------------------

    def connect(self, address: str, client=None) -> None:
        st = self.studio
        with st.lock:
            if self.not_yours(client, "connect to the robot") or st.refuse_if_busy(client, "connect to the robot"):
                return
            address = address.strip()
            if not address:
                st.notify(client, "No robot address", "Type the robot's address first.", error=True)
                return
            try:
                backend = self.robot_factory(address)
                if hasattr(backend, "on_log"):
                    backend.on_log = self._robot_says
                backend.connect()
            except Exception as e:
                self.robot = None
                st.notify(client, "Robot not connected", error_text(e), error=True)
                return self.refresh()
            self.robot, self.robot_address, self.robot_armed = backend, address, False
            st.notify(client, "Robot connected", f"{address}: arm it to enable Send to robot.")
            self.refresh()

    def arm(self, on: bool, client=None) -> None:
        """Arm (this browser takes control) or disarm (it gives control back)."""
        st = self.studio
        with st.lock:
            if self.not_yours(client, "arm or disarm the robot"):
                return
            if st.jobs.busy == "robot run":
                st.notify(client, "Robot", "the robot is running the plan: press Stop robot", error=True)
                return self.refresh()
            if self.robot is None:
                self.robot_armed = False
                self.control.release()
                return self.refresh()
            try:
                self.robot.arm() if on else self.robot.disarm()
                self.robot_armed = on
            except Exception as e:
                self.robot_armed = False
                st.notify(client, "Robot", error_text(e), error=True)
            if self.robot_armed:
                self.control.take(client)
            else:
                self.control.release()
            self.refresh()

    def _robot_says(self, line: str) -> None:
        with self.studio.lock:
            self.robot_log = [*self.robot_log[-19:], line]
            self.refresh()

    def request_send(self, client=None) -> None:
        """Send to robot: checked here, then confirmed in a dialog (`confirm_send`)."""
        st = self.studio
        with st.lock:
            if self.not_yours(client, "send to the robot"):
                return
            why = None
            if st.state.plan is None:
                why = "there is no plan yet: press Plan first"
            elif self.robot is None:
                why = "no robot is connected"
            elif not self.robot_armed:
                why = "the robot is not armed"
            elif st.jobs.busy:
                why = f"{st.jobs.busy} is running"
            else:
                why = st.look.refusal()
            if why:
                st.notify(client, "Cannot send to the robot", why, error=True)
                return
            self._pending_send = True
            st.executor_panel.confirm(client, self.confirm_send)

    def confirm_send(self, client=None) -> Job | None:
        st = self.studio
        with st.lock:
            if self.not_yours(client, "send to the robot"):
                return None
            if not self._pending_send or self.robot is None or not self.robot_armed:
                return None
            self._pending_send = False
            waits = st.look.refusal()  # (the Camera field or the plan may have changed since the dialog opened)
            if waits is not None:
                st.notify(client, "Cannot send to the robot", waits, error=True)
                return None
            plan, robot = S.chosen(st.state), self.robot
            if hasattr(robot, "speed"):
                robot.speed = float(self.robot_speed)
            try:
                job = st.jobs.start("robot run", lambda j: self._run(j, robot, plan), lambda j: self._done(j, plan), client)
            except Busy as e:
                st.notify(client, "Send refused", str(e), error=True)
                return None
            self.reports, st.state.failure = [], None
            st.look.forget()  # the run moves things: the camera must look again before the next one
            st.status = f"Running the plan on the robot at {self.robot_address}..."
            self.refresh()
            return job

    def close(self) -> None:
        if self._sim_world is not None:
            self._sim_world.close()
            self._sim_world = None
