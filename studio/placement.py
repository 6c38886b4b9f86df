"""Editing the scene by hand, through the PyBullet world: settle a scene, move an object (drag).

Every scene the studio shows has been through the world: `settled` resets the world to a scene,
lets it come to rest and reads it back, so the view and the simulator agree. `place` is what a
drag release does: the object goes upright onto the table (or the top of a rack it is dropped
on) at the given xy and yaw, whatever rests on it travels along, and the result is checked
(off the table, onto the robot's base, interpenetrating anything) before the world settles it.
A refused placement raises `PlacementError` and leaves the world at the scene it was given.
"""

from __future__ import annotations

import math

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.poses import Pose, from_yaw
from gsc.world.scene import Scene, resting_pose
from gsc.world.sim import TableWorld

PENETRATION_MARGIN = 0.003  # m: resting contacts sit within a fraction of a millimetre; deeper is interpenetration
FELL_Z = -0.05  # an object whose origin ends below this fell off the table


class PlacementError(ValueError):
    """A placement the studio refuses; the message says why, in words."""


def settled(world: TableWorld, scene: Scene) -> Scene:
    """The scene after the world has let it come to rest (the world is left there)."""
    world.reset(scene)
    world.settle()
    return world.read()


def support_under(scene: Scene, name: str, x: float, y: float) -> tuple[str, float]:
    """What an object dropped at (x, y) rests on: a rack whose top covers the point, else the table."""
    if scene.get(name).kind != "rack":
        for rack in scene.of_kind("rack"):
            if rack.name != name and P.footprint(rack).contains((x, y)):
                return rack.name, P.top_z(rack)
    return O.TABLE, 0.0


def _point_distance(rect: F.Rect, point) -> float:
    """Distance from a point to a rectangle (0 inside)."""
    local = np.abs(rect.local(point)) - np.asarray(rect.half)
    return float(np.linalg.norm(np.maximum(local, 0.0)))


def check_footprints(scene: Scene, names) -> None:
    """Refuse objects that hang off the table or stand on the robot's base."""
    for name in names:
        for rect in P.shapes(scene.get(name)):
            if not P.over_table(rect):
                raise PlacementError(f"{name} would hang off the table")
            if _point_distance(rect, (0.0, 0.0)) < O.ROBOT_BASE_RADIUS:
                raise PlacementError(f"{name} would stand on the robot's base")


def moved_scene(scene: Scene, name: str, x: float, y: float, yaw: float) -> tuple[Scene, list[str]]:
    """The scene with `name` upright at (x, y, yaw) on what lies under it, and what rests on it carried along."""
    o = scene.get(name)
    _, support_z = support_under(scene, name, x, y)
    pose = resting_pose(o.kind, o.size, x, y, yaw, support_z)
    riders = [r.name for r in scene.objects if r.name != name and P.on(scene, r.name, name)]
    delta = pose * o.pose.inverse()
    out = scene.with_pose(name, pose)
    for r in riders:
        out = out.with_pose(r, delta * scene.get(r).pose)
    return out, [name, *riders]


def place(world: TableWorld, scene: Scene, name: str, x: float, y: float, yaw: float) -> Scene:
    """Move `name` to (x, y, yaw) and let the world settle; PlacementError (world back at `scene`) if refused."""
    if not scene.has(name) or name == O.TABLE:
        raise PlacementError(f"there is no movable object {name!r}")
    if scene.held == name:
        raise PlacementError(f"{name} is in the gripper: it cannot be dragged")
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise PlacementError(f"{name}: the pose must be finite numbers")
    candidate, moving = moved_scene(scene, name, x, y, yaw)
    check_footprints(candidate, moving)
    try:
        world.reset(candidate)
        hits = world.penetrations(PENETRATION_MARGIN, involving=moving)
        if hits:
            a, b, d = max(hits, key=lambda h: h[2])
            other = b if a in moving else a
            raise PlacementError(f"{name} would interpenetrate {other} ({d * 100:.1f} cm deep)")
        world.settle()
        after = world.read()
        fallen = [n for n in moving if after.get(n).pose.position[2] < FELL_Z] + world.lost
        if fallen:
            raise PlacementError(f"{', '.join(sorted(set(fallen)))} would fall off the table")
    except PlacementError:
        world.reset(scene)
        raise
    return after


def yaw_of_gizmo(wxyz) -> float:
    """The heading (rotation about world z) of a gizmo's orientation."""
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def gizmo_pose(pose: Pose) -> Pose:
    """The gizmo shown for an object: at its origin, turned by its yaw only (drags stay in the table plane)."""
    return Pose.make(pose.position, from_yaw(pose.yaw))
