"""Real to sim: AprilTags in a camera image -> a `Scene` of upright objects on the table or the rack.

For each tag of the tag map found in the image, the object under it rests upright on the table
or on the rack's top plate, so the height of the tag is known from the object's size; the
corners' rays are met with that horizontal plane (far steadier than a tag's own depth), which
gives the tag's position and its yaw; the tag's pose in its object then gives the object's.
A box is put on a support only on evidence: a rack seen in the image that it lies on (then the
nearer of rack top and table by the tag's PnP height), the PnP height within SUPPORT_TOL of exactly
one support (the rack top is 16 cm up), or else the expected scene's support, which `assumed`
records. Without any of these it is `ambiguous`, named with why, and never guessed. An object held
by the robot is taken from the robot (tool pose times the grasp), not from the camera.

Expected objects (those of the scene the caller believes in) that are not seen are reported by
name, with why: outside the camera's view, hidden under the rack, or a tag not visible
(occluded, or the object is not where it was).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from gsc.perception.calibration import CameraCalibration, TagMap, TagSpec
from gsc.perception.detect import TagDetection, check_image, detect_tags, on_plane, pnp_pose, project
from gsc.world import objects as O
from gsc.world.poses import Pose, from_yaw, wrap_angle
from gsc.world.scene import Scene, SceneObject, make_object

AGREE_POSITION = 0.01  # m: two tags or two views of one object farther apart than this disagree
AGREE_YAW = math.radians(3.0)
HEIGHT_WARNING = 0.05  # m between the tag's PnP height and the support's: probably stacked or tipped
# m: a tag's PnP height this close to a support's tells which it stands on. Under half the rack's 16 cm
# height, so no tag fits both; wide enough for a real 4 cm tag's depth error (synthetic images: under 0.5 cm).
SUPPORT_TOL = 0.06
RACK_MARGIN = 0.01  # a box's centre this far inside the rack's top plate counts as on it


class PerceptionError(RuntimeError):
    pass


class MissingObjects(PerceptionError):
    """Expected objects not seen, and objects seen whose support cannot be told (`ambiguous`), each with why."""

    def __init__(self, missing: dict[str, str], ambiguous: dict[str, str] | None = None):
        parts = [("not seen", missing), ("support unknown", ambiguous or {})]
        super().__init__("; ".join(f"{label}: " + "; ".join(f"{n} ({why})" for n, why in d.items()) for label, d in parts if d))
        self.missing, self.ambiguous = missing, ambiguous or {}


@dataclass(frozen=True)
class Sighting:
    tag: int
    pose: Pose  # the object's pose, world frame
    support: str  # "table" or the rack's name
    height_error: float  # PnP height of the tag minus the height the support implies, m
    pixels: np.ndarray  # the tag's corners in the image
    camera: str = "camera"  # the name of the camera whose image they are in


@dataclass
class Observation:
    scene: Scene
    seen: dict[str, Sighting] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)  # expected objects not seen -> why
    not_seen: list[str] = field(default_factory=list)  # tag-map objects absent from the image
    unknown: list[int] = field(default_factory=list)  # tag ids the map does not know
    problems: list[str] = field(default_factory=list)
    ambiguous: dict[str, str] = field(default_factory=dict)  # objects seen whose support cannot be told -> why
    assumed: dict[str, str] = field(default_factory=dict)  # objects placed on a support the image does not show -> how
    disagreements: dict[str, str] = field(default_factory=dict)  # objects whose tags or views disagree -> by how much

    def to_json(self) -> dict:
        return {
            "scene": self.scene.to_json(),
            "seen": {n: {"tag": s.tag, "x": s.pose.position[0], "y": s.pose.position[1], "z": s.pose.position[2],
                         "yaw": s.pose.yaw, "support": s.support, "height_error": s.height_error, "camera": s.camera}
                     for n, s in self.seen.items()},
            "missing": self.missing, "not_seen": self.not_seen, "unknown_tags": self.unknown, "problems": self.problems,
            "ambiguous": self.ambiguous, "assumed": self.assumed, "disagreements": self.disagreements,
        }


def _locate(camera: CameraCalibration, det: TagDetection, spec: TagSpec, obj: SceneObject, support_z: float) -> Pose:
    """The object's pose if it rests upright on a surface at `support_z`."""
    tag_z = support_z + O.bottom_offset(obj.kind, obj.size) + spec.offset.position[2]
    corners = on_plane(camera, det.corners, tag_z)
    x_dir = (corners[1] - corners[0]) + (corners[2] - corners[3])
    y_dir = (corners[0] - corners[3]) + (corners[1] - corners[2])
    a, b = math.atan2(x_dir[1], x_dir[0]), math.atan2(y_dir[1], y_dir[0]) - math.pi / 2
    yaw = a + 0.5 * wrap_angle(b - a)
    tag = Pose.make(corners.mean(axis=0), from_yaw(yaw))
    pose = tag * spec.offset.inverse()
    return Pose.from_xyz_yaw(pose.position[0], pose.position[1], support_z + O.bottom_offset(obj.kind, obj.size), pose.yaw)


