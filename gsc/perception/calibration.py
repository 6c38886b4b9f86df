"""The cameras' calibration and the tag-to-object map: the two files perception reads.

Camera (`assets/calibration/camera_overhead.json`): the image size, the OpenCV intrinsics `K`
and distortion `dist`, and `camera_in_world`, the pose in the world of the OpenCV camera frame
(x right, y down, z along the optical axis). A file may instead list several cameras under
`cameras`, each with a `name` (`assets/calibration/camera_pair.json`); `load_cameras` reads either.

Tags (`assets/apriltags/tag_map.json`): the AprilTag family, and for each tag id the object it
sits on, the tag's edge length (the black square, metres) and its pose in the object's frame
(tag x to the right of the printed tag, y up it, z out of its face). An object may carry several
tags (the rack has one at each front corner, so a box standing on one still leaves the other seen).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gsc.world import objects as O
from gsc.world.poses import Pose

SCHEMA = 1
ASSETS = Path(__file__).resolve().parents[2] / "assets"
DEFAULT_TAG_MAP = ASSETS / "apriltags" / "tag_map.json"
DEFAULT_CAMERA = ASSETS / "calibration" / "camera_overhead.json"
FAMILIES = {"36h11": "DICT_APRILTAG_36h11"}


class CalibrationError(ValueError):
    pass


def read_pose(data, where: str) -> Pose:
    """A pose from {"position": [x, y, z], "orientation": [w, x, y, z]}, with the field named in errors."""
    if not isinstance(data, dict) or "position" not in data:
        raise ValueError(f"{where}: expected {{'position': [x, y, z], 'orientation': [w, x, y, z]}}")
    p, q = data["position"], data.get("orientation", [1.0, 0.0, 0.0, 0.0])
    if len(p) != 3 or len(q) != 4 or not np.all(np.isfinite(np.array([*p, *q], dtype=float))):
        raise ValueError(f"{where}: position needs 3 finite numbers and orientation 4 (w, x, y, z)")
    return Pose.make(p, q)


def _read(path: str | Path) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such file") from None
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: expected a JSON object")
    if data.get("schema", SCHEMA) != SCHEMA:
        raise CalibrationError(f"{path}: schema {data.get('schema')!r} is not supported (this code reads {SCHEMA})")
    return data


@dataclass(frozen=True)
class CameraCalibration:
    width: int
    height: int
    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,) or empty
    camera_in_world: Pose  # the OpenCV camera frame in the world
    name: str = "camera"

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA, "name": self.name, "width": self.width, "height": self.height, "K": self.K.tolist(),
            "dist": self.dist.tolist(), "camera_in_world": self.camera_in_world.to_json(),
        }

    @staticmethod
    def from_json(data: dict, where: str = "camera") -> "CameraCalibration":
        try:
            K = np.asarray(data["K"], dtype=float)
            dist = np.asarray(data.get("dist", []), dtype=float).reshape(-1)
            width, height = int(data["width"]), int(data["height"])
            pose = read_pose(data["camera_in_world"], f"{where}.camera_in_world")
        except KeyError as e:
            raise CalibrationError(f"{where}: missing field {e}") from None
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{where}: {e}") from None
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f"{where}.K: expected a 3x3 camera matrix with positive focal lengths")
        if dist.size not in (0, 4, 5, 8, 12, 14):
            raise CalibrationError(f"{where}.dist: expected 0, 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
        if width <= 0 or height <= 0:
            raise CalibrationError(f"{where}: width and height must be positive")
        return CameraCalibration(width, height, K, dist, pose, str(data.get("name", "camera")))

    @staticmethod
    def load(path: str | Path = DEFAULT_CAMERA) -> "CameraCalibration":
        """The one camera of a calibration file (a file listing several is refused: see `load_cameras`)."""
        cameras = load_cameras(path)
        if len(cameras) != 1:
            raise CalibrationError(f"{path}: lists {len(cameras)} cameras where one is expected")
        return cameras[0]

    @staticmethod
    def pinhole(width: int, height: int, vertical_fov_deg: float, camera_in_world: Pose) -> "CameraCalibration":
        """An ideal camera (no distortion, square pixels, principal point at the image centre)."""
        f = (height / 2.0) / np.tan(np.radians(vertical_fov_deg) / 2.0)
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return CameraCalibration(width, height, K, np.zeros(5), camera_in_world)


def load_cameras(path: str | Path = DEFAULT_CAMERA) -> list[CameraCalibration]:
    """The cameras of a calibration file: the one it describes, or each of those it lists under `cameras`."""
    data = _read(path)
    if "cameras" not in data:
        return [CameraCalibration.from_json(data, str(path))]
    entries = data["cameras"]
    if not isinstance(entries, list) or not entries:
        raise CalibrationError(f"{path}.cameras: expected a non-empty list of cameras")
    cameras = []
    for i, entry in enumerate(entries):
        where = f"{path}.cameras[{i}]"
        if not isinstance(entry, dict):
            raise CalibrationError(f"{where}: expected a JSON object")
        camera = CameraCalibration.from_json({"name": f"camera{i}", **entry}, where)
        if camera.name in [c.name for c in cameras]:
            raise CalibrationError(f"{where}.name: {camera.name!r} is already the name of a camera")
        cameras.append(camera)
    return cameras


def look_at(eye, target, up=(1.0, 0.0, 0.0)) -> Pose:
    """The OpenCV camera frame at `eye` looking at `target`, with `up` towards the top of the image."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # image right; image down is -up
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, y, z])
    m[:3, 3] = eye
    return Pose.from_matrix(m)


@dataclass(frozen=True)
class TagSpec:
    id: int
    object: str
    size: float  # the black square's edge, m
    offset: Pose  # the tag in the object's frame


@dataclass(frozen=True)
class TagMap:
    family: str = "36h11"
    tags: dict[int, TagSpec] = field(default_factory=dict)

    def of(self, name: str) -> list[TagSpec]:
        """The tags on object `name` (none if it carries no tag)."""
        return [t for t in self.tags.values() if t.object == name]

    @property
    def objects(self) -> list[str]:
        return list(dict.fromkeys(t.object for t in self.tags.values()))

    @staticmethod
    def load(path: str | Path = DEFAULT_TAG_MAP) -> "TagMap":
        data = _read(path)
        family = data.get("family", "36h11")
        if family not in FAMILIES:
            raise CalibrationError(f"{path}.family: {family!r} is not one of {list(FAMILIES)}")
        tags: dict[int, TagSpec] = {}
        for key, entry in (data.get("tags") or {}).items():
            where = f"{path}.tags[{key}]"
            try:
                tag = TagSpec(int(key), str(entry["object"]), float(entry["size"]), read_pose(entry["offset"], f"{where}.offset"))
            except KeyError as e:
                raise CalibrationError(f"{where}: missing field {e}") from None
            except (TypeError, ValueError) as e:
                raise CalibrationError(f"{where}: {e}") from None
            if not 0.005 <= tag.size <= 0.5:
                raise CalibrationError(f"{where}.size: {tag.size} m is not a plausible tag size")
            try:
                O.catalogue_kind(tag.object)
            except KeyError as e:
                raise CalibrationError(f"{where}.object: {e.args[0]}") from None
            tags[tag.id] = tag
        if not tags:
            raise CalibrationError(f"{path}: no tags")
        return TagMap(family, tags)
