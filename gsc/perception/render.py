"""Synthetic camera images of a scene, AprilTags on the objects: PyBullet's TinyRenderer, no window.

The table, the objects (the same parts `gsc.world.objects` gives the simulator) and, when the
scene knows its joints (or a tool pose is given, such as the perception pose), the Panda are drawn; each object carries its tag from the tag map as a
textured square (the printed tag with its white margin) at the tag's pose. The camera is the
one a calibration file describes: its intrinsics become PyBullet's projection (pixel centres
at integer coordinates, as OpenCV has them) and its extrinsics the view. Rendering at `supersample`
times the size and averaging down (as a lens and a sensor would) keeps edges honest.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb
import pybullet_data

from gsc.perception.calibration import FAMILIES, CameraCalibration, TagMap
from gsc.world import objects as O
from gsc.world.poses import Pose, to_pybullet
from gsc.world.robot import ARM, FINGERS, Panda
from gsc.world.scene import HOME_JOINTS, Scene

MARGIN_CELLS = 1  # white cells around the tag's black border


def tag_image(tag_id: int, family: str = "36h11", cell_px: int = 16) -> np.ndarray:
    """The printed tag (grey levels): the code's 8 x 8 cells and a white margin of MARGIN_CELLS."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, FAMILIES[family]))
    cells = dictionary.markerSize + 2
    marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), cells * cell_px, borderBits=1)
    return cv2.copyMakeBorder(marker, *([MARGIN_CELLS * cell_px] * 4), cv2.BORDER_CONSTANT, value=255)


def plate_size(tag_size: float, family: str = "36h11") -> float:
    cells = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, FAMILIES[family])).markerSize + 2
    return tag_size * (cells + 2 * MARGIN_CELLS) / cells


