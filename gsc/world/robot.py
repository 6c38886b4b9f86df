"""The Franka Panda in PyBullet: joint position motors driven by damped least-squares IK.

Controller (documented choice): every motion is a straight line of the tool point
(`panda_grasptarget`, 0.105 m beyond the hand) in Cartesian space with a smooth time scaling.
Every `CONTROL_EVERY` physics steps the pose on the line is turned into joint targets by
PyBullet's damped least-squares IK seeded with the joints commanded last, and the joint
position motors (with the URDF's force limits and a velocity feed-forward) track them while
physics is stepped. Nothing is teleported: contact with the table or objects stops the arm.

The IK runs on a copy of the arm in a physics client of its own, so that it can start from the
last target rather than from where the real arm is: each point of the line is then solved next to
the one before, and the line becomes one continuous joint path; where that path would turn a joint
faster than `MAX_JOINT_SPEED`, its stretch of the line is taken more slowly (`TableWorld`). Started
from the arm's actual joints, which lag behind their targets, the IK lets the arm's redundancy swing
where joints 1 and 3 come into line (joint 2 near zero) and the tool leaves its line; solved from the
last target, the path is exact but can ask a joint for more speed than its motor gives, hence the
slowing (docs/history.md has the case that showed both).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pybullet_data

from gsc.world.panda import MAX_WIDTH
from gsc.world.poses import Pose, from_pybullet, to_pybullet

ARM = tuple(range(7))
FINGERS = (9, 10)
HAND_LINK = 8
TOOL_LINK = 11
LOWER = np.array([-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671])
UPPER = np.array([2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671])
FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
FINGER_FORCE = 40.0
MAX_JOINT_SPEED = 1.0  # rad/s: where a move's joint path asks more of a joint, that stretch is taken more slowly
CONTROL_EVERY = 2
POSITION_GAIN = 1.0  # PyBullet's position-motor gains; softer gains let the tool lag by centimetres
VELOCITY_GAIN = 1.0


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
        self._solver: Panda | None = None  # the copy of the arm that `ik_path` solves on, made when first asked

    def close(self) -> None:
        """Disconnect the IK's copy of the arm (the arm itself goes with its world's client)."""
        if self._solver is not None and pb.isConnected(self._solver.c):
            pb.disconnect(self._solver.c)
        self._solver = None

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

    def ik_path(self, poses) -> np.ndarray:
        """Joint angles (len(poses), 7) putting the tool at each pose in turn, each solved from the one
        before and the first from the joints commanded last (clipped to limits), on the copy of the
        arm: nothing here moves."""
        if self._solver is None:
            self._solver = Panda(pb.connect(pb.DIRECT))
        q, path = self._target, []
        for pose in poses:
            self._solver.reset(q, 0.0)
            q = self._solver.ik_from_here(pose)
            path.append(q)
        return np.array(path).reshape(-1, 7)

    def ik_from_here(self, pose: Pose) -> np.ndarray:
        """Joint angles putting the tool at `pose`, seeded with this arm's own joints (clipped to limits)."""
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
                self.reset(self.ik_from_here(pose), self.width())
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
