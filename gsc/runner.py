"""Where embarrassingly parallel work runs: a runner maps a picklable function over work items.

`LocalRunner` uses worker processes on this machine (each keeps its own PyBullet world);
`gsc.ray_runner.RayRunner` runs the same work on a local Ray instance or a cluster. Both keep the
one contract `run(fn, items, window=None)`: results come back as they finish, tagged with their
item, so callers can write them out in any order and stay deterministic by keying everything on
the item. A worker process that dies mid-task has its task run again; every item is yielded
exactly once. Local workers exit on their own when the process that started them dies (killed,
say), rather than running on unowned.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any


class LocalRunner:
    def __init__(self, workers: int = 1, max_retries: int = 3):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be at least 0, got {max_retries}")
        self.workers, self.max_retries = workers, max_retries

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any], window: int | None = None) -> Iterator[tuple[Any, Any]]:
        """Yield (item, fn(item)) as they finish, keeping at most `window` items in flight.

        The caller may stop iterating at any time; work already in flight is finished first (so
        nothing half-written is left behind) and the rest is never started. With one worker the
        items run in this process, one after the other.
        """
        items = iter(items)
        if self.workers == 1:
            for item in items:
                yield item, fn(item)
            return
        window = window or 2 * self.workers
        pool = _Pool(self.workers, self.max_retries)
        try:
            for item in items:
                pool.submit(fn, item)
                if len(pool.pending) >= window:
                    yield from pool.drain(fn, until=len(pool.pending) - 1)
            yield from pool.drain(fn, until=0)
        finally:
            pool.close()


class _Pool:
    """A spawn process pool that is rebuilt when a worker dies, its lost items submitted again.

    A worker that dies (killed, out of memory, a crash in C) breaks the whole executor: every item
    not finished by then fails with `BrokenProcessPool`. Those items, and only those, go to a fresh
    executor; one that has been lost more than `max_retries` times raises.
    """

    def __init__(self, workers: int, max_retries: int):
        self.workers, self.max_retries = workers, max_retries
        self.executor = self._executor()
        self.pending: dict[Future, tuple[Any, int]] = {}  # future -> (item, times lost so far), in submission order

    def _executor(self) -> ProcessPoolExecutor:
        # spawn: no inherited PyBullet clients or torch threads
        return ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"), initializer=_exit_with_parent,
                                   initargs=(os.getpid(),))

    def submit(self, fn: Callable[[Any], Any], item: Any, lost: int = 0) -> None:
        self.pending[self.executor.submit(fn, item)] = (item, lost)

    def drain(self, fn: Callable[[Any], Any], until: int) -> Iterator[tuple[Any, Any]]:
        while len(self.pending) > until:
            done, _ = wait(list(self.pending), return_when=FIRST_COMPLETED)
            if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
                yield from self._recover(fn)
                continue
            for f in done:
                item, _ = self.pending.pop(f)
                yield item, f.result()

    def _recover(self, fn: Callable[[Any], Any]) -> Iterator[tuple[Any, Any]]:
        """After a worker died: lost items to a fresh executor, then what finished before the break."""
        wait(list(self.pending))  # a broken executor settles every future at once
        settled = [(f, item, times, isinstance(f.exception(), BrokenProcessPool)) for f, (item, times) in self.pending.items()]
        self.pending.clear()
        self.executor.shutdown(wait=True)
        self.executor = self._executor()
        for _, item, times, lost in settled:
            if lost and times >= self.max_retries:
                raise BrokenProcessPool(f"a worker died running {repr(item)[:200]} {times + 1} times; giving up")
            if lost:
                self.submit(fn, item, times + 1)
        for f, item, _, lost in settled:
            if not lost:
                yield item, f.result()

    def close(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)


PARENT_POLL_S = 1.0


def _exit_with_parent(parent: int) -> None:
    """In a worker: a daemon thread that ends this process once `parent` is gone (its children are
    then handed to another process, so the parent id changes). A killed parent cannot tell its
    workers to stop, and an executor's own check runs only between tasks."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def make_runner(workers: int = 1, ray: str | None = None):
    """Local processes by default; Ray with `ray="local"` (a local Ray instance) or a cluster address."""
    if ray is None:
        return LocalRunner(workers)
    from gsc.ray_runner import RayRunner

    return RayRunner(workers, address=ray)