def _on_rack(pose: Pose, rack: Pose) -> bool:
    local = rack.inverse().transform(pose.p)
    return abs(local[0]) < O.RACK_SIZE[0] / 2 - RACK_MARGIN and abs(local[1]) < O.RACK_SIZE[1] / 2 - RACK_MARGIN


@dataclass(frozen=True)
class _Look:
    """One tag of an object found in one camera's image."""

    camera: CameraCalibration
    det: TagDetection
    spec: TagSpec

    @property
    def area(self) -> float:
        """The tag's area in the image (px^2): the larger, the better the view of it."""
        x, y = self.det.corners[:, 0], self.det.corners[:, 1]
        return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def observe(image: np.ndarray, camera: CameraCalibration, tags: TagMap | None = None, expected: Scene | None = None) -> Observation:
    """Everything one camera's image says about the scene; never raises for what it cannot see."""
    return observe_views([(image, camera)], tags, expected)


def observe_views(views: Sequence[tuple[np.ndarray, CameraCalibration]], tags: TagMap | None = None,
                  expected: Scene | None = None) -> Observation:
    """Everything the cameras' images say about the scene, fused: each object from the tag and view
    that see it largest; its other tags and views only check it (`disagreements` beyond AGREE_*)."""
    tags = tags or TagMap.load()
    if not views:
        raise PerceptionError("no camera image to observe")
    looks: dict[str, list[_Look]] = {}
    unknown, problems = [], []
    for image, camera in views:
        check_image(image, camera)
        here: set[int] = set()
        for det in detect_tags(image, tags.family):
            if det.id not in tags.tags:
                unknown.append(det.id)
            elif det.id in here:
                problems.append(f"tag {det.id} ({tags.tags[det.id].object}) is seen twice by {camera.name}; the first is used")
            else:
                here.add(det.id)
                looks.setdefault(tags.tags[det.id].object, []).append(_Look(camera, det, tags.tags[det.id]))
    held = expected.held if expected is not None else None
    known = {o.name: o for o in expected.objects} if expected is not None else {}

    def template(name: str) -> SceneObject:
        return known.get(name) or make_object(name, Pose())

    seen: dict[str, Sighting] = {}
    ambiguous: dict[str, str] = {}
    assumed: dict[str, str] = {}
    disagreements: dict[str, str] = {}
    # racks a box might stand on without the rack itself in sight: the expected scene's, else the tag map's
    racks = [o.name for o in expected.objects if o.kind == "rack"] if expected is not None else \
        [n for n in tags.objects if template(n).kind == "rack"]
    for name in sorted(looks, key=lambda n: template(n).kind != "rack"):  # the rack first: boxes may stand on it
        if name == held:
            continue
        obj = template(name)
        best, *others = sorted(looks[name], key=lambda look: -look.area)
        measured_z = pnp_pose(best.camera, best.det, best.spec.size).position[2]
        seen_racks = {n: s.pose for n, s in seen.items() if n in racks} if obj.kind == "box" else {}
        unseen = [r for r in racks if r not in seen] if obj.kind == "box" else []
        choice = _support(best.camera, best.det, best.spec, obj, measured_z, seen_racks, unseen, known.get(name))
        if isinstance(choice, str):
            ambiguous[name] = choice
            continue
        support, pose, err, note = choice
        if note:
            assumed[name] = note
        if abs(err) > HEIGHT_WARNING:
            problems.append(f"{name}: its tag is {err * 100:+.0f} cm off the height of resting on the {support} (stacked or tipped?)")
        support_z = pose.position[2] - O.bottom_offset(obj.kind, obj.size)
        for other in others:
            alt = _locate(other.camera, other.det, other.spec, obj, support_z)
            gap, turn = float(np.linalg.norm(alt.p - pose.p)), abs(wrap_angle(alt.yaw - pose.yaw))
            if gap > AGREE_POSITION or turn > AGREE_YAW:
                disagreements[name] = (f"{other.camera.name}'s view of tag {other.spec.id} puts it {gap * 100:.1f} cm and "
                                       f"{math.degrees(turn):.1f} deg from where {best.camera.name}'s view of tag {best.spec.id} does")
                problems.append(f"{name}: {disagreements[name]}")
        seen[name] = Sighting(best.spec.id, pose, support, float(err), best.det.corners, best.camera.name)

    missing = {}
    if expected is not None:
        cameras = [camera for _, camera in views]
        for o in expected.objects:
            if o.name not in seen and o.name != held and o.name not in ambiguous:
                missing[o.name] = _why_unseen(cameras, tags, o, expected, seen)
    scene = _scene(tags, seen, expected, template, missing)
    not_seen = [n for n in tags.objects if n not in seen and n != held and n not in ambiguous]
    return Observation(scene, seen, missing, not_seen, list(dict.fromkeys(unknown)), problems, ambiguous, assumed, disagreements)


