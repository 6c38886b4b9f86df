"""`gsc bench perception`: how well the cameras see every task's start scene, clean and degraded.

Start scenes of all ten tasks (scene i is task i mod 10, seed `seed + i // 10`) are drawn by
`SyntheticCamera` through each camera of the calibration file, with the arm at the robot calibration's
perception pose and, once more, at the task's start joints; the perception-pose images are also
degraded (sensor noise, defocus blur, JPEG, dim light, a quarter of one tag covered). Each set of
views is perceived as the executor does (`observe_views` with the planned scene as `expected`), and
per condition the bench reports the fraction of objects seen (overall, per task, per object), the
position and yaw error of those seen (mean, 95th percentile, max), the gap between a tag's PnP height
and the height its support implies (what tells the table from the rack), how many stand on a wrong
support or on one assumed from the expected scene, and which were reported ambiguous.
"""

from __future__ import annotations

import datetime
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np
from tqdm import tqdm

from gsc.eval.machine import cpu_model, git_commit
from gsc.execution.commands import DEFAULT_CALIBRATION
from gsc.execution.safety import RobotCalibration
from gsc.perception.calibration import DEFAULT_CAMERA, DEFAULT_TAG_MAP, TagMap, load_cameras
from gsc.perception.detect import detect_tags
from gsc.perception.reconstruct import Observation, observe_views
from gsc.perception.render import SyntheticCamera
from gsc.world.poses import wrap_angle
from gsc.world.scene import Scene
from gsc.world.tasks import TASKS, sample_scene

SEED = 70000  # the scenes' first seed: none of the perception work was tuned on scenes from here on
WRONG_SUPPORT_M = 0.02  # a seen object this far from its true height stands on the wrong support


