"""The Franka executor: the simulator's motion scripts, sent to a Franka arm through franky.

What is simulated is what is sent. `run` first measures where the robot's tool is, dry-runs the
whole plan from there in a PyBullet `TableWorld` (refusing when a step fails, unless told
otherwise), checks every waypoint against the calibration's workspace, and only then sends, step
by step, each script's commands:

- `Move(pose)`: a franky `CartesianMotion` to the tool pose in the robot-base frame
  (`calibration.world_to_base * pose`), with `ee_frame` set to the tool in the robot's configured
  end-effector frame (`inv(F_T_EE) * flange_to_tool`, F_T_EE read from the robot), so franky moves
  the tool point itself along the straight line. Its speed is the move's phase speed times the
  speed factor, as a relative dynamics factor.
- `Gripper("open", w)`: `Gripper.move(w)`; `Gripper("grasp", w)`: `Gripper.grasp(w)` with the command's
  tolerances (epsilon inner and outer, which the simulator's grasp honours too); a grasp whose fingers stop
  outside them fails the step.

Threads: every franky call runs on one of two daemon worker threads (arm, gripper) and is waited
for with a deadline, so a robot that stops answering costs a `ConnectionLost` within seconds,
never a hang, and cannot hold up the process at exit. `connect`, `arm`, `disarm`, `stop` and
`recover` may be called from a GUI thread while `run` works on another; `stop` makes the running
motion give way at once to a `CartesianStopMotion` (franky's stop for Cartesian control: it
brakes within the arm's limits and holds the pose; the gripper keeps what it holds).
"""

from __future__ import annotations

import concurrent.futures
import ipaddress
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsc.execution.base import (
    ConnectionLost,
    ExecutionError,
    ExecutionResult,
    OwnsWorld,
    Progress,
    RobotError,
    SafetyRefusal,
    StepReport,
)
from gsc.execution.safety import DryRun, RobotCalibration, Violation, check_look, check_scripts, dry_run, look_script
from gsc.execution.sim import check_plan
from gsc.world.motion import TRANSIT, Gripper, Move, MotionScript
from gsc.world.poses import Pose
from gsc.world.robot import MAX_WIDTH
from gsc.world.scene import GRIPPER_OPEN, Scene
from gsc.world.sim import REACH_TOL, TRANSIT_TOL, TableWorld
from gsc.world.skeleton import Step

log = logging.getLogger(__name__)

POLL_S = 0.02  # how often a running motion is checked for Stop and errors
CALL_TIMEOUT_S = 2.5  # a franky call that takes longer means the robot stopped answering
CONNECT_TIMEOUT_S = 4.0
STOP_TIMEOUT_S = 3.0  # time allowed for the arm to brake to a standstill
MOTION_MARGIN_S = 5.0  # beyond the expected duration, before a motion counts as stuck
GRIPPER_SPEED = 0.05  # m/s
GRASP_FORCE = 20.0  # N
RECOVER_HINT = "make sure the robot is clear, press Recover (automatic error recovery), then arm again"
RECONNECT_HINT = "check the cable, the robot's power and that FCI is enabled in Desk, then connect again"


GRIPPER_GIVE_UP_S = 1.0  # after a gripper stop, how long the stopped command may take to return


class _Timeout(Exception):
    pass


class _Worker:
    """One daemon thread making blocking franky calls: a call that never returns costs its caller a
    deadline, not a hang, and a daemon thread never holds up the process at exit."""

    def __init__(self, name: str):
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.stuck = False
        threading.Thread(target=self._serve, name=name, daemon=True).start()

    def _serve(self) -> None:
        while True:
            fn, box = self._jobs.get()
            if fn is None:
                return
            try:
                box.set_result(fn())
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                box.set_exception(e)

    def submit(self, fn: Callable) -> concurrent.futures.Future:
        box: concurrent.futures.Future = concurrent.futures.Future()
        self._jobs.put((fn, box))
        return box

    def call(self, fn: Callable, timeout: float):
        if self.stuck:
            raise _Timeout
        try:
            return self.submit(fn).result(timeout)
        except concurrent.futures.TimeoutError:
            self.stuck = True
            raise _Timeout from None

    def close(self) -> None:
        self._jobs.put((None, None))


def _franky():
    try:
        import franky
    except ImportError:
        raise ExecutionError("the Franka executor needs franky: pip install franky-control") from None
    return franky


def _affine(pose: Pose):
    return _franky().Affine(pose.matrix())


