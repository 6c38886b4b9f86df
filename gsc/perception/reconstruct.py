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
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from gsc.perception.calibration import CameraCalibration, TagMap, TagSpec
from gsc.perception.detect import TagDetection, check_image, detect_tags, on_plane, pnp_pose, project
from gsc.world import objects as O
from gsc.world.poses import Pose, from_yaw, wrap_angle
from gsc.world.scene import Scene, SceneObject, make_object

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

    def to_json(self) -> dict:
        return {
            "scene": self.scene.to_json(),
            "seen": {n: {"tag": s.tag, "x": s.pose.position[0], "y": s.pose.position[1], "z": s.pose.position[2],
                         "yaw": s.pose.yaw, "support": s.support, "height_error": s.height_error} for n, s in self.seen.items()},
            "missing": self.missing, "not_seen": self.not_seen, "unknown_tags": self.unknown, "problems": self.problems,
            "ambiguous": self.ambiguous, "assumed": self.assumed,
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


def observe(image: np.ndarray, camera: CameraCalibration, tags: TagMap | None = None, expected: Scene | None = None) -> Observation:
    """Everything the image says about the scene; never raises for what it cannot see."""
    tags = tags or TagMap.load()
    check_image(image, camera)
    found: dict[int, TagDetection] = {}
    unknown, problems = [], []
    for det in detect_tags(image, tags.family):
        if det.id not in tags.tags:
            unknown.append(det.id)
        elif det.id in found:
            problems.append(f"tag {det.id} ({tags.tags[det.id].object}) is seen twice; the first is used")
        else:
            found[det.id] = det
    held = expected.held if expected is not None else None
    known = {o.name: o for o in expected.objects} if expected is not None else {}

    def template(spec: TagSpec) -> SceneObject:
        return known.get(spec.object) or make_object(spec.object, Pose())

    seen: dict[str, Sighting] = {}
    ambiguous: dict[str, str] = {}
    assumed: dict[str, str] = {}
    # racks a box might stand on without the rack itself in sight: the expected scene's, else the tag map's
    racks = [o.name for o in expected.objects if o.kind == "rack"] if expected is not None else \
        [t.object for t in tags.tags.values() if template(t).kind == "rack"]
    # the rack first: boxes may stand on it
    specs = sorted((tags.tags[i] for i in found), key=lambda s: template(s).kind != "rack")
    for spec in specs:
        if spec.object == held:
            continue
        obj, det = template(spec), found[spec.id]
        measured_z = pnp_pose(camera, det, spec.size).position[2]
        seen_racks = {n: s.pose for n, s in seen.items() if n in racks} if obj.kind == "box" else {}
        unseen = [r for r in racks if r not in seen] if obj.kind == "box" else []
        choice = _support(camera, det, spec, obj, measured_z, seen_racks, unseen, known.get(spec.object))
        if isinstance(choice, str):
            ambiguous[spec.object] = choice
            continue
        support, pose, err, note = choice
        if note:
            assumed[spec.object] = note
        if abs(err) > HEIGHT_WARNING:
            problems.append(f"{spec.object}: its tag is {err * 100:+.0f} cm off the height of resting on the {support} (stacked or tipped?)")
        seen[spec.object] = Sighting(spec.id, pose, support, float(err), det.corners)

    missing = {}
    if expected is not None:
        for o in expected.objects:
            if o.name not in seen and o.name != held and o.name not in ambiguous:
                missing[o.name] = _why_unseen(camera, tags, o, expected, seen)
    scene = _scene(tags, seen, expected, template, missing)
    not_seen = [t.object for t in tags.tags.values() if t.object not in seen and t.object != held and t.object not in ambiguous]
    return Observation(scene, seen, missing, not_seen, unknown, problems, ambiguous, assumed)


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


def _why_unseen(camera: CameraCalibration, tags: TagMap, o: SceneObject, expected: Scene, seen: dict[str, Sighting]) -> str:
    spec = tags.for_object(o.name)
    if spec is None:
        return "it has no tag in the tag map"
    h = spec.size / 2
    tag = o.pose * spec.offset
    _, inside = project(camera, np.array([tag.transform(c) for c in ((-h, h, 0), (h, h, 0), (h, -h, 0), (-h, -h, 0))]))
    if not inside.any():
        return f"its tag (id {spec.id}) would be outside the camera's view"
    if not inside.all():
        return f"its tag (id {spec.id}) would be at the edge of the camera's view, partly outside it"
    for name, s in seen.items():
        rack = expected.get(name) if expected.has(name) else None
        if rack is not None and rack.kind == "rack" and _on_rack(o.pose, s.pose) and o.pose.position[2] < s.pose.position[2]:
            return f"it is under {name}, hidden from the camera"
    return f"its tag (id {spec.id}) is not visible: occluded, or the object is not where it was"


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
    for spec in tags.tags.values():
        if spec.object in seen and spec.object not in order:
            objects.append(replace(template(spec), pose=seen[spec.object].pose))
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
    """A camera bound to its calibration: `perceiver(expected) -> Scene`, the hook the Franka executor
    calls after each step and the re-planning loop before each re-plan. `last` keeps the last Observation."""

    def __init__(self, source, camera: CameraCalibration, tags: TagMap | None = None, *, keep_missing: bool = False):
        self.source, self.camera, self.tags, self.keep_missing = source, camera, tags or TagMap.load(), keep_missing
        self.last: Observation | None = None

    def observe(self, expected: Scene | None = None) -> Observation:
        self.last = observe(self.source.read(), self.camera, self.tags, expected)
        return self.last

    def __call__(self, expected: Scene | None = None) -> Scene:
        return _checked(self.observe(expected), self.keep_missing)


PerceiveFn = Callable[[Scene], Scene]
