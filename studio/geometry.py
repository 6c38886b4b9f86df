"""Triangle meshes of the things the studio draws, built from the world's procedural parts.

`object_mesh(kind, size)` is the object's trimesh mesh (`gsc.world.meshes`, from the parts of
`gsc.world.objects.parts`) as arrays, so the live objects, the ghosts of the chain, the exported
animation and the glTF export draw exactly the shapes the simulator collides. Colours are RGB uint8 triples (viser's convention).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from gsc.world import meshes
from gsc.world.poses import to_matrix

Mesh = tuple[np.ndarray, np.ndarray]  # vertices (V, 3) float32, faces (F, 3) uint32

_CUBE_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_CUBE_FACES = np.array(  # counter-clockwise seen from outside
    [
        [0, 3, 2], [0, 1, 3],  # -x
        [4, 7, 5], [4, 6, 7],  # +x
        [0, 5, 1], [0, 4, 5],  # -y
        [2, 7, 6], [2, 3, 7],  # +y
        [0, 6, 4], [0, 2, 6],  # -z
        [1, 7, 3], [1, 5, 7],  # +z
    ]
)


def box(size) -> Mesh:
    """A box of full extents `size`, centred at the origin."""
    return (_CUBE_CORNERS * np.asarray(size, dtype=float)).astype(np.float32), _CUBE_FACES.astype(np.uint32)


def cylinder(radius: float, length: float, segments: int = 16) -> Mesh:
    """A closed cylinder along z, centred at the origin."""
    a = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    bottom = np.column_stack([ring, np.full(segments, -length / 2)])
    top = np.column_stack([ring, np.full(segments, length / 2)])
    vertices = np.vstack([bottom, top, [[0.0, 0.0, -length / 2], [0.0, 0.0, length / 2]]])
    faces = []
    cb, ct = 2 * segments, 2 * segments + 1
    for i in range(segments):
        j = (i + 1) % segments
        faces += [[i, j, segments + j], [i, segments + j, segments + i], [cb, j, i], [ct, segments + i, segments + j]]
    return vertices.astype(np.float32), np.array(faces, dtype=np.uint32)


def transform(mesh: Mesh, position, wxyz) -> Mesh:
    vertices, faces = mesh
    moved = vertices @ to_matrix(wxyz).T + np.asarray(position, dtype=float)
    return moved.astype(np.float32), faces


def merge(meshes: list[Mesh]) -> Mesh:
    vertices, faces, offset = [], [], 0
    for v, f in meshes:
        vertices.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.vstack(vertices).astype(np.float32), np.vstack(faces).astype(np.uint32)


@lru_cache(maxsize=64)
def _object_mesh(kind: str, size: tuple[float, float, float]) -> Mesh:
    mesh = meshes.object_mesh(kind, size)
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def object_mesh(kind: str, size) -> Mesh:
    """The object's solid parts as one mesh in its own frame (`gsc.world.meshes`, which the glTF export writes too)."""
    return _object_mesh(kind, tuple(round(float(s), 6) for s in size))


def gripper_marker() -> Mesh:
    """A Panda-hand glyph in the tool frame (tool z points out between the fingertips, fingers along y)."""
    parts = [
        transform(box((0.012, 0.012, 0.05)), (0.0, 0.04, -0.025), (1, 0, 0, 0)),  # fingers
        transform(box((0.012, 0.012, 0.05)), (0.0, -0.04, -0.025), (1, 0, 0, 0)),
        transform(box((0.02, 0.10, 0.012)), (0.0, 0.0, -0.056), (1, 0, 0, 0)),  # palm
        transform(box((0.012, 0.012, 0.04)), (0.0, 0.0, -0.082), (1, 0, 0, 0)),  # wrist
    ]
    return merge(parts)


def unit_cube() -> Mesh:
    return box((1.0, 1.0, 1.0))


def rgb(color) -> tuple[int, int, int]:
    """An RGBA or RGB colour in [0, 1] -> a uint8 RGB triple."""
    return tuple(int(round(255 * float(c))) for c in tuple(color)[:3])  # type: ignore[return-value]


# Stops of the chain palette (from the first link to the last): blue, teal, green, amber, red.
_STOPS = np.array([[59, 76, 192], [38, 166, 154], [111, 190, 68], [244, 180, 40], [214, 48, 39]], dtype=float)


def chain_colors(n: int) -> np.ndarray:
    """n colours (n, 3) uint8 along the chain: the position of a node (or link) in the chain."""
    if n <= 0:
        return np.zeros((0, 3), dtype=np.uint8)
    s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    x = s * (len(_STOPS) - 1)
    i = np.minimum(x.astype(int), len(_STOPS) - 2)
    f = (x - i)[:, None]
    return np.round(_STOPS[i] * (1 - f) + _STOPS[i + 1] * f).astype(np.uint8)


def box_edges(low, high) -> np.ndarray:
    """The 12 edges (12, 2, 3) of the axis-aligned box from `low` to `high`."""
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return corners[np.array(pairs)].astype(np.float32)
