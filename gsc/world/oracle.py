"""A scripted oracle with simulator access: proves each task is solvable in this world.

Depth-first search over the skeleton: at every step it proposes heuristic actions, runs each in
the simulator, and goes on from the first that succeeds; when a later step cannot be made to
work it backtracks. Proposals know the rest of the skeleton (this is what makes it an oracle,
not a planner): a box that will be pushed is put down in front of the rack, and other
placements keep out of the corridors that later hook strokes will sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from gsc.world import predicates as P
from gsc.world.poses import heading, wrap_angle
from gsc.world.primitives import PRIMITIVES
from gsc.world.primitives.base import Outcome
from gsc.world.scene import Scene
from gsc.world.sim import TableWorld
from gsc.world.skeleton import Skeleton, Step, parse, validate
from gsc.world.tasks import Task, get, sample_scene

FRONT_GAP = (0.07, 0.11)  # a box to be pushed goes this far in front of the rack's near edge
FRONT_MIN_RADIUS = 0.56  # ... but no closer to the base than this
CORRIDOR_HALF_WIDTH = 0.22  # other placements keep this far from a future stroke's line
PROPOSALS = 40  # tries for a placement that keeps corridors clear
PULL_THETAS = (0.0, -math.pi / 8, math.pi / 8)
RETRY_NOISE = 0.1  # normalised noise added to the heuristic after its first attempt


@dataclass(frozen=True)
class OracleConfig:
    tries_per_step: int = 4  # actions tried at a step before backtracking to the step before
    budget: int = 60  # primitive executions per episode


@dataclass
class StepLog:
    index: int
    step: Step
    params: np.ndarray
    outcome: Outcome


@dataclass
class OracleResult:
    success: bool
    path: list[StepLog]  # the steps that led to the final scene
    tried: list[StepLog] = field(default_factory=list)  # every execution, failures included
    goal_failures: list[str] = field(default_factory=list)
    scene: Scene | None = None

    @property
    def executions(self) -> int:
        return len(self.tried)


def solve(
    scene: Scene, skeleton, goal, world: TableWorld, rng: np.random.Generator, config: OracleConfig = OracleConfig()
) -> OracleResult:
    steps = parse(skeleton)
    validate(steps, scene)
    result = OracleResult(False, [])
    last_goal_failures: list[str] = []

    def dfs(i: int, here: Scene) -> bool:
        nonlocal last_goal_failures
        if i == len(steps):
            last_goal_failures = P.failing(here, goal)
            result.scene = here
            return not last_goal_failures
        for attempt in range(config.tries_per_step):
            if result.executions >= config.budget:
                return False
            params = propose(steps, i, here, rng, attempt)
            out = PRIMITIVES[steps[i].primitive].execute(world, here, steps[i].args, params)
            log = StepLog(i, steps[i], params, out)
            result.tried.append(log)
            if not out.success:
                continue
            result.path.append(log)
            if dfs(i + 1, out.scene):
                return True
            result.path.pop()
        return False

    result.success = dfs(0, scene)
    result.goal_failures = [] if result.success else last_goal_failures
    return result


# --- proposals ------------------------------------------------------------------------------------


def propose(steps: Skeleton, i: int, scene: Scene, rng: np.random.Generator, attempt: int) -> np.ndarray:
    step = steps[i]
    prim = PRIMITIVES[step.primitive]
    if step.primitive == "place" and step.args[1] == "table":
        pushed_later = _later_push_of(steps, i, step.args[0])
        if pushed_later is not None:
            base = _in_front_of(scene, step.args[0], pushed_later.args[2], rng)
        else:
            base = _out_of_the_way(steps, i, scene, rng)
    else:
        base = prim.heuristic(scene, step.args, rng)
    if step.primitive == "pull":  # turn the hook either way: its handle side sweeps wider
        base[3] = prim.unscale((0, 0, 0, PULL_THETAS[attempt % len(PULL_THETAS)]))[3]
        return base if attempt < len(PULL_THETAS) else np.clip(base + rng.normal(0.0, RETRY_NOISE, 4), -1.0, 1.0)
    if attempt == 0:
        return base
    return np.clip(base + rng.normal(0.0, RETRY_NOISE, 4), -1.0, 1.0)


def _later_push_of(steps: Skeleton, i: int, obj: str) -> Step | None:
    for s in steps[i + 1 :]:
        if s.primitive == "push" and s.args[0] == obj:
            return s
        if obj in s.args and s.primitive in ("pick", "place"):
            return None
    return None


def _in_front_of(scene: Scene, obj: str, rack: str, rng: np.random.Generator) -> np.ndarray:
    """Put `obj` on the line from the base to the rack's centre, a little in front of the rack, turned
    so the fingers lie across the line (the hand then stays clear of the rack's edge); the clearest
    of a few such spots."""
    place = PRIMITIVES["place"]
    r = scene.get(rack)
    rr = P.radius(r)
    u = np.array(r.pose.position[:2]) / rr
    azimuth = math.atan2(u[1], u[0])
    near = rr - P.footprint(r).extent_along(u)
    o = scene.get(obj)
    in_hand = scene.tool.inverse() * o.pose if scene.held == obj else o.pose
    yaw = azimuth + heading(in_hand.orientation)  # the object's heading that points the tool along u
    best, best_gap = None, -np.inf
    for _ in range(PROPOSALS):
        radius = max(FRONT_MIN_RADIUS, near - rng.uniform(*FRONT_GAP) - o.size[0] / 2)
        x, y = u * radius + np.array([-u[1], u[0]]) * rng.normal(0.0, 0.015)
        params = place.params_at(scene, "table", x, y, 0.01, wrap_angle(yaw))
        gap = place.room(scene, obj, "table", params)
        if gap > best_gap:
            best, best_gap = params, gap
        if gap >= 0.0:
            break
    return best


def _corridors(steps: Skeleton, i: int, scene: Scene) -> list[tuple[np.ndarray, np.ndarray]]:
    """Segments that later hook strokes will sweep (pushes: along the line to the rack)."""
    out = []
    for s in steps[i + 1 :]:
        if s.primitive == "push":
            r = scene.get(s.args[2])
            u = np.array(r.pose.position[:2]) / P.radius(r)
            out.append((u * 0.15, np.array(r.pose.position[:2])))
        elif s.primitive == "pull":
            o = scene.get(s.args[0])
            u = np.array(o.pose.position[:2]) / P.radius(o)
            out.append((u * 0.2, u * (P.radius(o) + 0.25)))
    return out


def _out_of_the_way(steps: Skeleton, i: int, scene: Scene, rng: np.random.Generator) -> np.ndarray:
    """A free spot on the table that keeps clear of the corridors later strokes will sweep."""
    place = PRIMITIVES["place"]
    obj = steps[i].args[0]
    corridors = _corridors(steps, i, scene)
    best, best_score = None, -np.inf
    for _ in range(PROPOSALS):
        params = place.heuristic(scene, steps[i].args, rng)
        spot = replace(scene.get(obj), pose=place.object_pose(scene, obj, "table", place.scale(params)))
        score = min((P.distance_to_segment(spot, a, b) - CORRIDOR_HALF_WIDTH for a, b in corridors), default=0.0)
        if score > best_score:
            best, best_score = params, score
        if score >= 0.0:
            break
    return best


# --- the demo command -----------------------------------------------------------------------------


def run_demo(task_name: str, seed: int = 0, echo=print, config: OracleConfig = OracleConfig()) -> bool:
    task: Task = get(task_name)
    scene = sample_scene(task, seed)
    echo(f"{task.name} (seed {seed}): {task.description}")
    echo(f"skeleton: {' -> '.join(task.skeleton)}")
    echo(f"goal: {', '.join(task.goal)}")
    with TableWorld() as world:
        result = solve(scene, task.skeleton, task.goal, world, np.random.default_rng(seed), config)
    for log in result.tried:
        status = "ok " if log.outcome.success else "FAIL"
        why = "" if log.outcome.success else f"  ({log.outcome.reason})"
        echo(f"  [{status}] step {log.index + 1}: {log.step}  params={np.round(log.params, 2).tolist()}{why}")
    if result.success:
        echo(f"solved in {result.executions} executions; goal holds")
    else:
        echo(f"not solved in {result.executions} executions; failing goal: {result.goal_failures or 'steps could not all succeed'}")
    return result.success
