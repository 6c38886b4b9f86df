"""The closed loop: it stops, successful, as soon as the goal holds, even mid-skeleton."""

import torch

from gsc.models.untrained import untrained_library
from gsc.planning.closed_loop import run_closed_loop
from gsc.planning.planner import PlanParams
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.tasks import TASKS, sample_scene


def test_a_goal_reached_early_ends_the_run_as_a_success(world):
    task = TASKS["rearrangement_push/1"]  # pick, place the box, pick the hook, push the box under the rack
    scene = sample_scene(task, 0)
    rack, box = scene.get("rack"), scene.get("yellow_box")
    under = scene.with_pose("yellow_box", Pose.make((*rack.pose.position[:2], box.pose.position[2]), box.pose.orientation))

    def knock_under(w, after, index):  # after the first step, whatever it did, the box ends up under the rack
        if index != 0:
            return after
        w.reset(under)
        w.settle()
        return w.read()

    args = (world, scene, task.skeleton, task.goal, PlanParams(candidates=2, steps=2), untrained_library())
    result = run_closed_loop(*args, torch.Generator().manual_seed(0), perturb=knock_under)
    assert result.success and result.goal_reached_at == 0 and len(result.events) == 1
    assert "the goal already holds: done" in result.events[0].why and not P.failing(result.scene, task.goal)
    open_loop = run_closed_loop(*args, torch.Generator().manual_seed(0), perturb=knock_under, replan=False)
    assert open_loop.goal_reached_at is None and len(open_loop.events) == 4  # the baseline runs every step