def noise(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Gaussian sensor noise, sigma 8 grey levels."""
    return np.clip(image + rng.normal(0.0, 8.0, image.shape), 0, 255).astype(np.uint8)


def defocus(image: np.ndarray, across_px: int) -> np.ndarray:
    """The image convolved with a disc `across_px` pixels across (an out-of-focus lens)."""
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (across_px, across_px)).astype(np.float32)
    return cv2.filter2D(image, -1, disc / disc.sum())


def blur(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Slight defocus: a disc 3 px across."""
    return defocus(image, 3)


def blur_strong(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Strong defocus: a disc 5 px across, wider than a cell of a 4 cm tag seen from 1 m (about 3 px)."""
    return defocus(image, 5)


def jpeg(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """JPEG compression at quality 60 and back."""
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 60])
    return cv2.imdecode(data, cv2.IMREAD_UNCHANGED)


def low_light(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A dim room: a quarter of the light, with the sensor noise that comes with it (sigma 3)."""
    return np.clip(image * 0.25 + rng.normal(0.0, 3.0, image.shape), 0, 255).astype(np.uint8)


def cover_quarter(image: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """The tag with corners `corners` (4, 2) covered over the quarter at its first corner, in mid grey."""
    c = np.asarray(corners, np.float64)
    centre = c.mean(axis=0)
    patch = np.array([c[0], (c[0] + c[1]) / 2, centre, (c[0] + c[3]) / 2])
    out = image.copy()
    cv2.fillConvexPoly(out, np.round(patch).astype(np.int32), (128, 128, 128) if out.ndim == 3 else 128)
    return out


DEGRADATIONS: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "noise": noise, "blur": blur, "blur_strong": blur_strong, "jpeg": jpeg, "low_light": low_light}
CONDITIONS = ("clean", *DEGRADATIONS, "covered", "start_joints")


@dataclass(frozen=True)
class BenchPerceptionConfig:
    scenes: int = 100
    seed: int = SEED
    cameras: str = str(DEFAULT_CAMERA)  # a calibration file: one camera or several
    tags: str = str(DEFAULT_TAG_MAP)
    calibration: str | None = None  # the robot calibration whose perception pose is used (None: the shipped one)

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise ValueError(f"scenes must be at least 1 (got {self.scenes})")


class _Tally:
    """What one condition saw over the scenes."""

    def __init__(self) -> None:
        self.seen, self.total = Counter(), Counter()  # per object name
        self.task_seen, self.task_total = Counter(), Counter()
        self.position_m: list[float] = []
        self.yaw_rad: list[float] = []
        self.height_m: list[float] = []  # |a tag's PnP height minus its support's|, what support is told by
        self.wrong_support: list[str] = []
        self.assumed_support = 0
        self.ambiguous = Counter()
        self.scenes, self.seconds = 0, 0.0

    def add(self, task: str, scene: Scene, obs: Observation, seconds: float, label: str) -> None:
        self.scenes += 1
        self.seconds += seconds
        self.ambiguous.update(obs.ambiguous)
        for o in scene.objects:
            self.total[o.name] += 1
            self.task_total[task] += 1
            if o.name not in obs.seen:
                continue
            self.seen[o.name] += 1
            self.task_seen[task] += 1
            got = obs.seen[o.name].pose
            self.position_m.append(float(np.linalg.norm(got.p - o.pose.p)))
            self.yaw_rad.append(abs(wrap_angle(got.yaw - o.pose.yaw)))
            self.height_m.append(abs(obs.seen[o.name].height_error))
            if abs(got.p[2] - o.pose.p[2]) > WRONG_SUPPORT_M:
                self.wrong_support.append(f"{label}: {o.name}")
            self.assumed_support += o.name in obs.assumed

    def summary(self) -> dict:
        seen, total = sum(self.seen.values()), sum(self.total.values())
        return {
            "detection": round(seen / total, 4), "seen": seen, "objects": total,
            "per_task": {t: round(self.task_seen[t] / self.task_total[t], 4) for t in self.task_total},
            "per_object": {n: round(self.seen[n] / self.total[n], 4) for n in sorted(self.total)},
            "position_mm": _spread(np.asarray(self.position_m) * 1000.0),
            "yaw_deg": _spread(np.degrees(self.yaw_rad)),
            "tag_height_error_mm": _spread(np.asarray(self.height_m) * 1000.0),
            "wrong_support": len(self.wrong_support), "wrong_support_cases": self.wrong_support[:20],
            "assumed_support": self.assumed_support,
            "ambiguous": dict(sorted(self.ambiguous.items())),
            "perceive_s_per_scene": round(self.seconds / self.scenes, 4),
        }


def _spread(values: np.ndarray) -> dict:
    if not len(values):
        return {"mean": None, "p95": None, "max": None}
    return {"mean": round(float(values.mean()), 3), "p95": round(float(np.percentile(values, 95)), 3),
            "max": round(float(values.max()), 3)}


def targets(conditions: dict) -> dict:
    """The bench's goals, each with whether it was met: every task's objects seen in 95 % of its clean
    scenes at the perception pose, no wrong support anywhere, and the 95th-percentile position error
    under 5 mm clean and 10 mm degraded."""
    degraded = [c for c in conditions if c not in ("clean", "start_joints")]
    clean = conditions["clean"]
    return {
        "clean_detection_every_task_ge_0.95": min(clean["per_task"].values()) >= 0.95,
        "no_wrong_support": all(c["wrong_support"] == 0 for c in conditions.values()),
        "clean_position_p95_lt_5mm": clean["position_mm"]["p95"] is not None and clean["position_mm"]["p95"] < 5.0,
        "degraded_position_p95_lt_10mm": all(conditions[c]["position_mm"]["p95"] is not None and
                                             conditions[c]["position_mm"]["p95"] < 10.0 for c in degraded),
    }


def _covered(images: list[np.ndarray], clean: Observation, name: str) -> list[np.ndarray]:
    """The views with the tag that saw `name` best covered over a quarter, wherever that tag is in sight."""
    tag = clean.seen[name].tag
    out = []
    for image in images:
        corners = [d.corners for d in detect_tags(image) if d.id == tag]
        out.append(cover_quarter(image, corners[0]) if corners else image)
    return out


def run_bench_perception(config: BenchPerceptionConfig = BenchPerceptionConfig(), progress: bool = True) -> dict:
    commit = git_commit()  # (read first: the tree may change while it runs)
    cameras, tags = load_cameras(config.cameras), TagMap.load(config.tags)
    look_from = RobotCalibration.load(config.calibration or DEFAULT_CALIBRATION).perception_pose
    tally = {c: _Tally() for c in CONDITIONS}
    covered: dict[str, list[int]] = defaultdict(lambda: [0, 0])  # object whose tag was covered -> [scenes, still seen]
    names = list(TASKS)
    renderers = [SyntheticCamera(c, tags) for c in cameras]
    try:
        for i in tqdm(range(config.scenes), desc="bench perception", file=sys.stderr, disable=not progress):
            task, seed = names[i % len(names)], config.seed + i // len(names)
            scene = sample_scene(task, seed)
            rng = np.random.default_rng([config.seed, i])
            label = f"{task} seed {seed}"

            def perceive(condition: str, images: list[np.ndarray]) -> Observation:
                start = time.perf_counter()
                obs = observe_views(list(zip(images, cameras)), tags, expected=scene)
                tally[condition].add(task, scene, obs, time.perf_counter() - start, label)
                return obs

            clean_images = [r.render(scene, arm_at=look_from) for r in renderers]
            clean = perceive("clean", clean_images)
            for name, degrade in DEGRADATIONS.items():
                perceive(name, [degrade(image, rng) for image in clean_images])
            target = scene.objects[int(rng.integers(len(scene.objects)))].name  # whose tag is covered
            if target in clean.seen:
                obs = perceive("covered", _covered(clean_images, clean, target))
                covered[target][0] += 1
                covered[target][1] += target in obs.seen
            perceive("start_joints", [r.render(scene) for r in renderers])
    finally:
        for r in renderers:
            r.close()
    report = {"conditions": {c: t.summary() for c, t in tally.items()}}
    report["covered_tag_still_seen"] = {n: f"{seen}/{scenes}" for n, (scenes, seen) in sorted(covered.items())}
    report["targets"] = targets(report["conditions"])
    report["config"] = {"scenes": config.scenes, "seed": config.seed, "cameras": [c.name for c in cameras],
                        "camera_file": config.cameras, "perception_pose": look_from.to_json(), "cpu": cpu_model(),
                        "commit": commit, "date": datetime.date.today().isoformat()}
    return report
