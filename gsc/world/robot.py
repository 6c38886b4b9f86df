"""The Franka Panda in PyBullet: joint position motors driven by damped least-squares IK.

Controller (documented choice): every motion is a straight line of the tool point
(`panda_grasptarget`, 0.105 m beyond the hand) in Cartesian space with a smooth time scaling.
Every `CONTROL_EVERY` physics steps the pose on the line is turned into joint targets by
PyBullet's damped least-squares IK seeded with the arm's current joints, and the joint
position motors (with the URDF's force limits and a velocity feed-forward) track them while
physics is stepped. Nothing is teleported: contact with the table or objects stops the arm.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pybullet_data

from gsc.world.poses import Pose, from_pybullet, to_pybullet

ARM = tuple(range(7))
FINGERS = (9, 10)
HAND_LINK = 8
TOOL_LINK = 11
LOWER = np.array([-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671])
UPPER = np.array([2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671])
FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
FINGER_FORCE = 40.0
MAX_WIDTH = 0.08
CONTROL_EVERY = 2
POSITION_GAIN = 1.0  # PyBullet's position-motor gains; softer gains let the tool lag by centimetres
VELOCITY_GAIN = 1.0
TOOL_YAW_AT_ZERO = math.pi / 4  # tool yaw minus the arm's azimuth when joint 7 is at zero
# How close to the base's axis the tool point gets down to the table (3 cm up, pointing down): at
# 0.24 m the arm reached to within 2 mm at azimuths -30, 0 and 30 degrees, at 0.20 m it stopped up
# to 6.5 cm short, at 0.16 m 12 cm.
MIN_LOW_REACH = 0.24


class Panda:
    def __init__(self, client: int):
        self.c = client
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        self.body = pb.loadURDF(
            "franka_panda/panda.urdf", [0, 0, 0], useFixedBase=True, flags=pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES,
            physicsClientId=client,
        )
        for f in FINGERS:
            pb.changeDynamics(self.body, f, lateralFriction=1.5, spinningFriction=0.01, physicsClientId=client)
        self._target = np.zeros(7)

    # --- state ------------------------------------------------------------------------------------

    def joints(self) -> np.ndarray:
        return np.array([s[0] for s in pb.getJointStates(self.body, ARM, physicsClientId=self.c)])

    def joint_velocities(self) -> np.ndarray:
        return np.array([s[1] for s in pb.getJointStates(self.body, ARM, physicsClientId=self.c)])

    def width(self) -> float:
        return float(sum(s[0] for s in pb.getJointStates(self.body, FINGERS, physicsClientId=self.c)))

    def tool_pose(self) -> Pose:
        s = pb.getLinkState(self.body, TOOL_LINK, computeForwardKinematics=True, physicsClientId=self.c)
        return Pose.make(s[4], from_pybullet(s[5]))

    def hand_inertial_pose(self) -> Pose:
        """The hand link's centre-of-mass frame: the frame PyBullet expresses constraints in."""
        s = pb.getLinkState(self.body, HAND_LINK, computeForwardKinematics=True, physicsClientId=self.c)
        return Pose.make(s[0], from_pybullet(s[1]))

    def reset(self, q, width: float) -> None:
        """Set joints without dynamics (only when (re)building a scene, never during a motion)."""
        for i, v in zip(ARM, q):
            pb.resetJointState(self.body, i, float(v), physicsClientId=self.c)
        for f in FINGERS:
            pb.resetJointState(self.body, f, width / 2.0, physicsClientId=self.c)
        self.command(np.asarray(q, dtype=float))
        self.grip(width)

    # --- control ----------------------------------------------------------------------------------

    def ik(self, pose: Pose) -> np.ndarray:
        """Joint angles putting the tool at `pose`, seeded with the current joints (clipped to limits)."""
        sol = pb.calculateInverseKinematics(
            self.body, TOOL_LINK, list(pose.position), to_pybullet(pose.orientation),
            jointDamping=[0.01] * 9, maxNumIterations=100, residualThreshold=1e-6, physicsClientId=self.c,
        )
        return np.clip(np.array(sol[:7]), LOWER, UPPER)

    def solve(self, pose: Pose, seeds=()) -> np.ndarray:
        """IK by repeated resets: exact, but it moves the arm, so only for building scenes."""
        best, best_err = None, math.inf
        for seed in (self.joints(), *seeds):
            self.reset(seed, self.width())
            for _ in range(4):
                self.reset(self.ik(pose), self.width())
            err = self.tool_pose().distance(pose)[0]
            if err < best_err:
                best, best_err = self.joints(), err
        self.reset(best, self.width())
        return best

    def command(self, q: np.ndarray, qdot: np.ndarray | None = None) -> None:
        self._target = q
        pb.setJointMotorControlArray(
            self.body, ARM, pb.POSITION_CONTROL, targetPositions=list(q),
            targetVelocities=list(qdot if qdot is not None else np.zeros(7)), forces=FORCES,
            positionGains=[POSITION_GAIN] * 7, velocityGains=[VELOCITY_GAIN] * 7, physicsClientId=self.c,
        )

    def grip(self, width: float, force: float = FINGER_FORCE) -> None:
        half = float(np.clip(width, 0.0, MAX_WIDTH)) / 2.0
        pb.setJointMotorControlArray(
            self.body, FINGERS, pb.POSITION_CONTROL, targetPositions=[half, half], forces=[force, force],
            positionGains=[0.3, 0.3], physicsClientId=self.c,
        )

    @property
    def target(self) -> np.ndarray:
        return self._target


def canonical_gripper_yaw(yaw: float, azimuth: float) -> float:
    """Of the two tool yaws that grasp alike (the hand is symmetric under a half turn), the one that
    keeps joint 7 nearest the middle of its range for an arm pointing at `azimuth`."""
    centre = azimuth + TOOL_YAW_AT_ZERO
    k = round((centre - yaw) / math.pi)
    return yaw + k * math.pi
