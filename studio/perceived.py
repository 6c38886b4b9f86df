"""What a Look says about sending a plan: per object of the plan's start scene, seen where the plan has
it (and how far off), moved, not seen, or on a support the image cannot tell; and whether Send may go.

Pure: a `gsc.perception.reconstruct.Observation` and the planned `Scene` in, a `Verdict` out. The Robot
panel shows its lines and holds Send to robot back until `may_send` (studio.look).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gsc.world.poses import wrap_angle
from gsc.world.scene import Scene

if TYPE_CHECKING:
    from gsc.perception.reconstruct import Observation

MOVED_M = 0.02  # an object seen farther than this from its planned pose has moved: re-plan
MOVED_YAW = math.radians(5.0)  # ... or turned more than this about z

OK = ("seen", "held")  # the statuses that let Send go
MARK = {"seen": "✓", "held": "✓", "moved": "✗", "missing": "✗", "ambiguous": "✗", "extra": "✗"}


@dataclass(frozen=True)
class Offset:
    """A perceived pose minus the planned one: metres in the world frame, yaw in radians."""

    dx: float
    dy: float
    dz: float
    dyaw: float

    @property
    def distance(self) -> float:
        return float(math.sqrt(self.dx ** 2 + self.dy ** 2 + self.dz ** 2))

    def text(self) -> str:
        return (f"{_cm(self.distance):.1f} cm from the plan's pose (x {_cm(self.dx):+.1f}, y {_cm(self.dy):+.1f}, "
                f"z {_cm(self.dz):+.1f} cm; yaw {round(math.degrees(self.dyaw), 1) + 0.0:+.1f}°)")


def _cm(metres: float) -> float:
    return round(metres * 100, 1) + 0.0  # (no "-0.0")


@dataclass(frozen=True)
class ObjectCheck:
    name: str
    status: str  # "seen", "held", "moved", "missing", "ambiguous" or "extra" (seen, not in the plan's scene)
    why: str = ""  # the observation's reason (missing, ambiguous), or where an extra object is
    offset: Offset | None = None  # seen and moved objects
    assumed: str = ""  # how its support was assumed, when the image does not show it

    @property
    def ok(self) -> bool:
        return self.status in OK

    def line(self) -> str:
        head = f"{MARK[self.status]} `{self.name}` "
        body = {
            "seen": lambda: f"seen, {self.offset.text()}",
            "held": lambda: "in the hand: taken from the robot, not the camera",
            "moved": lambda: f"**MOVED** {self.offset.text()}: re-plan from the perceived scene",
            "missing": lambda: f"**NOT SEEN**: {self.why}",
            "ambiguous": lambda: f"**SUPPORT UNKNOWN**: {self.why}",
            "extra": lambda: f"**NOT IN THE PLAN'S SCENE**, seen {self.why}: re-plan from the perceived scene",
        }[self.status]()
        return head + body + (f" (assumed: {self.assumed})" if self.assumed else "")


@dataclass(frozen=True)
class Verdict:
    checks: tuple[ObjectCheck, ...]
    notes: tuple[str, ...] = ()  # the observation's problems and unknown tags: shown, not blocking

    @property
    def may_send(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def complete(self) -> bool:
        """Every object of the plan's scene was seen (or is held): the perceived scene can stand in for it."""
        return not any(c.status in ("missing", "ambiguous") for c in self.checks)

    def named(self, status: str) -> list[str]:
        return [c.name for c in self.checks if c.status == status]

    def reason(self) -> str | None:
        """Why Send to robot waits (None: it may go)."""
        parts = [f"{label}: {', '.join(names)}" for label, names in (
            ("not seen", self.named("missing")), ("support unknown", self.named("ambiguous")),
            ("moved", self.named("moved")), ("not in the plan's scene", self.named("extra"))) if names]
        if not parts:
            return None
        hint = "; re-plan from the perceived scene" if self.named("moved") or self.named("extra") else ""
        return "; ".join(parts) + hint

    def markdown(self) -> str:
        lines = [c.line() for c in self.checks] + [f"- {n}" for n in self.notes]
        return "\n\n".join(lines)


def offset(seen, planned) -> Offset:
    d = np.subtract(seen.position, planned.position)
    return Offset(float(d[0]), float(d[1]), float(d[2]), wrap_angle(seen.yaw - planned.yaw))


def judge(obs: "Observation", planned: Scene, moved_m: float = MOVED_M, moved_yaw: float = MOVED_YAW) -> Verdict:
    """Each object of `planned` (the plan's start scene) against what `obs` saw of it, then the objects
    seen that `planned` lacks."""
    checks = []
    for o in planned.objects:
        assumed = obs.assumed.get(o.name, "")
        if o.name == planned.held:
            checks.append(ObjectCheck(o.name, "held"))
        elif o.name in obs.seen:
            off = offset(obs.seen[o.name].pose, o.pose)
            moved = off.distance > moved_m or abs(off.dyaw) > moved_yaw
            checks.append(ObjectCheck(o.name, "moved" if moved else "seen", offset=off, assumed=assumed))
        elif o.name in obs.ambiguous:
            checks.append(ObjectCheck(o.name, "ambiguous", obs.ambiguous[o.name]))
        else:
            checks.append(ObjectCheck(o.name, "missing", obs.missing.get(o.name, "not in the image")))
    for name, s in obs.seen.items():
        if not planned.has(name):
            x, y, z = s.pose.position
            checks.append(ObjectCheck(name, "extra", f"at ({x:.2f}, {y:.2f}, {z:.2f}) m on the {s.support}"))
    checks += [ObjectCheck(name, "ambiguous", why) for name, why in obs.ambiguous.items() if not planned.has(name)]
    notes = [*obs.problems, *(f"tag {i} is not in the tag map" for i in obs.unknown)]
    return Verdict(tuple(checks), tuple(notes))
