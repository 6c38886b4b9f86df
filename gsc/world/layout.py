"""Drawing object layouts on the table: named regions, clearances and rejection sampling.

Regions an object can be drawn from:

- `workspace`: centre in the reachable zone (x >= 0.40, radius < 0.68), any yaw in +-pi/2;
- `beyond`: radius 0.71-0.77 (out of reach for a pick), azimuth +-0.5;
- `pullable`: radius 0.62-0.77, azimuth +-0.5 (far enough to be pulled in 10 cm or more);
- `rack_workspace` / `rack_beyond`: the rack inside (off to one side, leaving room for the hook) /
  beyond the workspace, long side facing the robot;
- `on_rack`: on the rack's top, with a margin to its edges, all in one half of it (room for more);
- `front_of_rack`: between the robot and the rack, on the ray from the base through the rack
  (so a push straight out brings the object under it).

Objects keep the `free` clearances from each other (0.05 m, 0.10 m to the rack); objects on
the rack only keep 0.02 m from each other.
"""

from __future__ import annotations

import math

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.scene import Scene, SceneObject, make_object, resting_pose

WORKSPACE_BOX = ((0.40, 0.68), (-0.42, 0.42))  # where in-workspace objects are drawn (x, y) ...
WORKSPACE_DRAW_RADIUS = 0.68  # ... inside this radius
BEYOND_RADIUS = (0.71, 0.77)
BEYOND_AZIMUTH = (-0.5, 0.5)
PULLABLE_RADIUS = (0.62, 0.77)
RACK_WORKSPACE = ((0.46, 0.60), (0.12, 0.26))  # x, and |y| (either side): room for the hook beside it
RACK_BEYOND_RADIUS = (0.76, 0.80)
RACK_BEYOND_AZIMUTH = (-0.4, 0.4)
ON_RACK_MARGIN = 0.015
FRONT_OF_RACK_MIN_RADIUS = 0.54  # closer in, the hook's tail would hit the robot's base in a push
FRONT_OF_RACK_GAP = 0.05
FRONT_OF_RACK_CLEARANCE = 0.03
FRONT_OF_RACK_SPREAD = 0.04  # lateral spread (m) about the line to the rack's centre
GAP = {"box": 0.05, "hook": 0.05, "rack": 0.10}
REGIONS = ("workspace", "beyond", "pullable", "rack_workspace", "rack_beyond", "on_rack", "front_of_rack")
RACK_REGIONS = ("on_rack", "front_of_rack")  # drawn relative to a rack placed before
OBJECT_TRIES = 60
SCENE_TRIES = 500


class SamplingError(RuntimeError):
    pass


