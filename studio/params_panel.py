"""The Parameters tab: a preset (`paper`, `full` or "custom") and one widget per `PlanParams` field,
built from the dataclass's fields by their types (checkbox, dropdown, slider or number box), gamma per
link, the sampler seed; constraints.

Every edit goes through the studio's `edit_params` to `dataclasses.replace` on the state's PlanParams,
so the planner's own checks refuse a bad value; a preset sets every field, and an edit that leaves
both presets shows "custom" (`PlanParams.preset_name`).

Constraints come from the library (`gsc.planning.constraints`): pick a kind, Add, then edit its
fields (objects from dropdowns, numbers and lists as text); every edit is checked at once and the
library's message shown under it. Regions (inside_region, keep_away boxes and distances, pin
targets) are drawn in the scene under `/constraints`.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gsc.planning.constraints import Constraint
from gsc.planning.planner import PRESET_NOTES, PRESETS, SAMPLERS, PlanParams

from studio import geometry as G
from studio import state as S
from studio.widgets import new_folder

if TYPE_CHECKING:
    from studio.app import Studio

OBJECT_FIELDS = ("obj", "other")
REGION_HEIGHT = 0.25  # an xy region is drawn as a box this tall above the table
REGION_COLOR = (120, 200, 120)
AWAY_COLOR = (230, 110, 90)
CUSTOM = "custom"


@dataclass(frozen=True)
class Widget:
    """How a PlanParams field is shown: its label and hint, a number's range and step, a slider or a box,
    a string's choices."""

    label: str
    hint: str
    low: float | None = None
    high: float | None = None
    step: float | None = None
    slider: bool = False
    options: tuple[str, ...] = ()


WIDGETS = {
    "gamma": Widget("gamma", "Chaining weight at every shared state (0 forward, 1 backward)", 0.0, 1.0, 0.05, slider=True),
    "alpha": Widget("alpha", "Weight of the constraints' guidance while sampling (0: none)", 0.0, 20.0, 0.1, slider=True),
    "sampler": Widget("Sampler", "fast: DPM-Solver++ 2M; ancestral: the paper's sampler", options=tuple(sorted(SAMPLERS))),
    "steps": Widget("Steps", "Sampler steps (switching the sampler takes its default)", 1, 1024, 1),
    "corrector": Widget("Langevin steps", "Langevin corrector steps per noise level", 0, 64, 1),
    "search": Widget("Search steps", "Sampler steps at which the candidates are reweighted by what the ranking reads and "
                     "resampled as a population (0: none)", 0, 64, 1),
    "search_moves": Widget("Search moves", "Langevin steps after each resampling, to part the copies (0: the next sampler "
                           "step's noise parts them)", 0, 16, 1),
    "start_guidance": Widget("start guidance", "Classifier-free guidance on the start state: samples follow where things are "
                             "more closely", 0.0, 5.0, 0.1, slider=True),
    "candidates": Widget("Candidates", "Chains sampled at once and ranked", 1, 256, 1),
    "rounds": Widget("Rounds", "Draw up to this many batches of candidates, until one passes every physical check", 1, 100, 1),
    "rank_checks": Widget("Rank by checks", "Rank first by the physical checks, then by Q (off: by the product of Q alone)"),
    "rollout_check": Widget("Rollout check", "Rank also by Q along the actions' rollout through the dynamics models"),
    "refine": Widget("Refine steps", "Gradient steps on the drawn actions towards the constraints (clear_places)", 0, 10000, 10),
    "places_from_states": Widget("Places from states", "Set a place whose object is used again where the chain's next state has it"),
    "grasps_on_handle": Widget("Grasps on handle", "Move every hook grasp onto the handle's axis"),
}
ELSEWHERE = {  # PlanParams fields with a widget of their own shape
    "gammas": "gamma per link: the sliders under gamma",
    "constraints": "the Constraints folder",
    "trace": "always recorded: the player plays it",
}
_HINTS = typing.get_type_hints(PlanParams)


def field_type(name: str) -> type:
    """The PlanParams field's type, an optional one's inner type."""
    hint = _HINTS[name]
    inner = [h for h in typing.get_args(hint) if h is not type(None)]
    return inner[0] if typing.get_origin(hint) in (typing.Union, type(int | None)) and len(inner) == 1 else hint


def shown_value(params: PlanParams, name: str):
    """What the field's widget shows (steps: the sampler's default where none is set)."""
    return params.num_steps if name == "steps" else getattr(params, name)


def number(handle, cast):
    """A number handle's value, or None while its box is empty or holds no number."""
    try:
        return cast(handle.value)
    except (TypeError, ValueError):
        return None


def preset_note(state: S.StudioState) -> str:
    name = S.preset_name(state)
    if name != CUSTOM:
        return f"*{name}*: {PRESET_NOTES[name]}"
    full = PlanParams().to_json()
    differ = [k for k, v in state.params.to_json().items() if k != "trace" and full[k] != v]
    return f"*custom*: edited (differs from full in {', '.join(differ) or 'the constraints being edited'})"


class ParamsPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, state = studio.server.gui, studio.state
        self.preset = gui.add_dropdown("Preset", (*PRESETS, CUSTOM), initial_value=S.preset_name(state),
                                       hint="A planner a result names; editing any field below makes it custom")
        self.note = gui.add_markdown(preset_note(state))
        self.fields: dict[str, object] = {}  # PlanParams field -> its handle
        self.per_link = None
        self.link_sliders: list = []
        self._links = None
        for f in dataclasses.fields(PlanParams):
            if f.name in ELSEWHERE:
                continue
            self.fields[f.name] = self._add_field(f.name, state.params)
            if f.name == "gamma":
                self.per_link = gui.add_checkbox("gamma per link", state.params.gammas is not None,
                                                 hint="A gamma of its own at each shared state of the chain")
                self._links_parent = gui.add_folder(None)
        self.seed = gui.add_number("Sampler seed", state.sampler_seed, min=0, max=S.SEED_LIMIT - 1, step=1,
                                   hint="The sampler's noise (not a planner parameter)")
        self._links_k: tuple | None = None

        on, edit = studio.quiet.wrap, studio.edit_params
        self.preset.on_update(on(lambda e: self._preset_chosen(e.client)))
        for name, handle in self.fields.items():
            handle.on_update(on(lambda e, name=name, handle=handle: self._changed(name, handle, e.client)))
        self.per_link.on_update(on(lambda e: edit(lambda s: S.set_per_link(s, bool(self.per_link.value)), e.client)))
        self.seed.on_update(on(lambda e: self._seed_changed(e.client)))

    def _add_field(self, name: str, params: PlanParams):
        gui, kind = self.studio.server.gui, field_type(name)
        w = WIDGETS.get(name) or Widget(name, f"PlanParams.{name}")
        value = shown_value(params, name)
        if kind is bool:
            return gui.add_checkbox(w.label, value, hint=w.hint)
        if kind is str:
            if w.options:
                return gui.add_dropdown(w.label, w.options, initial_value=value, hint=w.hint)
            return gui.add_text(w.label, value, hint=w.hint)
        if kind in (int, float):
            if w.slider:
                return gui.add_slider(w.label, w.low, w.high, w.step, value, hint=w.hint)
            step = w.step or (1 if kind is int else 0.01)
            return gui.add_number(w.label, value, min=w.low, max=w.high, step=step, hint=w.hint)
        raise TypeError(f"PlanParams.{name}: no widget for a field of type {_HINTS[name]}")

    def _preset_chosen(self, client) -> None:
        name = self.preset.value
        if name == CUSTOM:  # what edits lead to, not a choice: the dropdown goes back to what the fields are
            self.studio.edit_params(lambda s: None, client)
        else:
            self.studio.edit_params(lambda s: S.apply_preset(s, name), client)

    def _seed_changed(self, client) -> None:
        seed = number(self.seed, int)
        if seed is not None:
            self.studio.edit_params(lambda s: S.set_sampler_seed(s, seed), client)

    def _changed(self, name: str, handle, client) -> None:
        kind = field_type(name)
        value = number(handle, kind) if kind in (int, float) else kind(handle.value)
        if value is not None:
            self.studio.edit_params(lambda s: S.set_params(s, **{name: value}), client)

    def refresh(self) -> None:
        state = self.studio.state
        params = state.params
        for handle, value in (
            *((h, shown_value(params, name)) for name, h in self.fields.items()),
            (self.per_link, params.gammas is not None), (self.seed, state.sampler_seed), (self.preset, S.preset_name(state)),
        ):
            if handle.value != value:
                handle.value = value
        self.note.content = preset_note(state)
        K = len(state.skeleton)
        shape = (K, params.gammas is not None)
        if shape != self._links_k:
            self._rebuild_links(*shape)
            self._links_k = shape
        for slider, g in zip(self.link_sliders, params.link_gammas(K)):
            if slider.value != g:
                slider.value = g

    def _rebuild_links(self, K: int, on: bool) -> None:
        gui, studio = self.studio.server.gui, self.studio
        self._links = new_folder(gui, self._links_parent, self._links, "gamma per link", visible=on and K > 1)
        self.link_sliders = []
        gammas = studio.state.params.link_gammas(K)
        with self._links:
            for k in range(max(K - 1, 0)):  # the last link has no shared state after it
                slider = gui.add_slider(f"link {k + 1} -> {k + 2}", 0.0, 1.0, 0.05, gammas[k])
                slider.on_update(studio.quiet.wrap(
                    lambda e, k=k, s=slider: studio.edit_params(lambda st: S.set_link_gamma(st, k, float(s.value)), e.client)))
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
        self._list = new_folder(gui, self._parent, self._list)
        self.entries = []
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
