"""`Scene`: the plain, serialisable description of the table world every part exchanges.

A scene lists the movable objects (the table is implicit, see `objects.TABLE`), the tool pose
of the robot (`panda_grasptarget`), the arm's joint angles when known, the gripper opening and,
when something is held, which object and where it sits in the tool frame.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gsc.world import objects as O
from gsc.world.poses import Pose, top_down

SCHEMA_VERSION = 1
MAX_OBJECTS = 6  # movable objects; with the table and the end effector a state has 8 rows
HOME_JOINTS = (0.0, -0.5, 0.0, -2.28, 0.0, 1.78, 0.0)
HOME_TOOL = Pose.make((0.40, 0.0, 0.44), top_down(0.0))
GRIPPER_OPEN = 0.08
WORLD_EXTENT = 5.0  # the floor under the table reaches this far; an object that falls off lands on it
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")


class SceneError(ValueError):
    """A scene that cannot exist; the message starts with the offending field."""

    def __init__(self, field_path: str, problem: str):
        super().__init__(f"{field_path}: {problem}")
        self.field = field_path


@dataclass(frozen=True)
class SceneObject:
    name: str
    kind: str  # "box" | "hook" | "rack"
    size: tuple[float, float, float]
    pose: Pose
    color: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)


@dataclass(frozen=True)
class Grasp:
    """What the gripper holds: the object's pose in the tool frame."""

    obj: str
    offset: Pose


