"""`gsc execute`: run a saved session's chosen plan in simulation or on a Franka, with the same checks
as the studio.

    gsc execute --session PATH --backend sim
    gsc execute --session PATH --backend franka --host 172.16.0.2 [--speed 0.2] [--calib PATH] [--yes]
                [--camera SPEC ... --camera-calib PATH [--tags PATH]] [--allow-sim-failure] [--json PATH]

On a Franka: the plan is dry-run in simulation from the robot's measured pose and every waypoint is
checked before anything is asked; then a confirmation (type `yes`, or `--yes`) arms the executor
for this one run. Ctrl-C stops the robot. With `--camera` the scene is perceived before the run
(the session's scene is only what is expected to be seen) and again after every step, so the
report holds the world as it is; the re-planning loop (gsc.planning.closed_loop) takes those scenes.
A calibration file listing several cameras takes one `--camera` for each, in its order; their views are fused.
On a Franka the arm first moves to the calibration's perception pose, out of the camera's view, and
the plan is dry-run again from what is seen there; it returns there to look after every step.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from gsc.execution.base import ExecutionError, ExecutionResult, StepReport

if TYPE_CHECKING:
    from gsc.world.scene import Scene

DEFAULT_CALIBRATION = str(Path(__file__).resolve().parents[2] / "assets" / "calibration" / "robot_identity.json")
MARK = {"running": "...", "succeeded": "ok", "failed": "FAILED", "stopped": "STOPPED"}


@dataclass(frozen=True)
class ExecuteConfig:
    session: str
    backend: str = "sim"  # "sim" | "franka"
    host: str | None = None
    yes: bool = False
    speed: float = 0.2
    calib: str = DEFAULT_CALIBRATION
    allow_sim_failure: bool = False
    camera: tuple[str, ...] = ()  # image sources for perception, one per camera: a file, opencv:N, realsense
    camera_calib: str | None = None
    tags: str | None = None
    json: str | None = None


def _ask(question: str) -> bool:
    try:
        return input(f"{question} Type 'yes' to go on: ").strip().lower() == "yes"
    except EOFError:
        return False


def run_execute(config: ExecuteConfig, echo: Callable[[str], None] = print, confirm: Callable[[str], bool] = _ask) -> int:
    """0 when every step succeeded, 1 when a step failed, was stopped or execution was refused, 2 for bad input."""
    from gsc.session import SessionError, load

    if config.backend not in ("sim", "franka"):
        echo(f"error: --backend must be sim or franka, got {config.backend!r}")
        return 2
    if config.backend == "franka" and not config.host:
        echo("error: the franka backend needs the robot's address: --host H (nothing guesses it)")
        return 2
    try:
        session = load(config.session)
    except SessionError as e:
        echo(f"error: {e}")
        return 2
    chosen = session.chosen()
    if chosen is None:
        echo(f"error: session {session.name!r} has no plan: plan it first (in the studio)")
        return 2
    actions = chosen[0]
    skeleton = session.skeleton

    def progress(r: StepReport) -> None:
        if r.status == "running":
            echo(f"step {r.index + 1}/{len(skeleton)} {r.step} ...")
        else:
            echo(f"step {r.index + 1}/{len(skeleton)} {r.step}: {MARK[r.status]}" + (f" ({r.reason})" if r.reason else ""))

    perceiver = None
    try:
        perceiver = _perceiver(config)
        scene = session.scene
        if perceiver is not None and config.backend == "sim":  # a robot looks from its perception pose (below)
            scene = perceiver(session.scene)
            _drift(echo, session.scene, scene)
        if config.backend == "sim":
            from gsc.execution.sim import SimExecutor

            ex = SimExecutor()
            try:
                result = ex.run(scene, skeleton, actions, progress)
            finally:
                ex.close()
        else:
            result = _on_franka(config, scene, skeleton, actions, progress, perceiver, echo, confirm)
            if result is None:
                return 1
    except ExecutionError as e:
        echo(f"error: {e}" + (f"\nto recover: {e.recover}" if e.recover else ""))
        if config.json and e.result is not None:
            _write(config.json, e.result, error=str(e))
        return 1
    except (ValueError, RuntimeError) as e:  # calibration files, perception (missing objects named)
        echo(f"error: {e}")
        return 1
    finally:
        if perceiver is not None:
            perceiver.close()
    echo("done: every step succeeded" if result.success else ("stopped" if result.stopped else "failed"))
    if config.json:
        _write(config.json, result)
    return 0 if result.success else 1


def _perceiver(config: ExecuteConfig):
    if not config.camera:
        return None
    from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP
    from gsc.perception.sources import open_perceiver

    return open_perceiver(config.camera, config.camera_calib or DEFAULT_CAMERA, config.tags or DEFAULT_TAG_MAP)


def _drift(echo, planned, seen) -> None:
    for o in planned.objects:
        d = float(((seen.get(o.name).pose.p - o.pose.p) ** 2).sum() ** 0.5)
        if d > 0.01:
            echo(f"perceived: {o.name} is {d * 100:.1f} cm from where the plan had it")


def _on_franka(config: ExecuteConfig, scene, skeleton, actions, progress, perceiver, echo, confirm) -> ExecutionResult | None:
    from gsc.execution.franka import FrankaExecutor

    first = True

    def perceive(expected: Scene) -> Scene:
        nonlocal first
        seen = perceiver(expected)
        if first:  # the first look, before the run: what moved since the plan was made
            first = False
            _drift(echo, expected, seen)
        return seen

    ex = FrankaExecutor(config.host, config.calib, config.speed, allow_sim_failure=config.allow_sim_failure,
                        perceive=perceive if perceiver is not None else None, on_log=echo)
    ex.connect()
    try:
        prepared = ex.prepare(scene, skeleton, actions)
        echo(f"dry run in simulation: {prepared.summary()}")
        if not prepared.safe:
            for v in prepared.violations:
                echo(f"  outside the workspace: {v}")
            echo("refused: nothing was sent to the robot")
            return None
        question = f"Move the robot at {config.host} through {len(skeleton)} steps at speed factor {config.speed:g}?"
        if perceiver is not None:
            question = (f"Move the robot at {config.host} to its perception pose, look, and (if the plan still passes the dry run "
                        f"from what the camera sees) through {len(skeleton)} steps at speed factor {config.speed:g}, looking after each?")
        if not (config.yes or confirm(question)):
            echo("not confirmed: nothing was sent to the robot")
            return None
        ex.arm()
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGINT, lambda *_: (echo("Ctrl-C: stopping the robot"), ex.stop()))
        try:
            return ex.run(scene, skeleton, actions, progress)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
    finally:
        ex.close()


def _write(path: str, result: ExecutionResult, error: str | None = None) -> None:
    doc = {
        "success": result.success, "stopped": result.stopped, "error": error,
        "steps": [{"index": r.index, "step": str(r.step), "status": r.status, "reason": r.reason} for r in result.reports],
        "scene": None if result.scene is None else result.scene.to_json(),
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(doc, indent=1) + "\n")


def _execute(args: argparse.Namespace) -> int:
    return run_execute(ExecuteConfig(
        session=args.session, backend=args.backend, host=args.host, yes=args.yes, speed=args.speed, calib=args.calib,
        allow_sim_failure=args.allow_sim_failure, camera=tuple(args.camera or ()), camera_calib=args.camera_calib, tags=args.tags,
        json=args.json,
    ))


def add_execute(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("execute", help="run a saved plan in simulation or on a Franka (dry run and checks first)")
    p.add_argument("--session", required=True, help="sessions/NAME (or its session.json)")
    p.add_argument("--backend", choices=["sim", "franka"], default="sim")
    p.add_argument("--host", default=None, help="the robot's FCI address (franka only; required there)")
    p.add_argument("--yes", action="store_true", help="do not ask before moving the robot")
    p.add_argument("--speed", type=float, default=0.2, help="speed factor in (0, 1] (franka)")
    p.add_argument("--calib", default=DEFAULT_CALIBRATION, help="robot calibration JSON: world-to-base, tool, workspace")
    p.add_argument("--allow-sim-failure", action="store_true", help="send even if a step fails in the dry run")
    p.add_argument("--camera", action="append", default=None,
                   help="perceive the scene first and after each step: a file, opencv:N, realsense (once per camera)")
    p.add_argument("--camera-calib", default=None, help="camera calibration JSON, one camera or several "
                   "(default: the shipped overhead camera)")
    p.add_argument("--tags", default=None, help="tag-to-object map JSON (default: assets/apriltags/tag_map.json)")
    p.add_argument("--json", default=None, help="write the outcome here")
    p.set_defaults(func=_execute)
