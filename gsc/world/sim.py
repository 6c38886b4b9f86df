"""The PyBullet table world: builds bodies from a `Scene`, runs motion scripts with physics, reads back.

One `TableWorld` owns one PyBullet client (DIRECT, no window). Bodies are cached by their
geometry, so resetting to a new scene of the same objects only moves them.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pybullet as pb

from gsc.world import objects as O
from gsc.world.motion import Gripper, Move, MotionScript, Record
from gsc.world.poses import Pose, from_pybullet, to_pybullet
from gsc.world.robot import CONTROL_EVERY, FINGERS, HAND_LINK, MAX_JOINT_SPEED, Panda
from gsc.world.scene import GRIPPER_OPEN, HOME_JOINTS, WORLD_EXTENT, Grasp, Scene, SceneObject

HZ = 240
DT = 1.0 / HZ
SETTLE_S = 0.3
REACH_TOL = 0.01  # m: a move whose end the tool misses by more is "unreachable"
TRANSIT_TOL = 0.04
REST_CHECK_STEPS = 8
MAX_GRASP_OFFSET = 0.3  # a held object farther from the tool than this has been torn out of the grasp
FRICTION = {"box": 0.6, "hook": 0.4, "rack": 0.9, "table": 0.5}


class TableWorld:
    def __init__(self):
        self.c = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.c)
        pb.setPhysicsEngineParameter(fixedTimeStep=DT, numSolverIterations=40, physicsClientId=self.c)
        self.table = self._create(O.TABLE, "table", O.TABLE_SIZE, O.COLORS["table"], mass=0.0)
        pb.resetBasePositionAndOrientation(self.table, O.TABLE_CENTER, [0, 0, 0, 1], physicsClientId=self.c)
        self.floor = self._create("floor", "table", (10.0, 10.0, 0.1), (0.3, 0.3, 0.3, 1.0), mass=0.0)
        pb.resetBasePositionAndOrientation(self.floor, (0, 0, -0.9), [0, 0, 0, 1], physicsClientId=self.c)
        self.robot = Panda(self.c)
        for link in (-1, 0, 1):  # the base stands on the table
            pb.setCollisionFilterPair(self.robot.body, self.table, link, -1, 0, physicsClientId=self.c)
        self._pristine = pb.saveState(physicsClientId=self.c)  # robot, table and floor, nothing cached yet
        self._bodies: dict[str, tuple[tuple, int]] = {}  # name -> (geometry key, body id)
        self._names: dict[int, str] = {self.table: O.TABLE, self.floor: "floor", self.robot.body: "robot"}
        self._attach: int | None = None
        self._held: str | None = None
        self._template: list[SceneObject] = []
        self.lost: list[str] = []
        self._observer: Callable[["TableWorld"], None] | None = None
        self._observe_every = 8
        self.steps = 0

    def close(self) -> None:
        self.robot.close()
        if pb.isConnected(self.c):
            pb.disconnect(self.c)

    def __enter__(self) -> "TableWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- bodies -----------------------------------------------------------------------------------

    def _create(self, name: str, kind: str, size, color, mass: float) -> int:
        types, half, radii, lengths, pos, orn = [], [], [], [], [], []
        for part in O.parts(kind, size):
            if part.shape == "box":
                types.append(pb.GEOM_BOX)
                half.append([s / 2 for s in part.size])
                radii.append(0.0)
                lengths.append(0.0)
            else:
                types.append(pb.GEOM_CYLINDER)
                half.append([0.0, 0.0, 0.0])
                radii.append(part.size[0])
                lengths.append(part.size[2])
            pos.append(list(part.pose.position))
            orn.append(to_pybullet(part.pose.orientation))
        kw = dict(
            shapeTypes=types, halfExtents=half, radii=radii, lengths=lengths, physicsClientId=self.c,
        )
        col = pb.createCollisionShapeArray(collisionFramePositions=pos, collisionFrameOrientations=orn, **kw)
        vis = pb.createVisualShapeArray(
            visualFramePositions=pos, visualFrameOrientations=orn, rgbaColors=[list(color)] * len(types), **kw
        )
        body = pb.createMultiBody(mass, col, vis, physicsClientId=self.c)
        pb.changeDynamics(
            body, -1, lateralFriction=FRICTION.get(kind, 0.5), spinningFriction=0.001, rollingFriction=0.0001,
            physicsClientId=self.c,
        )
        return body

    def body(self, name: str) -> int:
        if name == O.TABLE:
            return self.table
        return self._bodies[name][1]

    def name_of(self, body: int) -> str:
        return self._names.get(body, f"body{body}")

    def _sync_bodies(self, scene: Scene) -> None:
        """Rebuild every object body: contact caches and solver warm starts from an earlier episode would
        otherwise make the same scene and action come out differently (same seed, same data)."""
        for name, (key, body) in list(self._bodies.items()):
            pb.removeBody(body, physicsClientId=self.c)
            del self._bodies[name]
            del self._names[body]
        pb.restoreState(self._pristine, physicsClientId=self.c)  # and the robot's cached solver state
        for name, o in {o.name: o for o in scene.objects}.items():
            if name not in self._bodies:
                body = self._create(name, o.kind, o.size, o.color, O.MASS[o.kind])
                pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=self.c)
                self._bodies[name] = (_geometry_key(o), body)
                self._names[body] = name

    # --- scene in, scene out ----------------------------------------------------------------------

    def reset(self, scene: Scene) -> None:
        """Make the simulation match `scene` (poses, robot, grasp); velocities are zeroed."""
        self._release()
        self._sync_bodies(scene)
        self._template = list(scene.objects)
        for o in scene.objects:
            self._set_pose(o.name, o.pose)
        if scene.joints is not None:
            self.robot.reset(scene.joints, scene.gripper)
        else:
            self.robot.reset(HOME_JOINTS, scene.gripper)
            self.robot.solve(scene.tool)
        if scene.grasp is not None:
            self._set_pose(scene.grasp.obj, self.robot.tool_pose() * scene.grasp.offset)
            self._attach_body(scene.grasp.obj)
        self._rest()

    def _rest(self) -> None:
        """Put objects that are at rest to sleep: a sleeping body costs nothing until something touches it.

        A few steps first, so that an object left hanging in the air has picked up speed and stays awake.
        """
        self.step(REST_CHECK_STEPS)
        for name, (_, body) in self._bodies.items():
            if name == self._held:
                continue
            v, w = pb.getBaseVelocity(body, physicsClientId=self.c)
            if np.linalg.norm(v) < 0.01 and np.linalg.norm(w) < 0.05:
                pb.changeDynamics(body, -1, activationState=pb.ACTIVATION_STATE_SLEEP, physicsClientId=self.c)

    def read(self) -> Scene:
        """The current world as a Scene. An object thrown out of the world (a physics blow-up) is
        clamped to its edge and named in `self.lost`."""
        objs = []
        self.lost = []
        for o in self._template:
            pos, orn = pb.getBasePositionAndOrientation(self.body(o.name), physicsClientId=self.c)
            inside = np.clip(pos, (-WORLD_EXTENT, -WORLD_EXTENT, -1.5), (WORLD_EXTENT, WORLD_EXTENT, 3.0))
            if not np.allclose(inside, pos):
                self.lost.append(o.name)
            objs.append(SceneObject(o.name, o.kind, o.size, Pose.make(inside, from_pybullet(orn)), o.color))
        tool = self.robot.tool_pose()
        grasp = None
        if self._held is not None:
            held = next(o for o in objs if o.name == self._held)
            offset = tool.inverse() * held.pose
            if np.linalg.norm(offset.position) > MAX_GRASP_OFFSET:  # torn out of the hand: it was dropped
                self._release()
            else:
                grasp = Grasp(self._held, offset)
        width = min(max(self.robot.width(), 0.0), GRIPPER_OPEN)
        return Scene(tuple(objs), tool, tuple(float(v) for v in self.robot.joints()), width, grasp)

    def _set_pose(self, name: str, pose: Pose) -> None:
        body = self.body(name)
        pb.resetBasePositionAndOrientation(body, list(pose.position), to_pybullet(pose.orientation), physicsClientId=self.c)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.c)

    def pose(self, name: str) -> Pose:
        pos, orn = pb.getBasePositionAndOrientation(self.body(name), physicsClientId=self.c)
        return Pose.make(pos, from_pybullet(orn))

    # --- grasp ------------------------------------------------------------------------------------

    def _attach_body(self, name: str) -> None:
        hand = self.robot.hand_inertial_pose()
        rel = hand.inverse() * self.pose(name)  # objects are built with their centre of mass at the origin
        self._attach = pb.createConstraint(
            self.robot.body, HAND_LINK, self.body(name), -1, pb.JOINT_FIXED, [0, 0, 0],
            parentFramePosition=list(rel.position), childFramePosition=[0, 0, 0],
            parentFrameOrientation=to_pybullet(rel.orientation), physicsClientId=self.c,
        )
        pb.changeConstraint(self._attach, maxForce=200.0, physicsClientId=self.c)
        self._hand_collides(name, False)  # the constraint holds it: finger contacts would only cost time
        pb.changeDynamics(self.body(name), -1, activationState=pb.ACTIVATION_STATE_WAKE_UP, physicsClientId=self.c)
        self._held = name

    def _release(self) -> None:
        if self._attach is not None:
            pb.removeConstraint(self._attach, physicsClientId=self.c)
            if self._held in self._bodies:
                self._hand_collides(self._held, True)
        self._attach, self._held = None, None

    def _hand_collides(self, name: str, enabled: bool) -> None:
        for link in (HAND_LINK, *FINGERS):
            pb.setCollisionFilterPair(self.robot.body, self.body(name), link, -1, int(enabled), physicsClientId=self.c)

    @property
    def held(self) -> str | None:
        return self._held

    # --- physics ----------------------------------------------------------------------------------

    def watch(self, observer: Callable[["TableWorld"], None] | None, every: int = 8) -> None:
        """Call `observer(world)` every `every` physics steps (None to stop): for animating a run live."""
        self._observer, self._observe_every = observer, max(1, every)

    def step(self, n: int = 1, record: Record | None = None, phase: str | None = None) -> None:
        for i in range(n):
            pb.stepSimulation(physicsClientId=self.c)
            self.steps += 1
            if record is not None and phase is not None and i % CONTROL_EVERY == 0:
                self._note_contacts(record, phase)
            if self._observer is not None and self.steps % self._observe_every == 0:
                self._observer(self)
        if record is not None:
            record.steps += n

    def settle(self, seconds: float = SETTLE_S) -> None:
        self.step(int(seconds * HZ))

    def _note_contacts(self, record: Record, phase: str) -> None:
        touched = record.contacts.setdefault(phase, set())
        points = record.points.setdefault(phase, {})
        movers = [self.robot.body] + ([self.body(self._held)] if self._held else [])
        for body in movers:
            for c in pb.getContactPoints(bodyA=body, physicsClientId=self.c):
                other = c[2]
                if other in movers or other == self.table:
                    continue
                name = self.name_of(other)
                touched.add(name)
                points.setdefault(name, tuple(float(v) for v in c[6]))

    # --- running a motion script -----------------------------------------------------------------

    def run(self, script: MotionScript) -> Record:
        record = Record()
        for cmd in script.commands:
            if isinstance(cmd, Move):
                self._move(cmd, record)
            elif cmd.action == "grasp":
                self._grasp(cmd, record)
            else:
                self._open(cmd.width, record)
        return record

    def _move(self, move: Move, record: Record) -> None:
        start = self.robot.tool_pose()
        goal = move.pose
        dist, ang = start.distance(goal)
        dt = CONTROL_EVERY * DT
        prev = self.robot.target
        for q in self._joint_path(start, goal, max(dist / move.velocity, ang / 2.0, 0.1)):
            self.robot.command(q, (q - prev) / dt)
            prev = q
            self.step(CONTROL_EVERY, record, move.phase)
        self.robot.command(prev)
        tol = TRANSIT_TOL if move.phase == "transit" else REACH_TOL
        for _ in range(int(0.5 * HZ / CONTROL_EVERY)):  # let the arm catch up with the last target
            err = self.robot.tool_pose().distance(goal)[0]
            if err < 0.003 and np.abs(self.robot.joint_velocities()).max() < 0.05:
                break
            self.step(CONTROL_EVERY, record, move.phase)
        err = self.robot.tool_pose().distance(goal)[0]
        if err > tol:
            record.missed.append((move.phase, err))

    def _joint_path(self, start: Pose, goal: Pose, duration: float) -> np.ndarray:
        """The joint targets, one per control tick, taking the tool along the line from `start` to
        `goal` in `duration` s with a smooth time scaling, slowed down where that would ask a joint
        to turn faster than `MAX_JOINT_SPEED` (such a tick's stretch of the line is cut into as many
        ticks as it takes). Near the shoulder's singularity (joints 1 and 3 in line) a few
        centimetres of the line can take a radian of joint 1, which the motors do not follow at
        speed: the tool left its line by 4.7 cm there (tests/test_world_robot.py)."""
        ticks = max(1, int(math.ceil(duration * HZ / CONTROL_EVERY)))
        along = np.array([_smooth(k / ticks) for k in range(ticks + 1)])  # how far along the line at each tick
        limit = MAX_JOINT_SPEED * CONTROL_EVERY * DT  # rad per tick
        for _ in range(3):
            path = self.robot.ik_path([_interpolate(start, goal, u) for u in along[1:]])
            steps = np.abs(np.diff(path, axis=0, prepend=self.robot.target[None])).max(1)  # (ticks,)
            if steps.max() <= limit:
                break
            cuts = np.ceil(steps / limit).astype(int)
            along = np.concatenate([[0.0]] + [np.linspace(a, b, n + 1)[1:] for a, b, n in zip(along[:-1], along[1:], cuts)])
        return path

    def _grasp(self, cmd: Gripper, record: Record) -> None:
        """Close the fingers until they stop, as the Franka hand does, and hold what both touch, but only
        where they stopped within the grasp's tolerances (`Gripper.holds`): a grasp the real hand would
        report failed fails here too."""
        self.robot.grip(0.0)
        self.step(int(0.3 * HZ), record, "grasp")
        width = self.robot.width()
        touching = [self._finger_contacts(f) for f in (9, 10)]
        both = touching[0] & touching[1]
        if width < 0.004:
            record.grasp_failure = "the fingers closed on nothing"
        elif not both:
            names = sorted({self.name_of(b) for b in touching[0] | touching[1]}) or ["nothing"]
            record.grasp_failure = f"the fingers do not both touch one object (touching {', '.join(names)})"
        else:
            body = sorted(both)[0]
            name = self.name_of(body)
            if name not in self._bodies or self._bodies[name][0][0] == "rack":
                record.grasp_failure = f"the fingers closed on {name}, which cannot be held"
            elif not cmd.holds(width):
                record.grasp_failure = (f"the fingers stopped {width * 100:.1f} cm apart on {name}, outside the "
                                        f"{(cmd.width - cmd.epsilon_inner) * 100:.1f}-{(cmd.width + cmd.epsilon_outer) * 100:.1f} cm the grasp expects")
            else:
                self.robot.grip(width, force=20.0)  # hold at the width they closed to: squeezing harder pushes it out
                self._attach_body(name)
                record.grasped = name

    def _finger_contacts(self, link: int) -> set[int]:
        return {
            c[2] for c in pb.getContactPoints(bodyA=self.robot.body, linkIndexA=link, physicsClientId=self.c)
            if c[2] not in (self.robot.body, self.table, self.floor)
        }

    def _open(self, width: float, record: Record) -> None:
        self._release()
        self.robot.grip(width)
        self.step(int(0.15 * HZ), record, "release")

    # --- checks used by the studio and the perturbation protocol -----------------------------------

    def penetrations(self, margin: float = 0.0, involving=None) -> list[tuple[str, str, float]]:
        """Pairs of bodies closer than `-margin` (interpenetrating), with the depth in m; with
        `involving` (object names), only the pairs with one of them in."""
        out = []
        bodies = [(n, b) for n, (_, b) in self._bodies.items()]
        others = bodies + [("robot", self.robot.body), (O.TABLE, self.table)]
        for i, (na, a) in enumerate(bodies):
            for nb, b in others[i + 1 :]:
                if involving is not None and na not in involving and nb not in involving:
                    continue
                pts = pb.getClosestPoints(a, b, distance=0.0, physicsClientId=self.c)
                depth = min((p[8] for p in pts), default=1.0)
                if depth < -margin:
                    out.append((na, nb, -depth))
        return out


def _geometry_key(o: SceneObject) -> tuple:
    return (o.kind, tuple(round(s, 6) for s in o.size), tuple(o.color))


def _smooth(s: float) -> float:
    """Quintic time scaling: zero velocity and acceleration at both ends."""
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _interpolate(a: Pose, b: Pose, s: float) -> Pose:
    qa, qb = np.asarray(a.orientation), np.asarray(b.orientation)
    if np.dot(qa, qb) < 0:
        qb = -qb
    q = qa + s * (qb - qa)  # normalised lerp: fine for the small rotations of one move
    return Pose.make(a.p + s * (b.p - a.p), q)
