"""Scenes that meet one primitive's preconditions, with varied content (1-4 boxes, hook, rack).

Used to measure primitive success and to collect each skill's training data. A variant names the
primitive and the kind of situation: `pick_box`, `pick_hook`, `place_table`, `place_rack`,
`pull`, `push`. Skills that start with something in the hand get it there physically: the
sampler runs a heuristic pick in the simulator first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.layout import SamplingError, sample_layout
from gsc.world.panda import canonical_gripper_yaw
from gsc.world.poses import Pose, top_down
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.sim import TableWorld
from gsc.world.symbolic import SymbolicState

VARIANTS = ("pick_box", "pick_hook", "place_table", "place_rack", "pull", "push")
SKILL_VARIANTS = {"pick": ("pick_box", "pick_hook"), "place": ("place_table", "place_rack"), "pull": ("pull",), "push": ("push",)}
BOXES = tuple(O.BOX_SIZES)
PICK_TRIES = 6
LAYOUT_TRIES = 50
START_X, START_Y = (0.30, 0.60), (-0.35, 0.35)  # where the robot waits at lift height when a skill starts
CORRIDOR_BACK = 0.45  # a hook stroke sweeps from this far inside the object ...
CORRIDOR_OUT = 0.25  # ... to this far beyond it, along the object's radial line,
CORRIDOR_HALF_WIDTH = {  # this wide on either side:
    "pull": P.NONBLOCKING_MARGIN,  # the head (a pull may turn the hook to keep the handle and hand off a bystander, as in the tasks)
    "push": 0.22,  # the head, the handle, the hand across it and a margin (a push goes square)
}


@dataclass(frozen=True)
class SkillScene:
    variant: str
    primitive: str
    args: tuple[str, ...]
    scene: Scene


def _layout(variant: str, rng: np.random.Generator) -> tuple[list[tuple[str, str]], list[str], tuple[str, ...], str | None]:
    """(objects with regions, atoms, skill arguments, object to pick first) for a variant."""
    boxes = [str(b) for b in rng.permutation(BOXES)[: rng.integers(1, 5)]]
    hook_is_subject = variant == "pick_hook" or (variant == "place_table" and rng.random() < 0.3)
    box_region = {"push": "front_of_rack", "pull": "pullable"}.get(variant, "workspace")
    target = None if hook_is_subject else boxes[0]
    others = boxes if target is None else boxes[1:]
    with_hook = hook_is_subject or variant in ("pull", "push") or rng.random() < 0.5
    with_rack = variant in ("place_rack", "push") or rng.random() < 0.5
    if variant in ("pull", "push"):
        rack_region = "rack_beyond"
    elif variant == "place_rack":
        rack_region = "rack_workspace"
    else:
        rack_region = str(rng.choice(["rack_workspace", "rack_beyond"]))

    objs: list[tuple[str, str]] = [("rack", rack_region)] if with_rack else []
    atoms: list[str] = ["inworkspace(rack)"] if with_rack and rack_region == "rack_workspace" else []
    if target is not None:
        objs.append((target, box_region))
    if variant == "push":
        atoms.append(f"infront({target}, rack)")
    if variant == "pull" and with_rack:
        atoms.append(f"nonblocking({target}, rack)")
    if with_hook:
        objs.append(("hook", "workspace"))
    other_regions = ["workspace", "workspace", "beyond"] + (["on_rack"] if rack_region == "rack_workspace" and with_rack else [])
    objs += [(b, str(rng.choice(other_regions))) for b in others]
    loaded = any(r == "on_rack" for _, r in objs)
    pushed = {target, "rack"} if variant == "push" else set()  # a box to be pushed sits close in front of the rack
    atoms += [f"free({n})" for n, r in objs if r != "on_rack" and not (n == "rack" and loaded) and n not in pushed]

    subject = "hook" if hook_is_subject else target
    args, held = {
        "pick_box": ((subject,), None),
        "pick_hook": (("hook",), None),
        "place_table": ((subject, O.TABLE), subject),
        "place_rack": ((subject, "rack"), subject),
        "pull": ((target, "hook"), "hook"),
        "push": ((target, "hook", "rack"), "hook"),
    }[variant]
    return objs, atoms, args, held


def sample_skill_scene(variant: str, world: TableWorld, rng: np.random.Generator) -> SkillScene:
    """A scene meeting the variant's preconditions, the object to be held already picked up."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)})")
    primitive = variant.split("_")[0]
    for _ in range(LAYOUT_TRIES):
        objs, atoms, args, held = _layout(variant, rng)
        try:
            scene = sample_layout(objs, atoms, rng, label=f"{variant} scene")
        except SamplingError:
            continue
        if primitive in ("pull", "push") and not _corridor_clear(scene, args, CORRIDOR_HALF_WIDTH[primitive]):
            continue
        scene = scene.replace(tool=_start_pose(rng), joints=None)  # mid-task skills start wherever the last one ended
        if held is not None:
            scene = _pick_up(world, scene, held, rng)
            if scene is None:
                continue
        prim = PRIMITIVES[primitive]
        if prim.symbolic_check(SymbolicState.of(scene), args) or prim.precondition(scene, args):
            continue
        return SkillScene(variant, primitive, args, scene)
    raise SamplingError(f"could not make a {variant} scene in {LAYOUT_TRIES} layouts")


def _start_pose(rng: np.random.Generator) -> Pose:
    """The tool at lift height above a random spot of the workspace, pointing down."""
    x, y = rng.uniform(*START_X), rng.uniform(*START_Y)
    return Pose.make((x, y, O.LIFT_Z), top_down(canonical_gripper_yaw(rng.uniform(-math.pi, math.pi), math.atan2(y, x))))


def _corridor_clear(scene: Scene, args, half_width: float) -> bool:
    """No bystander lies in the strip the hook sweeps along the object's radial line."""
    target = scene.get(args[0])
    r = P.radius(target)
    u = np.array(target.pose.position[:2]) / r
    a, b = u * max(r - CORRIDOR_BACK, 0.0), u * (r + CORRIDOR_OUT)
    for o in scene.objects:
        if o.name in args or (scene.has("rack") and P.on(scene, o.name, "rack")):
            continue
        if P.distance_to_segment(o, a, b) < half_width:
            return False
    return True


def _pick_up(world: TableWorld, scene: Scene, obj: str, rng: np.random.Generator) -> Scene | None:
    pick = PRIMITIVES["pick"]
    for i in range(PICK_TRIES):
        params = pick.heuristic(scene, (obj,), rng) if i == 0 else pick.sample(scene, (obj,), rng, uniform=False)
        out = pick.execute(world, scene, (obj,), params)
        if out.success:
            return out.scene
    return None
