"""The Sessions tab: save and load `sessions/NAME/`, the list of saved sessions, the export of the
denoising animation as a self-contained HTML page, and of the scene or the chosen plan as glTF."""

from __future__ import annotations

from typing import TYPE_CHECKING

from gsc.session import list_sessions

from studio.sessions import default_name
from studio.widgets import set_options

if TYPE_CHECKING:
    from studio.app import Studio

NONE = "(no sessions)"


class SessionsPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        self.name = gui.add_text("Name", "")
        self.save = gui.add_button("Save session")
        self.sessions = gui.add_dropdown("Saved sessions", (NONE,), initial_value=NONE)
        self.load = gui.add_button("Load session")
        self.rescan = gui.add_button("Refresh the list")
        self.export = gui.add_button("Export animation (HTML)", hint="The denoising of the shown candidates, as one page")
        self.glb_scene = gui.add_button("Export the scene (glTF)", hint="The table and the objects as a .glb file")
        self.glb_plan = gui.add_button("Export the plan (glTF)", hint="The chosen plan's chain, one node per state, as a .glb file")
        self.status = gui.add_markdown(f"Sessions live in `{studio.sessions_root}`.")
        self._default = ""

        self.save.on_click(on(lambda e: studio.save_session(self.name.value.strip(), e.client)))
        self.load.on_click(on(lambda e: studio.load_session(self.sessions.value, e.client)))
        self.rescan.on_click(on(lambda e: self.refresh_list()))
        self.export.on_click(on(lambda e: studio.export_animation(self.name.value.strip(), e.client)))
        self.glb_scene.on_click(on(lambda e: studio.export_glb("scene", self.name.value.strip(), e.client)))
        self.glb_plan.on_click(on(lambda e: studio.export_glb("plan", self.name.value.strip(), e.client)))
        self.refresh_list()

    def refresh_list(self) -> None:
        set_options(self.sessions, tuple(list_sessions(self.studio.sessions_root)) or (NONE,))

    def refresh(self) -> None:
        name = default_name(self.studio.state)
        if self.name.value.strip() in ("", self._default) and self.name.value != name:
            self.name.value = name  # follow the task while the user has not typed a name of their own
        self._default = name
        self.export.disabled = self.studio.state.trace is None
        self.glb_plan.disabled = self.studio.state.plan is None
