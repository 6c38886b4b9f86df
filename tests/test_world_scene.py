"""Scene JSON: round trip, and clear errors naming the field for malformed or impossible input."""

import json
import math

import pytest

from gsc.world.poses import Pose
from gsc.world.scene import Grasp, Scene, SceneError, make_object, resting_pose


def sample() -> Scene:
    box = make_object("red_box", resting_pose("box", (0.08, 0.055, 0.08), 0.5, 0.1, 0.3))
    hook = make_object("hook", resting_pose("hook", (0.4, 0.22, 0.04), 0.45, -0.2, -1.0))
    return Scene((box, hook), grasp=None)


def test_round_trip_is_exact():
    s = sample()
    again = Scene.loads(s.dumps())
    assert again == s
    held = s.replace(grasp=Grasp("red_box", Pose.make((0.0, 0.0, 0.03), (0.0, 1.0, 0.0, 0.0))))
    assert Scene.loads(held.dumps()) == held


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["objects"][0].pop("kind"), "objects[0].kind"),
        (lambda d: d["objects"][1].__setitem__("kind", "sofa"), "objects[1].kind"),
        (lambda d: d["objects"][0].__setitem__("position", [0.5, "x", 0.0]), "objects[0].position"),
        (lambda d: d["objects"][0].__setitem__("position", [0.5, float("nan"), 0.0]), "objects[0].position"),
        (lambda d: d["objects"][0].__setitem__("orientation", [0, 0, 0, 0]), "objects[0].orientation"),
        (lambda d: d["objects"][0].__setitem__("size", [0.5, 0.5, 0.5]), "objects[0].size"),
        (lambda d: d["objects"][1].__setitem__("size", [0.3, 0.2, 0.04]), "objects[1].size"),
        (lambda d: d["objects"][1].__setitem__("name", "red_box"), "objects[1].name"),
        (lambda d: d["objects"][1].__setitem__("name", "table"), "objects[1].name"),
        (lambda d: d["objects"][0].__setitem__("color", [2, 0, 0, 1]), "objects[0].color"),
        (lambda d: d["objects"][0].__setitem__("position", [40.0, 0.0, 0.0]), "objects[0].position"),
        (lambda d: d.__setitem__("gripper", 0.5), "gripper"),
        (lambda d: d.__setitem__("joints", [0.0] * 6), "joints"),
        (lambda d: d.__setitem__("grasp", {"object": "ghost", "position": [0, 0, 0]}), "grasp.object"),
        (lambda d: d.__setitem__("schema", 99), "schema"),
        (lambda d: d.__setitem__("objects", {"a": 1}), "objects"),
    ],
)
def test_malformed_json_names_the_field(edit, field):
    data = json.loads(sample().dumps())
    edit(data)
    with pytest.raises(SceneError) as err:
        Scene.loads(json.dumps(data))
    assert err.value.field == field, str(err.value)
    assert str(err.value).startswith(field)


def test_not_json_at_all():
    with pytest.raises(SceneError, match="not valid JSON"):
        Scene.loads("{objects: [")
    with pytest.raises(SceneError, match="expected an object"):
        Scene.loads("[1, 2]")


def test_edits_return_new_validated_scenes():
    s = sample()
    moved = s.with_pose("red_box", Pose.from_xyz_yaw(0.6, 0.0, 0.04, math.pi / 3))
    assert moved.get("red_box").pose.position[0] == 0.6 and s.get("red_box").pose.position[0] == 0.5
    with pytest.raises(KeyError):
        s.with_pose("nothing", Pose())
    assert s.get("table").kind == "table" and s.has("table")
