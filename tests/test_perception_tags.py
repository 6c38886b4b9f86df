"""Perception on synthetic images: PyBullet renders the scene with AprilTag 36h11 textures at known poses
(the shipped overhead camera, 640x480), OpenCV finds the tags, and the scene comes back."""

import json
import math

import cv2
import numpy as np
import pytest

from gsc.perception import CalibrationError, CameraCalibration, MissingObjects, Perceiver, TagMap, observe, perceive
from gsc.perception.commands import PerceiveConfig, run_perceive
from gsc.perception.detect import detect_tags
from gsc.perception.render import SyntheticCamera, tag_image
from gsc.perception.sources import ImageFile, OpenCVCamera, RealSenseCamera, open_source
from gsc.perception.reconstruct import PerceptionError
from gsc.world import predicates as P
from gsc.world.poses import Pose, top_down, wrap_angle
from gsc.world.scene import Scene, make_object, resting_pose

CAMERA = CameraCalibration.load("assets/calibration/camera_overhead.json")
TAGS = TagMap.load("assets/apriltags/tag_map.json")
POSITION_TOL = 0.005  # m
YAW_TOL = math.radians(2.0)


def at(name, x, y, yaw=0.0, support_z=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw, support_z))


def random_scene(rng) -> Scene:
    """All six objects in the camera's view, apart: the rack with the cyan box on it, the rest on the table
    (the hook's handle points away from the robot, so its tag is at the far end)."""
    u = rng.uniform
    rack = at("rack", 0.60, -0.25, u(-0.2, 0.2))
    on_rack = rack.pose * Pose.make((u(-0.04, 0.0), u(-0.08, 0.0), 0.0))
    return Scene((
        rack,
        at("cyan_box", on_rack.position[0], on_rack.position[1], u(-math.pi, math.pi), rack.pose.position[2]),
        at("red_box", u(0.3, 0.45), u(0.05, 0.3), u(-math.pi, math.pi)),
        at("hook", 0.30, 0.30, math.pi + u(-0.2, 0.2)),
        at("blue_box", u(0.62, 0.75), u(0.15, 0.3), u(-math.pi, math.pi)),
        at("yellow_box", u(0.22, 0.3), u(-0.05, 0.05), u(-math.pi, math.pi)),
    ), joints=None)


@pytest.fixture(scope="module")
def camera():
    with SyntheticCamera(CAMERA, TAGS) as cam:
        yield cam


def errors(truth: Scene, seen: Scene) -> dict[str, tuple[float, float]]:
    return {
        o.name: (float(np.linalg.norm(seen.get(o.name).pose.p - o.pose.p)), abs(wrap_angle(seen.get(o.name).pose.yaw - o.pose.yaw)))
        for o in truth.objects
    }


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_poses_come_back_within_5_mm_and_2_degrees(camera, world, seed):
    truth = random_scene(np.random.default_rng(seed))
    world.reset(truth)
    assert world.penetrations(margin=0.001) == []  # a scene that can exist
    image = camera.render(truth)
    assert image.shape == (480, 640, 3)
    obs = observe(image, CAMERA, TAGS, truth)
    assert obs.missing == {} and obs.problems == [] and obs.unknown == []
    for name, (d, yaw) in errors(truth, obs.scene).items():
        assert d <= POSITION_TOL and yaw <= YAW_TOL, (name, d, math.degrees(yaw))
    assert obs.seen["cyan_box"].support == "rack" and obs.seen["red_box"].support == "table"
    assert P.on(obs.scene, "cyan_box", "rack") and P.on(obs.scene, "red_box", "table")
    assert all(abs(s.height_error) < 0.04 for s in obs.seen.values())  # the PnP depth agrees with the support


def test_without_an_expected_scene_it_reports_what_it_sees(camera):
    truth = Scene((at("red_box", 0.4, 0.1, 0.5), at("hook", 0.4, -0.3, 0.2)), joints=None)
    scene = perceive(camera.render(truth), CAMERA, TAGS)
    assert sorted(scene.names) == ["hook", "red_box"]
    assert all(d < POSITION_TOL and a < YAW_TOL for d, a in errors(truth, scene).values())


