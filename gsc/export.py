"""`gsc export --session S --glb F`: a scene, or a plan's chain of states, as glTF binary through trimesh.

    gsc export --session sessions/NAME --glb plan.glb              # the chosen plan, one node per state
    gsc export --session sessions/NAME --glb scene.glb --what scene

The file has one root node, `gsc`, that turns the world's z up into glTF's y up. Under it: `table`,
and for a scene `scene` with one node per object (`scene/red_box`); for a plan `state_0` (the
start) to `state_K` (after the last step), each with its objects (`state_2/red_box`) at the poses
the chain predicts. Meshes come from `gsc.world.meshes` (what the studio draws), one per object,
shared by its nodes, in the object's colour. The robot is not in the file.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from gsc.world import encoding as E
from gsc.world import meshes
from gsc.world import objects as O
from gsc.world.poses import Pose
from gsc.world.scene import Scene

ROOT = "gsc"
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])  # (x, y, z) -> (x, z, -y)


def chain_scenes(scene: Scene, states: np.ndarray) -> list[Scene]:
    """The states of a chain (K + 1, R, F), normalised, as scenes of `scene`'s objects (the start exact)."""
    return [scene] + [E.decode(states[k], scene) for k in range(1, len(states))]


def _material(color) -> trimesh.visual.TextureVisuals:
    rgba = [round(255 * float(c)) for c in (*tuple(color)[:3], 1.0)]
    return trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.8))


def _add_mesh(out: trimesh.Scene, name: str, kind: str, size, color) -> None:
    if name not in out.geometry:
        mesh = meshes.object_mesh(kind, size).copy()
        mesh.visual = _material(color)
        out.add_geometry(mesh, geom_name=name, node_name=f"_{name}", parent_node_name=ROOT)
        out.graph.transforms.remove_node(f"_{name}")  # the geometry is kept; only the nodes below show it


def to_trimesh(groups: Sequence[tuple[str, Scene]]) -> trimesh.Scene:
    """A trimesh scene of (group name, scene) pairs: the table once, then each group's objects under its node."""
    out = trimesh.Scene()
    out.graph.update(frame_from=out.graph.base_frame, frame_to=ROOT, matrix=Z_UP_TO_Y_UP)
    _add_mesh(out, O.TABLE, "table", O.TABLE_SIZE, O.COLORS["table"])
    out.graph.update(frame_from=ROOT, frame_to=O.TABLE, matrix=Pose.make(O.TABLE_CENTER).matrix(), geometry=O.TABLE)
    for group, scene in groups:
        out.graph.update(frame_from=ROOT, frame_to=group, matrix=np.eye(4))
        for o in scene.objects:
            _add_mesh(out, o.name, o.kind, o.size, o.color)
            out.graph.update(frame_from=group, frame_to=f"{group}/{o.name}", matrix=o.pose.matrix(), geometry=o.name)
    return out


def scene_glb(scene: Scene) -> bytes:
    """The scene's table and objects as one glTF binary."""
    return to_trimesh([("scene", scene)]).export(file_type="glb")


def chain_glb(scenes: Sequence[Scene]) -> bytes:
    """A chain's states (`chain_scenes`) as one glTF binary, a node per state."""
    return to_trimesh([(f"state_{k}", s) for k, s in enumerate(scenes)]).export(file_type="glb")


def read_poses(glb: bytes | str | Path) -> dict[str, Pose]:
    """Every node below the root of a file this module wrote, by name, with its pose in the world (z up)."""
    data = glb if isinstance(glb, bytes) else Path(glb).read_bytes()
    loaded = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
    graph = loaded.graph
    return {node: Pose.from_matrix(graph.get(frame_to=node, frame_from=ROOT)[0])
            for node in graph.nodes if node not in (ROOT, graph.base_frame) and ROOT in _ancestors(graph, node)}


def _ancestors(graph, node: str) -> list[str]:
    out, parents = [], graph.transforms.parents
    while node in parents:
        node = parents[node]
        out.append(node)
    return out


# --- the command --------------------------------------------------------------------------------


def session_glb(session_path: str | Path, what: str | None = None) -> tuple[bytes, str]:
    """(the glTF binary, what it holds in words) of a saved session: its chosen plan's chain, or with
    what="scene" (or where it has no plan) its scene; SessionError for a session it cannot read."""
    from gsc.session import SessionError, load

    session = load(session_path)
    what = what or ("plan" if session.plan is not None else "scene")
    if what == "scene":
        return scene_glb(session.scene), f"the scene of {session.name}, {len(session.scene.objects)} objects"
    if session.plan is None:
        raise SessionError(f"{session_path}: the session has no plan; export its scene with --what scene")
    states = session.plan["candidate_states"][int(session.plan["ranking"][0])]
    return chain_glb(chain_scenes(session.scene, states)), f"the {len(states)} states of {session.name}'s chosen plan"
