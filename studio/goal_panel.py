"""The Task tab's goal and task files.

The goal predicates are edited like skeleton steps: each is a folder with its predicate (from
`gsc.world.predicates.PREDICATES`), "not", one dropdown per argument (the scene's objects) and
Remove, checked live. Below them the predicates of interest (the task's initial predicates, the
goal, the relations between objects) with whether each holds now. *Save task* writes the problem
as a task file into the studio's tasks folder; *Load task* opens one from there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gsc.world import predicates as P

from studio import state as S
from studio import task_files
from studio.widgets import new_folder, set_options

if TYPE_CHECKING:
    from studio.app import Studio

NONE = "(no task files)"
HOLDS = {True: "✓", False: "○", None: "✗"}  # holds now, does not hold (yet), cannot be judged
GROUPS = {"initial": "Initial (what a drawn scene meets)", "goal": "Goal", "now": "Holding now"}


def predicates_text(state: S.StudioState) -> str:
    """The predicates of interest as markdown, one line each with whether it holds now."""
    lines, group = [], None
    for g, atom, holds in S.predicates_of_interest(state):
        if g != group:
            lines.append(f"\n**{GROUPS[g]}**\n")
            group = g
        lines.append(f"- {HOLDS[holds]} `{atom}`")
    legend = "✓ holds now, ○ does not hold now, ✗ cannot be judged on this scene"
    return "\n".join([legend, *lines]) if lines else "No predicates."


class GoalPanel:
    def __init__(self, studio: "Studio"):
        self.studio = studio
        gui, on = studio.server.gui, studio.quiet.wrap
        with gui.add_folder("Goal"):
            self.status = gui.add_markdown("")
            self._goal_parent = gui.add_folder(None, order=10.0)
            self.add = gui.add_button("Add goal predicate", order=20.0)
            self.reset = gui.add_button("Reset to the task's goal", order=21.0)
        with gui.add_folder("Predicates", expand_by_default=False):
            self.predicates = gui.add_markdown("")
        with gui.add_folder("Task file"):
            self.name = gui.add_text("Task name", "", hint="Lower-case letters, digits, '_', '-', parts joined by '/'")
            self.description = gui.add_text("Description", "")
            self.save = gui.add_button("Save task")
            self.files = gui.add_dropdown("Task files", (NONE,), initial_value=NONE)
            self.load = gui.add_button("Load task")
            gui.add_markdown(f"Task files live in `{studio.tasks_root}`.")
        self._goal_folder = None
        self.goal_handles: list[dict] = []
        self._drawn: list | None = None
        self._defaults = ("", "")

        self.add.on_click(on(lambda e: studio.edit_goal(S.add_goal, e.client)))
        self.reset.on_click(on(lambda e: studio.edit_goal(S.reset_goal, e.client)))
        self.save.on_click(on(lambda e: studio.save_task(self.name.value.strip(), self.description.value.strip(), e.client)))
        self.load.on_click(on(lambda e: studio.load_task(self.files.value, e.client)))
        self.refresh_list()

    def refresh_list(self) -> None:
        set_options(self.files, tuple(task_files.list_files(self.studio.tasks_root)) or (NONE,))

    def refresh(self) -> None:
        st = self.studio.state
        ok, message = S.goal_status(st)
        self.status.content = ("✓ " if ok else "✗ ") + message
        self.predicates.content = predicates_text(st)
        marks = [HOLDS[S.atom_status(st.scene, a)[1]] for a in st.goal]
        drawn = [list(st.goal), marks, tuple(st.scene.names)]
        if drawn != self._drawn:
            self._rebuild_goal(marks)
            self._drawn = drawn
        self.reset.disabled = st.source is None
        defaults = (task_files.default_name(st), st.source.description if st.source else "")
        for handle, old, new in zip((self.name, self.description), self._defaults, defaults):
            if handle.value.strip() in ("", old) and handle.value != new:
                handle.value = new  # follow the task while the user has not typed their own
        self._defaults = defaults

    def _rebuild_goal(self, marks: list[str]) -> None:
        studio, gui = self.studio, self.studio.server.gui
        self._goal_folder = new_folder(gui, self._goal_parent, self._goal_folder)
        self.goal_handles = []
        with self._goal_folder:
            for i, (atom, mark) in enumerate(zip(studio.state.goal, marks)):
                try:
                    negated, name, args = P.parse(atom)
                except ValueError:  # a goal the library cannot read (from an old file): shown, to be replaced
                    negated, name, args = False, "on", ()
                with gui.add_folder(f"{i + 1}. {mark} {atom}", expand_by_default=mark == HOLDS[None]):
                    pred = gui.add_dropdown("Predicate", tuple(P.PREDICATES), initial_value=name)
                    negate = gui.add_checkbox("not", negated, hint="The goal is that this does not hold")
                    arg_handles = []
                    for j, options in enumerate(S.goal_options(studio.state.scene, name)):
                        value = args[j] if j < len(args) else (options[0] if options else "")
                        opts = tuple(options) if value in options else (value, *options)
                        arg_handles.append(gui.add_dropdown(f"Argument {j + 1}", opts or ("",), initial_value=value))
                    remove = gui.add_button("Remove predicate")
                self._wire(i, pred, negate, arg_handles, remove)
                self.goal_handles.append({"predicate": pred, "not": negate, "args": arg_handles, "remove": remove})

    def _wire(self, i: int, pred, negate, args, remove) -> None:
        studio = self.studio

        def changed(event) -> None:
            values = (pred.value, tuple(a.value for a in args), bool(negate.value))
            studio.edit_goal(lambda s: S.set_goal(s, i, *values), event.client)

        for handle in (pred, negate, *args):
            handle.on_update(studio.quiet.wrap(changed))
        remove.on_click(studio.quiet.wrap(lambda e: studio.edit_goal(lambda s: S.remove_goal(s, i), e.client)))