def projection(K: np.ndarray, width: int, height: int, near: float = 0.05, far: float = 5.0) -> list[float]:
    """OpenGL projection (column-major) under which TinyRenderer draws a point where the pinhole K puts it.

    TinyRenderer samples column i at window x = i and row r at window y = H - 1 - r (from the bottom),
    so u = (x_ndc + 1) W / 2 and v = (1 - y_ndc) H / 2 - 1; measured: with these offsets the corners of
    rendered tags land on their projections with no bias (under 0.05 px), where the textbook half-pixel
    offsets leave a quarter-pixel one at supersample 2.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.array([
        [2 * fx / width, 0.0, 1 - 2 * cx / width, 0.0],
        [0.0, 2 * fy / height, 2 * (cy + 1) / height - 1, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.T.reshape(-1).tolist()


def view(camera_in_world: Pose) -> list[float]:
    """OpenGL view matrix (column-major) of an OpenCV camera frame: GL looks down -z with y up."""
    gl_in_world = camera_in_world.matrix() @ np.diag([1.0, -1.0, -1.0, 1.0])
    return np.linalg.inv(gl_in_world).T.reshape(-1).tolist()


class SyntheticCamera:
    def __init__(self, camera: CameraCalibration, tags: TagMap, supersample: int = 2):
        self.camera, self.tags, self.supersample = camera, tags, max(1, int(supersample))
        self.c = pb.connect(pb.DIRECT)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.c)
        self._dir = tempfile.TemporaryDirectory(prefix="gsc-tags-")
        self._textures: dict[int, int] = {}
        self._bodies: list[int] = []
        self._table = self._body(O.parts("table", O.TABLE_SIZE), O.COLORS["table"], Pose.make(O.TABLE_CENTER))
        self._panda = Panda(self.c)
        self._robot = self._panda.body

    def close(self) -> None:
        if pb.isConnected(self.c):
            pb.disconnect(self.c)
        self._dir.cleanup()

    def __enter__(self) -> "SyntheticCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- bodies -----------------------------------------------------------------------------------

    def _body(self, parts, color, pose: Pose) -> int:
        shapes = []
        for part in parts:
            if part.shape == "box":
                kw = dict(shapeType=pb.GEOM_BOX, halfExtents=[s / 2 for s in part.size])
            else:
                kw = dict(shapeType=pb.GEOM_CYLINDER, radius=part.size[0], length=part.size[2])
            shapes.append((kw, part.pose))
        vis = pb.createVisualShapeArray(
            shapeTypes=[k["shapeType"] for k, _ in shapes],
            halfExtents=[k.get("halfExtents", [0, 0, 0]) for k, _ in shapes],
            radii=[k.get("radius", 0.0) for k, _ in shapes],
            lengths=[k.get("length", 0.0) for k, _ in shapes],
            rgbaColors=[list(color)] * len(shapes),
            visualFramePositions=[list(p.position) for _, p in shapes],
            visualFrameOrientations=[to_pybullet(p.orientation) for _, p in shapes],
            physicsClientId=self.c,
        )
        return pb.createMultiBody(0.0, -1, vis, list(pose.position), to_pybullet(pose.orientation), physicsClientId=self.c)

    def _texture(self, tag_id: int) -> int:
        if tag_id not in self._textures:
            path = Path(self._dir.name) / f"tag{tag_id}.png"
            cv2.imwrite(str(path), cv2.cvtColor(tag_image(tag_id, self.tags.family), cv2.COLOR_GRAY2RGB))
            self._textures[tag_id] = pb.loadTexture(str(path), physicsClientId=self.c)
        return self._textures[tag_id]

    def _tag(self, tag_id: int, size: float, pose: Pose) -> int:
        h = plate_size(size, self.tags.family) / 2
        # corners top-left, top-right, bottom-right, bottom-left of the printed tag (tag y runs up it);
        # PyBullet's texture v runs from the image's bottom row up
        vertices = [[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]]
        uvs = [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=vertices, indices=[0, 2, 1, 0, 3, 2], uvs=uvs, normals=[[0.0, 0.0, 1.0]] * 4,
            rgbaColor=[1, 1, 1, 1], physicsClientId=self.c,
        )
        body = pb.createMultiBody(0.0, -1, vis, list(pose.position), to_pybullet(pose.orientation), physicsClientId=self.c)
        pb.changeVisualShape(body, -1, textureUniqueId=self._texture(tag_id), physicsClientId=self.c)
        return body

    def _build(self, scene: Scene, hide_tags, arm_at: Pose | None) -> None:
        for b in self._bodies:
            pb.removeBody(b, physicsClientId=self.c)
        self._bodies = []
        for o in scene.objects:
            self._bodies.append(self._body(O.parts(o.kind, o.size), o.color, o.pose))
            if o.name not in hide_tags:
                self._bodies += [self._tag(spec.id, spec.size, o.pose * spec.offset) for spec in self.tags.of(o.name)]
        if arm_at is not None:  # the joints the PyBullet Panda's IK gives for this tool pose, from home
            pb.resetBasePositionAndOrientation(self._robot, [0, 0, 0], [0, 0, 0, 1], physicsClientId=self.c)
            self._panda.reset(HOME_JOINTS, scene.gripper)
            self._panda.solve(arm_at)
        elif scene.joints is not None:
            for i, q in zip(ARM, scene.joints):
                pb.resetJointState(self._robot, i, q, physicsClientId=self.c)
            for f in FINGERS:
                pb.resetJointState(self._robot, f, scene.gripper / 2, physicsClientId=self.c)
            pb.resetBasePositionAndOrientation(self._robot, [0, 0, 0], [0, 0, 0, 1], physicsClientId=self.c)
        else:  # joints unknown: leave the arm out of the picture
            pb.resetBasePositionAndOrientation(self._robot, [0, 0, -10], [0, 0, 0, 1], physicsClientId=self.c)

    # --- rendering --------------------------------------------------------------------------------

    def render(self, scene: Scene, hide_tags=(), *, arm_at: Pose | None = None) -> np.ndarray:
        """The camera's image of `scene` (BGR, uint8), with the tags of `hide_tags` objects left off. The arm
        is drawn at the scene's joints, or with its tool at `arm_at` (e.g. the perception pose) when given."""
        self._build(scene, set(hide_tags), arm_at)
        cam, s = self.camera, self.supersample
        W, H = cam.width * s, cam.height * s
        K = cam.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = (K[0, 2] + 0.5) * s - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * s - 0.5
        _, _, rgba, _, _ = pb.getCameraImage(
            W, H, view(cam.camera_in_world), projection(K, W, H), renderer=pb.ER_TINY_RENDERER, shadow=0,
            lightDirection=[0.2, 0.3, 1.0], lightAmbientCoeff=0.6, lightDiffuseCoeff=0.4, lightSpecularCoeff=0.0,
            physicsClientId=self.c,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[:, :, :3]
        if s > 1:
            rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
