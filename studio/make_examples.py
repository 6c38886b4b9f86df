"""`python -m studio.make_examples`: regenerate the example sessions shipped in `sessions/`.

One session per task below, planned with the shipped skill models (never with untrained ones:
it refuses when any of the four is missing) and the planner's default settings, with the denoising
trace, then simulated once so the printout says whether the chosen plan works in PyBullet. The
scene seeds are ones whose plan also passes the Franka executor's dry run from franky-sim's start
pose (tests/test_execution_shipped.py): rearrangement_push/1's scene 0 plans a push that fails.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

EXAMPLES = (("hook_reach/1", 0), ("constrained_packing/2", 0), ("rearrangement_push/1", 1))


def make(root: Path, models: Path, candidates: int | None = None, seed: int = 0) -> list[Path]:
    import torch

    from gsc import session as gs
    from gsc.execution.sim import SimExecutor
    from gsc.models.library import SkillLibrary
    from gsc.planning.planner import PlanParams, plan
    from gsc.world.sim import TableWorld
    from gsc.world.tasks import TASKS, sample_scene
    from studio.placement import settled
    from studio.screenshots import shipped_models_present
    from studio.sessions import default_name
    from studio.state import new_state

    if not shipped_models_present(models):
        raise SystemExit(f"the example sessions are made with the shipped models only, and {models} lacks some of "
                         "pick, place, pull, push (score.json and q.json each)")
    library = SkillLibrary.load(models)
    out = []
    with TableWorld() as world:
        executor = SimExecutor()
        for task, scene_seed in EXAMPLES:
            scene = settled(world, sample_scene(task, scene_seed))
            params = PlanParams(trace=True) if candidates is None else PlanParams(candidates=candidates, trace=True)
            p = plan(scene, TASKS[task].skeleton, params, torch.Generator().manual_seed(seed), library)
            name = default_name(new_state(TASKS[task], scene_seed, scene))
            path = gs.save(gs.from_plan(name, p, task), root)
            result = executor.run(p.scene, p.skeleton, p.actions)
            bad = result.first_failure
            print(f"{path}: best Q {p.score:.3f}; in simulation "
                  + ("succeeded" if result.success else f"failed at step {bad.index + 1} ({bad.reason})"))
            out.append(path)
        executor.close()
    return out


def main(argv=None) -> int:
    from gsc.models.library import DEFAULT_ROOT

    parser = argparse.ArgumentParser("python -m studio.make_examples", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="sessions")
    parser.add_argument("--models", default=str(DEFAULT_ROOT))
    parser.add_argument("--candidates", type=int, default=None, help="default: the planner's")
    parser.add_argument("--seed", type=int, default=0, help="the sampler's seed")
    args = parser.parse_args(argv)
    make(Path(args.out), Path(args.models), args.candidates, args.seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
