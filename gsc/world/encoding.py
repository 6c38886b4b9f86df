"""Scene <-> the object-centric state a skill model sees.

A state is an (8, F) matrix. Row 0 is the end effector (the tool point), row 1 the table, then
the scene's movable objects in scene order; unused rows are all zero (in normalised units). A
skill sees the rows reordered: the end effector, the skill's arguments in order, then the
remaining objects in canonical order (`skill_order`, `permutation`).

Features of a row (`FEATURES`), physical units before normalisation:

| index | name            | meaning                                                                                |
|-------|-----------------|----------------------------------------------------------------------------------------|
| 0-2   | x, y, z         | position of the origin (m, world frame)                                                |
| 3-4   | cos_yaw, sin_yaw| cos and sin of k * yaw, k the kind's rotational symmetry (2 for boxes, rack, gripper; 1 for the hook), so a box turned by pi encodes the same |
| 5-6   | up_x, up_y      | x and y of the body's up axis (0, 0 when upright); for the end effector, of minus the tool axis |
| 7-9   | size_x/y/z      | bounding-box extents (m); zero for the end effector                                    |
| 10-14 | is_*            | one-hot kind: end_effector, table, box, hook, rack                                     |
| 15    | held            | 1 for the held object, and on the end-effector row when something is held              |
| 16    | gripper         | finger opening (m), end-effector row only                                              |

Normalisation maps each feature affinely from a fixed physical range onto [-1, 1] and clips:
x in [-0.4, 1.0], y in [-0.6, 0.6], z in [-0.1, 0.7] (an object that fell off the table is
clipped to the floor of that range), sizes in [0, 1.2] (the table is the largest thing), gripper
in [0, 0.08]; angles, tilts, one-hots and flags are already inside [-1, 1] and pass unchanged.
The ranges are part of every model's checkpoint config (`NORMALISATION`).
"""

from __future__ import annotations

import math

import numpy as np

from gsc.world import objects as O
from gsc.world.poses import Pose, cross, heading, join_tilt_yaw, split_tilt_yaw, to_matrix
from gsc.world.scene import Grasp, Scene, SceneObject

ROWS = 8
EE = "end_effector"
FEATURES = (
    "x", "y", "z", "cos_yaw", "sin_yaw", "up_x", "up_y", "size_x", "size_y", "size_z",
    "is_end_effector", "is_table", "is_box", "is_hook", "is_rack", "held", "gripper",
)
F = len(FEATURES)
X, Y, Z, COS_YAW, SIN_YAW, UP_X, UP_Y, SIZE_X, SIZE_Y, SIZE_Z = range(10)  # the features' indices by name
POSITION, XY, YAW, UP, SIZE = slice(X, Z + 1), slice(X, Y + 1), slice(COS_YAW, SIN_YAW + 1), slice(UP_X, UP_Y + 1), slice(SIZE_X, SIZE_Z + 1)
KIND_FEATURE = {"end_effector": 10, "table": 11, "box": 12, "hook": 13, "rack": 14}
HELD, GRIPPER = 15, 16
POSE_FEATURES = tuple(range(X, UP_Y + 1))  # what a motion can change
STATIC_FEATURES = tuple(range(SIZE_X, KIND_FEATURE["rack"] + 1))  # size and kind: fixed for a given object
STATE_DIM = ROWS * F

_LOW = np.array([-0.4, -0.6, -0.1, -1, -1, -1, -1, 0, 0, 0, -1, -1, -1, -1, -1, -1, 0.0])
_HIGH = np.array([1.0, 0.6, 0.7, 1, 1, 1, 1, 1.2, 1.2, 1.2, 1, 1, 1, 1, 1, 1, 0.08])
NORMALISATION = {"features": list(FEATURES), "low": _LOW.tolist(), "high": _HIGH.tolist()}


def canonical_order(scene: Scene) -> list[str]:
    """The object of each row after the end effector: the table, then the scene's objects."""
    return [O.TABLE, *scene.names]


def skill_order(scene: Scene, args) -> list[str]:
    """The skill's arguments first (in argument order), then the other objects in canonical order."""
    rest = [n for n in canonical_order(scene) if n not in args]
    return [*args, *rest]


def permutation(scene: Scene, args) -> np.ndarray:
    """Row indices: skill_state = canonical_state[perm] (row 0, the end effector, stays first)."""
    canon = canonical_order(scene)
    order = skill_order(scene, args)
    idx = [0] + [1 + canon.index(n) for n in order]
    return np.array(idx + list(range(len(idx), ROWS)))


def _row(o: SceneObject, held: bool) -> np.ndarray:
    row = np.zeros(F)
    up, yaw = split_tilt_yaw(o.pose.orientation)
    k = O.symmetry(o.kind)
    row[POSITION] = o.pose.position
    row[YAW] = math.cos(k * yaw), math.sin(k * yaw)
    row[UP] = up[:2]
    row[SIZE] = o.size
    row[KIND_FEATURE[o.kind]] = 1.0
    row[HELD] = float(held)
    return row


def _tool_row(scene: Scene) -> np.ndarray:
    row = np.zeros(F)
    m = to_matrix(scene.tool.orientation)
    yaw = heading(scene.tool.orientation)
    row[POSITION] = scene.tool.position
    row[YAW] = math.cos(2 * yaw), math.sin(2 * yaw)
    row[UP] = -m[:2, 2]
    row[KIND_FEATURE[EE]] = 1.0
    row[HELD] = float(scene.grasp is not None)
    row[GRIPPER] = scene.gripper
    return row


