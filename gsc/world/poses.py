"""Pose maths in this project's conventions: metres, radians, quaternions `wxyz`.

PyBullet speaks `xyzw`; `to_pybullet` / `from_pybullet` are the only places that convert.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # w, x, y, z

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def normalize(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    flat = q.ravel()
    n = math.sqrt(float(flat.dot(flat)))  # np.linalg.norm's own sum, without its overhead (poses are made by the thousand)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has no direction")
    q = q / n
    return q if q[0] >= 0 else -q  # one hemisphere: q and -q are the same rotation


def multiply(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def conjugate(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([w, -x, -y, -z])


def to_matrix(q) -> np.ndarray:
    w, x, y, z = normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def from_matrix(m) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return normalize(q)


def from_axis_angle(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    h = 0.5 * angle
    return normalize([math.cos(h), *(math.sin(h) * axis)])


def from_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])


def rotate(q, v) -> np.ndarray:
    return to_matrix(q) @ np.asarray(v, dtype=float)


def angle_between(a, b) -> float:
    """The rotation angle (radians, in [0, pi]) that takes orientation a to orientation b."""
    d = abs(float(np.dot(normalize(a), normalize(b))))
    return 2.0 * math.acos(min(1.0, d))


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def cross(a, b) -> np.ndarray:
    """a x b of two 3-vectors: numpy's products and differences, without its overhead (poses are
    made by the thousand)."""
    a1, a2, a3 = (float(v) for v in a)
    b1, b2, b3 = (float(v) for v in b)
    return np.array([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1])


def up_vector(q) -> np.ndarray:
    """The body's z axis in world coordinates."""
    return to_matrix(q)[:, 2]


def tilt_rotation(up) -> np.ndarray:
    """The smallest rotation taking world z onto the unit vector `up` (quaternion)."""
    up = np.asarray(up, dtype=float)
    up = up / np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, up))
    axis = cross(z, up)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.array(IDENTITY) if c > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    return from_axis_angle(axis / s, math.atan2(s, c))


def split_tilt_yaw(q) -> tuple[np.ndarray, float]:
    """Write q as tilt(up) * Rz(yaw): the body's up vector and its heading about that up vector.

    The split is unique except for an object upside down, where the tilt is taken about world x.
    """
    up = up_vector(q)
    rest = multiply(conjugate(tilt_rotation(up)), normalize(q))  # a pure rotation about z
    return up, 2.0 * math.atan2(rest[3], rest[0])


def join_tilt_yaw(up, yaw: float) -> np.ndarray:
    return normalize(multiply(tilt_rotation(up), from_yaw(yaw)))


def heading(q) -> float:
    """Direction of the body's x axis in the table plane: for an upright body its yaw, for the
    downward-pointing tool the `yaw` of `top_down(yaw)`."""
    m = to_matrix(q)
    return math.atan2(m[1, 0], m[0, 0])


def yaw_of(q) -> float:
    w, x, y, z = q
    if abs(x) < 1e-9 and abs(y) < 1e-9:  # a pure rotation about z: the common case, made cheap
        return wrap_angle(2.0 * math.atan2(z, w))
    return wrap_angle(split_tilt_yaw(q)[1])


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position (m) and orientation (`wxyz`)."""

    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: Quat = IDENTITY

    @staticmethod
    def make(position, orientation=IDENTITY) -> "Pose":
        p = tuple(np.asarray(position, dtype=float).reshape(3).tolist())
        q = tuple(normalize(orientation).tolist())
        return Pose(p, q)  # type: ignore[arg-type]

    @staticmethod
    def from_xyz_yaw(x: float, y: float, z: float, yaw: float) -> "Pose":
        return Pose.make((x, y, z), from_yaw(yaw))

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.position)

    @property
    def yaw(self) -> float:
        return yaw_of(self.orientation)

    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = to_matrix(self.orientation)
        m[:3, 3] = self.position
        return m

    @staticmethod
    def from_matrix(m) -> "Pose":
        m = np.asarray(m, dtype=float)
        return Pose.make(m[:3, 3], from_matrix(m[:3, :3]))

    def __mul__(self, other: "Pose") -> "Pose":
        q = multiply(self.orientation, other.orientation)
        return Pose.make(self.p + rotate(self.orientation, other.position), q)

    def inverse(self) -> "Pose":
        qi = conjugate(normalize(self.orientation))
        return Pose.make(-rotate(qi, self.position), qi)

    def transform(self, point) -> np.ndarray:
        return self.p + rotate(self.orientation, point)

    def distance(self, other: "Pose") -> tuple[float, float]:
        """(translation in m, rotation in rad) between two poses."""
        return float(np.linalg.norm(self.p - other.p)), angle_between(self.orientation, other.orientation)

    def to_json(self) -> dict:
        return {"position": list(self.position), "orientation": list(self.orientation)}


def to_pybullet(q) -> list[float]:
    """`wxyz` -> PyBullet's `xyzw`."""
    w, x, y, z = q
    return [float(x), float(y), float(z), float(w)]


def from_pybullet(q_xyzw) -> np.ndarray:
    """PyBullet's `xyzw` -> `wxyz` (normalised, w >= 0)."""
    x, y, z, w = q_xyzw
    return normalize([w, x, y, z])


def top_down(yaw: float) -> np.ndarray:
    """The tool orientation pointing straight down, fingers closing along Rz(yaw) * y.

    Rz(yaw) * Rx(pi): tool z points at the table; the Panda's fingers move along tool y.
    """
    return normalize(multiply(from_yaw(yaw), [0.0, 1.0, 0.0, 0.0]))