def _support(camera: CameraCalibration, det: TagDetection, spec: TagSpec, obj: SceneObject, measured_z: float,
             seen_racks: dict[str, Pose], unseen_racks: list[str], believed: SceneObject | None):
    """(support, pose, height error, note) for one sighting, or why its support cannot be told (a str).

    The candidates: the table, each rack seen in this image that the object would lie on, and (height
    only, its place unknown) a rack that may be out of sight. One whose height the tag's PnP height
    matches within SUPPORT_TOL is taken; failing that, the expected scene's support, noted as assumed."""
    def at(support, z):
        return support, _locate(camera, det, spec, obj, z), measured_z - _tag_z(spec, obj, z)

    options = [at("table", 0.0)]
    if obj.kind != "box":  # the hook and the rack only ever stand on the table
        return (*options[0], "")
    options += [c for c in (at(n, rack.position[2]) for n, rack in seen_racks.items()) if _on_rack(c[1], seen_racks[c[0]])]
    hidden = unseen_racks[0] if len(unseen_racks) == 1 else "a rack"
    if unseen_racks:
        options.append(at(hidden, O.RACK_SIZE[2]))
    fits = sorted((c for c in options if abs(c[2]) <= SUPPORT_TOL), key=lambda c: abs(c[2]))
    if fits:
        hidden_rack = fits[0][0] not in seen_racks and fits[0][0] != "table"
        return (*fits[0], f"on {hidden} by its tag's depth ({hidden} not seen)" if hidden_rack else "")
    heights = ", ".join(f"{c[2] * 100:+.0f} cm off resting on {c[0]}" for c in options)
    if believed is not None:
        z = believed.pose.position[2] - O.bottom_offset(obj.kind, obj.size)
        c = min(options, key=lambda c: abs(c[1].position[2] - O.bottom_offset(obj.kind, obj.size) - z))
        return (*c, f"its support ({c[0]}) is taken from the expected scene: the image does not show it "
                    f"(its tag's depth {measured_z:.3f} m is {heights})")
    return f"the image does not show what it stands on: its tag's depth {measured_z:.3f} m is {heights}"