def _draw(region: str, name: str, placed: list[SceneObject], rng: np.random.Generator) -> SceneObject:
    kind, size = O.catalogue_kind(name), O.catalogue_size(name)
    if region == "workspace":
        (x0, x1), (y0, y1) = WORKSPACE_BOX
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        while math.hypot(x, y) >= WORKSPACE_DRAW_RADIUS:
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        yaw = rng.uniform(-math.pi / 2, math.pi / 2)
        return make_object(name, resting_pose(kind, size, x, y, yaw))
    if region in ("beyond", "pullable"):
        r = rng.uniform(*(BEYOND_RADIUS if region == "beyond" else PULLABLE_RADIUS))
        a = rng.uniform(*BEYOND_AZIMUTH)
        return make_object(name, resting_pose(kind, size, r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi / 2, math.pi / 2)))
    if region in ("rack_workspace", "rack_beyond"):
        if region == "rack_workspace":
            (x0, x1), (y0, y1) = RACK_WORKSPACE
            x, y = rng.uniform(x0, x1), rng.choice([-1.0, 1.0]) * rng.uniform(y0, y1)
        else:
            r, a = rng.uniform(*RACK_BEYOND_RADIUS), rng.uniform(*RACK_BEYOND_AZIMUTH)
            x, y = r * math.cos(a), r * math.sin(a)
        yaw = math.atan2(y, x) + rng.normal(0.0, 0.05)  # the long side faces the robot
        return make_object(name, resting_pose(kind, size, x, y, yaw))
    if region == "on_rack":
        rack = next(o for o in placed if o.kind == "rack")
        hx = O.RACK_SIZE[0] / 2 - size[0] / 2 - ON_RACK_MARGIN
        hy = O.RACK_SIZE[1] / 2 - size[1] / 2 - ON_RACK_MARGIN
        # Boxes drawn onto the rack share one half of it, so there is room left for the task's own.
        frame = Pose.from_xyz_yaw(*rack.pose.position[:2], 0.0, rack.pose.yaw)
        loaded = [o for o in placed if o.kind == "box" and P.bottom_z(o) > O.RACK_CLEARANCE]
        side = np.sign(frame.inverse().transform(loaded[0].pose.position)[1]) if loaded else rng.choice([-1.0, 1.0])
        local = (rng.uniform(-hx, hx), side * rng.uniform(size[1] / 2 + ON_RACK_MARGIN, hy), 0.0)
        xy = frame.transform(local)
        yaw = rack.pose.yaw + rng.normal(0.0, 0.1)
        return make_object(name, resting_pose(kind, size, xy[0], xy[1], yaw, support_z=rack.pose.position[2]))
    if region == "front_of_rack":
        rack = next(o for o in placed if o.kind == "rack")
        rr = P.radius(rack)
        u = np.array(rack.pose.position[:2]) / rr
        near = rr - P.footprint(rack).extent_along(u)  # the rack's edge facing the robot
        r = rng.uniform(FRONT_OF_RACK_MIN_RADIUS, near - FRONT_OF_RACK_GAP)
        a = math.atan2(u[1], u[0]) + rng.uniform(-1.0, 1.0) * FRONT_OF_RACK_SPREAD / max(r, 0.3)
        return make_object(name, resting_pose(kind, size, r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi / 2, math.pi / 2)))
    raise ValueError(f"unknown region {region!r}")


def _clear(new: SceneObject, region: str, placed: list[SceneObject]) -> bool:
    fp = P.footprint(new)
    table = F.Rect((O.TABLE_CENTER[0], O.TABLE_CENTER[1]), (O.TABLE_SIZE[0] / 2 - 0.02, O.TABLE_SIZE[1] / 2 - 0.02))
    if not all(table.contains(c) for c in fp.corners()):
        return False
    if F.closer_than(fp, F.Rect((0.0, 0.0), (O.ROBOT_BASE_RADIUS, O.ROBOT_BASE_RADIUS)), 0.05):
        return False
    for o in placed:
        stacked = region == "on_rack" and o.kind == "rack"
        if stacked:
            continue
        if region == "on_rack" and P.bottom_z(o) > 0.1:  # another box on the rack
            gap = 0.02
        elif region == "front_of_rack" and o.kind == "rack":
            gap = FRONT_OF_RACK_CLEARANCE  # it is meant to be pushed under it: it sits close
        else:
            gap = max(GAP[new.kind], GAP[o.kind])
        if P.closer_than(new, o, gap):
            return False
    return True


def _atoms_over(atoms, names: set[str]) -> list[str]:
    """The atoms that mention only objects in `names` (checked as soon as those are placed)."""
    return [a for a in atoms if set(P.parse(a)[2]) <= names]


def sample_layout(objects, atoms, rng: np.random.Generator, label: str = "layout") -> Scene:
    """Objects drawn from their regions in order until the predicate `atoms` all hold.

    An atom is checked as soon as all the objects it names are placed, so a bad draw is redone
    locally instead of restarting the whole scene.
    """
    objects, atoms = tuple(objects), tuple(atoms)
    for _ in range(SCENE_TRIES):
        placed: list[SceneObject] = []
        for name, region in objects:
            local = _atoms_over(atoms, {o.name for o in placed} | {name, O.TABLE})
            for _ in range(OBJECT_TRIES):
                o = _draw(region, name, placed, rng)
                if _clear(o, region, placed) and not P.failing(Scene((*placed, o)), local):
                    placed.append(o)
                    break
            else:
                break
        if len(placed) < len(objects):
            continue
        scene = Scene(tuple(placed))
        if not P.failing(scene, atoms):
            return scene
    raise SamplingError(f"no {label} met {list(atoms)} in {SCENE_TRIES} tries")
