"""Several cameras fused, several tags per object, and the perception bench, on synthetic images."""

import dataclasses
import json
import re

import numpy as np
import pytest

from gsc.perception import CalibrationError, CameraCalibration, TagMap, load_cameras, observe, observe_views
from gsc.perception.detect import detect_tags
from gsc.perception.reconstruct import PerceptionError
from gsc.perception.render import SyntheticCamera
from gsc.perception.sources import open_perceiver
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object, resting_pose

PAIR = "assets/calibration/camera_pair.json"
TAGS = TagMap.load("assets/apriltags/tag_map.json")
OVERHEAD, FAR = load_cameras(PAIR)
POSITION_TOL = 0.005  # m


def at(name, x, y, yaw=0.0, support_z=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw, support_z))


def scene() -> Scene:
    rack = at("rack", 0.6, -0.2, 0.1)
    on = rack.pose * Pose.make((-0.03, 0.04, 0.0))
    return Scene((rack, at("red_box", on.position[0], on.position[1], 0.3, rack.pose.position[2]),
                  at("hook", 0.35, 0.25, np.pi), at("yellow_box", 0.45, 0.05, -0.4)), joints=None)


@pytest.fixture(scope="module")
def views():
    """The scene through each camera of the pair: (overhead image, far image)."""
    with SyntheticCamera(OVERHEAD, TAGS) as a, SyntheticCamera(FAR, TAGS) as b:
        yield a, b


def off(obs, truth, name) -> float:
    return float(np.linalg.norm(obs.scene.get(name).pose.p - truth.get(name).pose.p))


def test_the_pair_file_lists_two_named_cameras_and_one_camera_files_still_load():
    assert [c.name for c in load_cameras(PAIR)] == ["overhead", "far"]
    assert load_cameras("assets/calibration/camera_overhead.json")[0].width == OVERHEAD.width
    with pytest.raises(CalibrationError, match="lists 2 cameras where one is expected"):
        CameraCalibration.load(PAIR)


@pytest.mark.parametrize("cameras, error", [
    ([], r"cameras: expected a non-empty list"),
    (["overhead"], r"cameras\[0\]: expected a JSON object"),
    ([{"name": "a"}], r"cameras\[0\]: missing field 'K'"),
    ("both", r"cameras: expected a non-empty list"),
])
def test_a_malformed_camera_list_names_the_field(tmp_path, cameras, error):
    path = tmp_path / "cams.json"
    path.write_text(json.dumps({"schema": 1, "cameras": cameras}))
    with pytest.raises(CalibrationError, match=error):
        load_cameras(path)


def test_two_cameras_may_not_share_a_name(tmp_path):
    one = OVERHEAD.to_json()
    path = tmp_path / "cams.json"
    path.write_text(json.dumps({"schema": 1, "cameras": [one, one]}))
    with pytest.raises(CalibrationError, match=r"cameras\[1\]\.name: 'overhead' is already the name of a camera"):
        load_cameras(path)


def test_an_object_hidden_from_one_camera_is_taken_from_the_other(views):
    truth = scene()
    overhead = views[0].render(truth, hide_tags=("hook",))  # as if something stood between it and the hook
    alone = observe(overhead, OVERHEAD, TAGS, truth)
    assert "hook" in alone.missing
    obs = observe_views([(overhead, OVERHEAD), (views[1].render(truth), FAR)], TAGS, truth)
    assert obs.missing == {} and obs.ambiguous == {} and obs.disagreements == {}
    assert obs.seen["hook"].camera == "far" and off(obs, truth, "hook") < POSITION_TOL
    for name in ("rack", "red_box", "yellow_box"):
        assert off(obs, truth, name) < POSITION_TOL
    assert obs.seen["red_box"].support == "rack"


