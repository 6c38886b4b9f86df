"""The denoising player: a timeline over sampler steps (noise to clean), play / pause, speed,
which candidates to show, and the candidates with their Q scores (choose the one to run).

The frames come from `state.trace`, which grows while sampling runs; with "Follow sampling" on,
the player jumps to each new step as it arrives (at most `LIVE_HZ` redraws a second).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING

import numpy as np

from studio import state as S
from studio.chain import ChainFrame, chain_frame
from studio.lineage import lineage_chart, search_line
from studio.widgets import set_options

if TYPE_CHECKING:
    from studio.app import Studio

LIVE_HZ = 10.0
CACHE_FRAMES = 512
ALL_STEPS = "all steps"


def step_options(state: S.StudioState) -> tuple[str, ...]:
    """The Chain steps choices: every step, or one ("2. pull(yellow_box, hook)", a cross on the one the last run failed at)."""
    bad = state.failure.index if state.failure is not None else None
    return (ALL_STEPS, *(f"{i + 1}. {step}" + (" ✗" if i == bad else "") for i, step in enumerate(state.skeleton)))


def focus_of(option: str) -> int | None:
    """A Chain steps choice -> the 0-based step, or None for every step."""
    return None if option == ALL_STEPS else int(option.split(".", 1)[0]) - 1


class FrameCache:
    """Computed frames by (trace, step, shown candidates): a replayed animation costs only the sends."""

    def __init__(self, size: int = CACHE_FRAMES):
        self.size, self._frames = size, OrderedDict()

    def get(self, trace: S.Trace, step: int, shown: tuple[int, ...], link: int | None = None) -> ChainFrame:
        key = (trace.serial, step, shown, link)
        frame = self._frames.get(key)
        if frame is None:
            frame = chain_frame(trace.spec, trace.frames[step][list(shown)], link=link)
            self._frames[key] = frame
            if len(self._frames) > self.size:
                self._frames.popitem(last=False)
        else:
            self._frames.move_to_end(key)
        return frame

    def clear(self) -> None:
        self._frames.clear()


class PlayerPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        self.timeline = gui.add_slider("Sampler step", 0, 1, 1, 0, disabled=True, hint="From noise (left) to the clean chain (right)")
        self.where = gui.add_markdown("No plan yet: press **Plan**.")
        self.play = gui.add_button("Play", disabled=True)
        self.fps = gui.add_slider("Speed (steps/s)", 1, 60, 1, 12)
        self.shown = gui.add_text("Candidates shown (ranks)", studio.state.shown, hint="e.g. 1-4 or 1, 3, 5")
        self.focus = gui.add_dropdown("Chain steps", (ALL_STEPS,), initial_value=ALL_STEPS,
                                      hint="Draw every step of the chain, or one (a failed one is marked)")
        self.show_chain = gui.add_checkbox("Show the chain", True)
        self.follow = gui.add_checkbox("Follow sampling", True, hint="Jump to each new sampler step while planning runs")
        with gui.add_folder("Candidates"):
            self.table = gui.add_markdown("")
            self.choice = gui.add_dropdown("Plan to run", ("rank 1",), initial_value="rank 1", disabled=True)
        with gui.add_folder("Search", expand_by_default=False):
            self.search = gui.add_markdown(search_line(None, 0))
            self.lineage = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="Which candidates survived each step",
                                         format="png", visible=False)
        self._lineage_key: tuple | None = None
        self.playing = False
        self._thread: threading.Thread | None = None
        self._last_live = 0.0

        self.timeline.on_update(on(lambda e: studio.show_step(int(self.timeline.value))))
        self.play.on_click(on(lambda e: self.toggle()))
        self.shown.on_update(on(lambda e: studio.set_shown(self.shown.value, e.client)))
        self.focus.on_update(on(lambda e: studio.set_focus(focus_of(self.focus.value))))
        self.show_chain.on_update(on(lambda e: studio.chain_view.set_visible(bool(self.show_chain.value))))
        self.choice.on_update(on(lambda e: studio.choose(int(self.choice.value.split()[1]) - 1, e.client)))

    # --- playback ---------------------------------------------------------------------------------

    def toggle(self) -> None:
        if self.playing:
            self.pause()
        else:
            self.start()

    def start(self) -> None:
        trace = self.studio.state.trace
        if trace is None or len(trace.frames) < 2 or self.playing:
            return
        self.playing = True
        self.play.label = "Pause"
        self._thread = threading.Thread(target=self._loop, name="studio-player", daemon=True)
        self._thread.start()

    def pause(self) -> None:
        self.playing = False
        self.play.label = "Play"

    def _loop(self) -> None:
        while self.playing:
            t0 = time.perf_counter()
            with self.studio.lock:
                trace = self.studio.state.trace
                if trace is None or not trace.frames:
                    break
                nxt = (self.studio.state.step + 1) % len(trace.frames)
                self.timeline.value = nxt  # runs show_step through the slider's callback
            time.sleep(max(0.0, 1.0 / max(float(self.fps.value), 1.0) - (time.perf_counter() - t0)))
        self.playing = False

    # --- drawing ----------------------------------------------------------------------------------

    def refresh(self) -> None:
        st = self.studio.state
        trace = st.trace
        n = len(trace.frames) if trace is not None else 0
        self.timeline.disabled = n < 2
        self.play.disabled = n < 2 or (trace is not None and trace.live)
        self.timeline.max = max(n - 1, 1)
        if self.timeline.value != st.step:
            self.timeline.value = st.step
        if self.shown.value != st.shown:
            self.shown.value = st.shown
        options = step_options(st)
        set_options(self.focus, options)
        want = options[0] if st.focus is None or st.focus + 1 >= len(options) else options[st.focus + 1]
        if self.focus.value != want:
            self.focus.value = want
        if n == 0:
            self.where.content = "No plan yet: press **Plan**."
        else:
            last = "the clean chain" if not trace.live and st.step == n - 1 else ("sampling..." if trace.live else "")
            self.where.content = f"Step **{st.step + 1}** of {n}" + (f" ({last})" if last else "")
        self._refresh_candidates()
        self._refresh_search()

    def _refresh_search(self) -> None:
        """The search folder: what the population search did, and its lineage up to the player's step."""
        st = self.studio.state
        lineage = st.trace.lineage if st.trace is not None else None
        self.search.content = search_line(lineage, st.step)
        if lineage is None:
            self.lineage.visible, self._lineage_key = False, None
            return
        shown = S.shown_candidates(st)
        key = (st.trace.serial, st.step, tuple(shown))
        if key != self._lineage_key:
            self.lineage.image, self.lineage.visible = lineage_chart(lineage, st.step, shown), True
            self._lineage_key = key

    def _refresh_candidates(self) -> None:
        plan = self.studio.state.plan
        if plan is None:
            self.table.content = "*No candidates yet.*"
            self.choice.disabled = True
            return
        rows = S.candidate_rows(plan)
        lines = ["| rank | candidate | Q | Q per step | fails |", "|---|---|---|---|---|"]
        for r, i, q, per, failed in rows:
            fails = "-" if failed is None else (", ".join(failed) or "none")
            lines.append(f"| {r + 1} | #{i} | {q:.3f} | {' '.join(f'{v:.2f}' for v in per)} | {fails} |")
        if len(plan.ranking) > len(rows):
            lines.append(f"\n{len(plan.ranking) - len(rows)} more candidates not listed.")
        self.table.content = "\n".join(lines)
        options = tuple(f"rank {r + 1}" for r in range(len(plan.ranking)))
        if tuple(self.choice.options) != options:
            self.choice.options = options
        want = f"rank {self.studio.state.rank + 1}"
        if self.choice.value != want:
            self.choice.value = want
        self.choice.disabled = False

    def live_due(self) -> bool:
        """Rate-limit live redraws while sampling."""
        now = time.perf_counter()
        if now - self._last_live < 1.0 / LIVE_HZ:
            return False
        self._last_live = now
        return True
