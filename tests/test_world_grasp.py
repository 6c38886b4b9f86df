"""The Franka hand's grasp: a pick commands the width of the part between the fingers, and the simulator
holds only what the real hand would (the commanded width within franky's grasp tolerances)."""

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.execution.safety import RobotCalibration, check_scripts
from gsc.world import objects as O
from gsc.world.motion import Gripper, MotionScript
from gsc.world.poses import Pose
from gsc.world.primitives import PRIMITIVES
from gsc.world.primitives.pick import grasp_width
from gsc.world.robot import GRASP_EPSILON_INNER, GRASP_EPSILON_OUTER, MAX_WIDTH, grasp_holds
from gsc.world.scene import Scene, make_object, resting_pose

PICK = PRIMITIVES["pick"]
SIDE = st.floats(*O.BOX_SIZE_LIMITS)


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


def grasp_command(script: MotionScript) -> Gripper:
    (g,) = [c for c in script.commands if isinstance(c, Gripper) and c.action == "grasp"]
    return g


def with_grasp_width(script: MotionScript, width: float) -> MotionScript:
    cmds = tuple(dataclasses.replace(c, width=width) if isinstance(c, Gripper) and c.action == "grasp" else c for c in script.commands)
    return dataclasses.replace(script, commands=cmds)


@given(SIDE, SIDE, st.floats(-math.pi, math.pi))
def test_a_box_grasp_commands_the_side_the_fingers_square_up_against(sx, sy, yaw):
    w = grasp_width("box", (sx, sy, 0.05), yaw)
    assert 0.0 <= w <= MAX_WIDTH
    assert w in (min(sx, MAX_WIDTH), min(sy, MAX_WIDTH))
    assert math.isclose(w, grasp_width("box", (sx, sy, 0.05), yaw + math.pi))  # the hand is symmetric under a half turn
    if abs(math.cos(yaw)) > 0.8:
        assert w == min(sy, MAX_WIDTH)  # near yaw 0 the fingers close along the box's y axis
    if abs(math.sin(yaw)) > 0.8:
        assert w == min(sx, MAX_WIDTH)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.floats(-math.pi, math.pi))
def test_every_hook_grasp_commands_the_handle_not_the_whole_hook(params, yaw):
    scene = Scene((at("hook", 0.5, 0.0, yaw),))
    script = PICK.compile(scene, ("hook",), PICK.scale(params))
    assert grasp_command(script).width == 2 * O.HOOK_RADIUS
    assert not [v for v in check_scripts([script], RobotCalibration()) if "gripper width" in v.problem]


def test_the_tolerance_is_franky_s_band():
    w = 0.05
    assert grasp_holds(w, w) and grasp_holds(w, w - GRASP_EPSILON_INNER + 1e-4) and grasp_holds(w, w + GRASP_EPSILON_OUTER - 1e-4)
    assert not grasp_holds(w, w - GRASP_EPSILON_INNER - 1e-4) and not grasp_holds(w, w + GRASP_EPSILON_OUTER + 1e-4)


def test_the_simulated_hand_holds_only_a_grasp_commanded_with_the_part_s_width(world):
    scene = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25)))
    for obj, width in (("red_box", 0.055), ("hook", 0.04)):
        params = PICK.heuristic(scene, (obj,), np.random.default_rng(0))
        script = PICK.compile(scene, (obj,), PICK.scale(params))
        assert grasp_command(script).width == width
        out = PICK.execute(world, scene, (obj,), params, script)
        assert out.success, out.reason
        assert grasp_holds(width, out.scene.gripper), out.scene.gripper  # the fingers stopped on the part
        # the same motion, the hand told to expect another width: it closes on the part all the same and reports failure
        for wrong in (width - 2 * GRASP_EPSILON_INNER, width + 2 * GRASP_EPSILON_OUTER, O.HOOK_SIZE[1]):
            out = PICK.execute(world, scene, (obj,), params, with_grasp_width(script, wrong))
            assert not out.success and "outside the hand's tolerance" in out.reason, (obj, wrong, out.reason)
            assert out.scene.held is None
