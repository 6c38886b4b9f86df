"""The scene view: the Panda from its URDF, the table and the objects in their colours, with drag gizmos.

Nodes: `/table`, `/robot/...` (ViserUrdf), `/objects/<name>` (a transform gizmo, or a plain frame
when dragging is off) with the object's mesh under it at `/objects/<name>/body`, so a drag moves
the object in the browser at once. The gizmo only translates in the table plane and turns about
z; on release `on_release(name, position, wxyz, client)` is called (the studio checks, settles and
redraws, or reverts).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import lru_cache

import numpy as np
import pybullet_data
import viser

from gsc.world import objects as O
from gsc.world.poses import Pose
from gsc.world.scene import Scene, SceneObject

from studio import geometry as G
from studio.placement import gizmo_pose

PANDA_URDF = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
GIZMO_SCALE = 0.18

Release = Callable[[str, np.ndarray, np.ndarray, object], None]


@lru_cache(maxsize=1)
def panda_urdf():
    """pybullet_data's Panda for viser: its meshes are named `package://meshes/...`, resolved here."""
    import yourdfpy

    folder = os.path.dirname(PANDA_URDF)

    def resolve(fname: str) -> str:
        return os.path.join(folder, fname[len("package://"):] if fname.startswith("package://") else fname)

    return yourdfpy.URDF.load(PANDA_URDF, filename_handler=resolve, load_meshes=True, build_scene_graph=True)


def robot_configuration(joints, gripper: float) -> np.ndarray:
    """The URDF's actuated joints (seven arm joints, one finger; the other finger mimics it)."""
    return np.array([*joints, gripper / 2.0], dtype=float)


class SceneView:
    def __init__(self, server: viser.ViserServer, *, on_release: Release | None = None, robot: bool = True):
        self.server, self.api = server, server.scene
        self.on_release = on_release
        self.draggable = on_release is not None
        self._objects: dict[str, tuple[SceneObject, object]] = {}  # name -> (as drawn, gizmo or frame handle)
        self._bodies: dict[str, object] = {}
        self.poses: dict[str, Pose] = {}  # what each object is drawn at
        self._key: tuple | None = None
        self.api.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, position=(0.3, 0.0, -0.051))
        G_table = G.box(O.TABLE_SIZE)
        self.api.add_mesh_simple("/table", *G_table, color=G.rgb(O.COLORS["table"]), flat_shading=True, position=O.TABLE_CENTER)
        self.robot = None
        self._robot_cfg: np.ndarray | None = None
        if robot:
            from viser.extras import ViserUrdf

            self.robot = ViserUrdf(server, panda_urdf(), root_node_name="/robot")

    # --- drawing ----------------------------------------------------------------------------------

    def draw(self, scene: Scene) -> None:
        """Make the view show `scene`: objects (rebuilt when the set of objects changes) and the robot."""
        key = tuple((o.name, o.kind, o.size, o.color) for o in scene.objects) + (self.draggable,)
        with self.server.atomic():
            if key != self._key:
                self._rebuild(scene)
                self._key = key
            for o in scene.objects:
                self.set_pose(o.name, o.pose)
            if scene.joints is not None:
                self.set_robot(scene.joints, scene.gripper)

    def _rebuild(self, scene: Scene) -> None:
        for _, handle in self._objects.values():
            handle.remove()
        self._objects.clear()
        self._bodies.clear()
        self.poses.clear()
        for o in scene.objects:
            node = f"/objects/{o.name}"
            g = gizmo_pose(o.pose)
            if self.draggable:
                handle = self.api.add_transform_controls(
                    node, scale=GIZMO_SCALE, active_axes=(True, True, False), disable_sliders=False,
                    depth_test=False, opacity=0.8, position=g.position, wxyz=g.orientation,
                )
                handle.on_update(self._released(o.name))
            else:
                handle = self.api.add_frame(node, show_axes=False, position=g.position, wxyz=g.orientation)
            vertices, faces = G.object_mesh(o.kind, o.size)
            local = g.inverse() * o.pose
            self._bodies[o.name] = self.api.add_mesh_simple(
                f"{node}/body", vertices, faces, color=G.rgb(o.color), flat_shading=True,
                position=local.position, wxyz=local.orientation,
            )
            self._objects[o.name] = (o, handle)

    def _released(self, name: str):
        def callback(event) -> None:
            if event.phase != "end" or self.on_release is None:
                return
            self.on_release(name, np.asarray(event.target.position), np.asarray(event.target.wxyz), event.client)

        return callback

    def set_pose(self, name: str, pose: Pose) -> None:
        """Move one drawn object (its gizmo to the object's origin and heading, the body by the rest)."""
        if name not in self._objects:
            return
        self.poses[name] = pose
        g = gizmo_pose(pose)
        handle = self._objects[name][1]
        handle.position, handle.wxyz = g.position, g.orientation
        local = g.inverse() * pose
        body = self._bodies[name]
        body.position, body.wxyz = local.position, local.orientation

    def set_robot(self, joints, gripper: float) -> None:
        if self.robot is None:
            return
        cfg = robot_configuration(joints, gripper)
        if self._robot_cfg is not None and np.allclose(cfg, self._robot_cfg, atol=1e-5):
            return
        self._robot_cfg = cfg
        self.robot.update_cfg(cfg)

    def set_draggable(self, on: bool, scene: Scene) -> None:
        """Turn the drag gizmos on or off (the objects are redrawn under frames or gizmos)."""
        if self.on_release is None:
            return
        self.draggable = on
        self.draw(scene)

    def handle(self, name: str):
        """The gizmo (or frame) of an object: tests drive drags through it."""
        return self._objects[name][1]
