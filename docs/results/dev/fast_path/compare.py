"""The fast path against the slow one on the same dev trials (issue 29's check).

    PYTHONPATH=ROOT python compare.py plan OUT.npz [TRIALS]   # with ROOT's gsc: each task's chosen plans
    python compare.py execute SLOW.npz FAST.npz OUT.json

`plan` plans the dev split's first TRIALS trials of every task with the full preset, as `gsc eval
--split dev` does, on one torch thread, and keeps each chosen plan's actions. `execute` runs in the
simulator, for both files, every trial whose chosen actions differ between them (by more than 1e-6);
a trial whose chosen plans are the same succeeds or fails alike under both, so the difference in
success per task is what these executions show.
"""

import json
import sys

import numpy as np
import torch


def plan_all(out: str, trials: int) -> None:
    from gsc.eval.evaluate import SPLITS, trial_seed
    from gsc.models.library import SkillLibrary
    from gsc.planning.planner import PlanParams, plan
    from gsc.world.tasks import TASKS, sample_scene

    torch.set_num_threads(1)
    library = SkillLibrary.load()
    chosen, seconds = {}, {}
    for name, task in TASKS.items():
        for i in range(trials):
            seed = trial_seed(SPLITS["dev"], i)
            p = plan(sample_scene(task, seed), task.skeleton, PlanParams.preset("full"), torch.Generator().manual_seed(seed), library)
            chosen[f"{name}#{i}"], seconds[f"{name}#{i}"] = p.actions, p.seconds
        np.savez(out, seconds=json.dumps(seconds), **chosen)  # after every task: a stopped run keeps what it planned
        print(name, flush=True)


def execute(slow: str, fast: str, out: str) -> None:
    from gsc.eval.evaluate import SPLITS, _execute, trial_seed
    from gsc.world.sim import TableWorld
    from gsc.world.tasks import TASKS, sample_scene

    a, b = np.load(slow), np.load(fast)
    report: dict = {"tasks": {}}
    for key in a.files:
        if key == "seconds":
            continue
        name, i = key.split("#")
        row = report["tasks"].setdefault(name, {"trials": 0, "differing": 0, "slow_only": 0, "fast_only": 0, "both": 0, "neither": 0})
        row["trials"] += 1
        if np.abs(a[key] - b[key]).max() <= 1e-6:
            continue
        row["differing"] += 1
        task = TASKS[name]
        scene = sample_scene(task, trial_seed(SPLITS["dev"], int(i)))
        ok = []
        for actions in (a[key], b[key]):
            with TableWorld() as world:
                ok.append(_execute(world, task, scene, task.skeleton, actions)["success"])
        row[{(True, True): "both", (False, False): "neither", (True, False): "slow_only", (False, True): "fast_only"}[tuple(ok)]] += 1
        print(name, i, ok, flush=True)
    for row in report["tasks"].values():
        row["success_difference"] = (row["fast_only"] - row["slow_only"]) / row["trials"]  # fast minus slow
    secs = {k: json.loads(str(f["seconds"])) for k, f in (("slow", a), ("fast", b))}
    for name, row in report["tasks"].items():
        for k in secs:
            row[f"{k}_plan_s_mean"] = float(np.mean([v for key, v in secs[k].items() if key.split("#")[0] == name]))
    json.dump(report, open(out, "w"), indent=1)


if __name__ == "__main__":
    if sys.argv[1] == "plan":
        plan_all(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 100)
    else:
        execute(*sys.argv[2:5])
