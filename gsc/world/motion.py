"""Motion scripts: what a primitive compiles its parameters into, and the record of running one.

A script is a list of tool-point moves (straight lines in Cartesian space) and gripper
commands. The simulation executes it with physics; the robot executor sends the same script to
a real arm, so what is simulated is what is sent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gsc.world.poses import Pose

# Phases say what a move is for; the simulator watches contacts by phase and the robot executor
# may slow down the ones that touch things.
TRANSIT = "transit"  # through free space at lift height
APPROACH = "approach"  # down towards a grasp or a placement
STROKE = "stroke"  # a tool motion in contact (pull, push)
RETREAT = "retreat"  # back up to lift height
PHASES = (TRANSIT, APPROACH, STROKE, RETREAT)

SPEED = {TRANSIT: 1.0, APPROACH: 0.5, STROKE: 0.3, RETREAT: 0.6}  # m/s of the tool point


@dataclass(frozen=True)
class Move:
    """Move the tool point in a straight line to `pose` (world frame)."""

    pose: Pose
    phase: str
    speed: float = 0.0  # m/s; 0 means the phase's default

    @property
    def velocity(self) -> float:
        return self.speed or SPEED[self.phase]


GRASP_EPSILON = 0.005  # m: franky's default tolerance of a grasp's width, either way


@dataclass(frozen=True)
class Gripper:
    """Open the fingers to `width`, or close them on a part expected to be `width` wide. The grasp holds when
    the fingers stop within (width - epsilon_inner, width + epsilon_outer): the tolerances franky's
    Gripper.grasp takes, which the simulator's hand honours too."""

    action: str  # "open" | "grasp"
    width: float
    epsilon_inner: float = GRASP_EPSILON
    epsilon_outer: float = GRASP_EPSILON

    def holds(self, closed: float) -> bool:
        """Whether fingers that stopped `closed` m apart hold what this grasp asked for."""
        return self.width - self.epsilon_inner < closed < self.width + self.epsilon_outer


Command = Move | Gripper


@dataclass(frozen=True)
class MotionScript:
    primitive: str
    args: tuple[str, ...]
    commands: tuple[Command, ...]

    def moves(self) -> list[Move]:
        return [c for c in self.commands if isinstance(c, Move)]

    def to_json(self) -> dict:
        out = []
        for c in self.commands:
            if isinstance(c, Move):
                out.append({"move": c.pose.to_json(), "phase": c.phase, "speed": c.velocity})
            elif c.action == "grasp":
                out.append({"gripper": c.action, "width": c.width, "epsilon_inner": c.epsilon_inner, "epsilon_outer": c.epsilon_outer})
            else:
                out.append({"gripper": c.action, "width": c.width})
        return {"primitive": self.primitive, "args": list(self.args), "commands": out}

    @staticmethod
    def from_json(data: dict) -> "MotionScript":
        try:
            cmds: list[Command] = []
            for i, c in enumerate(data["commands"]):
                if "move" in c:
                    if c["phase"] not in PHASES:
                        raise ValueError(f"commands[{i}].phase: {c['phase']!r} is not one of {PHASES}")
                    pose = Pose.make(c["move"]["position"], c["move"]["orientation"])
                    cmds.append(Move(pose, c["phase"], float(c["speed"])))
                elif c.get("gripper") in ("open", "grasp"):
                    cmds.append(Gripper(c["gripper"], float(c["width"]), float(c.get("epsilon_inner", GRASP_EPSILON)),
                                        float(c.get("epsilon_outer", GRASP_EPSILON))))
                else:
                    raise ValueError(f"commands[{i}]: neither a move nor a gripper command: {c!r}")
            return MotionScript(str(data["primitive"]), tuple(data["args"]), tuple(cmds))
        except (KeyError, TypeError) as e:
            raise ValueError(f"malformed motion script: missing or bad field {e}") from None


@dataclass
class Record:
    """What happened while a script ran: the contacts of the robot and its load, by phase."""

    contacts: dict[str, set[str]] = field(default_factory=dict)  # phase -> names touched
    points: dict[str, dict[str, tuple[float, float, float]]] = field(default_factory=dict)  # phase -> name -> first contact (world)
    grasped: str | None = None  # what the last grasp command caught
    grasp_failure: str | None = None
    missed: list[tuple[str, float]] = field(default_factory=list)  # (phase, tool error in m) of moves that fell short
    steps: int = 0

    def touched(self, phase: str) -> set[str]:
        return self.contacts.get(phase, set())

    def point(self, phase: str, name: str) -> tuple[float, float, float] | None:
        """Where the robot or its load first touched `name` in `phase` (on `name`'s surface), if it did."""
        return self.points.get(phase, {}).get(name)
