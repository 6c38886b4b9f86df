"""`python -m studio.screenshots`: the README's screenshots, made in headless Chromium the way the
end-to-end test drives the studio (open, pick a task, Plan, scrub the player, Simulate).

With the shipped models when all four skills are there, else (`--untrained`, or when they are
missing) with small untrained networks, whose plans are noise: say which in the caption.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

SKILLS = ("pick", "place", "pull", "push")


def shipped_models_present(root: Path) -> bool:
    return all((root / s / "score.json").exists() and (root / s / "q.json").exists() for s in SKILLS)


def make(out: Path, task: str, seed: int, untrained: bool, models: str | None) -> list[Path]:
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
            B.wait_for(lambda: studio.jobs.busy is None and studio.runs.reports, 300, "the simulation")
            shots.append(_shot(page, out / "studio-simulate.png"))
    finally:
        studio.close()
        server.stop()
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
    args = parser.parse_args(argv)
    make(Path(args.out), args.task, args.seed, args.untrained, args.models)
    return 0


if __name__ == "__main__":
    sys.exit(main())
