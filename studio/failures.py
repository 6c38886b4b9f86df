"""A failed simulation in 3D: which step failed, what it disturbed, where the hand collided.

`failure_of(plan, reports)` reads a run's step reports into a `Failure` (plain data, tested without
a browser): the objects the reason names (for a collision, what was hit), every object that moved
though the step does not move it or that the reason names (from where it was to where it came to
rest), the collision point the simulator recorded, and the chain's predicted state after the step.
`FailureView` draws it under `/failure`: the named objects (where none is named, the step's own)
outlined in red where they ended, a see-through red copy where each moved object was with an arrow
to where it ended, a red ball at the collision point, the chain's prediction of the step's objects
outlined in amber, and a label.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gsc.execution.base import StepReport
from gsc.planning.planner import Plan
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene, SceneObject
from gsc.world.skeleton import Step

from studio import geometry as G

if TYPE_CHECKING:
    import viser

    from studio.app import Studio

ROOT = "/failure"
MOVED_M = 0.01  # an object the step does not move counts as displaced beyond this
NAMED_MOVED_M = 0.005  # an object the reason names, beyond this
OUTLINE_MARGIN = 0.01
RED, AMBER = (230, 40, 40), (250, 170, 30)
_COLLISION = re.compile(r"(?:collided with|came down on) (.+?) during the")


@dataclass(frozen=True)
class Displacement:
    name: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(np.subtract(self.end, self.start)))


@dataclass(frozen=True)
class Failure:
    index: int  # 0-based index of the step that failed
    step: Step
    reason: str
    named: tuple[str, ...]  # the objects the reason names (for a collision: what was hit)
    moved: tuple[Displacement, ...]
    contact: tuple[float, float, float] | None  # where the collision happened, when the simulator says
    before: Scene  # the world before the step
    after: Scene  # where the step left it
    planned: Scene | None  # the chain's predicted state after the step

    @property
    def label(self) -> str:
        return f"{self.index + 1}. {self.step}"

    @property
    def moves(self) -> tuple[str, ...]:
        """The objects the step itself moves."""
        return tuple(self.step.args[i] for i in PRIMITIVES[self.step.primitive].moves)

    @property
    def outlined(self) -> tuple[str, ...]:
        """The objects outlined in red: those the reason names, or where it names none the step's own."""
        return self.named or self.moves

    @property
    def focus(self) -> np.ndarray:
        """The point to look at: the collision, else the first object named, moved or moved by the step."""
        if self.contact is not None:
            return np.asarray(self.contact, dtype=float)
        for name in (*self.named, *(m.name for m in self.moved), *self.moves):
            if name in self.after.names:
                return self.after.get(name).pose.p
        return np.array([0.5, 0.0, 0.0])  # the middle of the workspace

    def region(self, half: float = 0.22) -> np.ndarray:
        """Corners of a box `half` either side of the focus (on the table): what the camera frames."""
        low, high = self.focus - half, self.focus + half
        return np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (0.0, max(high[2], 0.1))])

    def summary(self) -> str:
        """The failure in a few lines of markdown."""
        lines = [f"**✗ Step {self.label}** failed: {self.reason}"]
        lines += [f"- `{m.name}` moved {100 * m.distance:.1f} cm" for m in self.moved]
        if self.contact is not None:
            lines.append("- collision at ({:.2f}, {:.2f}, {:.2f}) m".format(*self.contact))
        return "\n".join(lines)


def named_objects(reason: str, scene: Scene) -> tuple[str, ...]:
    """The scene's objects a failure reason names; for a collision only those that were hit."""
    hit = _COLLISION.search(reason)
    text = hit.group(1) if hit else reason
    return tuple(n for n in scene.names if re.search(rf"\b{re.escape(n)}\b", text))


def failure_of(plan: Plan, reports: list[StepReport]) -> Failure | None:
    """The first failed step of a run of `plan` (its reports, one per step that ran), or None."""
    bad = next((r for r in reports if r.status == "failed"), None)
    if bad is None or bad.scene is None:
        return None
    earlier = [r for r in reports if r.index == bad.index - 1 and r.scene is not None]
    before = earlier[0].scene if earlier else plan.scene
    after = bad.scene
    named = named_objects(bad.reason, before)
    moves = {bad.step.args[i] for i in PRIMITIVES[bad.step.primitive].moves}
    moved = []
    for o in before.objects:
        if o.name not in after.names:
            continue
        d = Displacement(o.name, o.pose.position, after.get(o.name).pose.position)
        if d.distance > (NAMED_MOVED_M if o.name in named else MOVED_M) and (o.name in named or o.name not in moves):
            moved.append(d)
    planned = plan.predicted_scene(bad.index + 1)
    return Failure(bad.index, bad.step, bad.reason, named, tuple(moved),
                   None if bad.contact is None else tuple(map(float, bad.contact)), before, after, planned)


def outline(o: SceneObject, margin: float = OUTLINE_MARGIN) -> np.ndarray:
    """The edges (12, 2, 3) of the object's box, grown by `margin`, at its pose."""
    vertices, _ = G.object_mesh(o.kind, o.size)
    edges = G.box_edges(vertices.min(0) - margin, vertices.max(0) + margin)
    return (edges @ o.pose.matrix()[:3, :3].T + o.pose.p).astype(np.float32)


class FailureView:
    def __init__(self, api: "viser.SceneApi"):
        self.api = api
        self.drawn: Failure | None = None
        self._root = None

    def draw(self, failure: Failure | None) -> None:
        """Show `failure` (None: nothing); redrawn only when it changes."""
        if failure is self.drawn:
            return
        if self._root is not None:
            self._root.remove()
            self._root = None
        self.drawn = failure
        if failure is None:
            return
        api = self.api
        self._root = api.add_frame(ROOT, show_axes=False)
        outlines = [outline(failure.after.get(n)) for n in failure.outlined if n in failure.after.names]
        if outlines:
            api.add_line_segments(f"{ROOT}/outlines", np.concatenate(outlines), RED, thickness=0.006)
        if failure.planned is not None:
            planned = [outline(failure.planned.get(n), 0.0) for n in failure.moves if n in failure.planned.names]
            if planned:
                api.add_line_segments(f"{ROOT}/planned", np.concatenate(planned), AMBER, thickness=0.004)
        for m in failure.moved:
            o = failure.before.get(m.name)
            api.add_mesh_simple(f"{ROOT}/was/{m.name}", *G.object_mesh(o.kind, o.size), color=RED, opacity=0.3,
                                position=o.pose.position, wxyz=o.pose.orientation)
        if failure.moved:
            points = np.array([[m.start, m.end] for m in failure.moved], dtype=np.float32)
            api.add_arrows(f"{ROOT}/moves", points, RED, shaft_radius=0.006, head_radius=0.014, head_length=0.03)
        if failure.contact is not None:
            api.add_icosphere(f"{ROOT}/contact", radius=0.018, color=RED, position=failure.contact)
        api.add_label(f"{ROOT}/label", f"✗ {failure.label}: {failure.reason}", position=tuple(failure.focus + (0.0, 0.0, 0.06)))



class FailurePanel:
    """Below the Run tab's outcome: what failed, and a button that shows that step in the player and the view."""

    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        self.text = gui.add_markdown("")
        self.show = gui.add_button("Show the failing step", disabled=True, color="red",
                                   hint="The chain of that step alone in the player, and the camera on what went wrong")
        self.show.on_click(on(lambda e: studio.runs.show_failure(e.client)))

    def refresh(self) -> None:
        failure = self.studio.state.failure
        self.text.content = failure.summary() if failure is not None else ""
        self.show.disabled = failure is None
