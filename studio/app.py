"""GSC Studio: the browser planning studio on viser (`gsc-studio`).

`Studio` owns the one shared state (every browser sees it), the PyBullet world the scene lives
in, the views and the panels. Its methods are what the panels' callbacks call: each takes the
lock, calls plain functions of `studio.state` / `studio.placement` / `studio.sessions`, and
redraws. Planning, simulation and robot runs are background jobs (`studio.worker.Jobs`), one at a
time, so the UI stays responsive and a second Plan is refused with a message.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import viser

from gsc.export import chain_glb, chain_scenes, scene_glb
from gsc.models.library import SkillLibrary
from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP, CalibrationError, TagMap, load_cameras
from gsc.planning.planner import PRESETS, PlanningError, PlanParams
from gsc.session import SessionError, check_name
from gsc.world.layout import SamplingError
from gsc.world.sim import TableWorld
from gsc.world.tasks import HELDOUT, TASKS, Task, TaskError, check_task, get, read_task, sample_scene

from studio import auth
from studio import sessions as sessions_io
from studio import state as S
from studio import task_files
from studio.chain import ChainSpec, parse_ranks
from studio.chain_view import ChainView
from studio.executor_panel import ExecutorPanel, RobotFactory, franka_backend
from studio.camera import CameraBar
from studio.evaluate_panel import EvaluatePanel, Evaluator
from studio.export import animation_html
from studio.failures import FailurePanel, FailureView
from studio.goal_panel import GoalPanel
from studio.look import Look
from studio.params_panel import ConstraintsPanel, ParamsPanel
from studio.placement import PlacementError, place, settled, yaw_of_gizmo
from studio.plan_panel import PlanBar
from studio.player import FrameCache, PlayerPanel
from studio.quiet import Quiet
from studio.runs import ExecutorFactory, Runs
from studio.scene_view import SceneView
from studio.sessions_panel import NONE, SessionsPanel
from studio.task_panel import TaskPanel
from studio.worker import Busy, Job, Jobs, run_plan

DEFAULT_TASK = "hook_reach/1"


class Studio:
    def __init__(
        self,
        server: viser.ViserServer,
        library: SkillLibrary,
        *,
        task: str | Task = DEFAULT_TASK,
        seed: int = 0,
        preset: str = "full",
        sessions_root: str | Path = "sessions",
        tasks_root: str | Path = "tasks",
        executor_factory: ExecutorFactory | None = None,
        robot_factory: RobotFactory = franka_backend,
        camera_calib: str | Path = DEFAULT_CAMERA,
        tag_map: str | Path = DEFAULT_TAG_MAP,
    ):
        """`library`: the skill models; `task` a task's name or a Task (from a file); `preset` the planner it
        opens with; task files are saved into `tasks_root`; `executor_factory(on_frame)` makes the Simulate
        executor (default: a SimExecutor in a world of its own); `robot_factory(address)` the Send-to-robot backend;
        `camera_calib` and `tag_map` the files the Robot panel's Look perceives with."""
        self.server, self.library = server, library
        self.sessions_root, self.tasks_root = Path(sessions_root), Path(tasks_root)
        self.lock = threading.RLock()
        self.quiet = Quiet()
        self.jobs = Jobs()
        self.log: list[tuple[str, str, bool]] = []  # every notification: (title, body, is_error)
        self.status = "Ready."
        self.world = TableWorld()
        self.runs = Runs(self, executor_factory, robot_factory)
        self.frames = FrameCache()
        self.last_release_s: float | None = None
        task = get(task) if isinstance(task, str) else task
        self.state = S.new_state(task, seed, settled(self.world, sample_scene(task, seed)), PlanParams.preset(preset))

        server.gui.configure_theme(control_width="large", show_share_button=False)
        self.view = SceneView(server, on_release=self.release)
        self.chain_view = ChainView(server.scene)
        self.failure_view = FailureView(server.scene)
        self.look = Look(self, camera_calib, tag_map)
        self.evaluator = Evaluator(self)
        gui = server.gui
        gui.add_markdown("**GSC Studio**: generative skill chaining")
        self.plan_bar = PlanBar(self)
        self.camera = CameraBar(self)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Task"):
            self.task_panel = TaskPanel(self)
            self.goal_panel = GoalPanel(self)
        with tabs.add_tab("Parameters"):
            self.params_panel = ParamsPanel(self)
            with gui.add_folder("Constraints"):
                self.constraints_panel = ConstraintsPanel(self)
        with tabs.add_tab("Player"):
            self.player = PlayerPanel(self)
        with tabs.add_tab("Run"):
            self.executor_panel = ExecutorPanel(self)
            self.failure_panel = FailurePanel(self)
        with tabs.add_tab("Evaluate"):
            self.evaluate_panel = EvaluatePanel(self)
        with tabs.add_tab("Sessions"):
            self.sessions_panel = SessionsPanel(self)
        self.refresh()

    # --- notifications and redraw ---------------------------------------------------------------

    def notify(self, client, title: str, body: str, error: bool = False) -> None:
        """Tell the browser that asked (a browser that has gone away simply misses it)."""
        self.log.append((title, body, error))
        if client is None or client.client_id not in self.server.get_clients():
            return
        try:
            client.add_notification(title, body, color="red" if error else "green", auto_close_seconds=None if error else 6.0)
        except Exception:
            pass

    def refresh(self) -> None:
        """Write the whole state into the panels and the scene."""
        with self.lock, self.quiet:
            self.view.draw(self.state.scene)
            if self.state.scene.joints is None:  # a scene without joint angles: the arm as the world solved it
                self.view.set_robot(self.world.robot.joints(), self.world.robot.width())
            for panel in (self.plan_bar, self.task_panel, self.goal_panel, self.params_panel, self.constraints_panel,
                          self.player, self.executor_panel, self.failure_panel, self.evaluate_panel, self.sessions_panel):
                panel.refresh()
            self._draw_chain()
            self.failure_view.draw(self.state.failure)
            self.look.view.draw(self.look.current())

    def refuse(self, client, what: str, why: str | None) -> bool:
        """If there is a `why`, tell the browser that asked and put back what it changed."""
        if why:
            self.notify(client, f"Cannot {what} now", why, error=True)
            self.refresh()
        return bool(why)

    def refuse_if_busy(self, client, what: str) -> bool:
        """Refuse an edit while a job runs or the robot is armed (the armed plan is the one that runs)."""
        busy = self.jobs.busy
        return self.refuse(client, what, f"{busy} is running: wait for it to finish or stop it." if busy
                           else self.runs.armed_refusal())

    def _problem_changed(self) -> None:
        """The scene or skeleton changed: an earlier plan no longer applies."""
        st = self.state
        st.plan, st.trace, st.step, st.rank = None, None, 0, 0
        st.focus, st.failure = None, None
        self.runs.reports = []
        S.recheck_constraints(st)
        self.refresh()

    # --- task, skeleton, scene ------------------------------------------------------------------

    def select_task(self, task: str, seed: int, client=None) -> None:
        """Switch to the task named `task` (shipped, held out, or loaded from a file) on the scene `seed` draws."""
        with self.lock:
            if self.refuse_if_busy(client, "change the task"):
                return
            try:
                chosen = S.known_task(self.state, task)
                scene = settled(self.world, sample_scene(chosen, int(seed)))
            except (KeyError, SamplingError) as e:
                self.notify(client, "No scene", str(e).strip("'\""), error=True)
                self.world.reset(self.state.scene)
                return self.refresh()
            S.select_task(self.state, chosen, int(seed), scene)
            self._problem_changed()
            self.camera.frame_all()

    def edit_goal(self, edit: Callable[[S.StudioState], None], client=None) -> None:
        """Change the goal predicates (a plan stays: the goal judges execution, the planner does not read it)."""
        with self.lock:
            try:
                edit(self.state)
            except (KeyError, IndexError) as e:
                self.notify(client, "Goal", str(e).strip("'\""), error=True)
            with self.quiet:
                self.goal_panel.refresh()

    def save_task(self, name: str, description: str = "", client=None) -> Path | None:
        """Write the problem as a task file into the tasks folder, once the library would load it."""
        with self.lock:
            try:
                path = task_files.save(self.state, name, self.tasks_root, description)
            except TaskError as e:
                self.notify(client, "Task not saved", str(e), error=True)
                return None
            self.notify(client, "Task saved", str(path))
            with self.quiet:
                self.goal_panel.refresh_list()
            return path

    def load_task(self, file_name: str, client=None) -> bool:
        """Open the task file `file_name` of the tasks folder on the current scene seed; a file the library
        refuses is named and changes nothing."""
        with self.lock:
            if self.refuse_if_busy(client, "load a task"):
                return False
            try:
                task, scene = task_files.read(self.tasks_root / file_name, self.state.seed)
                scene = settled(self.world, scene)
            except TaskError as e:
                self.notify(client, "Task not loaded", str(e), error=True)
                self.world.reset(self.state.scene)
                return False
            S.select_task(self.state, task, self.state.seed, scene)
            self.status = f"Loaded task {task.name} from {file_name}."
            self._problem_changed()
            self.camera.frame_all()
            self.notify(client, "Task loaded", f"{task.name} ({len(task.skeleton)} steps, goal {', '.join(task.goal)})")
            return True

    def replay(self, task: Task, seed: int, scene, params: PlanParams, client=None) -> Job | None:
        """Open `task` on `scene` (drawn with `seed` and not settled again, as an evaluation's trial drew it),
        with `params` and `seed` for the sampler, and plan it: the trial's plan comes out again."""
        with self.lock:
            if self.refuse_if_busy(client, "open a trial"):
                return None
            self.world.reset(scene)
            S.select_task(self.state, task, seed, scene)
            S.apply_params(self.state, params)
            self.state.sampler_seed = int(seed)
            self.status = f"Planning {task.name} again from seed {seed}..."
            self._problem_changed()
            self.camera.frame_all()
            return self.plan(client)

    def edit_skeleton(self, edit: Callable[[S.StudioState], None], client=None) -> None:
        with self.lock:
            if self.refuse_if_busy(client, "edit the skeleton"):
                return
            try:
                edit(self.state)
            except (KeyError, IndexError) as e:
                self.notify(client, "Skeleton", str(e).strip("'\""), error=True)
                return self.refresh()
            self._problem_changed()

    def set_scene(self, scene, client=None, what: str = "change the scene") -> bool:
        """Put `scene` (settled in the world) in place of the one being edited: an earlier plan no longer applies."""
        with self.lock:
            if self.refuse_if_busy(client, what):
                return False
            S.set_scene(self.state, settled(self.world, scene))
            self.state.start_scene = None
            self._problem_changed()
            return True

    def set_draggable(self, on: bool) -> None:
        with self.lock:
            self.view.set_draggable(on, self.state.scene)

    def release(self, name: str, position, wxyz, client=None) -> None:
        """A drag ended: check and settle the new placement, or put the object back."""
        t0 = time.perf_counter()
        with self.lock:
            if self.refuse_if_busy(client, "move objects"):
                return
            x, y = float(position[0]), float(position[1])
            try:
                scene = place(self.world, self.state.scene, name, x, y, yaw_of_gizmo(wxyz))
            except PlacementError as e:
                self.view.draw(self.state.scene)
                self.notify(client, "Placement refused", str(e), error=True)
                return
            S.set_scene(self.state, scene)
            self._problem_changed()
            self.server.flush()
        self.last_release_s = time.perf_counter() - t0

    # --- parameters and constraints -------------------------------------------------------------

    def edit_params(self, edit: Callable[[S.StudioState], None], client=None) -> None:
        """Change the plan parameters (PlanParams, the sampler seed); a value the planner refuses is named
        and the panel put back."""
        with self.lock:
            try:
                edit(self.state)
            except (PlanningError, KeyError, IndexError) as e:
                self.notify(client, "Parameters", str(e).strip("'\""), error=True)
            self._params_changed()

    def update_params(self, **changes) -> None:
        """Set PlanParams fields by name (scripts and tests)."""
        self.edit_params(lambda s: S.set_params(s, **changes))

    def edit_constraints(self, edit: Callable[[S.StudioState], None], client=None) -> None:
        with self.lock:
            try:
                edit(self.state)
            except (KeyError, IndexError, ValueError) as e:
                self.notify(client, "Constraint", str(e), error=True)
            self._params_changed()

    def _params_changed(self) -> None:
        with self.quiet:
            self.params_panel.refresh()
            self.constraints_panel.refresh()

    # --- planning -------------------------------------------------------------------------------

    def plan(self, client=None) -> Job | None:
        with self.lock:
            if self.refuse(client, "plan", self.runs.armed_refusal()):
                return None
            ok, message, _ = S.skeleton_status(self.state)
            if not ok:
                self.notify(client, "Cannot plan", message, error=True)
                return None
            try:
                params = S.plan_params(self.state)
            except PlanningError as e:
                self.notify(client, "Cannot plan", str(e), error=True)
                return None
            scene, skeleton, seed = self.state.scene, tuple(self.state.skeleton), self.state.sampler_seed
            trace = S.Trace(ChainSpec.of(scene, skeleton), [])
            try:
                job = self.jobs.start("planning", lambda j: self._plan_work(j, trace, scene, skeleton, params, seed),
                                      self._plan_done, client)
            except Busy as e:
                self.notify(client, "Plan refused", str(e), error=True)
                return None
            self.state.plan, self.state.trace, self.state.step = None, trace, 0  # the job's steps wait for this lock
            self.status = f"Planning {len(skeleton)} steps, {params.candidates} candidates, {params.num_steps} {params.sampler} steps..."
            self.plan_bar.set_progress(0.0)
            self.refresh()
            return job

    def _plan_work(self, job: Job, trace: S.Trace, scene, skeleton, params, seed):
        live_failed: list[Exception] = []

        def on_step(i: int, steps: int, frame) -> None:
            with self.lock:
                if self.state.trace is not trace:
                    return
                trace.frames.append(frame)
                self.plan_bar.set_progress((i + 1) / steps)
                if self.player.follow.value and self.player.live_due():
                    try:
                        self.show_step(len(trace.frames) - 1)
                    except Exception as e:  # a drawing failure must not end the plan; it is reported once
                        if not live_failed:
                            live_failed.append(e)
                            self.notify(job.client, "Live view failed", f"{type(e).__name__}: {e}", error=True)

        return run_plan(scene, skeleton, params, seed, self.library, on_step, job)

    def _plan_done(self, job: Job) -> None:
        with self.lock:
            if job.error is not None or job.cancelled:
                if self.state.trace is not None:
                    self.state.trace.live = False
                if job.cancelled:
                    self.status = "Planning cancelled."
                    self.notify(job.client, "Planning cancelled", "The partial trace stays in the player.")
                else:
                    self.status = f"Planning failed: {job.error}"
                    self.notify(job.client, "Planning failed", str(job.error), error=True)
            else:
                plan = job.result
                S.finish_plan(self.state, plan)
                self.plan_bar.set_progress(1.0)
                self.status = f"Plan ready: best Q = {plan.score:.3f} of {len(plan.ranking)} candidates ({plan.seconds:.1f} s)."
                self.notify(job.client, "Plan ready", self.status)
            self.refresh()

    def cancel(self) -> None:
        if self.jobs.busy == "planning":
            self.jobs.cancel()

    # --- the player -----------------------------------------------------------------------------

    def show_step(self, step: int) -> None:
        with self.lock:
            trace = self.state.trace
            if trace is None or not trace.frames:
                return
            self.state.step = min(max(int(step), 0), len(trace.frames) - 1)
            self._draw_chain()
            with self.quiet:
                self.player.refresh()

    def _draw_chain(self) -> None:
        trace = self.state.trace
        if trace is None or not trace.frames:
            self.chain_view.clear()
            return
        shown, focus = tuple(S.shown_candidates(self.state)), self.state.focus
        frame = self.frames.get(trace, self.state.step, shown, focus)
        with self.server.atomic():
            self.chain_view.draw(frame, trace.spec.scene, (trace.serial, shown, focus))

    def set_shown(self, text: str, client=None) -> None:
        with self.lock:
            trace = self.state.trace
            try:
                if trace is not None and trace.frames:
                    parse_ranks(text, trace.frames[0].shape[0])
            except ValueError as e:
                self.notify(client, "Candidates shown", str(e), error=True)
                return
            self.state.shown = text
            self._draw_chain()

    def set_focus(self, step: int | None) -> None:
        """Draw one step of the chain (0-based), or every step (None)."""
        with self.lock:
            self.state.focus = step if step is None or 0 <= step < len(self.state.skeleton) else None
            self._draw_chain()
            with self.quiet:
                self.player.refresh()

    def choose(self, rank: int, client=None) -> None:
        with self.lock:
            if self.refuse(client, "choose another plan", self.runs.armed_refusal()):
                return
            if self.state.plan is not None and 0 <= rank < len(self.state.plan.ranking):
                self.state.rank = rank

    # --- sessions -------------------------------------------------------------------------------

    def save_session(self, name: str, client=None) -> Path | None:
        with self.lock:
            try:
                path = sessions_io.save(self.state, name, self.sessions_root)
            except SessionError as e:
                self.notify(client, "Session not saved", str(e), error=True)
                return None
            self.notify(client, "Session saved", str(path))
            self.sessions_panel.refresh_list()
            return path

    def load_session(self, name: str, client=None) -> bool:
        with self.lock:
            if self.refuse_if_busy(client, "load a session"):
                return False
            if not name or name == NONE:
                self.notify(client, "No session", "Pick a saved session first.", error=True)
                return False
            try:
                loaded = sessions_io.read(self.sessions_root / name)
            except SessionError as e:
                self.notify(client, "Session not loaded", str(e), error=True)
                return False
            self.world.reset(loaded.session.scene)
            sessions_io.apply(self.state, loaded)
            self.runs.reports = []
            self.frames.clear()
            self.status = f"Loaded session {name}."
            self.refresh()
            self.camera.frame_all()
            self.notify(client, "Session loaded", name)
            return True

    def export_animation(self, name: str, client=None) -> Path | None:
        with self.lock:
            trace, shown = self.state.trace, S.shown_candidates(self.state)
            name = name or sessions_io.default_name(self.state)
        if trace is None or not trace.frames:
            self.notify(client, "Nothing to export", "Plan first: the animation is the denoising trace.", error=True)
            return None
        try:
            folder = self.sessions_root / check_name(name)
        except SessionError as e:
            self.notify(client, "Animation not exported", str(e), error=True)
            return None
        html = animation_html(trace, shown)  # outside the lock: a private server records it, the UI goes on
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "denoising.html"
        path.write_text(html)
        self.notify(client, "Animation exported", str(path))
        if client is not None:
            try:
                client.send_file_download("denoising.html", html.encode())
            except Exception:
                pass
        return path

    def export_glb(self, what: str, name: str, client=None) -> Path | None:
        """Write the scene, or the chosen plan's chain (`what`: "scene" or "plan"), as `sessions/NAME/<what>.glb`
        (gsc.export, through trimesh) and offer it as a download."""
        with self.lock:
            name = name or sessions_io.default_name(self.state)
            if what == "plan" and self.state.plan is None:
                self.notify(client, "Nothing to export", "Plan first: the plan's file holds its chain of states.", error=True)
                return None
            plan = S.chosen(self.state) if what == "plan" else None
            scene = self.state.scene
        try:
            folder = self.sessions_root / check_name(name)
        except SessionError as e:
            self.notify(client, "glTF not exported", str(e), error=True)
            return None
        data = chain_glb(chain_scenes(plan.scene, plan.states)) if plan is not None else scene_glb(scene)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{what}.glb"
        path.write_bytes(data)
        self.notify(client, "glTF exported", str(path))
        if client is not None:
            try:
                client.send_file_download(f"{name}_{what}.glb", data, save_immediately=True)
            except Exception:
                pass
        return path

    # --- shutdown -------------------------------------------------------------------------------

    def close(self) -> None:
        self.evaluator.close()
        self.player.pause()
        self.jobs.cancel()
        self.jobs.wait(10.0)
        self.world.close()
        self.runs.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser("gsc-studio", description="GSC Studio: plan, watch the denoising, simulate, in the browser")
    parser.add_argument("--host", default="127.0.0.1", help="interface to listen on (default: loopback only)")
    parser.add_argument("--port", type=int, default=8080)
    parser.add_argument("--token", default=None, help=f"the token every browser must bring (default: ${auth.TOKEN_ENV}, "
                        "else a new one when --host is not loopback; none on loopback)")
    parser.add_argument("--models", default=None, help="skill model folder (default: the shipped assets/models)")
    parser.add_argument("--sessions", default="sessions", help="where sessions are saved and listed")
    parser.add_argument("--tasks", default="tasks", help="where task files are saved and listed (never assets/)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--task", default=DEFAULT_TASK, choices=[*TASKS, *HELDOUT])
    which.add_argument("--task-file", default=None, help="open on the task in this task file")
    parser.add_argument("--preset", default="full", choices=list(PRESETS), help="the planner it opens with (default: full)")
    parser.add_argument("--seed", type=int, default=0, help="the opening scene's sampling seed")
    parser.add_argument("--camera-calib", default=str(DEFAULT_CAMERA),
                        help="the camera calibration (one camera or several) the Robot panel's Look perceives with "
                        "(default: the shipped overhead camera)")
    parser.add_argument("--tags", default=str(DEFAULT_TAG_MAP), help="the AprilTag-to-object map (default: the shipped one)")
    parser.add_argument("--untrained", action="store_true", help="small untrained networks instead of the models (a demo of the UI)")
    args = parser.parse_args(argv)
    task: str | Task = args.task
    if Path(args.tasks).resolve().is_relative_to(task_files.ASSETS.resolve()):
        print(f"error: --tasks {args.tasks}: the shipped files under {task_files.ASSETS} are not written from the studio",
              file=sys.stderr)
        return 2
    if args.task_file is not None:
        try:
            task = read_task(args.task_file)
            check_task(task, args.seed, where=args.task_file)  # as load_task, on the scene the studio opens with
        except TaskError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    try:
        load_cameras(args.camera_calib)
        TagMap.load(args.tags)
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        token = auth.choose_token(args.host, args.token)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.untrained:
        from gsc.models.untrained import untrained_library

        library = untrained_library()
    else:
        try:
            library = SkillLibrary.load(args.models)
        except (OSError, ValueError) as e:
            print(f"error: cannot load the skill models: {e} (train them, point --models at them, or try --untrained)",
                  file=sys.stderr)
            return 2
    logging.basicConfig(format="%(asctime)s %(name)s: %(message)s")  # the gate's refusals
    with contextlib.redirect_stdout(io.StringIO()):  # viser's own banner: the studio prints its address below
        served = auth.open_server(args.host, args.port, token)
    server = served.server
    studio = Studio(server, library, task=task, seed=args.seed, preset=args.preset, sessions_root=args.sessions,
                    tasks_root=args.tasks, camera_calib=args.camera_calib, tag_map=args.tags)
    print(f"GSC Studio on {served.url}  (task {studio.state.task}, seed {args.seed}, "
          f"preset {args.preset}, models in {library.precision}; Ctrl-C to stop)", flush=True)
    try:
        server.sleep_forever()
    except KeyboardInterrupt:
        pass
    finally:
        studio.close()
        served.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