def _tag_z(spec: TagSpec, obj: SceneObject, support_z: float) -> float:
    return support_z + O.bottom_offset(obj.kind, obj.size) + spec.offset.position[2]


def _why_unseen(cameras: list[CameraCalibration], tags: TagMap, o: SceneObject, expected: Scene, seen: dict[str, Sighting]) -> str:
    specs = tags.of(o.name)
    if not specs:
        return "it has no tag in the tag map"
    ids = ", ".join(str(spec.id) for spec in specs)
    label = f"its tag (id {ids})" if len(specs) == 1 else f"its tags (ids {ids})"
    view = "the camera's view" if len(cameras) == 1 else "every camera's view"
    inside = []
    for spec in specs:
        h, tag = spec.size / 2, o.pose * spec.offset
        corners = np.array([tag.transform(c) for c in ((-h, h, 0), (h, h, 0), (h, -h, 0), (-h, -h, 0))])
        inside += [project(camera, corners)[1] for camera in cameras]
    if not any(i.any() for i in inside):
        return f"{label} would be outside {view}"
    if not any(i.all() for i in inside):
        return f"{label} would be at the edge of {view}, partly outside it"
    for name, s in seen.items():
        rack = expected.get(name) if expected.has(name) else None
        if rack is not None and rack.kind == "rack" and _on_rack(o.pose, s.pose) and o.pose.position[2] < s.pose.position[2]:
            return f"it is under {name}, hidden from the camera"
    return f"{label} not visible: occluded, or the object is not where it was"


def _scene(tags: TagMap, seen: dict[str, Sighting], expected: Scene | None, template, missing: dict[str, str]) -> Scene:
    objects = []
    if expected is not None:
        for o in expected.objects:
            if o.name in seen:
                objects.append(replace(o, pose=seen[o.name].pose))
            else:
                objects.append(o)  # held, or missing (kept where it was believed to be)
        order = [o.name for o in objects]
    else:
        order = []
    for name in tags.objects:
        if name in seen and name not in order:
            objects.append(replace(template(name), pose=seen[name].pose))
    if expected is None:
        return Scene(tuple(objects))
    return expected.with_objects(objects)


def perceive(image: np.ndarray, camera: CameraCalibration, tags: TagMap | None = None, expected: Scene | None = None,
             *, keep_missing: bool = False) -> Scene:
    """The scene in the image. With `expected`, its robot state and held object carry over and every
    expected object must be seen (MissingObjects names those that are not), unless `keep_missing`
    leaves them where `expected` has them. An object whose support cannot be told always raises."""
    return _checked(observe(image, camera, tags, expected), keep_missing)


def _checked(obs: Observation, keep_missing: bool) -> Scene:
    if obs.ambiguous or (obs.missing and not keep_missing):
        raise MissingObjects({} if keep_missing else obs.missing, obs.ambiguous)
    return obs.scene


class Perceiver:
    """Cameras bound to their calibrations: `perceiver(expected) -> Scene`, the hook the Franka executor
    calls after each step and the re-planning loop before each re-plan. `last` keeps the last Observation."""

    def __init__(self, views: Sequence[tuple[object, CameraCalibration]], tags: TagMap | None = None, *, keep_missing: bool = False):
        """`views`: (image source, its camera's calibration) for each camera; a source has `read()`."""
        if not views:
            raise PerceptionError("a perceiver needs at least one camera")
        self.views, self.tags, self.keep_missing = list(views), tags or TagMap.load(), keep_missing
        self.last: Observation | None = None

    def observe(self, expected: Scene | None = None) -> Observation:
        self.last = observe_views([(source.read(), camera) for source, camera in self.views], self.tags, expected)
        return self.last

    def __call__(self, expected: Scene | None = None) -> Scene:
        return _checked(self.observe(expected), self.keep_missing)

    def close(self) -> None:
        for source, _ in self.views:
            source.close()


PerceiveFn = Callable[[Scene], Scene]