def test_the_view_that_sees_a_tag_largest_decides(views):
    import cv2

    truth = scene()
    images = [views[0].render(truth), views[1].render(truth)]
    obs = observe_views([(images[0], OVERHEAD), (images[1], FAR)], TAGS, truth)
    area = {}  # (tag id, camera) -> pixels
    for image, camera in zip(images, (OVERHEAD, FAR)):
        for d in detect_tags(image):
            area[d.id, camera.name] = cv2.contourArea(d.corners.astype(np.float32))
    for name, s in obs.seen.items():
        largest = max((a, cam) for (tag, cam), a in area.items() if TAGS.tags[tag].object == name)
        assert (s.camera, s.tag) == (largest[1], next(t for (t, c), a in area.items() if (a, c) == largest))


def test_views_that_disagree_are_reported_by_name_and_distance(views):
    truth = scene()
    shifted = dataclasses.replace(FAR, camera_in_world=Pose.make((0.03, 0.0, 0.0)) * FAR.camera_in_world)  # 3 cm off
    obs = observe_views([(views[0].render(truth), OVERHEAD), (views[1].render(truth), shifted)], TAGS, truth)
    assert set(obs.disagreements) == set(obs.seen)  # every object is seen by both, the far one's calibration is off
    for name, why in obs.disagreements.items():
        other = "overhead" if obs.seen[name].camera == "far" else "far"
        assert re.fullmatch(rf"{other}'s view of tag \d+ puts it [23]\.\d cm and \d+\.\d deg from where "
                            rf"{obs.seen[name].camera}'s view of tag \d+ does", why), why
        assert f"{name}: {why}" in obs.problems


def test_the_rack_is_seen_with_one_of_its_two_tags_covered(views):
    from gsc.eval.bench_perception import cover_quarter

    truth = scene()
    image = views[0].render(truth)
    rack_tags = [s.id for s in TAGS.of("rack")]
    assert len(rack_tags) == 2
    first = next(d for d in detect_tags(image) if d.id == rack_tags[0])
    covered = cover_quarter(image, first.corners)
    assert rack_tags[0] not in [d.id for d in detect_tags(covered)]  # a quarter covered: that tag is lost
    obs = observe(covered, OVERHEAD, TAGS, truth)
    assert obs.seen["rack"].tag == rack_tags[1] and off(obs, truth, "rack") < POSITION_TOL
    assert obs.seen["red_box"].support == "rack" and "red_box" not in obs.assumed  # the rack seen: no assumption


def test_a_perceiver_needs_one_source_per_camera(tmp_path):
    with pytest.raises(PerceptionError, match=r"1 image source\(s\) for the 2 camera\(s\) of .* \(overhead, far\)"):
        open_perceiver(["frame.png"], PAIR, "assets/apriltags/tag_map.json")


def test_the_perception_bench_reports_every_condition(tmp_path):
    from gsc.cli import main
    from gsc.eval.bench_perception import CONDITIONS, BenchPerceptionConfig
    from gsc.world.tasks import sample_scene

    out = tmp_path / "bench.json"
    assert main(["bench", "perception", "--scenes", "2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert list(report["conditions"]) == list(CONDITIONS)
    clean = report["conditions"]["clean"]
    assert clean["objects"] == sum(len(sample_scene(t, 70000).objects) for t in ("hook_reach/1", "hook_reach/2"))
    assert set(clean["per_task"]) == {"hook_reach/1", "hook_reach/2"} and 0.0 <= clean["detection"] <= 1.0
    assert clean["position_mm"]["p95"] < 5.0 and clean["wrong_support"] == 0
    assert set(report["targets"]) == {"clean_detection_every_task_ge_0.95", "no_wrong_support", "clean_position_p95_lt_5mm",
                                      "degraded_position_p95_lt_10mm"}
    assert report["config"]["cameras"] == ["camera"] and report["config"]["scenes"] == 2
    with pytest.raises(ValueError, match="scenes must be at least 1"):
        BenchPerceptionConfig(scenes=0)
