"""The Robot panel's Look: the camera's view of the scene the chosen plan starts from, before Send to robot.

`Look` belongs to a `Studio`: it holds the Camera field's sources (an image file, `opencv:N`, `realsense`; one
per camera of the calibration file, comma-separated), perceives through `gsc.perception` and judges the observation against the plan's start scene
(`studio.perceived`). With a camera named, Send to robot waits for a Look of this plan that saw every
object where the plan has it; a new plan, another scene or another camera makes the Look stale, and so
does a robot run. `PerceivedView` draws what was seen as see-through ghosts under `/perceived`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP, CalibrationError
from gsc.planning.planner import Plan
from gsc.world.scene import Scene

from studio import geometry as G
from studio.perceived import Verdict, judge

if TYPE_CHECKING:
    import viser

    from gsc.perception.reconstruct import Observation
    from studio.app import Studio

ROOT = "/perceived"
SEEN, MOVED = (0, 190, 230), (250, 140, 0)  # ghosts of objects seen where planned, and of moved ones
GHOST_OPACITY = 0.45
TRUSTED = ("*No camera: the plan's scene is trusted unseen.* Type an image file, `opencv:N` or `realsense` into "
           "Camera to have Send to robot wait for a Look that sees it.")


@dataclass(frozen=True)
class LookResult:
    spec: str  # the camera it looked through
    plan: Plan | None  # the plan it was taken for (None: before planning)
    expected: Scene  # what it was judged against: the plan's start scene, else the scene being edited
    observation: "Observation | None" = None
    verdict: Verdict | None = None
    error: str | None = None  # why it saw nothing


def perceive(spec: str, camera_path: str | Path, tags_path: str | Path, expected: Scene) -> "Observation":
    """One image from each source of `spec` (comma-separated, one per camera of `camera_path`, as
    `gsc.perception.sources.open_source` takes them) read and fused into an Observation."""
    from gsc.perception.sources import open_perceiver

    perceiver = open_perceiver([part.strip() for part in spec.split(",")], camera_path, tags_path)
    try:
        return perceiver.observe(expected)
    finally:
        perceiver.close()


def error_line(e: BaseException) -> str:
    from gsc.perception.reconstruct import PerceptionError

    return str(e) if isinstance(e, (PerceptionError, CalibrationError, OSError)) else f"{type(e).__name__}: {e}"


class PerceivedView:
    """Each object a Look saw, as a ghost at its perceived pose (orange where it moved), and a label on each
    object that blocks sending; redrawn only when the shown result changes."""

    def __init__(self, api: "viser.SceneApi"):
        self.api = api
        self.drawn: LookResult | None = None
        self.nodes: dict[str, object] = {}  # object name -> its ghost mesh
        self._root = None

    def draw(self, result: LookResult | None) -> None:
        if result is self.drawn:
            return
        if self._root is not None:
            self._root.remove()
            self._root = None
        self.drawn, self.nodes = result, {}
        if result is None or result.verdict is None:
            return
        self._root = self.api.add_frame(ROOT, show_axes=False)
        obs = result.observation
        for check in result.verdict.checks:
            where = obs.seen[check.name].pose if check.name in obs.seen else (
                result.expected.get(check.name).pose if result.expected.has(check.name) else None)
            if check.name in obs.seen:
                o = obs.scene.get(check.name)
                self.nodes[check.name] = self.api.add_mesh_simple(
                    f"{ROOT}/{check.name}", *G.object_mesh(o.kind, o.size), color=SEEN if check.ok else MOVED,
                    opacity=GHOST_OPACITY, position=where.position, wxyz=where.orientation, cast_shadow=False)
            if not check.ok and where is not None:
                self.api.add_label(f"{ROOT}/labels/{check.name}", f"{check.name}: {check.status}",
                                   position=tuple(where.p + (0.0, 0.0, 0.08)))


class Look:
    def __init__(self, studio: "Studio", camera_calib: str | Path = DEFAULT_CAMERA, tag_map: str | Path = DEFAULT_TAG_MAP):
        self.studio = studio
        self.camera_calib, self.tag_map = Path(camera_calib), Path(tag_map)
        self.spec = ""  # the Camera field: empty, the plan's scene is trusted unseen
        self.last: LookResult | None = None
        self.looking = False
        self.view = PerceivedView(studio.server.scene)

    # --- what the last Look counts for ---------------------------------------------------------

    def expected(self) -> Scene:
        """What a Look is judged against: the plan's start scene, else (no plan yet) the scene being edited."""
        st = self.studio.state
        return st.plan.scene if st.plan is not None else st.scene

    def current(self) -> LookResult | None:
        """The last Look while it still applies: same plan, same scene, same camera."""
        last, st = self.last, self.studio.state
        if last is None or last.plan is not st.plan or last.expected is not self.expected() or last.spec != self.spec.strip():
            return None
        return last

    def refusal(self) -> str | None:
        """Why Send to robot must wait for the camera (None: it need not)."""
        if not self.spec.strip():
            return None
        cur = self.current()
        if cur is None:
            return "the camera has not looked at this plan's scene: press Look"
        if cur.verdict is None:
            return f"the last Look failed: {cur.error}"
        why = cur.verdict.reason()
        return None if why is None else f"the camera does not see the plan's scene ({why})"

    def usable(self) -> bool:
        """A Look that saw every object: its scene can replace the one being edited."""
        cur = self.current()
        return cur is not None and cur.verdict is not None and cur.verdict.complete

    def markdown(self) -> str:
        spec = self.spec.strip()
        if self.looking:
            return f"*Looking through `{spec}`...*"
        if not spec:
            return TRUSTED
        cur = self.current()
        if cur is None:
            stale = " The last Look was of another plan, scene or camera." if self.last is not None else ""
            return f"*Press Look:* Send to robot waits for the camera to see every object where the plan has it.{stale}"
        if cur.verdict is None:
            return f"**Look failed**: {cur.error}"
        if cur.plan is None:
            head = "Looked at the scene (no plan yet): plan, then Look again before sending."
        else:
            why = cur.verdict.reason()
            head = "**The camera sees the plan's scene.**" if why is None else f"**Send to robot waits**: {why}."
        return "\n\n".join([head, cur.verdict.markdown()])

    # --- actions --------------------------------------------------------------------------------

    def set_camera(self, spec: str, client=None) -> None:
        st = self.studio
        with st.lock:
            if st.runs.not_yours(client, "change the camera"):
                return
            self.spec = str(spec)
            self.refresh()

    def look(self, client=None) -> LookResult | None:
        """Perceive the plan's start scene through the camera (outside the lock) and judge it."""
        st = self.studio
        with st.lock:
            if st.runs.not_yours(client, "look"):
                return None
            spec = self.spec.strip()
            why = ("a Look is under way" if self.looking else "the robot is running the plan" if st.jobs.busy == "robot run"
                   else "type an image file, opencv:N or realsense into Camera first" if not spec else None)
            if why:
                st.notify(client, "Cannot look", why, error=True)
                return None
            plan, expected = st.state.plan, self.expected()
            self.looking = True
            self.refresh()
        try:
            observation, error = perceive(spec, self.camera_calib, self.tag_map, expected), None
        except Exception as e:  # an unreadable file, a bad source, a calibration or perception error: said in the panel
            observation, error = None, error_line(e)
        with st.lock:
            self.looking = False
            verdict = judge(observation, expected) if observation is not None else None
            self.last = LookResult(spec, plan, expected, observation, verdict, error)
            if error is not None:
                st.notify(client, "Look failed", error, error=True)
            self.refresh()
            return self.last

    def use_perceived(self, client=None) -> bool:
        """Make the perceived scene the one being edited (settled in the world), to plan from it."""
        st = self.studio
        with st.lock:
            if not self.usable():
                st.notify(client, "Cannot use the perceived scene", "press Look first: it must see every object", error=True)
                return False
            if not st.set_scene(self.current().observation.scene, client, "use the perceived scene"):
                return False
            st.status = "The perceived scene is the scene now: press Plan."
            st.refresh()
            return True

    def forget(self) -> None:
        """A robot run starts: what the camera saw before it no longer holds."""
        self.last = None

    def refresh(self) -> None:
        st = self.studio
        with st.lock, st.quiet:
            st.executor_panel.refresh()
            self.view.draw(self.current())
