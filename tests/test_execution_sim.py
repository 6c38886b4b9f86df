"""The simulation executor: a plan run step by step with physics, progress, frames and Stop."""

import threading

import numpy as np
import pytest

from gsc.execution.base import ExecutionError
from gsc.execution.sim import SimExecutor, heuristic_actions
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.scene import Scene, make_object, resting_pose
from gsc.world.skeleton import parse


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


SCENE = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25)))
SKELETON = parse(["pick(red_box)", "place(red_box, table)"])


def test_runs_a_pick_and_place_with_progress_and_frames(world):
    actions = heuristic_actions(world, SCENE, SKELETON)
    frames, reports = [], []
    ex = SimExecutor(world, on_frame=lambda w: frames.append(w.steps), frame_every=16)
    result = ex.run(SCENE, SKELETON, actions, progress=reports.append)
    assert result.success and not result.stopped, result.first_failure
    assert [(r.index, r.status) for r in reports] == [(0, "running"), (0, "succeeded"), (1, "running"), (1, "succeeded")]
    assert reports[1].scene.held == "red_box" and reports[3].scene.held is None
    assert P.on(result.scene, "red_box", "table") and result.scene is reports[3].scene
    assert len(frames) > 20 and all(b - a == 16 for a, b in zip(frames, frames[1:]) if b > a)
    assert [o.script.primitive for o in ex.outcomes] == ["pick", "place"]
    assert world._observer is None  # the frame hook is removed after the run


def test_a_failed_step_ends_the_run_with_its_reason(world):
    far = Scene((at("red_box", 0.5, 0.1), at("hook", 0.45, -0.25)))
    # place before pick: the hand is empty, so the precondition fails and nothing after it runs
    result = SimExecutor(world).run(far, parse(["place(red_box, table)", "pick(red_box)"]), np.zeros((2, 4)))
    assert not result.success and len(result.reports) == 1
    assert result.first_failure.status == "failed" and "precondition" in result.first_failure.reason


def test_stop_interrupts_the_motion(world):
    actions = heuristic_actions(world, SCENE, SKELETON)
    stop = threading.Event()
    frames = []

    def on_frame(w):
        frames.append(w.robot.tool_pose().position[2])
        if len(frames) == 10:
            stop.set()

    reports = []
    result = SimExecutor(world, on_frame=on_frame, frame_every=4).run(SCENE, SKELETON, actions, reports.append, stop)
    assert result.stopped and not result.success
    assert len(frames) == 10  # not one frame after the stop
    assert [r.status for r in result.reports] == ["stopped"]
    assert result.scene.held is None and result.scene.tool.position[2] > 0.2  # halted in transit, mid-air
    assert reports[-1].status == "stopped"


def test_a_stop_already_set_runs_nothing(world):
    stop = threading.Event()
    stop.set()
    result = SimExecutor(world).run(SCENE, SKELETON, np.zeros((2, 4)), stop=stop)
    assert result.stopped and result.reports == [] and result.scene == SCENE


@pytest.mark.parametrize("actions, message", [(np.zeros((3, 4)), "shape"), (np.full((2, 4), np.nan), "non-finite")])
def test_malformed_actions_are_refused(world, actions, message):
    with pytest.raises(ExecutionError, match=message):
        SimExecutor(world).run(SCENE, SKELETON, actions)
