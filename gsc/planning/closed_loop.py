"""Closed loop: execute a step, monitor, and re-plan the rest of the skeleton when needed.

After every step the monitor looks at what a robot could know: the observed scene (here the
simulator's, on hardware perception's), Q(s, s') of the step just run on the observed states,
the skeleton's symbolic preconditions from the observed scene, and how far every object is from
where the plan predicted it. It re-plans

- the rest of the skeleton from the current state, when the step failed (Q below `q_threshold`)
  or the world moved away from the prediction (an object more than `drift` from it: a
  perturbation); a step Q doubts is run again only where the world does not show it done, i.e.
  where the skeleton's next step cannot run (Q is a learned judge: a second pull of a box already
  in reach drags it towards the base, where nothing can pick it);
- from an earlier skill, when the rest of the skeleton is no longer valid from here (a
  precondition was lost, e.g. a box knocked out of reach), or when the last step is done and the
  goal does not hold: the latest step from which the skeleton validates again.

Before it re-plans it checks the task's goal on the observed scene: a goal that already holds (a
push's box knocked under the rack before the push) ends the run, a success, with nothing left to do.
When its `max_replans` are spent, the monitor stops re-planning and the run goes on with the plan
it has, open loop, as the baseline would (a false alarm then costs nothing); it stops early only
when no step of the skeleton can run from where the world is.

Two baselines do not re-plan: *open* loop runs the first plan's actions, each grounded in the
scene as it is when the step starts (its parameters are relative to the objects it acts on), and
*blind* replays the motions those actions made in a rehearsal of the plan in the undisturbed world
(`rehearse`), as a robot that does not look again after planning would.

`observe` (the scene after each step) and `perturb` (applied to the world after a given step, for
the perturbation protocol) are arguments, so the same loop serves the simulator and hardware.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from gsc.models.library import SkillLibrary
from gsc.planning.planner import PlanParams, plan
from gsc.world import encoding as E
from gsc.world import predicates as P
from gsc.world.poses import Pose
from gsc.world.primitives import PRIMITIVES
from gsc.world.scene import Scene
from gsc.world.sim import TableWorld
from gsc.world.skeleton import SkeletonError, Step, parse, validate


PENETRATION = 0.001  # m: a displaced object starting this deep in another body is not a displacement a hand makes
MODES = ("replan", "open", "blind")  # re-planning, and the two baselines above


@dataclass(frozen=True)
class LoopConfig:
    q_threshold: float = 0.5
    drift: float = 0.03  # m: an object this far from its predicted position means the world changed
    max_replans: int = 4
    max_steps: int = 24  # executed steps in all, re-runs included


@dataclass
class LoopEvent:
    step: int  # index in the skeleton
    primitive: str
    success: bool  # the simulator's own judgement (for the record; the monitor does not read it)
    q: float
    replan_from: int | None = None  # where re-planning restarted, if it did
    why: str = ""


@dataclass
class LoopResult:
    success: bool
    scene: Scene
    events: list[LoopEvent] = field(default_factory=list)
    replans: int = 0
    goal_failures: list[str] = field(default_factory=list)
    goal_reached_at: int | None = None  # the step after which the goal held and the run stopped early


def resume_index(skeleton, scene: Scene, current: int) -> int | None:
    """The latest step i <= current from which skeleton[i:] validates from `scene` (None: none does)."""
    steps = parse(skeleton)
    for i in range(min(current, len(steps) - 1), -1, -1):
        try:
            validate(steps[i:], scene)
            return i
        except SkeletonError:
            continue
    return None


def drifted(observed: Scene, predicted: Scene, tolerance: float) -> str | None:
    for o in observed.objects:
        d = float(np.linalg.norm(o.pose.p - predicted.get(o.name).pose.p))
        if d > tolerance and observed.held != o.name:
            return f"{o.name} is {d * 100:.1f} cm from where the plan expected it"
    return None


def q_of(library: SkillLibrary, step: Step, before: Scene, after: Scene) -> float:
    rows = E.permutation(before, step.args)
    s = E.normalize(E.encode(before))[rows].reshape(1, -1)
    s2 = E.normalize(E.encode(after))[rows].reshape(1, -1)
    with torch.no_grad():
        return float(library.classifiers[step.primitive](torch.as_tensor(s, dtype=torch.float32), torch.as_tensor(s2, dtype=torch.float32)))


def monitor(steps, index: int, q: float, observed: Scene, predicted: Scene, goal, config: LoopConfig) -> tuple[str | None, int | None]:
    """(why re-plan or None, the step to go on from or None if none can) after step `index`."""
    K = len(steps)
    if q < config.q_threshold:
        # a step Q doubts is redone only where the world does not show it done: the run goes on from
        # the latest step, the next one at most, from which the rest of the skeleton runs (a pull
        # that brought its box into reach is not pulled again, a pick that holds nothing is redone)
        return f"Q = {q:.2f} after {steps[index]}", resume_index(steps, observed, index + 1)
    if index + 1 == K:
        failing = P.failing(observed, goal)
        if not failing:
            return None, K
        return f"the goal does not hold after the last step ({', '.join(failing)})", resume_index(steps, observed, index)
    why, nxt = drifted(observed, predicted, config.drift), index + 1
    if nxt < K:
        try:
            validate(steps[nxt:], observed)
        except SkeletonError as e:
            lost = f"precondition lost (step {nxt + e.index + 1}: {e.reason})"  # numbered in the whole skeleton
            why, nxt = (f"{why}; {lost}" if why else lost), resume_index(steps, observed, nxt)
    return why, nxt


def run_closed_loop(
    world: TableWorld,
    scene: Scene,
    skeleton,
    goal,
    params: PlanParams,
    library: SkillLibrary,
    generator: torch.Generator,
    config: LoopConfig = LoopConfig(),
    perturb: Callable[[TableWorld, Scene, int], Scene] | None = None,
    mode: str = "replan",
) -> LoopResult:
    """Run `skeleton` from `scene` in `world`: with `mode` "replan" re-planning as described above,
    with "open" executing the first plan to the end (the baseline), with "blind" replaying the
    motions of its rehearsal."""
    if mode not in MODES:
        raise ValueError(f"mode is one of {', '.join(MODES)}, got {mode!r}")
    steps = parse(skeleton)
    result = LoopResult(False, scene)
    current, offset = plan(scene, steps, params, generator, library), 0  # offset: the step the plan starts at
    scripts = rehearse(world, scene, steps, current.actions) if mode == "blind" else [None] * len(steps)
    index, executed, monitoring = 0, 0, mode == "replan"
    while index < len(steps) and executed < config.max_steps:
        step = steps[index]
        out = PRIMITIVES[step.primitive].execute(world, scene, step.args, current.actions[index - offset], scripts[index])
        executed += 1
        observed = perturb(world, out.scene, index) if perturb is not None else out.scene
        event = LoopEvent(index, step.primitive, out.success, q_of(library, step, scene, observed))
        result.events.append(event)
        predicted = current.predicted_scene(index - offset + 1)
        scene = observed
        if not monitoring:
            index += 1
            continue
        why, nxt = monitor(steps, index, event.q, observed, predicted, goal, config)
        if why is None:
            index = nxt
            continue
        if not P.failing(scene, goal):
            event.why, result.goal_reached_at = why + "; the goal already holds: done", index
            break
        if nxt is None:
            event.why = why + "; no step of the skeleton can run from here"
            break
        if result.replans >= config.max_replans:
            event.why, monitoring, index = why + "; out of re-plans: going on with the plan, open loop", False, index + 1
            continue
        result.replans += 1
        event.replan_from, event.why = nxt, why
        current, offset, index = plan(scene, steps[nxt:], params, generator, library), nxt, nxt
    result.scene = scene
    result.goal_failures = P.failing(scene, goal)
    result.success = (index >= len(steps) or result.goal_reached_at is not None) and not result.goal_failures
    return result


def rehearse(world: TableWorld, scene: Scene, steps, actions: np.ndarray) -> list:
    """Each step's motion script as `actions` make it when the plan runs from `scene` with nothing
    disturbing the world (None for a step whose precondition failed there)."""
    scripts = []
    for step, a in zip(steps, actions):
        out = PRIMITIVES[step.primitive].execute(world, scene, step.args, a)
        scripts.append(out.script)
        scene = out.scene
    return scripts


def displace_after(step_index: int, rng: np.random.Generator, low: float = 0.05, high: float = 0.10, tries: int = 20):
    """The perturbation protocol: after step `step_index` (0-based), one object not in the hand is
    moved 5-10 cm in a random direction along the table and the world settles. A displacement a
    hand could make: the object stays on the table and does not start inside another body (the
    held hook, a box); directions and distances are drawn again until one is (`tries` at most,
    else the world is left as it is)."""

    def perturb(world: TableWorld, scene: Scene, index: int) -> Scene:
        if index != step_index:
            return scene
        candidates = [o for o in scene.objects if o.name != scene.held and o.kind != "rack" and P.upright(scene, o.name)]
        if not candidates:
            return scene
        o = candidates[int(rng.integers(len(candidates)))]
        x, y, z = o.pose.position
        for _ in range(tries):
            angle, dist = rng.uniform(0, 2 * np.pi), rng.uniform(low, high)
            moved = scene.with_pose(o.name, Pose.make((x + dist * np.cos(angle), y + dist * np.sin(angle), z), o.pose.orientation))
            world.reset(moved)
            if P.over_table(P.footprint(moved.get(o.name))) and not world.penetrations(PENETRATION, involving=(o.name,)):
                world.settle()
                return world.read()
        world.reset(scene)
        return world.read()

    return perturb

