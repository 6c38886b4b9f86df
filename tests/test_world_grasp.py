"""The Franka hand's grasp: a pick commands the width of the part between the fingers with franky's
tolerances, and the simulator holds only what the real hand would (the fingers stopping within them)."""

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc.execution.safety import RobotCalibration, check_scripts
from gsc.world import objects as O
from gsc.world.motion import GRASP_EPSILON, Gripper, MotionScript
from gsc.world.poses import Pose
from gsc.world.primitives import PRIMITIVES
from gsc.world.primitives.pick import grasp_command, width_across_fingers
from gsc.world.panda import MAX_WIDTH
from gsc.world.scene import Scene, make_object, resting_pose

PICK = PRIMITIVES["pick"]
SIDE = st.floats(*O.BOX_SIZE_LIMITS)


def at(name, x, y, yaw=0.0):
    o = make_object(name, Pose())
    return make_object(name, resting_pose(o.kind, o.size, x, y, yaw))


def grasp_of(script: MotionScript) -> Gripper:
    (g,) = [c for c in script.commands if isinstance(c, Gripper) and c.action == "grasp"]
    return g


def with_grasp(script: MotionScript, grasp: Gripper) -> MotionScript:
    return dataclasses.replace(script, commands=tuple(grasp if isinstance(c, Gripper) and c.action == "grasp" else c for c in script.commands))


@given(SIDE, SIDE, st.floats(-math.pi, math.pi))
def test_a_box_grasp_commands_a_side_and_holds_it_squared_or_turned_part_way(sx, sy, yaw):
    g = grasp_command("box", (sx, sy, 0.05), yaw)
    assert 0.0 <= g.width <= MAX_WIDTH and g.width in (min(sx, MAX_WIDTH), min(sy, MAX_WIDTH))
    assert g.epsilon_inner >= GRASP_EPSILON and g.epsilon_outer >= GRASP_EPSILON
    narrowest, widest = min(sx, sy, MAX_WIDTH), min(max(width_across_fingers((sx, sy, 0.05), yaw), g.width), MAX_WIDTH)
    for closed in np.linspace(narrowest, widest, 5):  # squared up, turned part-way, not turned (or the hand wide open)
        assert g.holds(closed)
    assert not g.holds(narrowest - 1.01 * GRASP_EPSILON) and not g.holds(widest + 1.01 * GRASP_EPSILON)
    # the side is where the width across the fingers falls to as the squeeze turns the box: yaw 0 for its y, pi/2 for its x
    folded = math.atan2(abs(math.sin(yaw)), abs(math.cos(yaw)))
    towards = 0.0 if g.width == min(sy, MAX_WIDTH) else math.pi / 2
    step = math.copysign(1e-3, towards - folded)
    if min(sx, MAX_WIDTH) != min(sy, MAX_WIDTH) and abs(towards - folded) > 1e-3:
        assert width_across_fingers((sx, sy, 0.05), folded + step) <= width_across_fingers((sx, sy, 0.05), folded) + 1e-12


def test_a_box_turns_to_the_side_its_width_across_the_fingers_falls_to():
    red = O.BOX_SIZES["red_box"]  # 8 x 5.5 cm: its width across the fingers is greatest at 55.5 degrees
    assert grasp_command("box", red, math.radians(50)).width == red[1]
    assert grasp_command("box", red, math.radians(60)).width == red[0]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), st.floats(-math.pi, math.pi))
def test_every_hook_grasp_commands_the_handle_not_the_whole_hook(params, yaw):
    scene = Scene((at("hook", 0.5, 0.0, yaw),))
    script = PICK.compile(scene, ("hook",), PICK.scale(params))
    assert grasp_of(script) == Gripper("grasp", 2 * O.HOOK_RADIUS, GRASP_EPSILON, GRASP_EPSILON)
    assert not [v for v in check_scripts([script], RobotCalibration()) if "gripper width" in v.problem]


def test_the_tolerance_is_franky_s_band():
    g = Gripper("grasp", 0.05, 0.004, 0.006)
    assert g.holds(0.05) and g.holds(0.0461) and g.holds(0.0559)
    assert not g.holds(0.0459) and not g.holds(0.0561) and not g.holds(0.0)
    assert MotionScript.from_json(MotionScript("pick", ("x",), (g,)).to_json()).commands == (g,)


def test_the_simulated_hand_holds_only_what_the_grasp_expects(world):
    scene = Scene((at("red_box", 0.5, 0.1, 0.3), at("hook", 0.45, -0.25)))
    for obj, width in (("red_box", 0.055), ("hook", 0.04)):
        params = PICK.heuristic(scene, (obj,), np.random.default_rng(0))
        script = PICK.compile(scene, (obj,), PICK.scale(params))
        grasp = grasp_of(script)
        assert grasp.width == width
        out = PICK.execute(world, scene, (obj,), params, script)
        assert out.success, out.reason
        assert grasp.holds(out.scene.gripper) and abs(out.scene.gripper - width) < 0.002  # the fingers stopped on the part
        # the same motion, the hand told to expect another width: it closes on the part all the same and reports failure
        for wrong in (width - 2 * GRASP_EPSILON, width + 2 * GRASP_EPSILON, O.HOOK_SIZE[1]):
            out = PICK.execute(world, scene, (obj,), params, with_grasp(script, dataclasses.replace(grasp, width=wrong)))
            assert not out.success and "the grasp expects" in out.reason, (obj, wrong, out.reason)
            assert out.scene.held is None


def test_a_box_turned_part_way_between_the_fingers_is_held(world):
    """A 5 cm square box grasped at 30 degrees: the fingers stop where it jams, short of squaring it (6.8 cm across)."""
    scene = Scene((at("blue_box", 0.5, 0.05, 0.2),))
    z = PICK.scale(PICK.heuristic(scene, ("blue_box",), np.random.default_rng(0)))[2]
    out = PICK.execute(world, scene, ("blue_box",), PICK.unscale((0.0, 0.0, z, math.radians(30))))
    assert out.success, out.reason
    g = grasp_of(out.script)
    assert g.width == 0.05 and g.holds(out.scene.gripper)