def _pose(affine) -> Pose:
    return Pose.from_matrix(np.asarray(affine.matrix))


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


@dataclass(frozen=True)
class MoveLog:
    step: int
    command: int
    phase: str
    target: Pose  # the tool pose commanded, world frame
    reached: Pose  # the tool pose the robot reports afterwards, world frame
    ee_in_base: Pose  # the robot's own report (O_T_EE: its end-effector frame in its base frame)
    seconds: float

    @property
    def error(self) -> tuple[float, float]:
        return self.target.distance(self.reached)


@dataclass(frozen=True)
class GripperLog:
    step: int
    command: int
    action: str
    width: float  # commanded
    measured: float  # the opening afterwards
    ok: bool
    seconds: float


@dataclass(frozen=True)
class StopLog:
    requested: float  # time.monotonic() when Stop was seen
    preempted: float  # when the stop motion replaced the running one
    standstill: float  # when the arm reported rest (nan when it never did)

    @property
    def latency(self) -> float:
        return self.standstill - self.requested


@dataclass
class Prepared:
    """A plan ready to send: the dry run's scripts, checked against the workspace."""

    scene: Scene  # the start scene the dry run used (the robot's measured tool pose when connected)
    dry: DryRun
    violations: list[Violation] = field(default_factory=list)

    @property
    def scripts(self) -> list[MotionScript]:
        return self.dry.scripts

    @property
    def safe(self) -> bool:
        return not self.violations

    def summary(self) -> str:
        moves = sum(len(s.moves()) for s in self.scripts)
        grips = sum(len(s.commands) - len(s.moves()) for s in self.scripts)
        failed = f"; {len(self.dry.failures)} step(s) fail in simulation (overridden)" if self.dry.failures else ""
        checks = "all inside the workspace" if self.safe else f"{len(self.violations)} outside the workspace"
        n = len(self.scripts)
        return f"{n} step{'s' if n != 1 else ''}, {moves} moves and {grips} gripper commands, {checks}{failed}"