def test_a_missing_tag_is_reported_by_name(camera):
    truth = random_scene(np.random.default_rng(3))
    image = camera.render(truth, hide_tags=("yellow_box",))
    with pytest.raises(MissingObjects, match="yellow_box") as info:
        perceive(image, CAMERA, TAGS, truth)
    assert list(info.value.missing) == ["yellow_box"] and "not visible" in info.value.missing["yellow_box"]
    kept = perceive(image, CAMERA, TAGS, truth, keep_missing=True)
    assert kept.get("yellow_box").pose == truth.get("yellow_box").pose  # left where it was believed to be
    assert errors(truth, kept)["red_box"][0] < POSITION_TOL


def test_a_tag_under_the_robot_hand_is_reported_as_occluded(camera, world):
    truth = Scene((at("red_box", 0.45, 0.1, 0.3), at("blue_box", 0.65, -0.2, 0.0)), tool=Pose.make((0.45, 0.1, 0.12), top_down(0.3)), joints=None)
    world.reset(truth)
    with_arm = world.read()  # the Panda's joints for a hand 8 cm above the red box
    obs = observe(camera.render(with_arm), CAMERA, TAGS, with_arm)
    assert list(obs.missing) == ["red_box"] and "occluded" in obs.missing["red_box"]
    assert errors(truth, obs.scene)["blue_box"][0] < POSITION_TOL


def test_why_an_object_is_not_seen(camera):
    rack = at("rack", 0.6, 0.1, 0.0)
    truth = Scene((rack, at("red_box", 0.6, 0.1, 0.0), at("blue_box", 1.2, 0.0)), joints=None)  # red under the rack
    obs = observe(camera.render(truth), CAMERA, TAGS, truth)
    assert "under rack" in obs.missing["red_box"] and "outside the camera's view" in obs.missing["blue_box"]
    assert "rack" in obs.seen


def test_a_held_object_comes_from_the_robot_not_the_camera(camera, world):
    scene = Scene((at("red_box", 0.45, 0.1, 0.3), at("blue_box", 0.65, -0.2)), joints=None)
    from gsc.world.primitives import PRIMITIVES

    pick = PRIMITIVES["pick"]
    held = pick.execute(world, scene, ("red_box",), pick.heuristic(scene, ("red_box",), np.random.default_rng(0))).scene
    assert held.held == "red_box"
    obs = observe(camera.render(held), CAMERA, TAGS, held)
    assert "red_box" not in obs.missing and "red_box" not in obs.seen
    assert obs.scene.held == "red_box" and obs.scene.get("red_box").pose == held.get("red_box").pose
    assert obs.scene.tool == held.tool


def test_tags_decode_to_their_ids_and_unknown_ids_are_listed(camera):
    for tag_id in TAGS.tags:
        image = cv2.copyMakeBorder(tag_image(tag_id), 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
        assert [d.id for d in detect_tags(image)] == [tag_id]
    partial = TagMap(TAGS.family, {i: t for i, t in TAGS.tags.items() if t.object != "hook"})
    truth = Scene((at("hook", 0.4, -0.3), at("red_box", 0.4, 0.1)), joints=None)
    obs = observe(camera.render(truth), CAMERA, partial)
    assert obs.unknown == [TAGS.of("hook")[0].id] and list(obs.seen) == ["red_box"]


def test_the_image_must_match_the_calibration(camera, tmp_path):
    with pytest.raises(CalibrationError, match="640x480"):
        observe(np.zeros((240, 320, 3), np.uint8), CAMERA, TAGS)
    bad = CAMERA.to_json()
    bad["K"] = [[0, 0, 0], [0, 1, 0], [0, 0, 1]]
    (tmp_path / "cam.json").write_text(json.dumps(bad))
    with pytest.raises(CalibrationError, match="K"):
        CameraCalibration.load(tmp_path / "cam.json")
    doc = json.loads(open("assets/apriltags/tag_map.json").read())
    doc["tags"]["9"] = dict(doc["tags"]["0"])
    (tmp_path / "tags.json").write_text(json.dumps(doc))
    assert [t.id for t in TagMap.load(tmp_path / "tags.json").of("blue_box")] == [0, 9]  # an object may carry several
    doc["tags"]["9"]["object"] = "lamp"
    (tmp_path / "tags.json").write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="lamp"):
        TagMap.load(tmp_path / "tags.json")


