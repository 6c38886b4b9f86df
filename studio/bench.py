"""`python -m studio.bench`: the studio's two interactive speeds, measured on a real viser server.

- Player: scene updates per second while the denoising player steps through a plan of 8 links with
  8 candidates shown (constrained_packing/3), every frame computed and sent (cache cleared), and
  from the frame cache (a replay). Target: >= 20 frames/s.
- Drag: from a drag release (the gizmo's 'end') to the updated scene: placement checks, the world
  reset and settled, state and panels refreshed, messages flushed. Target: < 200 ms.

The networks do not matter to either (untrained ones by default; `--models` for the shipped ones).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def run(frames_per_pass: int = 3, drags: int = 20, models: str | None = None, browser: bool = False) -> dict:
    import viser

    from gsc.models.library import SkillLibrary
    from studio.app import Studio
    from gsc.models.untrained import untrained_library

    library = SkillLibrary.load(models) if models else untrained_library()
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = Studio(server, library, task="constrained_packing/3", seed=0, sessions_root=os.devnull)
    watcher = contextlib.ExitStack()
    try:
        if browser:  # a headless browser connected: the messages are encoded and sent too
            from studio import browser as B

            page = B.open_studio(watcher.enter_context(B.chromium()), f"http://127.0.0.1:{server.get_port()}", viewport=B.SMALL)
            watcher.callback(page.close)
        studio.update_params(candidates=8, steps=20, sampler="fast")
        studio.state.shown = "1-8"
        studio.plan()
        studio.jobs.wait(300)
        trace = studio.state.trace
        links, shown = trace.spec.num_links, len(studio.state.trace.frames[0])
        n = len(trace.frames)

        def sweep(cold: bool) -> float:
            t0 = time.perf_counter()
            for _ in range(frames_per_pass):
                for i in range(n):
                    if cold:
                        studio.frames.clear()
                    studio.show_step(i)
                    server.flush()
            return frames_per_pass * n / (time.perf_counter() - t0)

        cold, warm = sweep(True), sweep(False)

        box = "red_box"
        spots = _free_spots(studio, box)
        times = []
        for k in range(drags):
            x, y = spots[k % len(spots)]
            studio.release(box, (x, y, 0.0), (1.0, 0.0, 0.0, 0.0))
            times.append(studio.last_release_s)
        refused = sum(1 for t, _, e in studio.log if e)
        return {
            "player": {"links": links, "candidates_shown": min(shown, 8), "frames": n,
                       "frames_per_s_computed": cold, "frames_per_s_cached": warm, "target_frames_per_s": 20},
            "drag": {"drags": drags, "refused": refused, "median_ms": 1e3 * statistics.median(times),
                     "max_ms": 1e3 * max(times), "target_ms": 200},
            "browser_connected": browser,
        }
    finally:
        watcher.close()
        studio.close()
        server.stop()


def _free_spots(studio, name: str) -> list[tuple[float, float]]:
    """Two places on the table where `name` fits (so every drag in the loop is a valid one)."""
    from studio.placement import PlacementError, place

    scene = studio.state.scene
    found = []
    for x in (0.35, 0.45, 0.55, 0.65):
        for y in (-0.35, -0.2, 0.2, 0.35):
            try:
                place(studio.world, scene, name, x, y, 0.0)
                found.append((x, y))
            except PlacementError:
                pass
            studio.world.reset(scene)
            if len(found) == 2:
                return found
    raise RuntimeError(f"no room on the table to drag {name} back and forth")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser("python -m studio.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--passes", type=int, default=3, help="sweeps over the player's frames")
    parser.add_argument("--drags", type=int, default=20)
    parser.add_argument("--models", default=None, help="use these skill models instead of untrained networks")
    parser.add_argument("--browser", action="store_true", help="with a headless Chromium connected (the sends included)")
    parser.add_argument("--json", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    r = run(args.passes, args.drags, args.models, args.browser)
    p, d = r["player"], r["drag"]
    print(f"player: {p['links']} links x {p['candidates_shown']} candidates shown, {p['frames']} sampler steps: "
          f"{p['frames_per_s_computed']:.1f} frames/s computed and sent, {p['frames_per_s_cached']:.1f} frames/s from the cache "
          f"(target >= {p['target_frames_per_s']})")
    print(f"drag release -> updated scene: median {d['median_ms']:.1f} ms, max {d['max_ms']:.1f} ms over {d['drags']} drags "
          f"({d['refused']} refused; target < {d['target_ms']} ms)")
    print("(a headless Chromium was connected)" if r["browser_connected"] else "(no browser connected: server side only)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=2)
    ok = p["frames_per_s_computed"] >= p["target_frames_per_s"] and d["median_ms"] < d["target_ms"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
