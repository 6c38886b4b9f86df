"""The closed loop: it stops, successful, as soon as the goal holds, even mid-skeleton."""

import numpy as np
import pytest
import torch

from gsc.models.untrained import untrained_library
from gsc.planning.closed_loop import LoopConfig, rehearse, run_closed_loop
from gsc.planning.planner import PlanParams
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import resting_pose
from gsc.world.skeleton import parse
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

    args = (world, scene, task.skeleton, task.goal, PlanParams(rounds=1, refine=0, candidates=2, steps=2), untrained_library())
    result = run_closed_loop(*args, torch.Generator().manual_seed(0), perturb=knock_under)
    assert result.success and result.goal_reached_at == 0 and len(result.events) == 1
    assert "the goal already holds: done" in result.events[0].why and not P.failing(result.scene, task.goal)
    open_loop = run_closed_loop(*args, torch.Generator().manual_seed(0), perturb=knock_under, mode="open")
    assert open_loop.goal_reached_at is None and len(open_loop.events) == 4  # the baseline runs every step


def test_a_goal_missed_after_the_last_step_is_re_planned_from_where_the_skeleton_runs_again(world):
    scene = sample_scene(TASKS["constrained_packing/2"], 0)  # a rack and boxes in the workspace, the hand empty
    skeleton, goal = ("pick(red_box)", "place(red_box, rack)"), ("on(red_box, rack)",)
    fired = []

    def undo_once(w, after, index):  # after the first placing, whatever it did, the world is put back as it began
        if index != 1 or fired:
            return after
        fired.append(index)
        w.reset(scene)
        w.settle()
        return w.read()

    loop = LoopConfig(q_threshold=0.0, drift=10.0, max_replans=1)  # only the goal can call for a re-plan
    result = run_closed_loop(world, scene, skeleton, goal, PlanParams(rounds=1, refine=0, candidates=2, steps=2), untrained_library(),
                             torch.Generator().manual_seed(0), loop, perturb=undo_once)
    assert "the goal does not hold after the last step (on(red_box, rack))" in result.events[1].why
    assert result.events[1].replan_from == 0 and result.replans == 1
    assert [e.step for e in result.events[:3]] == [0, 1, 0]  # the pick again, on a new plan (an untrained one: whether it holds is luck)


def test_when_re_plans_run_out_the_run_goes_on_open_loop(world):
    task = TASKS["hook_reach/1"]
    scene = sample_scene(task, 0)
    loop = LoopConfig(q_threshold=2.0, max_replans=0)  # every step looks failed, and there is no re-plan to spend
    result = run_closed_loop(world, scene, task.skeleton, task.goal, PlanParams(rounds=1, refine=0, candidates=2, steps=2), untrained_library(),
                             torch.Generator().manual_seed(0), loop)
    assert result.replans == 0 and [e.step for e in result.events] == [0, 1, 2, 3]  # every step, once, as the baseline
    assert "out of re-plans: going on with the plan, open loop" in result.events[0].why
    assert all(e.why == "" for e in result.events[1:])  # the monitor is off from there on


def test_a_step_q_doubts_but_the_world_shows_done_is_not_redone(world):
    import numpy as np

    from gsc.planning.closed_loop import monitor
    from gsc.world.primitives import PRIMITIVES
    from gsc.world.skeleton import parse

    task = TASKS["hook_reach/1"]  # pick(hook), pull(yellow_box, hook), place(hook, table), pick(yellow_box)
    scene = sample_scene(task, 0)
    pick = PRIMITIVES["pick"]
    out = pick.execute(world, scene, ("hook",), pick.heuristic(scene, ("hook",), np.random.default_rng(0)))
    assert out.success and out.scene.held == "hook"
    steps = parse(task.skeleton)
    why, nxt = monitor(steps, 0, 0.1, out.scene, out.scene, task.goal, LoopConfig(q_threshold=0.5))
    assert nxt == 1 and "Q = 0.10" in why  # re-plan from the pull: picking the hook again cannot run
    why, nxt = monitor(steps, 0, 0.1, scene, scene, task.goal, LoopConfig(q_threshold=0.5))
    assert nxt == 0  # the hook still on the table: the pick is redone