def test_sources_and_the_command_line(camera, tmp_path):
    truth = Scene((at("red_box", 0.4, 0.1, 0.5), at("yellow_box", 0.5, -0.2, 1.0)), joints=None)
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), camera.render(truth))
    assert isinstance(open_source(str(path)), ImageFile)
    assert isinstance(open_source("opencv:2"), OpenCVCamera) and isinstance(open_source("realsense"), RealSenseCamera)
    with pytest.raises(PerceptionError, match="no such image"):
        ImageFile(tmp_path / "none.png").read()
    perceiver = Perceiver([(ImageFile(path), CAMERA)], TAGS)
    seen = perceiver(truth)
    assert errors(truth, seen)["yellow_box"][0] < POSITION_TOL and perceiver.last.missing == {}
    lines = []
    out = tmp_path / "scene.json"
    code = run_perceive(PerceiveConfig((str(path),), expect=("red_box", "yellow_box", "hook"), json=str(out)), echo=lines.append)
    assert code == 1 and any("hook: NOT SEEN" in line for line in lines)
    report = json.loads(out.read_text())
    back = Scene.from_json(report["scene"])
    assert errors(truth, back)["red_box"][0] < POSITION_TOL and list(report["missing"]) == ["hook"]
    assert run_perceive(PerceiveConfig((str(path),), expect=("red_box",)), echo=lines.append) == 0


def on_rack_scene() -> Scene:
    """Two boxes standing on the rack, a third on the table."""
    rack = at("rack", 0.55, -0.15, 0.1)
    on = [rack.pose * Pose.make((dx, dy, 0.0)) for dx, dy in ((-0.04, -0.08), (-0.03, 0.04))]
    return Scene((
        rack,
        at("cyan_box", on[0].position[0], on[0].position[1], 0.4, rack.pose.position[2]),
        at("red_box", on[1].position[0], on[1].position[1], -0.2, rack.pose.position[2]),
        at("yellow_box", 0.35, 0.2, 0.3),
    ), joints=None)


def test_boxes_on_a_rack_the_camera_cannot_see_stand_on_it_by_their_tags_depth(camera):
    truth = on_rack_scene()
    image = camera.render(truth, hide_tags=("rack",))
    for expected in (truth, None):
        obs = observe(image, CAMERA, TAGS, expected)
        assert "rack" not in obs.seen and obs.ambiguous == {}
        for name in ("cyan_box", "red_box"):
            assert obs.seen[name].support == "rack" and "depth" in obs.assumed[name]
            assert np.linalg.norm(obs.scene.get(name).pose.p - truth.get(name).pose.p) < POSITION_TOL
        assert obs.seen["yellow_box"].support == "table" and "yellow_box" not in obs.assumed
    assert list(obs.missing) == [] and "rack" in obs.not_seen
    with pytest.raises(MissingObjects, match="rack"):  # expected, the rack itself is still missing
        perceive(image, CAMERA, TAGS, truth)


def test_a_box_whose_support_the_image_cannot_show_is_ambiguous_unless_the_expected_scene_says(camera):
    """The yellow box stands on the red box, 8 cm up: its tag's depth fits neither the table nor the top
    of the rack, whose own tag is hidden. Nothing guesses: it is ambiguous, or placed as expected and noted."""
    rack = at("rack", 0.6, -0.2, 0.0)
    red = at("red_box", 0.4, 0.15, 0.0)
    stacked = at("yellow_box", 0.4, 0.15, 0.2, support_z=0.08)
    truth = Scene((rack, red, stacked), joints=None)
    image = camera.render(truth, hide_tags=("rack",))
    obs = observe(image, CAMERA, TAGS)
    assert list(obs.ambiguous) == ["yellow_box"] and "does not show what it stands on" in obs.ambiguous["yellow_box"]
    assert "yellow_box" not in obs.seen and not obs.scene.has("yellow_box")  # (the red box's tag is under it)
    with pytest.raises(MissingObjects, match="yellow_box") as info:
        perceive(image, CAMERA, TAGS)
    assert list(info.value.ambiguous) == ["yellow_box"]
    believed = truth.with_pose("yellow_box", at("yellow_box", 0.4, 0.15, 0.2, support_z=0.16).pose)  # on a rack, as it were
    obs = observe(image, CAMERA, TAGS, believed)
    assert obs.ambiguous == {} and "expected scene" in obs.assumed["yellow_box"]
    assert obs.seen["yellow_box"].support == "rack" and abs(obs.scene.get("yellow_box").pose.position[2] - believed.get("yellow_box").pose.position[2]) < 1e-9
