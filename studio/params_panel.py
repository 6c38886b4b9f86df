"""The Parameters tab: gamma (global and per link), alpha, sampler, steps, candidates, what is done to
the drawn places (refinement, from states), seed; constraints.

Constraints come from the library (`gsc.planning.constraints`): pick a kind, Add, then edit its
fields (objects from dropdowns, numbers and lists as text); every edit is checked at once and the
library's message shown under it. Regions (inside_region, keep_away boxes and distances, pin
targets) are drawn in the scene under `/constraints`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from gsc.planning.constraints import Constraint
from gsc.planning.planner import SAMPLERS

from studio import geometry as G
from studio import state as S

if TYPE_CHECKING:
    from studio.app import Studio

OBJECT_FIELDS = ("obj", "other")
REGION_HEIGHT = 0.25  # an xy region is drawn as a box this tall above the table
REGION_COLOR = (120, 200, 120)
AWAY_COLOR = (230, 110, 90)


def number(handle, cast):
    """A number handle's value, or None while its box is empty or holds no number."""
    try:
        return cast(handle.value)
    except (TypeError, ValueError):
        return None


class ParamsPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, st, on = studio.server.gui, studio.state.settings, studio.quiet.wrap
        self.gamma = gui.add_slider("gamma", 0.0, 1.0, 0.05, st.gamma, hint="Chaining weight at every shared state (0 forward, 1 backward)")
        self.per_link = gui.add_checkbox("gamma per link", st.per_link)
        self._links_parent = gui.add_folder(None)
        self._links = None
        self.link_sliders: list = []
        self.alpha = gui.add_slider("alpha", 0.0, 20.0, 0.1, st.alpha, hint="Weight of the constraints' guidance")
        self.sampler = gui.add_dropdown("Sampler", tuple(sorted(SAMPLERS)), initial_value=st.sampler)
        self.steps = gui.add_number("Steps", st.steps, min=1, max=1024, step=1)
        self.candidates = gui.add_number("Candidates", st.candidates, min=1, max=256, step=1)
        self.rounds = gui.add_number("Rounds", st.rounds, min=1, max=100, step=1,
                                     hint="Draw up to this many batches of candidates, until one passes every physical check")
        self.corrector = gui.add_number("Langevin steps", st.corrector, min=0, max=16, step=1)
        self.start_guidance = gui.add_slider("start guidance", 0.0, 5.0, 0.1, st.start_guidance,
                                             hint="Classifier-free guidance on the start state: samples follow where things are more closely")
        self.refine = gui.add_number("Refine steps", st.refine, min=0, max=10000, step=10,
                                     hint="Gradient steps on the drawn actions towards the constraints (clear_places)")
        self.from_states = gui.add_checkbox("Places from states", st.places_from_states,
                                            hint="Set a place whose object is used again where the chain's next state has it")
        self.seed = gui.add_number("Sampler seed", st.seed, min=0, max=2**31 - 1, step=1)
        self._links_k: int | None = None

        self.gamma.on_update(on(lambda e: studio.update_settings(gamma=number(self.gamma, float))))
        self.per_link.on_update(on(lambda e: studio.update_settings(per_link=bool(self.per_link.value))))
        self.alpha.on_update(on(lambda e: studio.update_settings(alpha=number(self.alpha, float))))
        self.sampler.on_update(on(lambda e: studio.set_sampler(self.sampler.value)))
        self.steps.on_update(on(lambda e: studio.update_settings(steps=number(self.steps, int))))
        self.candidates.on_update(on(lambda e: studio.update_settings(candidates=number(self.candidates, int))))
        self.rounds.on_update(on(lambda e: studio.update_settings(rounds=number(self.rounds, int))))
        self.corrector.on_update(on(lambda e: studio.update_settings(corrector=number(self.corrector, int))))
        self.start_guidance.on_update(on(lambda e: studio.update_settings(start_guidance=number(self.start_guidance, float))))
        self.refine.on_update(on(lambda e: studio.update_settings(refine=number(self.refine, int))))
        self.from_states.on_update(on(lambda e: studio.update_settings(places_from_states=bool(self.from_states.value))))
        self.seed.on_update(on(lambda e: studio.update_settings(seed=number(self.seed, int))))

    def refresh(self) -> None:
        st = self.studio.state.settings
        for handle, value in (
            (self.gamma, st.gamma), (self.per_link, st.per_link), (self.alpha, st.alpha), (self.sampler, st.sampler),
            (self.steps, st.steps), (self.candidates, st.candidates), (self.rounds, st.rounds), (self.corrector, st.corrector),
            (self.start_guidance, st.start_guidance), (self.refine, st.refine),
            (self.from_states, st.places_from_states), (self.seed, st.seed),
        ):
            if handle.value != value:
                handle.value = value
        K = len(self.studio.state.skeleton)
        shape = (K, st.per_link)
        if shape != self._links_k:
            self._rebuild_links(K, st.per_link)
            self._links_k = shape
        for slider, g in zip(self.link_sliders, st.gammas):
            if slider.value != g:
                slider.value = g

    def _rebuild_links(self, K: int, on: bool) -> None:
        gui, studio = self.studio.server.gui, self.studio
        if self._links is not None:
            self._links.remove()
        self.link_sliders = []
        with self._links_parent:
            self._links = gui.add_folder("gamma per link", visible=on and K > 1)
        settings = studio.state.settings
        gammas = S.resized(settings.gammas, K, settings.gamma)
        with self._links:
            for k in range(max(K - 1, 0)):  # the last link has no shared state after it
                slider = gui.add_slider(f"link {k + 1} -> {k + 2}", 0.0, 1.0, 0.05, gammas[k])
                slider.on_update(studio.quiet.wrap(lambda e, k=k, s=slider: studio.set_link_gamma(k, float(s.value))))
                self.link_sliders.append(slider)


class ConstraintsPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        self.kind = gui.add_dropdown("Kind", S.CONSTRAINT_KINDS, initial_value="inside_region")
        self.add = gui.add_button("Add constraint")
        self._parent = gui.add_folder(None)
        self._list = None
        self.entries: list[dict] = []  # per constraint: field handles, status, remove button
        self._drawn: list | None = None
        self.regions: dict[str, object] = {}  # scene node name -> handle of what is drawn for the constraints
        self.add.on_click(on(lambda e: studio.edit_constraints(lambda s: S.add_constraint(s, self.kind.value), e.client)))

    def refresh(self) -> None:
        st = self.studio.state
        drawn = [(c.spec["kind"], len(self.entries)) for c in st.constraints] + [tuple(st.scene.names), len(st.constraints)]
        if drawn != self._drawn:
            self._rebuild()
            self._drawn = drawn
        for entry, c in zip(self.entries, st.constraints):
            entry["status"].content = f"✗ {c.error}" if c.error else "✓ ok"
            for name, handle in entry["fields"].items():
                text = c.spec.get(name)
                value = (text if text is not None else "none") if name in OBJECT_FIELDS else S.field_text(text)
                if handle.value != value and not c.error:
                    handle.value = value
        self.draw_regions()

    def _rebuild(self) -> None:
        studio, gui = self.studio, self.studio.server.gui
        if self._list is not None:
            self._list.remove()
        self.entries = []
        with self._parent:
            self._list = gui.add_folder(None)
        names = tuple(studio.state.scene.names)
        with self._list:
            for i, c in enumerate(studio.state.constraints):
                kind = c.spec["kind"]
                fields = {}
                with gui.add_folder(f"{i + 1}. {kind}"):
                    for name, hint in S.constraint_fields(kind):
                        value = c.spec.get(name)
                        if name in OBJECT_FIELDS:
                            options = names if name == "obj" else ("none", *names)
                            current = value if value in options else ("none" if name == "other" else options[0])
                            handle = gui.add_dropdown(name, options, initial_value=current)
                        else:
                            handle = gui.add_text(name, S.field_text(value))
                        fields[name] = handle
                    status = gui.add_markdown("")
                    remove = gui.add_button("Remove constraint")
                self._wire(i, fields, remove)
                self.entries.append({"fields": fields, "status": status, "remove": remove})

    def _wire(self, i: int, fields: dict, remove) -> None:
        studio = self.studio
        for name, handle in fields.items():

            def changed(event, name=name, handle=handle) -> None:
                text = "" if name == "other" and handle.value == "none" else str(handle.value)
                studio.edit_constraints(lambda s: S.set_constraint_field(s, i, name, text), event.client)

            handle.on_update(studio.quiet.wrap(changed))
        remove.on_click(studio.quiet.wrap(lambda e: studio.edit_constraints(lambda s: S.remove_constraint(s, i), e.client)))

    # --- regions in the scene -------------------------------------------------------------------

    def draw_regions(self) -> None:
        api = self.studio.server.scene
        api.add_frame("/constraints", show_axes=False)  # replaces the old drawings
        self.regions = {}
        scene = self.studio.state.scene
        for i, c in enumerate(self.studio.state.constraints):
            if c.error:
                continue
            spec = Constraint.from_json(c.spec)
            base = f"/constraints/c{i}"
            low, high = getattr(spec, "low", None), getattr(spec, "high", None)
            if low is not None and high is not None:
                color = REGION_COLOR if spec.kind == "inside_region" else AWAY_COLOR
                lo = np.array([*low, 0.0][:3]) if len(low) == 2 else np.array(low)
                hi = np.array([*high, REGION_HEIGHT][:3]) if len(high) == 2 else np.array(high)
                self.regions[f"{base}/region"] = api.add_box(
                    f"{base}/region", color=color, dimensions=tuple(hi - lo), position=tuple((lo + hi) / 2), opacity=0.25)
                api.add_box(f"{base}/edge", color=color, dimensions=tuple(hi - lo), position=tuple((lo + hi) / 2), wireframe=True)
            if spec.kind == "keep_away" and spec.other is not None and scene.has(spec.other):
                x, y, _ = scene.get(spec.other).pose.position
                self.regions[f"{base}/away"] = api.add_mesh_simple(
                    f"{base}/away", *G.cylinder(spec.min_distance, 0.01, 48), color=AWAY_COLOR, opacity=0.3, position=(x, y, 0.005))
            if spec.kind == "pin":
                p = (*spec.value, 0.02)[:3] if len(spec.value) == 2 else spec.value
                self.regions[f"{base}/pin"] = api.add_icosphere(f"{base}/pin", radius=0.015, color=(250, 200, 40), position=tuple(p))
