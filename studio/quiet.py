"""Keeping a panel's own writes from firing its callbacks.

Setting `handle.value` from Python runs that handle's callbacks at once, on the same thread. A
panel's `refresh()` writes the state into its handles inside `with quiet:`; callbacks wrapped with
`quiet.wrap` ignore what that thread does meanwhile, while a browser's events (other threads) and
a test's writes (outside the block) go through.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class Quiet:
    def __init__(self):
        self._local = threading.local()

    def __enter__(self) -> "Quiet":
        self._local.depth = getattr(self._local, "depth", 0) + 1
        return self

    def __exit__(self, *exc) -> None:
        self._local.depth -= 1

    @property
    def active(self) -> bool:
        return getattr(self._local, "depth", 0) > 0

    def wrap(self, fn: Callable) -> Callable:
        def callback(event) -> None:
            if not self.active:
                fn(event)

        return callback