@dataclass(frozen=True)
class Scene:
    objects: tuple[SceneObject, ...]
    tool: Pose = HOME_TOOL
    joints: tuple[float, ...] | None = HOME_JOINTS
    gripper: float = GRIPPER_OPEN
    grasp: Grasp | None = None

    def __post_init__(self):
        validate(self)

    # --- lookup ---------------------------------------------------------------------------------

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def get(self, name: str) -> SceneObject:
        if name == O.TABLE:
            return TABLE_OBJECT
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"no object named {name!r} in the scene (it has {list(self.names)})")

    def has(self, name: str) -> bool:
        return name == O.TABLE or name in self.names

    def of_kind(self, kind: str) -> list[SceneObject]:
        return [o for o in self.objects if o.kind == kind]

    @property
    def held(self) -> str | None:
        return self.grasp.obj if self.grasp else None

    # --- edits (each returns a new, validated scene) --------------------------------------------

    def with_pose(self, name: str, pose: Pose) -> "Scene":
        self.get(name)
        objs = tuple(replace(o, pose=pose) if o.name == name else o for o in self.objects)
        return replace(self, objects=objs)

    def with_objects(self, objects) -> "Scene":
        return replace(self, objects=tuple(objects))

    def replace(self, **changes) -> "Scene":
        return replace(self, **changes)

    # --- JSON -----------------------------------------------------------------------------------

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA_VERSION,
            "objects": [
                {"name": o.name, "kind": o.kind, "size": list(o.size), "color": list(o.color), **o.pose.to_json()}
                for o in self.objects
            ],
            "tool": self.tool.to_json(),
            "joints": None if self.joints is None else list(self.joints),
            "gripper": self.gripper,
            "grasp": None if self.grasp is None else {"object": self.grasp.obj, **self.grasp.offset.to_json()},
        }

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=1)

    @staticmethod
    def loads(text: str) -> "Scene":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise SceneError("<json>", f"not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
        return Scene.from_json(data)

    @staticmethod
    def from_json(data: Any) -> "Scene":
        r = _Reader(data, "")
        schema = r.get("schema", int, default=SCHEMA_VERSION)
        if schema != SCHEMA_VERSION:
            raise SceneError("schema", f"version {schema} is not supported (this code reads {SCHEMA_VERSION})")
        objs = []
        for i, item in enumerate(r.get("objects", list)):
            o = _Reader(item, f"objects[{i}]")
            objs.append(
                SceneObject(
                    name=o.get("name", str),
                    kind=o.get("kind", str),
                    size=o.vector("size", 3),
                    pose=o.pose(),
                    color=o.vector("color", 4, default=(0.5, 0.5, 0.5, 1.0)),
                )
            )
        tool = _Reader(r.get("tool", dict), "tool").pose() if "tool" in r.data else HOME_TOOL
        joints = r.data.get("joints", None)
        joints = None if joints is None else r.vector("joints", 7)
        grasp = r.data.get("grasp")
        if grasp is not None:
            g = _Reader(grasp, "grasp")
            grasp = Grasp(g.get("object", str), g.pose())
        return Scene(tuple(objs), tool, joints, r.get("gripper", (int, float), default=GRIPPER_OPEN), grasp)


TABLE_OBJECT = SceneObject(O.TABLE, "table", O.TABLE_SIZE, Pose.make(O.TABLE_CENTER), O.COLORS["table"])


class _Reader:
    """Reads one JSON object, naming the field in every error."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise SceneError(path or "<scene>", f"expected an object, got {type(data).__name__}")
        self.data, self.path = data, path

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, kind, default: Any = ...):
        if key not in self.data:
            if default is ...:
                raise SceneError(self.field(key), "missing")
            return default
        value = self.data[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise SceneError(self.field(key), f"expected {_kind_name(kind)}, got {value!r}")
        return value

    def vector(self, key: str, n: int, default: Any = ...) -> tuple[float, ...]:
        value = self.get(key, (list, tuple), default)
        if value is default:
            return tuple(default)
        if len(value) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise SceneError(self.field(key), f"expected {n} numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def pose(self) -> Pose:
        p = self.vector("position", 3)
        q = self.vector("orientation", 4, default=(1.0, 0.0, 0.0, 0.0))
        _finite(self.field("position"), p)
        _finite(self.field("orientation"), q)
        if np.linalg.norm(q) < 1e-6:
            raise SceneError(self.field("orientation"), "quaternion has zero length")
        return Pose.make(p, q)


def _kind_name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join({int: "an integer", float: "a number", str: "a string", list: "a list", dict: "an object", tuple: "a list"}[k] for k in kinds)


def _finite(path: str, values) -> None:
    if not all(math.isfinite(v) for v in values):
        raise SceneError(path, f"must be finite numbers, got {list(values)}")


def _close(a, b, atol: float = 1e-6, rtol: float = 1e-5) -> bool:
    """np.allclose(a, b) of two short sequences, element by element (scenes are made by the thousand)."""
    return len(a) == len(b) and all(abs(x - y) <= atol + rtol * abs(y) for x, y in zip(a, b))


def validate(scene: Scene) -> None:
    """Raise SceneError for a scene that cannot exist; called on every construction."""
    if len(scene.objects) > MAX_OBJECTS:
        raise SceneError("objects", f"at most {MAX_OBJECTS} movable objects fit a state, got {len(scene.objects)}")
    seen: set[str] = set()
    for i, o in enumerate(scene.objects):
        path = f"objects[{i}]"
        if not isinstance(o.name, str) or not _NAME.match(o.name):
            raise SceneError(f"{path}.name", f"{o.name!r} must be lower-case letters, digits and _ (starting with a letter)")
        if o.name == O.TABLE:
            raise SceneError(f"{path}.name", "'table' is reserved: the table is always present")
        if o.name in seen:
            raise SceneError(f"{path}.name", f"{o.name!r} appears twice")
        seen.add(o.name)
        if o.kind not in O.MOVABLE_KINDS:
            raise SceneError(f"{path}.kind", f"{o.kind!r} is not one of {list(O.MOVABLE_KINDS)}")
        _finite(f"{path}.size", o.size)
        fixed = O.fixed_size(o.kind)
        if fixed is not None and not _close(o.size, fixed):
            raise SceneError(f"{path}.size", f"a {o.kind} is always {list(fixed)}, got {list(o.size)}")
        lo, hi = O.BOX_SIZE_LIMITS
        if o.kind == "box" and not all(lo <= s <= hi for s in o.size):
            raise SceneError(f"{path}.size", f"box sides must lie in [{lo}, {hi}] m, got {list(o.size)}")
        if len(o.color) != 4 or not all(0.0 <= c <= 1.0 for c in o.color):
            raise SceneError(f"{path}.color", f"expected RGBA in [0, 1], got {list(o.color)}")
        _finite(f"{path}.position", o.pose.position)
        x, y, z = o.pose.position
        if not (-WORLD_EXTENT <= x <= WORLD_EXTENT and -WORLD_EXTENT <= y <= WORLD_EXTENT and -1.5 <= z <= 3.0):
            raise SceneError(f"{path}.position", f"{[x, y, z]} is outside the world (+-{WORLD_EXTENT} m)")
    _finite("tool.position", scene.tool.position)
    if scene.joints is not None and (len(scene.joints) != 7 or not all(math.isfinite(j) for j in scene.joints)):
        raise SceneError("joints", f"expected 7 finite joint angles, got {scene.joints}")
    if not (isinstance(scene.gripper, (int, float)) and 0.0 <= scene.gripper <= GRIPPER_OPEN + 1e-6):
        raise SceneError("gripper", f"opening must lie in [0, {GRIPPER_OPEN}] m, got {scene.gripper}")
    if scene.grasp is not None:
        if scene.grasp.obj not in seen:
            raise SceneError("grasp.object", f"{scene.grasp.obj!r} is not an object of the scene")
        if scene.get(scene.grasp.obj).kind == "rack":
            raise SceneError("grasp.object", "the rack cannot be held")
        _finite("grasp.position", scene.grasp.offset.position)
        if np.linalg.norm(scene.grasp.offset.position) > 0.3:
            raise SceneError("grasp.position", "a held object must sit within 0.3 m of the tool point")


def make_object(name: str, pose: Pose, *, kind: str | None = None, size=None, color=None) -> SceneObject:
    """An object of the catalogue (blue_box, red_box, yellow_box, cyan_box, hook, rack) or a custom one."""
    kind = kind or O.catalogue_kind(name)
    size = tuple(size) if size is not None else O.catalogue_size(name)
    color = tuple(color) if color is not None else O.COLORS.get(name, (0.5, 0.5, 0.5, 1.0))
    return SceneObject(name, kind, size, pose, color)  # type: ignore[arg-type]


def resting_pose(obj_kind: str, size, x: float, y: float, yaw: float, support_z: float = 0.0) -> Pose:
    """The pose of an upright object resting on a surface at height `support_z`."""
    return Pose.from_xyz_yaw(x, y, support_z + O.bottom_offset(obj_kind, size), yaw)
