"""Where the camera looks: the table and the work framed on load and on a task change, and the
top, front and robot views.

`framing(points, view, aspect, panel)` is plain geometry (tested without a browser): the points
that must show (the table top, the objects, the arm above its base) seen from the view's direction
from the nearest distance where they all fit, centred in the part of the canvas the control panel
leaves free. `CameraBar` is the row of view buttons: a task
change reframes every browser, a button the browser that pressed it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gsc.world import objects as O
from gsc.world.scene import Scene

if TYPE_CHECKING:
    from studio.app import Studio

FOV = math.radians(50.0)  # vertical field of view: less distortion than viser's 75 degrees
ASPECT = 1.6  # width / height, until a browser says its own
PANEL_PX = 400  # the control panel's width ("large"), over the right of the canvas
PANEL = 0.3  # its share of the canvas width, until a browser says its own
MARGIN = 1.04
ARM_TOP = (0.0, 0.0, 0.75)  # the arm above its base, kept in the views that show it from the side
# From the point looked at towards the camera (world z up; x away from the robot, y to its left),
# whether the arm is framed too, and the field of view (narrow from above: the arm, close to the
# camera there, would hide the table).
VIEWS = {
    "Frame": ((1.0, -0.9, 0.85), True, FOV),  # in front of the robot, to its right, above
    "Top": ((-0.2, 0.0, 1.0), False, math.radians(28.0)),  # from above, the robot at the bottom of the view
    "Front": ((1.0, 0.0, 0.35), True, FOV),  # facing the robot across the table
    "Robot view": ((-0.55, 0.5, 1.25), False, math.radians(40.0)),  # behind the robot, over its left shoulder
}
ANGLES = {**VIEWS, "Failure": ((0.45, -0.4, 1.0), False, FOV)}  # and steeply from above onto a failure, over what stands around it


@dataclass(frozen=True)
class Framing:
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov: float = FOV


def work_points(scene: Scene) -> np.ndarray:
    """The points a view must hold: the table top's corners, then every object's top and bottom."""
    (x0, x1), (y0, y1) = O.TABLE_X, O.TABLE_Y
    points = [(x, y, 0.0) for x in (x0, x1) for y in (y0, y1)]
    for o in scene.objects:
        half = max(o.size) / 2
        points += [(*o.pose.position[:2], o.pose.position[2] - half), (*o.pose.position[:2], o.pose.position[2] + half)]
    return np.array(points, dtype=float)


def _basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) of a camera looking along -direction with world z up (x up on the screen from straight above)."""
    forward = -direction / np.linalg.norm(direction)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    if np.linalg.norm(right) < 1e-3:
        right = np.cross(forward, (1.0, 0.0, 0.0))
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def framing(points: np.ndarray, view: str = "Frame", aspect: float = ASPECT, panel: float = PANEL,
            arm: bool | None = None) -> Framing:
    """The nearest camera, from the view's direction, that shows `points` (and the arm, for a view that
    shows it unless `arm` says otherwise) in the canvas left of the panel (a `panel` share of its width),
    centred there."""
    if view not in ANGLES:
        raise KeyError(f"unknown view {view!r} (known: {', '.join(ANGLES)})")
    direction, with_arm, fov = ANGLES[view]
    if with_arm if arm is None else arm:
        points = np.vstack([points, ARM_TOP])
    forward, right, up = _basis(np.asarray(direction, dtype=float))
    centre = (points.min(0) + points.max(0)) / 2
    q = points - centre
    x, y, z = q @ right, q @ up, q @ forward
    tan_v = math.tan(fov / 2) / MARGIN
    tan_h = tan_v * aspect
    axes = ((x, -tan_h, tan_h * (1.0 - 2.0 * panel)), (y, -tan_v, tan_v))  # (offsets, image bounds in tangents)

    def shifts(distance: float) -> list[tuple[float, float]] | None:
        """Per axis, the range of look-at shifts that keep every point inside its bounds at this distance."""
        depth = distance + z
        if np.any(depth <= 0.05):
            return None
        ranges = [(float(np.max(a - hi * depth)), float(np.min(a - lo * depth))) for a, lo, hi in axes]
        return ranges if all(low <= high for low, high in ranges) else None

    near, far = 0.05, 50.0
    for _ in range(60):  # the nearest distance at which the points fit (fitting only gets easier further away)
        mid = (near + far) / 2
        near, far = (near, mid) if shifts(mid) else (mid, far)
    (x0, x1), (y0, y1) = shifts(far)
    look_at = centre + right * (x0 + x1) / 2 + up * (y0 + y1) / 2
    return Framing(tuple(look_at - forward * far), tuple(look_at), fov)  # type: ignore[arg-type]


def canvas(camera) -> tuple[float, float]:
    """(aspect, panel share) of a browser's canvas, from what its camera reports (defaults before it has)."""
    w, h = int(getattr(camera, "image_width", 0) or 0), int(getattr(camera, "image_height", 0) or 0)
    if w <= 0 or h <= 0:
        return ASPECT, PANEL
    return w / h, min(PANEL_PX / w, 0.6)


def apply(camera, f: Framing) -> None:
    """Give a browser's camera (or the server's initial one) the framing."""
    camera.fov = f.fov
    camera.position = f.position
    camera.look_at = f.look_at  # after the position: a new position alone moves the point looked at with it


class CameraBar:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        server = studio.server
        self.views = server.gui.add_button_group("View", tuple(VIEWS))
        self.views.on_click(studio.quiet.wrap(lambda e: self.show(self.views.value, e.client)))
        self.frame_all()

    def show(self, view: str, client=None) -> None:
        """Show `view` in the browser that asked (all browsers when none did)."""
        if client is None:
            return self.frame_all(view)
        with self.studio.lock:
            points = work_points(self.studio.state.scene)
        aspect, panel = canvas(client.camera)
        with client.atomic():
            apply(client.camera, framing(points, view, aspect, panel))

    def frame_all(self, view: str = "Frame") -> None:
        """Frame the work for every browser, and for those that open later."""
        server = self.studio.server
        points = work_points(self.studio.state.scene)
        apply(server.initial_camera, framing(points, view))
        for client in server.get_clients().values():
            aspect, panel = canvas(client.camera)
            with client.atomic():
                apply(client.camera, framing(points, view, aspect, panel))

    def focus(self, points: np.ndarray, client=None) -> None:
        """Frame `points` (what went wrong) from above in the browser that asked, or in every browser."""
        clients = [client] if client is not None else list(self.studio.server.get_clients().values())
        for c in clients:
            aspect, panel = canvas(c.camera)
            with c.atomic():
                apply(c.camera, framing(points, "Failure", aspect, panel))
