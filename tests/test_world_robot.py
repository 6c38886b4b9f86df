"""The arm's controller: Cartesian lines turned into joint paths by IK, tracked with physics."""

import numpy as np

from gsc.world.motion import APPROACH, Move, MotionScript
from gsc.world.poses import Pose
from gsc.world.robot import MAX_JOINT_SPEED, MAX_WIDTH
from gsc.world.scene import Scene

# The joints at the top of constrained_packing/2 trial 33's fifth pick (0.40 m up, pointing down at
# (0.400, -0.182)): its line down to the grasp takes joint 2 through zero, where joints 1 and 3 line up.
NEAR_SHOULDER_SINGULARITY = (0.535, -0.570, -0.800, -2.252, -0.410, 1.812, -1.104)


def test_a_descent_past_the_shoulders_singularity_stays_on_its_line(world):
    world.reset(Scene((), joints=NEAR_SHOULDER_SINGULARITY, gripper=MAX_WIDTH))
    top = world.robot.tool_pose()
    goal = Pose.make((top.position[0], top.position[1], 0.0414), top.orientation)
    seen = []
    world.watch(lambda w: seen.append((w.robot.tool_pose().position, w.robot.joint_velocities())), every=2)
    try:
        record = world.run(MotionScript("test", (), (Move(goal, APPROACH),)))
    finally:
        world.watch(None)
    off_line = max(np.hypot(p[0] - top.position[0], p[1] - top.position[1]) for p, _ in seen)
    assert off_line < 0.003  # IK seeded with the lagging joints swung the tool 4.9 cm off here, and
    # solved from the last target but at the line's own pace, 4.7 cm: joint 1 had to turn at 5.6 rad/s
    assert max(np.abs(v).max() for _, v in seen) <= MAX_JOINT_SPEED
    assert not record.missed
    assert abs(world.robot.tool_pose().position[2] - 0.0414) < 0.003
