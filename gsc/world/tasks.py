"""The paper's ten evaluation tasks, as data, and a seeded scene sampler.

Each task names its objects with the region each is drawn from, the predicates a sampled scene
must satisfy (rejection sampling draws until they all hold), the skeleton, and the goal
predicates that decide success after execution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gsc.world import footprint as F
from gsc.world import objects as O
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.scene import Scene, SceneObject, make_object, resting_pose
from gsc.world.skeleton import Skeleton, parse


@dataclass(frozen=True)
class Task:
    name: str
    description: str
    objects: tuple[tuple[str, str], ...]  # (object, region), placed in this order
    initial: tuple[str, ...]
    skeleton: tuple[str, ...]
    goal: tuple[str, ...]

    @property
    def steps(self) -> Skeleton:
        return parse(self.skeleton)


def _free(*names: str) -> tuple[str, ...]:
    return tuple(f"free({n})" for n in names)


def _pick_place(obj: str, target: str) -> tuple[str, str]:
    return (f"pick({obj})", f"place({obj}, {target})")


TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task(
            "hook_reach/1",
            "A box beyond the workspace and a hook in it: pull the box in with the hook, then pick the box.",
            (("hook", "workspace"), ("yellow_box", "beyond")),
            ("beyondworkspace(yellow_box)", "inworkspace(hook)", *_free("hook", "yellow_box")),
            ("pick(hook)", "pull(yellow_box, hook)", "place(hook, table)", "pick(yellow_box)"),
            ("inhand(yellow_box)",),
        ),
        Task(
            "hook_reach/2",
            "The yellow box beyond the workspace, the blue box, hook and an empty rack in it: pull yellow in and put it on the rack.",
            (("rack", "rack_workspace"), ("hook", "workspace"), ("blue_box", "workspace"), ("yellow_box", "beyond")),
            (
                "beyondworkspace(yellow_box)", "inworkspace(blue_box)", "inworkspace(hook)", "inworkspace(rack)",
                "nonblocking(yellow_box, rack)", *_free("hook", "yellow_box", "blue_box", "rack"),
            ),
            ("pick(hook)", "pull(yellow_box, hook)", "place(hook, table)", *_pick_place("yellow_box", "rack")),
            ("on(yellow_box, rack)",),
        ),
        Task(
            "hook_reach/3",
            "The red box beyond the workspace; the rack already holds yellow and blue: pull red in and add it to the rack without disturbing them.",
            (
                ("rack", "rack_workspace"), ("yellow_box", "on_rack"), ("blue_box", "on_rack"), ("hook", "workspace"),
                ("red_box", "beyond"),
            ),
            (
                "beyondworkspace(red_box)", "inworkspace(hook)", "inworkspace(rack)", "on(yellow_box, rack)",
                "on(blue_box, rack)", "nonblocking(red_box, rack)", *_free("hook", "red_box"),
            ),
            ("pick(hook)", "pull(red_box, hook)", "place(hook, table)", *_pick_place("red_box", "rack")),
            ("on(red_box, rack)", "on(yellow_box, rack)", "on(blue_box, rack)"),
        ),
        Task(
            "constrained_packing/1",
            "Three boxes in the workspace and the blue box already on the rack: put all three on the rack too.",
            (("rack", "rack_workspace"), ("blue_box", "on_rack"), ("red_box", "workspace"), ("yellow_box", "workspace"), ("cyan_box", "workspace")),
            ("on(blue_box, rack)", "inworkspace(rack)", *_free("red_box", "yellow_box", "cyan_box")),
            (*_pick_place("red_box", "rack"), *_pick_place("yellow_box", "rack"), *_pick_place("cyan_box", "rack")),
            ("on(blue_box, rack)", "on(red_box, rack)", "on(yellow_box, rack)", "on(cyan_box, rack)"),
        ),
        Task(
            "constrained_packing/2",
            "Three boxes in the workspace and an empty rack: put all three on the rack.",
            (("rack", "rack_workspace"), ("red_box", "workspace"), ("yellow_box", "workspace"), ("cyan_box", "workspace")),
            ("inworkspace(rack)", *_free("rack", "red_box", "yellow_box", "cyan_box")),
            (*_pick_place("red_box", "rack"), *_pick_place("yellow_box", "rack"), *_pick_place("cyan_box", "rack")),
            ("on(red_box, rack)", "on(yellow_box, rack)", "on(cyan_box, rack)"),
        ),
        Task(
            "constrained_packing/3",
            "Four boxes in the workspace and an empty rack: put all four on the rack.",
            (
                ("rack", "rack_workspace"), ("blue_box", "workspace"), ("red_box", "workspace"), ("yellow_box", "workspace"),
                ("cyan_box", "workspace"),
            ),
            ("inworkspace(rack)", *_free("rack", "blue_box", "red_box", "yellow_box", "cyan_box")),
            (
                *_pick_place("blue_box", "rack"), *_pick_place("red_box", "rack"), *_pick_place("yellow_box", "rack"),
                *_pick_place("cyan_box", "rack"),
            ),
            ("on(blue_box, rack)", "on(red_box, rack)", "on(yellow_box, rack)", "on(cyan_box, rack)"),
        ),
        Task(
            "rearrangement_push/1",
            "A box and the hook in the workspace, the rack beyond it: place the box where the hook can push it under the rack.",
            (("rack", "rack_beyond"), ("hook", "workspace"), ("yellow_box", "workspace")),
            ("beyondworkspace(rack)", "inworkspace(yellow_box)", "inworkspace(hook)", *_free("rack", "hook", "yellow_box")),
            (*_pick_place("yellow_box", "table"), "pick(hook)", "push(yellow_box, hook, rack)"),
            ("under(yellow_box, rack)",),
        ),
        Task(
            "rearrangement_push/2",
            "Three boxes and the hook in the workspace, the rack beyond: move the hook and the cyan box, then push yellow under the rack.",
            (("rack", "rack_beyond"), ("hook", "workspace"), ("cyan_box", "workspace"), ("yellow_box", "workspace"), ("red_box", "workspace")),
            (
                "beyondworkspace(rack)", "inworkspace(hook)", "inworkspace(cyan_box)", "inworkspace(yellow_box)",
                *_free("rack", "hook", "cyan_box", "yellow_box", "red_box"),
            ),
            (*_pick_place("hook", "table"), *_pick_place("cyan_box", "table"), "pick(hook)", "push(yellow_box, hook, rack)"),
            ("under(yellow_box, rack)",),
        ),
        Task(
            "rearrangement_push/3",
            "Four boxes and the hook in the workspace, the rack beyond: move red, yellow and cyan, then push blue under the rack.",
            (
                ("rack", "rack_beyond"), ("hook", "workspace"), ("blue_box", "workspace"), ("red_box", "workspace"),
                ("yellow_box", "workspace"), ("cyan_box", "workspace"),
            ),
            (
                "beyondworkspace(rack)", "inworkspace(hook)", "inworkspace(blue_box)", "inworkspace(red_box)",
                "inworkspace(yellow_box)", "inworkspace(cyan_box)",
                *_free("rack", "hook", "blue_box", "red_box", "yellow_box", "cyan_box"),
            ),
            (
                *_pick_place("red_box", "table"), *_pick_place("yellow_box", "table"), *_pick_place("cyan_box", "table"),
                "pick(hook)", "push(blue_box, hook, rack)",
            ),
            ("under(blue_box, rack)",),
        ),
        Task(
            "rearrangement_push/4",
            "A box beyond the workspace, the hook in it, the rack beyond: pull the box in, place it, then push it under the rack.",
            (("rack", "rack_beyond"), ("hook", "workspace"), ("yellow_box", "beyond")),
            (
                "beyondworkspace(rack)", "beyondworkspace(yellow_box)", "inworkspace(hook)", "nonblocking(yellow_box, rack)",
                *_free("rack", "hook", "yellow_box"),
            ),
            (
                "pick(hook)", "pull(yellow_box, hook)", "place(hook, table)", *_pick_place("yellow_box", "table"),
                "pick(hook)", "push(yellow_box, hook, rack)",
            ),
            ("under(yellow_box, rack)",),
        ),
    )
}


def get(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r} (known: {', '.join(TASKS)})") from None


# --- scene sampling -------------------------------------------------------------------------------

WORKSPACE_BOX = ((0.40, 0.68), (-0.42, 0.42))  # where in-workspace objects are drawn (x, y) ...
WORKSPACE_DRAW_RADIUS = 0.68  # ... inside this radius
BEYOND_RADIUS = (0.71, 0.77)
BEYOND_AZIMUTH = (-0.5, 0.5)
RACK_WORKSPACE = ((0.46, 0.58), (-0.30, 0.30))
RACK_BEYOND_RADIUS = (0.76, 0.80)
RACK_BEYOND_AZIMUTH = (-0.4, 0.4)
ON_RACK_MARGIN = 0.015
GAP = {"box": 0.05, "hook": 0.05, "rack": 0.10}
OBJECT_TRIES = 60
SCENE_TRIES = 500


class SamplingError(RuntimeError):
    pass


def _draw(region: str, name: str, placed: list[SceneObject], rng: np.random.Generator) -> SceneObject:
    kind, size = O.catalogue_kind(name), O.catalogue_size(name)
    if region == "workspace":
        (x0, x1), (y0, y1) = WORKSPACE_BOX
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        while math.hypot(x, y) >= WORKSPACE_DRAW_RADIUS:
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        yaw = rng.uniform(-math.pi / 2, math.pi / 2)
        return make_object(name, resting_pose(kind, size, x, y, yaw))
    if region == "beyond":
        r, a = rng.uniform(*BEYOND_RADIUS), rng.uniform(*BEYOND_AZIMUTH)
        return make_object(name, resting_pose(kind, size, r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi / 2, math.pi / 2)))
    if region in ("rack_workspace", "rack_beyond"):
        if region == "rack_workspace":
            (x0, x1), (y0, y1) = RACK_WORKSPACE
            x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        else:
            r, a = rng.uniform(*RACK_BEYOND_RADIUS), rng.uniform(*RACK_BEYOND_AZIMUTH)
            x, y = r * math.cos(a), r * math.sin(a)
        yaw = math.atan2(y, x) + rng.normal(0.0, 0.05)  # the long side faces the robot
        return make_object(name, resting_pose(kind, size, x, y, yaw))
    if region == "on_rack":
        rack = next(o for o in placed if o.kind == "rack")
        hx = O.RACK_SIZE[0] / 2 - size[0] / 2 - ON_RACK_MARGIN
        hy = O.RACK_SIZE[1] / 2 - size[1] / 2 - ON_RACK_MARGIN
        local = (rng.uniform(-hx, hx), rng.uniform(-hy, hy), 0.0)
        xy = Pose.from_xyz_yaw(*rack.pose.position[:2], 0.0, rack.pose.yaw).transform(local)
        yaw = rack.pose.yaw + rng.normal(0.0, 0.1)
        return make_object(name, resting_pose(kind, size, xy[0], xy[1], yaw, support_z=rack.pose.position[2]))
    raise ValueError(f"unknown region {region!r}")


def _clear(new: SceneObject, region: str, placed: list[SceneObject]) -> bool:
    fp = P.footprint(new)
    table = F.Rect((O.TABLE_CENTER[0], O.TABLE_CENTER[1]), (O.TABLE_SIZE[0] / 2 - 0.02, O.TABLE_SIZE[1] / 2 - 0.02))
    if not all(table.contains(c) for c in fp.corners()):
        return False
    if F.closer_than(fp, F.Rect((0.0, 0.0), (O.ROBOT_BASE_RADIUS, O.ROBOT_BASE_RADIUS)), 0.05):
        return False
    for o in placed:
        stacked = region == "on_rack" and o.kind == "rack"
        if stacked:
            continue
        if region == "on_rack" and P.bottom_z(o) > 0.1:  # another box on the rack
            gap = 0.02
        else:
            gap = max(GAP[new.kind], GAP[o.kind])
        if F.closer_than(fp, P.footprint(o), gap):
            return False
    return True


def _atoms_over(atoms, names: set[str]) -> list[str]:
    """The atoms that mention only objects in `names` (checked as soon as those are placed)."""
    return [a for a in atoms if set(P.parse(a)[2]) <= names]


def sample_scene(task: Task | str, seed: int) -> Scene:
    """A scene for the task drawn with `seed`, meeting all its initial predicates (rejection sampling)."""
    task = get(task) if isinstance(task, str) else task
    rng = np.random.default_rng(seed)
    for _ in range(SCENE_TRIES):
        placed: list[SceneObject] = []
        for name, region in task.objects:
            atoms = _atoms_over(task.initial, {o.name for o in placed} | {name, O.TABLE})
            for _ in range(OBJECT_TRIES):
                o = _draw(region, name, placed, rng)
                if _clear(o, region, placed) and not P.failing(Scene((*placed, o)), atoms):
                    placed.append(o)
                    break
            else:
                break
        if len(placed) < len(task.objects):
            continue
        scene = Scene(tuple(placed))
        if not P.failing(scene, task.initial):
            return scene
    raise SamplingError(f"no scene for {task.name} met {list(task.initial)} in {SCENE_TRIES} tries (seed {seed})")