class FrankaExecutor(OwnsWorld):
    name = "franka"

    def __init__(
        self,
        host: str,
        calibration: RobotCalibration | str | Path | None = None,
        speed: float = 0.2,
        *,
        world: TableWorld | None = None,
        allow_sim_failure: bool = False,
        perceive: Callable[[Scene], Scene] | None = None,
        realtime: bool | None = None,
        on_log: Callable[[str], None] | None = None,
    ):
        """`host`: the robot's FCI address (required: nothing guesses it). `speed` in (0, 1] scales every
        motion's velocity, acceleration and jerk. `perceive(expected) -> Scene` re-observes the world after
        each step (see gsc.perception). `realtime`: insist on a real-time kernel (libfranka's default); None
        means yes, except for a simulator on a loopback address."""
        if not isinstance(host, str) or not host.strip():
            raise ExecutionError("the Franka executor needs the robot's address (host), e.g. 172.16.0.2")
        if not 0.0 < float(speed) <= 1.0:
            raise ExecutionError(f"speed factor must lie in (0, 1], got {speed}")
        if calibration is None or isinstance(calibration, (str, Path)):
            calibration = RobotCalibration() if calibration is None else RobotCalibration.load(calibration)
        self.host = host.strip()
        self.calibration: RobotCalibration = calibration
        self.speed = float(speed)
        self.allow_sim_failure = allow_sim_failure
        self.perceive = perceive
        self.realtime = (not _is_loopback(self.host)) if realtime is None else realtime
        self.on_log = on_log
        self._keep_world(world)
        self._robot = None
        self._gripper = None
        self._arm: _Worker | None = None
        self._hand: _Worker | None = None
        self._ee_to_tool = Pose()
        self._v_max = 1.7
        self._armed = False
        self._running = False
        self._gripping = False  # a gripper command is in flight
        self._gripper_wedged = False  # a stopped gripper command never returned: its connection is unusable
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.moves: list[MoveLog] = []  # of the last run
        self.grips: list[GripperLog] = []
        self.last_stop: StopLog | None = None

    # --- state ----------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._robot is not None

    @property
    def armed(self) -> bool:
        return self._armed and self.connected

    @property
    def running(self) -> bool:
        return self._running

    def _say(self, text: str) -> None:
        log.info(text)
        if self.on_log is not None:
            self.on_log(text)

    # --- connection -----------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the arm and gripper connections (ConnectionLost when nobody answers in a few seconds)."""
        with self._lock:
            if self.connected:
                return
            franky = _franky()
            self._arm, self._hand = _Worker("franky-arm"), _Worker("franky-gripper")
            rt = franky.RealtimeConfig.Enforce if self.realtime else franky.RealtimeConfig.Ignore
            try:
                robot = self._call(lambda: franky.Robot(self.host, realtime_config=rt), "connect to the arm", CONNECT_TIMEOUT_S)
                gripper = self._call(lambda: franky.Gripper(self.host), "connect to the gripper", CONNECT_TIMEOUT_S, self._hand)
                state = self._call(lambda: robot.state, "read the robot state", worker=self._arm)

                def configure():
                    robot.relative_dynamics_factor = 1.0  # speed is set per motion; stops brake at full rate
                    return float(robot.translation_velocity_limit.max)

                self._v_max = self._call(configure, "configure the arm")
            except ExecutionError:
                self._drop_links()
                raise
            self._robot, self._gripper = robot, gripper
            self._gripper_wedged = False
            self._ee_to_tool = _pose(state.F_T_EE).inverse() * self.calibration.flange_to_tool
            self._say(f"connected to {self.host} (tool {np.round(self._ee_to_tool.position, 4).tolist()} m from the robot's end-effector frame)")

    def disconnect(self) -> None:
        self.disarm()
        with self._lock:
            self._robot = self._gripper = None
            self._drop_links()

    def close(self) -> None:
        """Disconnect, and close the dry-run world if the executor made it."""
        self.disconnect()
        self._close_world()

    def _drop_links(self) -> None:
        """Let the worker threads drop the franky objects: a destructor that blocks then blocks them, not us."""
        for w in (self._arm, self._hand):
            if w is not None:
                w.close()
        self._arm = self._hand = None

    def _lost(self, what: str, detail: str) -> ConnectionLost:
        self._armed = False
        self._robot = self._gripper = None
        self._drop_links()
        return ConnectionLost(f"lost the connection to the robot at {self.host} while trying to {what}: {detail}", recover=RECONNECT_HINT)

    def _call(self, fn: Callable, what: str, timeout: float = CALL_TIMEOUT_S, worker: _Worker | None = None):
        """Run a franky call on a worker with a deadline; translate what it raises."""
        worker = worker or self._arm
        if worker is None:
            raise ConnectionLost(f"cannot {what}: not connected to {self.host}", recover="connect first")
        try:
            return worker.call(fn, timeout)
        except _Timeout:
            raise self._lost(what, f"no answer within {timeout:.1f} s") from None
        except Exception as e:  # noqa: BLE001 - translated, or raised as it was
            raise self._translate(e, what) from None

    def _translate(self, e: Exception, what: str) -> Exception:
        franky = _franky()
        if isinstance(e, franky.NetworkException) or (type(e) is RuntimeError and "Net" in str(e)):
            return self._lost(what, str(e))  # (a state read that timed out raises a bare RuntimeError("Net Exception"))
        if isinstance(e, (franky.Exception, franky.GripperException)) or type(e) is RuntimeError:
            # control, command, invalid operation, ...; and franky's motion generator failing on the robot's side
            # (a bare RuntimeError such as "Motion planner failed with error code -111", met when a stop motion
            # is asked of an arm that is standing still)
            self._armed = False
            return RobotError(f"the robot refused to {what}: {e}", recover=RECOVER_HINT)
        return e

    # --- arming, stopping, recovering -----------------------------------------------------------

    def arm(self) -> None:
        """Allow the next run to move the robot (after the operator confirmed). Refused with errors pending."""
        if not self.connected:
            raise ExecutionError("cannot arm: not connected", recover="connect first")
        if self._call(lambda: self._robot.has_errors, "read the robot's errors"):
            raise RobotError("cannot arm: the robot reports errors", recover=RECOVER_HINT)
        if self._gripper_wedged:
            raise ConnectionLost("cannot arm: the gripper never answered the command it was stopped in",
                                 recover="disconnect and connect again")
        self._stop.clear()
        self._armed = True
        self._say(f"armed: the next run moves the robot at {self.host} (speed factor {self.speed:g})")

    def disarm(self) -> None:
        if self._armed:
            self._say("disarmed")
        self._armed = False

    def stop(self) -> None:
        """Halt at once (safe to call from any thread, at any time): the motion in progress brakes to a
        standstill and the robot holds its pose; the executor is disarmed."""
        self._stop.set()
        self._armed = False
        if not self._running and self.connected:
            threading.Thread(target=self._halt_quietly, name="franky-stop", daemon=True).start()

    def _halt_quietly(self) -> None:
        try:
            self._halt(time.monotonic())
        except ExecutionError as e:
            self._say(f"stop: {e}")

    def recover(self) -> bool:
        """franky's automatic error recovery; True when the robot reports no errors afterwards."""
        ok = self._call(lambda: self._robot.recover_from_errors(), "recover from errors", timeout=10.0)
        clear = not self._call(lambda: self._robot.has_errors, "read the robot's errors")
        self._say("recovered from errors" if ok and clear else "error recovery failed")
        return bool(ok and clear)

    def _halt(self, requested: float) -> StopLog:
        franky = _franky()
        hand = self._gripper
        if hand is not None and self._gripping:  # the gripper gives up too (from here: its worker is the one busy)
            threading.Thread(target=lambda: _quiet(hand.stop), name="franky-gripper-stop", daemon=True).start()
        try:
            self._call(lambda: self._robot.move(franky.CartesianStopMotion(), asynchronous=True), "stop", timeout=1.0)
        except RobotError:
            self._call(lambda: _quiet(self._robot.stop), "stop", timeout=1.0)
        preempted = time.monotonic()
        standstill = math.nan
        deadline = preempted + STOP_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                done = self._call(lambda: self._robot.join_motion(POLL_S), "stop")
            except RobotError:
                done = True
            if done and self._speed_now() < 0.005:
                standstill = time.monotonic()
                break
        self.last_stop = StopLog(requested, preempted, standstill)
        self._say(f"stopped: standstill {standstill - requested:.2f} s after Stop" if math.isfinite(standstill) else "stopped (no standstill report)")
        return self.last_stop

    def _let_go(self, box: concurrent.futures.Future) -> None:
        """After a gripper stop the stopped command returns (aborted). If it does not (franky-sim never answers
        a command it stopped), its worker is left to it, a fresh one reads the gripper's state, and no gripper
        command is sent on that connection again: arming needs a new connection."""
        try:
            box.result(GRIPPER_GIVE_UP_S)
        except concurrent.futures.TimeoutError:
            self._hand = _Worker("franky-gripper")
            self._gripper_wedged = True
            self._say("the gripper did not answer the command it was stopped in: connect again before the next run")
        except Exception:  # noqa: BLE001 - the stopped command's own complaint
            pass

    def _speed_now(self) -> float:
        twist = self._call(lambda: self._robot.current_cartesian_state.velocity.end_effector_twist, "read the velocity")
        return float(np.linalg.norm(np.asarray(twist.linear)))

    # --- measuring ------------------------------------------------------------------------------

    def tool_pose(self) -> Pose:
        """Where the tool point is now, world frame, as the robot reports it."""
        return self.calibration.to_world(self._ee_in_base() * self._ee_to_tool)

    def _ee_in_base(self) -> Pose:
        return _pose(self._call(lambda: self._robot.current_pose.end_effector_pose, "read the pose"))

    def gripper_width(self) -> float:
        return float(self._call(lambda: self._gripper.width, "read the gripper", worker=self._hand))

    def measured(self, scene: Scene) -> Scene:
        """`scene` with the robot as measured: tool pose, opening, and a held object carried along."""
        tool = self.tool_pose()
        width = float(np.clip(self.gripper_width(), 0.0, GRIPPER_OPEN))
        out = scene.replace(tool=tool, joints=None, gripper=width)  # the PyBullet Panda solves its own joints
        if scene.grasp is not None:
            out = out.with_pose(scene.grasp.obj, tool * scene.grasp.offset)
        return out

    # --- running a plan -------------------------------------------------------------------------

    def prepare(self, scene: Scene, skeleton: Sequence[Step], actions) -> Prepared:
        """Dry-run the plan and check its waypoints, moving nothing. Connected, it starts from the robot's
        measured pose; raises SafetyRefusal when the dry run fails (unless overridden)."""
        actions = check_plan(skeleton, actions)
        start = self.measured(scene) if self.connected else scene
        dry = dry_run(self.world, start, skeleton, actions, self.allow_sim_failure)
        violations = check_scripts(dry.scripts, self.calibration, start.tool)
        if self.perceive is not None:  # the camera looks first and after every step, the arm at the perception pose
            looks = [(0, -1, start)] + [(i, len(dry.scripts[i].commands), o.scene) for i, o in enumerate(dry.outcomes)]
            for i, j, at in looks:
                violations += [Violation(i, j, self.calibration.perception_pose, f"the move to the perception pose from there: {p}")
                               for p in check_look(self.world, at, self.calibration)]
        return Prepared(start, dry, violations)

    def run(
        self,
        scene: Scene,
        skeleton: Sequence[Step],
        actions: np.ndarray,
        progress: Progress | None = None,
        stop: threading.Event | None = None,
    ) -> ExecutionResult:
        actions = check_plan(skeleton, actions)
        if not self.connected:
            raise ExecutionError(f"not connected to the robot at {self.host}", recover="connect first")
        if not self.armed:
            raise ExecutionError("not armed: confirm and arm the executor before running", recover="arm")
        stopping = (lambda: self._stop.is_set() or stop.is_set()) if stop is not None else self._stop.is_set
        self._running = True
        self.moves, self.grips = [], []
        result = ExecutionResult(success=False, scene=scene)
        try:
            if self.perceive is not None:  # the plan starts from what the camera sees, the arm out of its way
                seen = self._look(-1, scene, stopping, "before the run")
                if seen is None:
                    result.stopped = True
                    return result
                scene = result.scene = seen
            prepared = self.prepare(scene, skeleton, actions)
            if not prepared.safe:
                shown = "; ".join(str(v) for v in prepared.violations[:3])
                more = f" (and {len(prepared.violations) - 3} more)" if len(prepared.violations) > 3 else ""
                raise SafetyRefusal(f"refused before any motion: {shown}{more}", recover="re-plan, or widen the workspace in the calibration file")
            self._say(f"dry run passed: {prepared.summary()}")
            result.scene = prepared.scene
            for i, step in enumerate(skeleton):
                if stopping():
                    result.stopped = True
                    break
                _report(progress, StepReport(i, step, "running", scene=result.scene))
                try:
                    status, reason = self._send(i, prepared.scripts[i], stopping)
                    # after a step that did not finish, where its objects are is unknown: without perception
                    # the report keeps them where they were before it (the robot is always as measured)
                    believed = prepared.dry.outcomes[i].scene if status == "succeeded" else result.scene
                    after = self.measured(believed)
                    if self.perceive is not None and status != "stopped":
                        back = Move(after.tool, TRANSIT)  # the next step's script starts where this one ended
                        after = self._look(i, believed, stopping, f"after step {i + 1}")
                        if after is None:
                            status, reason, after = "stopped", "stopped by the operator on the way to the perception pose", result.scene
                        elif status == "succeeded" and i + 1 < len(skeleton):
                            if self._send(i, MotionScript("look", (), (back,)), stopping)[0] == "stopped":
                                status, reason = "stopped", "stopped by the operator on the way back from the perception pose"
                            after = self.measured(after)
                except ExecutionError as e:
                    failed = StepReport(i, step, "failed", str(e), result.scene)
                    result.reports.append(failed)
                    _report(progress, failed)
                    e.result = result
                    raise
                report = StepReport(i, step, status, reason, after)
                result.reports.append(report)
                result.scene = after
                _report(progress, report)
                if status == "stopped":
                    result.stopped = True
                if status != "succeeded":
                    break
            else:
                result.success = True
        finally:
            self._running = False
            self._armed = False  # an arming lasts one run
        return result

    def _look(self, step: int, believed: Scene, stopping, when: str) -> Scene | None:
        """Move the tool to the calibration's perception pose (checked in the workspace and in simulation
        first, as any motion) and perceive the scene from there; None when stopped on the way. A scene that
        cannot be perceived (an object missing, or one whose support cannot be told) stops the run."""
        here = self.measured(believed)
        problems = check_look(self.world, here, self.calibration)
        if problems:
            raise SafetyRefusal(f"refused to move to the perception pose {when}: {'; '.join(problems)}",
                                recover="put a reachable perception_pose in the robot calibration")
        status, reason = self._send(step, look_script(self.calibration), stopping)
        if status == "stopped":
            return None
        if status != "succeeded":
            raise RobotError(f"could not reach the perception pose {when}: {reason}", recover=RECOVER_HINT)
        try:
            return self.perceive(self.measured(believed))
        except Exception as e:  # noqa: BLE001 - a world that cannot be seen is no world to go on in
            raise ExecutionError(f"could not perceive the scene {when}: {e}; nothing more was sent to the robot",
                                 recover="make the named objects visible to the camera, then re-plan") from None

    def _send(self, step: int, script: MotionScript, stopping: Callable[[], bool]) -> tuple[str, str]:
        for j, cmd in enumerate(script.commands):
            if stopping():
                self._halt(time.monotonic())
                return "stopped", "stopped by the operator"
            if isinstance(cmd, Move):
                outcome = self._move(step, j, cmd, stopping)
            else:
                outcome = self._grip(step, j, cmd, stopping)
            if outcome is not None:
                return outcome
        return "succeeded", ""

    def _move(self, step: int, j: int, move: Move, stopping) -> tuple[str, str] | None:
        franky = _franky()
        target = self.calibration.to_base(move.pose)
        velocity = float(np.clip(self.speed * move.velocity / self._v_max, 0.01, 1.0))
        dynamics = franky.RelativeDynamicsFactor(velocity, self.speed, self.speed)
        motion = franky.CartesianMotion(
            franky.RobotPose(_affine(target)), franky.ReferenceType.Absolute, dynamics, True, _affine(self._ee_to_tool)
        )
        before = self.tool_pose()
        dist, ang = before.distance(move.pose)
        deadline = time.monotonic() + 3.0 * (dist / (velocity * self._v_max) + ang / (velocity * 2.5)) + MOTION_MARGIN_S
        t0 = time.monotonic()
        self._call(lambda: self._robot.move(motion, asynchronous=True), f"start command {j + 1} of step {step + 1}")
        while not self._call(lambda: self._robot.join_motion(POLL_S), f"finish command {j + 1} of step {step + 1}"):
            if stopping():
                self._halt(time.monotonic())
                return "stopped", f"stopped by the operator during command {j + 1} (a {move.phase} move)"
            if time.monotonic() > deadline:
                self._halt(time.monotonic())
                raise RobotError(f"command {j + 1} of step {step + 1} (a move) did not finish within {deadline - t0:.0f} s", recover=RECOVER_HINT)
        ee = self._ee_in_base()
        reached = self.calibration.to_world(ee * self._ee_to_tool)
        self.moves.append(MoveLog(step, j, move.phase, move.pose, reached, ee, time.monotonic() - t0))
        err = move.pose.distance(reached)[0]
        if err > (TRANSIT_TOL if move.phase == TRANSIT else REACH_TOL):
            return "failed", f"the tool stopped {err * 100:.1f} cm short of its {move.phase} target"
        return None

    def _grip(self, step: int, j: int, cmd: Gripper, stopping) -> tuple[str, str] | None:
        hand = self._gripper
        width = float(np.clip(cmd.width, 0.0, MAX_WIDTH))
        if cmd.action == "grasp":
            job = lambda: hand.grasp(width, GRIPPER_SPEED, GRASP_FORCE, cmd.epsilon_inner, cmd.epsilon_outer)  # noqa: E731
        else:
            job = lambda: hand.move(width, GRIPPER_SPEED)  # noqa: E731
        t0 = time.monotonic()
        deadline = t0 + MAX_WIDTH / GRIPPER_SPEED + MOTION_MARGIN_S
        self._gripping = True
        box = self._hand.submit(job)
        try:
            while True:
                try:
                    ok = box.result(POLL_S)
                    break
                except concurrent.futures.TimeoutError:
                    pass
                except Exception as e:  # noqa: BLE001
                    raise self._translate(e, f"{cmd.action} the gripper") from None
                if stopping():
                    self._halt(time.monotonic())
                    self._let_go(box)
                    return "stopped", f"stopped by the operator during command {j + 1} (the gripper {cmd.action})"
                if time.monotonic() > deadline:
                    raise self._lost(f"{cmd.action} the gripper", f"no answer within {deadline - t0:.0f} s")
        finally:
            self._gripping = False
        measured = self.gripper_width()
        self.grips.append(GripperLog(step, j, cmd.action, width, measured, bool(ok), time.monotonic() - t0))
        if cmd.action == "grasp" and not ok:
            return "failed", f"grasp failed: the fingers closed to {measured * 100:.1f} cm, expected {width * 100:.1f} cm"
        if cmd.action == "open" and not ok:
            return "failed", f"the gripper did not open to {width * 100:.1f} cm (it is at {measured * 100:.1f} cm)"
        return None


def _quiet(fn):
    try:
        return fn()
    except Exception:  # noqa: BLE001 - a best-effort stop
        return None


def _report(progress: Progress | None, report: StepReport) -> None:
    if progress is not None:
        progress(report)