def encode(scene: Scene, order: list[str] | None = None) -> np.ndarray:
    """Physical features (8, F), rows in `order` (default: canonical). Unused rows are NaN until normalised."""
    order = canonical_order(scene) if order is None else order
    if len(order) > ROWS - 1:
        raise ValueError(f"a state holds {ROWS - 1} objects besides the end effector, got {len(order)}")
    state = np.full((ROWS, F), np.nan)
    state[0] = _tool_row(scene)
    for i, name in enumerate(order):
        state[1 + i] = _row(scene.get(name), scene.held == name)
    return state


def normalize(state: np.ndarray) -> np.ndarray:
    """Physical -> [-1, 1]; NaN rows (unused) become zeros. Works on (..., 8, F)."""
    out = np.clip(2.0 * (state - _LOW) / (_HIGH - _LOW) - 1.0, -1.0, 1.0)
    return np.nan_to_num(out, nan=0.0)


def denormalize(state: np.ndarray) -> np.ndarray:
    return _LOW + (np.asarray(state) + 1.0) / 2.0 * (_HIGH - _LOW)


def yaws(rows: np.ndarray, symmetry) -> np.ndarray:
    """The yaws (...) that rows (..., F) encode, of objects of rotational symmetry `symmetry` (an
    order, or one per row); physical or normalised alike, angles pass normalisation unchanged."""
    return np.arctan2(rows[..., SIN_YAW], rows[..., COS_YAW]) / symmetry


def occupied(scene: Scene) -> np.ndarray:
    """Which rows hold something (end effector, table, objects)."""
    mask = np.zeros(ROWS, dtype=bool)
    mask[: 2 + len(scene.objects)] = True
    return mask


def decode(state: np.ndarray, template: Scene, normalized: bool = True) -> Scene:
    """A normalised (or physical) canonical-order state -> a Scene with the template's objects.

    Poses come from the state; names, kinds, sizes and colours from the template. The held object is
    the one with the largest `held` feature when the end-effector row says something is held.
    """
    phys = denormalize(state) if normalized else np.asarray(state, dtype=float)
    objs = []
    for i, o in enumerate(template.objects):
        row = phys[2 + i]
        objs.append(SceneObject(o.name, o.kind, o.size, _pose(row, O.symmetry(o.kind)), o.color))
    tool_row = phys[0]
    yaw = 0.5 * math.atan2(tool_row[SIN_YAW], tool_row[COS_YAW])
    tool = _tool_pose(tool_row[POSITION], _unit_up(tool_row[UP]), yaw)
    grasp = None
    holdable = [i for i, o in enumerate(objs) if o.kind != "rack"]
    if tool_row[HELD] > 0.5 and holdable:
        i = max(holdable, key=lambda j: phys[2 + j, HELD])
        offset = tool.inverse() * objs[i].pose
        if np.linalg.norm(offset.position) <= 0.3:  # a prediction too far from the hand to be held is not
            grasp = Grasp(objs[i].name, offset)
    gripper = float(np.clip(tool_row[GRIPPER], 0.0, 0.08))
    return Scene(tuple(objs), tool, None, gripper, grasp)


def decode_pose(state: np.ndarray, template: Scene, name: str) -> Pose:
    """The pose of the template's object `name` in a normalised canonical-order state, as `decode`
    reads it, without decoding the rest."""
    i = template.names.index(name)
    return _pose(denormalize(state[2 + i]), O.symmetry(template.objects[i].kind))


def scene_of(state: np.ndarray, names: dict[int, str] | None = None) -> Scene:
    """The Scene a physical canonical-order state describes on its own: each object's kind and size
    from its row's static features, poses and what is held as `decode` reads them. Rows in `names`
    (row index -> name) get those names, the others their kind and row ("box_3")."""
    names = names or {}
    template = []
    for r in range(2, ROWS):
        row = np.asarray(state[r], dtype=float)
        if np.isnan(row).all():
            break
        kind = max(O.MOVABLE_KINDS, key=lambda k: row[KIND_FEATURE[k]])
        size = O.fixed_size(kind) or tuple(float(v) for v in row[SIZE])
        template.append(SceneObject(names.get(r, f"{kind}_{r}"), kind, size, Pose()))
    return decode(state, Scene(tuple(template)), normalized=False)


def _unit_up(xy) -> np.ndarray:
    x, y = float(xy[0]), float(xy[1])
    n2 = x * x + y * y
    if n2 > 1.0:
        x, y, n2 = x / math.sqrt(n2), y / math.sqrt(n2), 1.0
    return np.array([x, y, math.sqrt(1.0 - n2)])


def _pose(row: np.ndarray, k: int) -> Pose:
    yaw = math.atan2(row[SIN_YAW], row[COS_YAW]) / k
    return Pose.make(row[POSITION], join_tilt_yaw(_unit_up(row[UP]), yaw))


def _tool_pose(position, up, yaw: float) -> Pose:
    """The tool orientation whose x axis heads along `yaw` and whose axis points along -up."""
    z = -np.asarray(up)
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    x = x - np.dot(x, z) * z
    x /= np.linalg.norm(x)
    y = cross(z, x)
    m = np.stack([x, y, z], axis=1)
    return Pose.from_matrix(np.block([[m, np.asarray(position, dtype=float).reshape(3, 1)], [np.zeros((1, 3)), 1.0]]))
