"""The Franka Panda's numbers that the primitives and the planner reason with, without the simulator
(`gsc.world.robot` drives the arm in PyBullet)."""

from __future__ import annotations

import math

MAX_WIDTH = 0.08  # m: the fingers' widest opening
TOOL_YAW_AT_ZERO = math.pi / 4  # tool yaw minus the arm's azimuth when joint 7 is at zero
# How close to the base's axis the tool point gets down to the table (3 cm up, pointing down):
# nearer in, the arm stops short of its target (docs/history.md has the measurements).
MIN_LOW_REACH = 0.24


def canonical_gripper_yaw(yaw: float, azimuth: float) -> float:
    """Of the two tool yaws that grasp alike (the hand is symmetric under a half turn), the one that
    keeps joint 7 nearest the middle of its range for an arm pointing at `azimuth`."""
    centre = azimuth + TOOL_YAW_AT_ZERO
    k = round((centre - yaw) / math.pi)
    return yaw + k * math.pi
