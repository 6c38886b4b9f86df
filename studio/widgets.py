"""Small helpers the panels share for their viser handles."""

from __future__ import annotations


def set_options(dropdown, options: tuple[str, ...]) -> None:
    """Give a dropdown new options, keeping its value where it is still one of them."""
    if tuple(dropdown.options) != options:
        current = dropdown.value
        dropdown.options = options
        if current in options:
            dropdown.value = current


def new_folder(gui, parent, old, label: str | None = None, **options):
    """A folder under `parent` in place of `old` (removed, with what it held): where a panel redraws a list."""
    if old is not None:
        old.remove()
    with parent:
        return gui.add_folder(label, **options)
