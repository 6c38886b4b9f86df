"""AprilTags in an image (OpenCV's aruco detector), and the camera geometry that takes them to the world."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gsc.perception.calibration import FAMILIES, CalibrationError, CameraCalibration
from gsc.world.poses import Pose


@dataclass(frozen=True)
class TagDetection:
    id: int
    corners: np.ndarray  # (4, 2) pixels: the printed tag's top-left, top-right, bottom-right, bottom-left

    @property
    def centre(self) -> np.ndarray:
        return self.corners.mean(axis=0)


def detector(family: str = "36h11") -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 3  # small tags: a window wider than a cell pulls corners inwards
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, FAMILIES[family]))
    return cv2.aruco.ArucoDetector(dictionary, params)


def detect_tags(image: np.ndarray, family: str = "36h11", refine: bool = True) -> list[TagDetection]:
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = detector(family).detectMarkers(grey)
    if ids is None:
        return []
    out = []
    for i, c in zip(ids.ravel(), corners):
        c = c.reshape(4, 2).astype(float)
        out.append(TagDetection(int(i), refine_corners(grey, c) if refine else c))
    return out


EDGE_REACH = 1.5  # px either side of an edge searched for the black-to-white step (less than a cell)


def refine_corners(grey: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Corners as the meeting points of lines fitted to the four outer edges of the black border.

    A corner found from the few pixels around it wobbles by half a pixel on small tags (a few
    pixels a cell), which is a degree or two of yaw; each edge line is fitted to the black-to-white
    step found, to a tenth of a pixel, at every half pixel along the side, so the error averages out.
    Keeps the detector's corners where an edge cannot be fitted.
    """
    img = grey.astype(np.float32)
    lines = []
    centre = corners.mean(axis=0)
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        length = float(np.linalg.norm(b - a))
        t = (b - a) / max(length, 1e-9)
        n = np.array([t[1], -t[0]])
        if np.dot(n, (a + b) / 2 - centre) < 0:
            n = -n  # outwards
        s = np.linspace(0.15, 0.85, max(4, int(length * 2)))
        d = np.linspace(-EDGE_REACH, EDGE_REACH, 31)
        pts = a[None, None, :] + (s[:, None, None] * (b - a)[None, None, :]) + d[None, :, None] * n[None, None, :]
        profile = cv2.remap(img, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR)
        found = []
        for i, row in enumerate(profile):
            lo, hi = row.min(), row.max()
            if hi - lo < 30:  # no clear step here (a neighbour's shadow, the image edge)
                continue
            mid = (lo + hi) / 2
            above = np.nonzero(row >= mid)[0]
            j = above[0] if len(above) else 0
            if j == 0:
                continue
            f = (mid - row[j - 1]) / max(row[j] - row[j - 1], 1e-6)
            found.append(a + s[i] * (b - a) + (d[j - 1] + f * (d[j] - d[j - 1])) * n)
        if len(found) < 4:
            return corners
        lines.append(_fit_line(np.array(found)))
    out = np.array([_meet(lines[(k - 1) % 4], lines[k]) for k in range(4)])
    return out if np.all(np.isfinite(out)) and np.abs(out - corners).max() < 2.0 else corners


def _fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the total-least-squares line, refitted once without the outliers."""
    for _ in range(2):
        c = points.mean(axis=0)
        _, _, vt = np.linalg.svd(points - c)
        direction = vt[0]
        dist = np.abs((points - c) @ np.array([-direction[1], direction[0]]))
        keep = dist < max(0.3, 2.5 * np.median(dist))
        if keep.all() or keep.sum() < 4:
            break
        points = points[keep]
    return c, direction


def _meet(l1, l2) -> np.ndarray:
    (p1, d1), (p2, d2) = l1, l2
    A = np.column_stack([d1, -d2])
    if abs(np.linalg.det(A)) < 1e-9:
        return np.array([np.nan, np.nan])
    u = np.linalg.solve(A, p2 - p1)
    return p1 + u[0] * d1


def check_image(image: np.ndarray, camera: CameraCalibration) -> None:
    h, w = image.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise CalibrationError(f"the image is {w}x{h} but the camera calibration is for {camera.width}x{camera.height}")


def rays(camera: CameraCalibration, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera centre and unit directions (world frame) of the rays through `pixels` (N, 2)."""
    normalised = cv2.undistortPoints(np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    d = np.column_stack([normalised, np.ones(len(normalised))])
    m = camera.camera_in_world.matrix()
    d = d @ m[:3, :3].T
    return m[:3, 3], d / np.linalg.norm(d, axis=1, keepdims=True)


def on_plane(camera: CameraCalibration, pixels: np.ndarray, z: float) -> np.ndarray:
    """Where the rays through `pixels` meet the horizontal plane at height z (world frame, (N, 3))."""
    origin, d = rays(camera, pixels)
    if np.any(np.abs(d[:, 2]) < 1e-9):
        raise ValueError("a ray runs parallel to the table")
    s = (z - origin[2]) / d[:, 2]
    return origin + s[:, None] * d


def pnp_pose(camera: CameraCalibration, det: TagDetection, size: float) -> Pose:
    """The tag's pose in the world from its four corners alone (IPPE for squares): good in x and y,
    a few centimetres uncertain in depth for small tags, which is enough to tell the table from the rack."""
    h = size / 2
    square = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    ok, rvec, tvec = cv2.solvePnP(square, det.corners, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise ValueError(f"no pose for tag {det.id}")
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(rvec)[0]
    m[:3, 3] = tvec.ravel()
    return Pose.from_matrix(camera.camera_in_world.matrix() @ m)


def project(camera: CameraCalibration, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of world points (N, 3), and whether each lies in front of the camera and inside the image."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    world_to_cam = np.linalg.inv(camera.camera_in_world.matrix())
    cam = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    px, _ = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), camera.K, camera.dist)
    px = px.reshape(-1, 2)
    inside = (cam[:, 2] > 0) & (px[:, 0] >= 0) & (px[:, 0] < camera.width) & (px[:, 1] >= 0) & (px[:, 1] < camera.height)
    return px, inside
