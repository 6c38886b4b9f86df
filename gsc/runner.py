"""Where embarrassingly parallel work runs: a runner maps a picklable function over work items.

`LocalRunner` uses worker processes on this machine (each keeps its own PyBullet world). Results
come back as they finish, tagged with their item, so callers can write them out in any order and
stay deterministic by keying everything on the item.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any


class LocalRunner:
    def __init__(self, workers: int = 1):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers = workers

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any], window: int | None = None) -> Iterator[tuple[Any, Any]]:
        """Yield (item, fn(item)) as they finish, keeping at most `window` items in flight.

        The caller may stop iterating at any time; work already in flight is finished first (so
        nothing half-written is left behind) and the rest is never started.
        """
        items = iter(items)
        if self.workers == 1:
            for item in items:
                yield item, fn(item)
            return
        window = window or 2 * self.workers
        ctx = mp.get_context("spawn")  # no inherited PyBullet clients or torch threads
        with ProcessPoolExecutor(self.workers, mp_context=ctx) as pool:
            pending: dict[Future, Any] = {}
            try:
                for item in items:
                    pending[pool.submit(fn, item)] = item
                    if len(pending) >= window:
                        yield from _drain(pending, until=len(pending) - 1)
                yield from _drain(pending, until=0)
            finally:
                for f in pending:
                    f.cancel()
                wait(list(pending))


def _drain(pending: dict[Future, Any], until: int) -> Iterator[tuple[Any, Any]]:
    while len(pending) > until:
        done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
        for f in done:
            item = pending.pop(f)
            yield item, f.result()


def make_runner(workers: int = 1, ray: str | None = None):
    """Local processes by default; Ray with `ray="local"` (a local Ray instance) or a cluster address."""
    if ray is None:
        return LocalRunner(workers)
    from gsc.ray_runner import RayRunner

    return RayRunner(workers, address=ray)
