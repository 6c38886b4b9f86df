"""The Run tab: Simulate the chosen plan in PyBullet (the robot animated in the browser, each
step's outcome listed), and Send to robot through a robot backend.

Both go through the one executor interface (`gsc.execution.base.Executor`). Nothing moves a robot
without an address typed in, a connected and armed backend, a confirmation in a dialog and, when a
Camera is named, a Look that saw every object where the plan has it (`studio.look`); the
browser that armed it is the only one that may act here until its run ends (`studio.control`),
the others may press Stop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from gsc.execution.base import ExecutionError, ExecutionResult, Progress, StepReport
from gsc.world.scene import Scene
from gsc.world.skeleton import Step

if TYPE_CHECKING:
    from studio.app import Studio

STATUS_MARK = {"running": "…", "succeeded": "✓", "failed": "✗", "stopped": "■"}


class RobotBackend(Protocol):
    """What the studio needs of a robot executor (gsc.execution.franka.FrankaExecutor)."""

    name: str

    def connect(self) -> None: ...

    def arm(self) -> None: ...

    def disarm(self) -> None: ...

    def stop(self) -> None: ...

    def run(self, scene: Scene, skeleton: Sequence[Step], actions: np.ndarray, progress: Progress | None = None,
            stop=None) -> ExecutionResult: ...


RobotFactory = Callable[[str], RobotBackend]


def franka_backend(address: str) -> RobotBackend:
    """The Franka executor for the robot at `address` (franky; the calibration is the identity one)."""
    try:
        from gsc.execution.franka import FrankaExecutor
    except ImportError as e:
        raise ExecutionError(f"the Franka backend is not available here ({e})") from None
    return FrankaExecutor(address)


def error_text(e: BaseException) -> str:
    """An execution error in words, with what the operator can do about it when the executor says."""
    recover = getattr(e, "recover", None)
    return f"{e} (to recover: {recover})" if recover else str(e)


def outcome_lines(reports: list[StepReport]) -> str:
    if not reports:
        return "*Nothing run yet.*"
    lines = []
    for r in reports:
        why = f": {r.reason}" if r.reason else ""
        lines.append(f"{STATUS_MARK.get(r.status, '')} {r.index + 1}. `{r.step}` {r.status}{why}")
    return "\n\n".join(lines)


class ExecutorPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        with gui.add_folder("Simulation"):
            self.simulate = gui.add_button("Simulate", hint="Play the chosen plan in PyBullet from the scene it was planned for")
            self.stop = gui.add_button("Stop", color="red", disabled=True)
            self.speed = gui.add_slider("Animation speed (x real time)", 0.25, 4.0, 0.25, 1.0)
            self.back = gui.add_button("Back to the start", disabled=True, hint="The scene before the last simulation")
            self.outcome = gui.add_markdown(outcome_lines([]))
        with gui.add_folder("Robot", expand_by_default=False):
            self.address = gui.add_text("Robot address", "", hint="IP or host name of the Franka controller")
            self.connect = gui.add_button("Connect")
            self.armed = gui.add_checkbox("Armed", False, disabled=True, hint="An arming lasts one run")
            self.robot_speed = gui.add_slider("Robot speed factor", 0.05, 1.0, 0.05, 0.2)
            self.camera = gui.add_text("Camera", "", hint="An image file, opencv:N or realsense (one per camera, comma-separated): Send to robot then waits for "
                                       "a Look that sees the plan's scene (empty: the scene is trusted unseen)")
            self.look = gui.add_button("Look", hint="Perceive the scene the chosen plan starts from and compare it with the plan's")
            self.perceived = gui.add_markdown("")
            self.use_perceived = gui.add_button("Use the perceived scene", disabled=True,
                                                hint="Make what the camera saw the scene, to plan from it")
            self.send = gui.add_button("Send to robot", color="orange", disabled=True)
            self.stop_robot = gui.add_button("Stop robot", color="red", disabled=True)
            self.robot_status = gui.add_markdown("*Not connected.*")

        runs = studio.runs
        self.simulate.on_click(on(lambda e: runs.simulate(e.client)))
        self.stop.on_click(on(lambda e: runs.stop()))
        self.speed.on_update(on(lambda e: runs.set_value("sim_speed", float(self.speed.value), e.client)))
        self.back.on_click(on(lambda e: runs.back_to_start(e.client)))
        self.connect.on_click(on(lambda e: runs.connect(self.address.value, e.client)))
        self.armed.on_update(on(lambda e: runs.arm(bool(self.armed.value), e.client)))
        self.robot_speed.on_update(on(lambda e: runs.set_value("robot_speed", float(self.robot_speed.value), e.client)))
        self.camera.on_update(on(lambda e: studio.look.set_camera(self.camera.value, e.client)))
        self.look.on_click(on(lambda e: studio.look.look(e.client)))
        self.use_perceived.on_click(on(lambda e: studio.look.use_perceived(e.client)))
        self.send.on_click(on(lambda e: runs.request_send(e.client)))
        self.stop_robot.on_click(on(lambda e: runs.stop()))

    def refresh(self) -> None:
        studio, runs = self.studio, self.studio.runs
        running = studio.jobs.busy
        self.stop.disabled = running != "simulation"
        self.stop_robot.disabled = running != "robot run"
        self.simulate.disabled = running is not None
        self.back.disabled = studio.state.start_scene is None or running is not None
        self.outcome.content = outcome_lines(runs.reports)
        for handle, value in ((self.speed, runs.sim_speed), (self.robot_speed, runs.robot_speed)):
            if handle.value != value:  # (puts back what a browser without control changed)
                handle.value = value
        robot = runs.robot
        self.armed.disabled = robot is None
        if self.armed.value != runs.robot_armed:
            self.armed.value = runs.robot_armed
        look = studio.look
        if self.camera.value != look.spec:
            self.camera.value = look.spec
        self.look.disabled = look.looking or running == "robot run"
        self.use_perceived.disabled = not look.usable() or running is not None or runs.control.held
        self.perceived.content = look.markdown()
        self.send.disabled = robot is None or not runs.robot_armed or running is not None or look.refusal() is not None
        if robot is None:
            self.robot_status.content = "*Not connected.*"
        else:
            armed = f"**armed**, {runs.control.describe()}." if runs.control.held else "not armed."
            head = f"Connected to **{runs.robot_address}**, " + armed
            self.robot_status.content = "\n\n".join([head, *(f"`{line}`" for line in runs.robot_log[-4:])])

    def confirm(self, client, on_confirm: Callable[[object], None]) -> None:
        """Ask this browser to confirm sending the plan to the robot (a dialog with Confirm / Cancel)."""
        if client is None:
            return
        with client.gui.add_modal("Send the plan to the robot?") as modal:
            client.gui.add_markdown(
                f"The arm at **{self.studio.runs.robot_address}** will execute the chosen plan "
                f"({len(self.studio.state.plan.skeleton) if self.studio.state.plan else 0} steps). Keep the workspace clear "
                "and a hand on the emergency stop."
            )
            ok = client.gui.add_button("Confirm: move the robot", color="orange")
            cancel = client.gui.add_button("Cancel")

        def confirmed(event) -> None:
            modal.close()
            on_confirm(event.client)

        ok.on_click(confirmed)
        cancel.on_click(lambda e: modal.close())
