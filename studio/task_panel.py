"""The Task tab: the task (shipped, held out, or loaded from a file) and its scene seed, drag handles,
and the skeleton editor.

Each step is a folder with its primitive, one dropdown per argument (the objects of the kinds it
takes) and Up / Down / Remove; the validator's message is shown live above the steps, and the
folder of the first offending step is named with a cross.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gsc.world.primitives import PRIMITIVES

from studio import state as S
from studio.params_panel import number
from studio.widgets import new_folder, set_options

if TYPE_CHECKING:
    from studio.app import Studio

STEP_ACTIONS = ("Up", "Down", "Remove")


class TaskPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui = studio.server.gui
        st = studio.state
        self.task = gui.add_dropdown("Task", tuple(st.known), initial_value=st.task or tuple(st.known)[0])
        self.seed = gui.add_number("Scene seed", st.seed, min=0, max=S.SEED_LIMIT - 1, step=1)
        self.resample = gui.add_button("Resample scene")
        self.drag = gui.add_checkbox("Drag objects", True, hint="Translate in the table plane, turn about z; checked on release")
        self.description = gui.add_markdown("")
        with gui.add_folder("Skeleton"):
            self.status = gui.add_markdown("")
            self._steps_parent = gui.add_folder(None, order=10.0)
            self.add = gui.add_button("Add step", order=20.0)
            self.reset = gui.add_button("Reset to the task's skeleton", order=21.0)
        self._steps_folder = None
        self.step_handles: list[dict] = []
        self._drawn: list | None = None

        on = studio.quiet.wrap
        self.task.on_update(on(lambda e: studio.select_task(self.task.value, self.scene_seed(), e.client)))
        self.resample.on_click(on(lambda e: studio.select_task(self.task.value, self.scene_seed(), e.client)))
        self.drag.on_update(on(lambda e: studio.set_draggable(self.drag.value)))
        self.add.on_click(on(lambda e: studio.edit_skeleton(lambda s: S.add_step(s, "pick"), e.client)))
        self.reset.on_click(on(lambda e: studio.edit_skeleton(S.reset_skeleton, e.client)))

    def scene_seed(self) -> int:
        seed = number(self.seed, int)
        return self.studio.state.seed if seed is None else seed

    def refresh(self) -> None:
        st = self.studio.state
        set_options(self.task, tuple(st.known))
        if st.task and self.task.value != st.task:
            self.task.value = st.task
        if number(self.seed, int) != st.seed:
            self.seed.value = st.seed
        origin = f"**{st.task}**" if st.task else "a custom problem"
        self.description.content = (st.source.description if st.source else "") + (
            f"\n\n*Skeleton edited (from {origin}).*" if st.custom else ""
        )
        ok, message, bad = S.skeleton_status(st)
        self.status.content = ("✓ " if ok else "✗ ") + message
        drawn = [(s.primitive, s.args) for s in st.skeleton] + [tuple(st.scene.names), bad]
        if drawn != self._drawn:
            self._rebuild_steps(bad)
            self._drawn = drawn

    def _rebuild_steps(self, bad: int | None) -> None:
        studio, gui = self.studio, self.studio.server.gui
        self._steps_folder = new_folder(gui, self._steps_parent, self._steps_folder)
        self.step_handles = []
        with self._steps_folder:
            for i, step in enumerate(studio.state.skeleton):
                mark = " ✗" if bad == i else ""
                with gui.add_folder(f"{i + 1}. {step}{mark}", expand_by_default=bad == i):
                    prim = gui.add_dropdown("Primitive", tuple(PRIMITIVES), initial_value=step.primitive)
                    args = []
                    for j, options in enumerate(S.arg_options(studio.state.scene, step.primitive)):
                        value = step.args[j] if j < len(step.args) else (options[0] if options else "")
                        opts = tuple(options) if value in options else (value, *options)
                        args.append(gui.add_dropdown(f"Argument {j + 1}", opts or ("",), initial_value=value))
                    actions = gui.add_button_group("Step", STEP_ACTIONS)
                self._wire(i, prim, args, actions)
                self.step_handles.append({"primitive": prim, "args": args, "actions": actions})

    def _wire(self, i: int, prim, args, actions) -> None:
        studio = self.studio

        def changed(event) -> None:
            current = studio.state.skeleton[i] if i < len(studio.state.skeleton) else None
            new = (prim.value, tuple(a.value for a in args))
            if current is not None and (current.primitive, current.args) != new:
                studio.edit_skeleton(lambda s: S.set_step(s, i, *new), event.client)

        prim.on_update(studio.quiet.wrap(changed))
        for a in args:
            a.on_update(studio.quiet.wrap(changed))

        def act(event) -> None:
            what = actions.value
            if what == "Remove":
                studio.edit_skeleton(lambda s: S.remove_step(s, i), event.client)
            else:
                studio.edit_skeleton(lambda s: S.move_step(s, i, -1 if what == "Up" else 1), event.client)

        actions.on_click(studio.quiet.wrap(act))
