"""Skeleton validation names the first offending step and why."""

import pytest

from gsc.world.skeleton import SkeletonError, Step, parse, validate
from gsc.world.tasks import TASKS, sample_scene


@pytest.fixture(scope="module")
def hook_reach():
    return sample_scene("hook_reach/2", 0)


def test_every_task_skeleton_validates_on_its_scenes():
    for name, task in TASKS.items():
        states = validate(task.skeleton, sample_scene(task, 1))
        assert len(states) == len(task.skeleton) + 1, name


@pytest.mark.parametrize(
    "skeleton, index, message",
    [
        (["pick(yellow_box)"], 0, "out of the workspace"),
        (["pick(hook)", "pick(blue_box)"], 1, "already holds hook"),
        (["pull(yellow_box, hook)"], 0, "needs hook in the hand"),
        (["pick(hook)", "place(blue_box, table)"], 1, "blue_box is not in the hand"),
        (["pick(hook)", "place(hook, blue_box)"], 1, "must be a table or rack"),
        (["pick(rack)"], 0, "must be a box or hook"),
        (["pick(sofa)"], 0, "no object named 'sofa'"),
        (["pick(hook, blue_box)"], 0, "takes 1 argument"),
        (["fly(hook)"], 0, "unknown primitive"),
        (["pick(hook)", "pull(yellow_box, hook)", "pick(yellow_box)"], 2, "already holds hook"),
        ([], None, "empty"),
    ],
)
def test_errors_name_the_step(hook_reach, skeleton, index, message):
    with pytest.raises(SkeletonError, match=message) as err:
        validate(skeleton, hook_reach)
    assert err.value.index == index
    if index is not None:
        assert str(err.value).startswith(f"step {index + 1}:")


def test_symbolic_effects_allow_the_task(hook_reach):
    states = validate(["pick(hook)", "pull(yellow_box, hook)", "place(hook, table)", "pick(yellow_box)"], hook_reach)
    assert "yellow_box" in states[0].beyond and "yellow_box" not in states[2].beyond and states[-1].held == "yellow_box"


def test_parse_forms():
    assert parse(["pick(hook)", ("place", ["hook", "table"]), {"primitive": "pick", "args": ["hook"]}]) == (
        Step("pick", ("hook",)), Step("place", ("hook", "table")), Step("pick", ("hook",)))
    with pytest.raises(SkeletonError, match="step 2"):
        parse(["pick(hook)", "pick hook"])


def test_a_box_too_close_to_the_base_is_named_so_not_sent_to_be_pulled_closer(hook_reach):
    from gsc.world.poses import Pose

    box = hook_reach.get("blue_box")
    near = hook_reach.with_pose("blue_box", Pose.make((0.36, 0.0, box.pose.position[2]), box.pose.orientation))
    with pytest.raises(SkeletonError, match="blue_box is too close to the base to pick"):
        validate(["pick(blue_box)"], near)
    with pytest.raises(SkeletonError, match=r"yellow_box is out of the workspace \(pull it closer first\)"):
        validate(["pick(yellow_box)"], near)