def test_a_pull_q_doubts_is_pulled_again_only_while_its_box_is_out_of_reach(world):
    from gsc.planning.closed_loop import monitor

    task = TASKS["hook_reach/1"]  # pick(hook), pull(yellow_box, hook), place(hook, table), pick(yellow_box)
    scene = sample_scene(task, 0)
    pick = PRIMITIVES["pick"]
    held = pick.execute(world, scene, ("hook",), pick.heuristic(scene, ("hook",), np.random.default_rng(0))).scene
    assert held.held == "hook"
    box = held.get("yellow_box")
    pulled = held.with_pose("yellow_box", Pose.make((0.55, 0.1, box.pose.position[2]), box.pose.orientation))
    steps, loop = parse(task.skeleton), LoopConfig(q_threshold=0.5)
    why, nxt = monitor(steps, 1, 0.2, pulled, pulled, task.goal, loop)
    assert nxt == 2 and why == "Q = 0.20 after pull(yellow_box, hook)"  # in reach: the run goes on with the hook's place
    assert monitor(steps, 1, 0.2, held, held, task.goal, loop)[1] == 1  # still beyond the workspace: the pull again
    why, nxt = monitor(steps, 1, 0.9, held, pulled, task.goal, loop)  # pulled, then knocked back out of reach
    assert nxt == 1 and "precondition lost (step 4: pick(yellow_box): yellow_box is out of the workspace" in why


def test_a_displacement_never_starts_inside_another_body_nor_off_the_table(world):
    """Boxes in a tight row at the table's corner, one displaced 5-10 cm at a time: draws that would put
    it inside a neighbour or over the edge are drawn again, so it moves by what was drawn, stays on the
    table, and no other box is pushed."""
    from gsc.planning.closed_loop import displace_after

    scene = sample_scene(TASKS["constrained_packing/2"], 0)
    boxes = [o.name for o in scene.of_kind("box")]
    for i, name in enumerate(boxes):
        o = scene.get(name)
        scene = scene.with_pose(name, Pose.make((0.84, 0.40 - 0.065 * i, o.pose.position[2]), o.pose.orientation))
    for seed in range(8):
        world.reset(scene)
        start = world.read()
        after = displace_after(0, np.random.default_rng(seed))(world, start, 0)
        shifts = {n: float(np.hypot(*np.subtract(after.get(n).pose.position[:2], start.get(n).pose.position[:2]))) for n in boxes}
        moved = [n for n, d in shifts.items() if d > 0.01]
        assert len(moved) <= 1 and all(0.045 < shifts[n] < 0.105 for n in moved), shifts
        assert all(P.upright(after, n) and abs(after.get(n).pose.position[2] - start.get(n).pose.position[2]) < 0.005 for n in boxes)


def test_a_blind_replay_misses_a_displaced_box_that_the_open_loop_grounds_its_grasp_on(world):
    scene = sample_scene(TASKS["hook_reach/1"], 0)
    scene = scene.with_pose("yellow_box", resting_pose("box", scene.get("yellow_box").size, 0.5, 0.1, 0.3))  # in the workspace
    steps = parse(("pick(yellow_box)",))
    pick = PRIMITIVES["pick"]
    action = pick.heuristic(scene, ("yellow_box",), np.random.default_rng(0))
    (script,) = rehearse(world, scene, steps, action[None])
    box = scene.get("yellow_box")
    displaced = scene.with_pose("yellow_box", Pose.make(box.pose.position + np.array([0.0, 0.08, 0.0]), box.pose.orientation))
    assert pick.execute(world, displaced, ("yellow_box",), action).success  # grounded in where the box is now
    blind = pick.execute(world, displaced, ("yellow_box",), action, script)  # the rehearsed motions, where it was
    assert not blind.success and "closed on nothing" in blind.reason


def test_a_blind_run_is_the_open_loop_without_grounding_and_does_not_re_plan(world):
    task = TASKS["hook_reach/1"]
    scene = sample_scene(task, 0)
    args = (world, scene, task.skeleton, task.goal, PlanParams(rounds=1, refine=0, candidates=2, steps=2), untrained_library(), torch.Generator().manual_seed(0))
    result = run_closed_loop(*args, mode="blind")
    assert result.replans == 0 and [e.step for e in result.events] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="mode is one of replan, open, blind, got 'shut'"):
        run_closed_loop(*args, mode="shut")
