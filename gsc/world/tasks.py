"""The paper's ten evaluation tasks, as data, and a seeded scene sampler.

Each task names its objects with the region each is drawn from, the predicates a sampled scene
must satisfy (rejection sampling draws until they all hold), the skeleton, and the goal
predicates that decide success after execution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gsc.world.layout import sample_layout
from gsc.world.scene import Scene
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
            (("yellow_box", "beyond"), ("rack", "rack_workspace"), ("hook", "workspace"), ("blue_box", "workspace")),
            (
                "beyondworkspace(yellow_box)", "inworkspace(blue_box)", "inworkspace(hook)", "inworkspace(rack)",
                "nonblocking(yellow_box, rack)", "nonblocking(yellow_box, blue_box)",
                *_free("hook", "yellow_box", "blue_box", "rack"),
            ),
            ("pick(hook)", "pull(yellow_box, hook)", "place(hook, table)", *_pick_place("yellow_box", "rack")),
            ("on(yellow_box, rack)",),
        ),
        Task(
            "hook_reach/3",
            "The red box beyond the workspace; the rack already holds yellow and blue: pull red in and add it to the rack without disturbing them.",
            (
                ("red_box", "beyond"), ("rack", "rack_workspace"), ("yellow_box", "on_rack"), ("blue_box", "on_rack"),
                ("hook", "workspace"),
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
            "Three boxes and the hook in the workspace, yellow in front of the rack beyond it, red out of its way: move the hook and the cyan box, then push yellow under the rack.",
            (("rack", "rack_beyond"), ("yellow_box", "front_of_rack"), ("hook", "workspace"), ("cyan_box", "workspace"), ("red_box", "workspace")),
            (
                "beyondworkspace(rack)", "inworkspace(hook)", "inworkspace(cyan_box)", "inworkspace(yellow_box)",
                "infront(yellow_box, rack)", "nonblocking(yellow_box, red_box)",
                *_free("hook", "cyan_box", "red_box"),
            ),
            (*_pick_place("hook", "table"), *_pick_place("cyan_box", "table"), "pick(hook)", "push(yellow_box, hook, rack)"),
            ("under(yellow_box, rack)",),
        ),
        Task(
            "rearrangement_push/3",
            "Four boxes and the hook in the workspace, blue in front of the rack beyond it: move red, yellow and cyan, then push blue under the rack.",
            (
                ("rack", "rack_beyond"), ("blue_box", "front_of_rack"), ("hook", "workspace"), ("red_box", "workspace"),
                ("yellow_box", "workspace"), ("cyan_box", "workspace"),
            ),
            (
                "beyondworkspace(rack)", "inworkspace(hook)", "inworkspace(blue_box)", "inworkspace(red_box)",
                "infront(blue_box, rack)",
                "inworkspace(yellow_box)", "inworkspace(cyan_box)",
                *_free("hook", "red_box", "yellow_box", "cyan_box"),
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
            (("yellow_box", "beyond"), ("rack", "rack_beyond"), ("hook", "workspace")),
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


def sample_scene(task: Task | str, seed: int) -> Scene:
    """A scene for the task drawn with `seed`, meeting all its initial predicates (rejection sampling)."""
    task = get(task) if isinstance(task, str) else task
    return sample_layout(task.objects, task.initial, np.random.default_rng(seed), label=f"scene for {task.name} (seed {seed})")
