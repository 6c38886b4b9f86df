"""Triangle meshes of the world's things, built once with trimesh from their procedural parts.

`object_mesh(kind, size)` merges an object's parts (`gsc.world.objects.parts`) into one mesh in the
object's frame. The studio draws these meshes and `gsc.export` writes them to glTF, so both show
the shapes the simulator collides. The meshes are cached and shared: copy one before changing it.
"""

from __future__ import annotations

from functools import lru_cache

import trimesh

from gsc.world import objects as O
from gsc.world.poses import Pose

CYLINDER_SECTIONS = 16


def part_mesh(part: O.Part) -> trimesh.Trimesh:
    """One part as a mesh in the object's frame."""
    if part.shape == "box":
        mesh = trimesh.creation.box(extents=part.size)
    else:
        mesh = trimesh.creation.cylinder(radius=part.size[0], height=part.size[2], sections=CYLINDER_SECTIONS)
    mesh.apply_transform(part.pose.matrix())
    return mesh


@lru_cache(maxsize=64)
def _object_mesh(kind: str, size: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.util.concatenate([part_mesh(p) for p in O.parts(kind, size)])


def object_mesh(kind: str, size) -> trimesh.Trimesh:
    """The object's solid parts as one mesh in its own frame (shared: copy before changing it)."""
    return _object_mesh(kind, tuple(round(float(s), 6) for s in size))


def table_mesh() -> trimesh.Trimesh:
    """The table top in the world frame."""
    return object_mesh("table", O.TABLE_SIZE).copy().apply_transform(Pose.make(O.TABLE_CENTER).matrix())
