"""The things on the table: their kinds, procedural geometry, masses and the fixed world constants.

Geometry is a list of primitive parts (boxes and cylinders) in the object's frame, so the
simulator, the studio and the perception renderer draw the same shapes. Frames:

- box: origin at the centroid; size is its full extent along its own x, y, z.
- hook: an L of two cylinders (radius 0.02). The handle runs along x at y = -0.09 from x = -0.20
  to x = 0.18; the head runs along y at x = 0.18 from y = -0.09 to y = 0.11. The origin is the
  centre of the 0.40 x 0.22 x 0.04 bounding box, so at rest it is at z = 0.02.
- rack: a 0.22 x 0.32 x 0.01 top plate on four 0.01 x 0.01 x 0.15 legs at its corners, 0.15 of
  clearance under the plate; the origin is the centre of the top surface (z = 0.16 at rest).
- table: a fixed box 1.2 x 0.9 x 0.05, top at z = 0. It is not part of a Scene's object list
  but is always present, under the reserved name `table`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gsc.world.poses import Pose

# --- world constants (REFERENCE.md section 1) ----------------------------------------------------

TABLE = "table"
TABLE_SIZE = (1.2, 0.9, 0.05)
TABLE_CENTER = (0.3, 0.0, -0.025)
TABLE_X = (-0.3, 0.9)
TABLE_Y = (-0.45, 0.45)

WORKSPACE_X_MIN = 0.40  # inworkspace: x >= 0.40 and radius < 0.70
WORKSPACE_RADIUS = 0.70  # beyondworkspace: radius >= 0.70
TABLE_X_MIN = 0.28  # closer to the base than this is out of distribution
PLACE_X = (0.28, 0.70)  # the table footprint a place action maps onto
PLACE_Y = (-0.45, 0.45)
LIFT_Z = 0.40  # transit height of the tool above the table
ROBOT_BASE_RADIUS = 0.16  # nothing may rest this close to the robot's base

KINDS = ("box", "hook", "rack")
MOVABLE_KINDS = KINDS

HOOK_RADIUS = 0.02
HOOK_SIZE = (0.40, 0.22, 0.04)
HOOK_HANDLE_Y = -0.09  # the handle's axis in the hook frame
HOOK_HEAD_X = 0.18  # the head's axis in the hook frame
HOOK_HEAD_Y = (-0.09, 0.11)  # the head's extent along y
RACK_SIZE = (0.22, 0.32, 0.16)
RACK_TOP_THICKNESS = 0.01
RACK_LEG = 0.01
RACK_CLEARANCE = 0.15

MASS = {"box": 0.1, "hook": 0.1, "rack": 1.0}
BOX_SIZE_LIMITS = (0.02, 0.15)  # each side of a box, m


@dataclass(frozen=True)
class Part:
    """One primitive solid of an object, in the object's frame."""

    shape: str  # "box" or "cylinder"
    pose: Pose
    size: tuple[float, float, float]  # box: full extents; cylinder: (radius, radius, length) along its z


def parts(kind: str, size: tuple[float, float, float]) -> list[Part]:
    if kind in ("box", "table"):
        return [Part("box", Pose(), tuple(size))]  # type: ignore[arg-type]
    if kind == "hook":
        r = HOOK_RADIUS
        handle_len = HOOK_HEAD_X - (-HOOK_SIZE[0] / 2)  # 0.38
        head_len = HOOK_HEAD_Y[1] - HOOK_HEAD_Y[0]  # 0.20
        along_x = Pose.make((-HOOK_SIZE[0] / 2 + handle_len / 2, HOOK_HANDLE_Y, 0.0), _rot_y90())
        along_y = Pose.make((HOOK_HEAD_X, sum(HOOK_HEAD_Y) / 2, 0.0), _rot_x90())
        return [Part("cylinder", along_x, (r, r, handle_len)), Part("cylinder", along_y, (r, r, head_len))]
    if kind == "rack":
        sx, sy, _ = RACK_SIZE
        t, leg, h = RACK_TOP_THICKNESS, RACK_LEG, RACK_CLEARANCE
        out = [Part("box", Pose.make((0.0, 0.0, -t / 2)), (sx, sy, t))]
        for ix in (-1, 1):
            for iy in (-1, 1):
                centre = (ix * (sx - leg) / 2, iy * (sy - leg) / 2, -t - h / 2)
                out.append(Part("box", Pose.make(centre), (leg, leg, h)))
        return out
    raise ValueError(f"unknown object kind {kind!r}")


def _rot_y90():
    return (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)


def _rot_x90():
    return (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)


def fixed_size(kind: str) -> tuple[float, float, float] | None:
    """The one size a kind may have, or None where the size is free (boxes)."""
    return {"hook": HOOK_SIZE, "rack": RACK_SIZE, "table": TABLE_SIZE}.get(kind)


def bottom_offset(kind: str, size) -> float:
    """Height of the object's origin above the surface it rests on when upright."""
    if kind == "rack":
        return RACK_SIZE[2]
    return float(size[2]) / 2.0


def top_offset(kind: str, size) -> float:
    """Height of the object's top surface above its origin."""
    return 0.0 if kind == "rack" else float(size[2]) / 2.0


def symmetry(kind: str) -> int:
    """Rotational symmetry order about the object's z axis (boxes and the rack look the same turned by pi)."""
    return 1 if kind == "hook" else 2


# --- the named objects of the paper's tasks -----------------------------------------------------

BOX_SIZES = {
    "blue_box": (0.05, 0.05, 0.10),
    "red_box": (0.08, 0.055, 0.08),
    "yellow_box": (0.07, 0.05, 0.065),
    "cyan_box": (0.06, 0.05, 0.07),
}
COLORS = {
    "blue_box": (0.16, 0.35, 0.85, 1.0),
    "red_box": (0.85, 0.18, 0.15, 1.0),
    "yellow_box": (0.95, 0.80, 0.15, 1.0),
    "cyan_box": (0.15, 0.80, 0.85, 1.0),
    "hook": (0.55, 0.42, 0.30, 1.0),
    "rack": (0.40, 0.40, 0.45, 1.0),
    "table": (0.82, 0.78, 0.70, 1.0),
}


def catalogue_kind(name: str) -> str:
    if name in BOX_SIZES:
        return "box"
    if name in ("hook", "rack"):
        return name
    raise KeyError(f"{name!r} is not one of the catalogue objects {catalogue_names()}")


def catalogue_names() -> list[str]:
    return sorted([*BOX_SIZES, "hook", "rack"])


def catalogue_size(name: str) -> tuple[float, float, float]:
    kind = catalogue_kind(name)
    return BOX_SIZES[name] if kind == "box" else fixed_size(kind)  # type: ignore[return-value]
