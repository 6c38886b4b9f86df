"""The plan bar, above the tabs: Plan, Cancel, a progress bar over the sampler steps, and what is going on."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from studio.app import Studio


class PlanBar:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        self.plan = gui.add_button("Plan", icon=None, hint="Sample candidate chains for the skeleton (in the background)")
        self.cancel = gui.add_button("Cancel", disabled=True, color="gray")
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.status = gui.add_markdown("Ready.")
        self.plan.on_click(on(lambda e: studio.plan(e.client)))
        self.cancel.on_click(on(lambda e: studio.cancel()))

    def set_progress(self, fraction: float) -> None:
        value = float(min(max(fraction, 0.0), 1.0) * 100.0)
        if abs(self.progress.value - value) > 1e-6:
            self.progress.value = value

    def refresh(self) -> None:
        studio = self.studio
        busy = studio.jobs.busy
        self.cancel.disabled = busy != "planning"
        self.progress.animated = busy == "planning"
        self.status.content = studio.status
