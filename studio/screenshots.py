"""`python -m studio.screenshots`: the README's screenshots, made in headless Chromium the way the
end-to-end test drives the studio (open, pick a task, Plan, scrub the player, Simulate, then
Evaluate a few trials of a task that fails at times and open a failed one, its failure shown in the
scene).

With the shipped models when all four skills are there, else (`--untrained`, or when they are
missing) with small untrained networks, whose plans are noise: say which in the caption. With the
shipped models the Run tab's plan must succeed (the default task and seed's does); a failed one is
an error, so that the README never shows a failing plan as the studio's result.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

SKILLS = ("pick", "place", "pull", "push")


def shipped_models_present(root: Path) -> bool:
    return all((root / s / "score.json").exists() and (root / s / "q.json").exists() for s in SKILLS)


def make(out: Path, task: str, seed: int, untrained: bool, models: str | None, eval_task: str = "rearrangement_push/3",
         trials: int = 6) -> list[Path]:
    import viser

    from gsc.models.library import DEFAULT_ROOT, SkillLibrary
    from studio import browser as B
    from studio.app import Studio
    from gsc.models.untrained import untrained_library

    root = Path(models) if models else DEFAULT_ROOT
    if not untrained and not shipped_models_present(root):
        print(f"no complete skill models in {root}: using untrained networks", file=sys.stderr)
        untrained = True
    library = untrained_library() if untrained else SkillLibrary.load(root)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = Studio(server, library, sessions_root=tempfile.mkdtemp(prefix="gsc-shots-"))
    studio.update_params(candidates=16)
    studio.runs.sim_speed = 2.0
    out.mkdir(parents=True, exist_ok=True)
    shots = []
    try:
        with B.chromium() as browser:
            page = B.open_studio(browser, f"http://127.0.0.1:{server.get_port()}")
            B.choose(page, "Task", task)
            B.wait_for(lambda: studio.state.task == task, 60, "the task")
            page.get_by_label("Scene seed").first.fill(str(seed))
            page.get_by_role("button", name="Resample scene").click()
            B.wait_for(lambda: studio.state.seed == seed, 60, "the scene")
            shots.append(_shot(page, out / "studio-task.png"))
            page.get_by_role("button", name="Plan").click()
            page.get_by_text("Plan ready").first.wait_for(timeout=300_000)
            page.get_by_role("tab", name="Player").click()
            timeline = page.get_by_role("slider").first
            timeline.focus()
            timeline.press("Home")
            for _ in range(len(studio.state.trace.frames) * 2 // 3):
                timeline.press("ArrowRight")
            shots.append(_shot(page, out / "studio-player.png"))
            timeline.press("End")
            page.get_by_role("tab", name="Run").click()
            page.get_by_role("button", name="Simulate").click()
            B.wait_for(lambda: studio.jobs.busy is None and studio.status.startswith("Simulation "), 300, "the simulation")
            if not untrained and studio.status != "Simulation succeeded.":
                raise RuntimeError(f"{task} seed {seed}: {studio.status} Choose a task and seed whose plan succeeds (--task, --seed)")
            shots.append(_shot(page, out / "studio-simulate.png"))
            shots += _evaluate(page, studio, out, eval_task, trials)
    finally:
        studio.close()
        server.stop()
    return shots


def _evaluate(page, studio, out: Path, task: str, trials: int) -> list[Path]:
    """The Evaluate tab after `trials` trials of `task`; then a failed trial opened, its failure shown (when one failed)."""
    from studio import browser as B

    page.get_by_role("tab", name="Task").click()
    B.choose(page, "Task", task)
    B.wait_for(lambda: studio.state.task == task, 60, "the task to evaluate")
    page.get_by_role("tab", name="Evaluate").click()
    page.get_by_label("Trials").first.fill(str(trials))
    B.wait_for(lambda: int(studio.evaluate_panel.trials.value) == trials, 60, "the trial count")
    page.get_by_role("button", name="Evaluate", exact=True).click()
    B.wait_for(lambda: studio.evaluator.current is not None and studio.evaluator.current.finished.is_set(), 1800, "the evaluation")
    shots = [_shot(page, out / "studio-evaluate.png")]
    ev = studio.evaluator.current
    failed = [i for i in ev.order if not ev.records[i]["success"] and ev.records[i]["failed_step"]]
    if failed:
        page.get_by_role("button", name=re.compile(rf"^#{failed[0] + 1} ")).click()
        B.wait_for(lambda: studio.jobs.busy is None and studio.state.sampler_seed == ev.records[failed[0]]["seed"]
                   and studio.status.startswith("Simulation "), 600, "the failed trial's replay")
        if studio.state.failure is None:
            raise RuntimeError(f"trial {failed[0] + 1} failed in the evaluation but not when opened: {studio.status}")
        page.get_by_role("tab", name="Run").click()
        page.get_by_role("button", name="Show the failing step").click()
        shots.append(_shot(page, out / "studio-failure.png"))
    return shots


def _shot(page, path: Path) -> Path:
    from studio import browser as B

    page.wait_for_timeout(1000)  # let the last notifications arrive, then close them
    B.dismiss_notifications(page)
    page.wait_for_timeout(1500)
    page.screenshot(path=str(path))
    if B.blankness(B.canvas_png(page)) >= 0.9:
        raise RuntimeError(f"{path}: the 3D canvas came out blank")
    print(path)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser("python -m studio.screenshots", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/screenshots")
    parser.add_argument("--task", default="hook_reach/2")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--untrained", action="store_true")
    parser.add_argument("--models", default=None)
    parser.add_argument("--eval-task", default="rearrangement_push/3", help="the task the Evaluate tab runs (one that fails at times)")
    parser.add_argument("--trials", type=int, default=6, help="the Evaluate tab's trials")
    args = parser.parse_args(argv)
    make(Path(args.out), args.task, args.seed, args.untrained, args.models, args.eval_task, args.trials)
    return 0


if __name__ == "__main__":
    sys.exit(main())
