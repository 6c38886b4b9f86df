"""The Ray backend of the runner: `LocalRunner`'s contract on a local Ray instance or a cluster.

`RayRunner(workers, address).run(fn, items, window=None)` yields `(item, fn(item))` as tasks
finish, with at most `window` tasks in flight (default `workers`: Ray starts a queued task within
milliseconds of a CPU coming free, so no deeper queue is needed, and `workers` stays the number of
tasks running at once even on a cluster with more CPUs). Each task takes one CPU.

- `address="local"` starts a Ray instance on this machine with `num_cpus=workers`, or joins the
  one this process has already initialised; any other string (`"auto"`, `"ray://head:10001"`,
  `"10.0.0.1:6379"`) connects to that cluster. `close()` (or leaving a `with` block) shuts Ray
  down again only when this runner started it.
- Fault tolerance: tasks run with `max_retries`, so a task whose worker process or node dies is
  run again (by Ray, under the same object reference). An exception raised by `fn` itself is not
  retried: the work is deterministic and would fail again; it is raised here.
- Exactly once: every item is submitted once and its reference is dropped when its result is
  yielded, so no result is lost or yielded twice, whichever attempt produced it. Side effects must
  be idempotent and atomic, as `collect_shard` (a whole shard file or none) and `run_trial` (none)
  are, since an attempt killed after writing is run again.
- Stopping early (`break`, `close()` on the generator): what is in flight finishes, its results
  dropped, and nothing more is submitted. On an error (a task raised, a task out of retries,
  Ctrl-C) the tasks in flight are cancelled instead.

Workers must import the project: on a local instance they share this interpreter and its
`sys.path`; on a cluster install the project on every node or pass a `runtime_env` (docs/ray.md).
Ray is imported only here, so the rest of the project works without it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any

INSTALL_HINT = 'the Ray backend needs Ray: pip install -e ".[ray]" (or pip install "ray>=2.40")'


def _import_ray():
    try:
        import ray
    except ImportError as e:
        raise ImportError(INSTALL_HINT) from e
    return ray


def _apply(fn: Callable[[Any], Any], item: Any) -> Any:
    """The task every item runs as (a module function, so workers import it rather than unpickle code)."""
    return fn(item)


class RayRunner:
    def __init__(self, workers: int = 1, address: str = "local", *, max_retries: int = 3, runtime_env: dict | None = None):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        if max_retries < 0:
            raise ValueError(f"max_retries must be at least 0, got {max_retries}")
        if not address:
            raise ValueError("address is 'local' or a Ray cluster address")
        self._ray = _import_ray()
        self.workers, self.address, self.max_retries, self.runtime_env = workers, address, max_retries, runtime_env
        self.started = False  # whether this runner started the Ray instance (and so shuts it down)
        self._task = None

    def connect(self) -> RayRunner:
        """Start or join Ray now (run() does it on first use)."""
        ray = self._ray
        if not ray.is_initialized():
            if self.address == "local":
                # a new instance, even where `ray start` left a cluster running on this machine
                ray.init(address="local", num_cpus=self.workers, include_dashboard=False, runtime_env=self.runtime_env)
            else:
                ray.init(address=self.address, runtime_env=self.runtime_env)
            self.started = True
        if self._task is None:
            self._task = ray.remote(_apply).options(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)
        return self

    def close(self) -> None:
        """Shut down the Ray instance if this runner started it; a joined one is left running."""
        if self.started and self._ray.is_initialized():
            self._ray.shutdown()
        self.started, self._task = False, None

    def __enter__(self) -> RayRunner:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, fn: Callable[[Any], Any], items: Iterable[Any], window: int | None = None) -> Iterator[tuple[Any, Any]]:
        """Yield (item, fn(item)) as they finish, keeping at most `window` tasks in flight."""
        window = window or self.workers
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        ray = self.connect()._ray
        items = iter(items)
        fn_ref = ray.put(fn)
        pending: dict[Any, Any] = {}  # ObjectRef -> item; popped exactly once, when its result is yielded
        try:
            for item in items:
                pending[self._task.remote(fn_ref, item)] = item
                if len(pending) >= window:
                    yield from _drain(ray, pending, until=len(pending) - 1)
            yield from _drain(ray, pending, until=0)
        except GeneratorExit:  # the caller stopped: let what is in flight finish, start nothing new
            if pending:
                ray.wait(list(pending), num_returns=len(pending), fetch_local=False)
            raise
        except BaseException:
            for ref in pending:
                ray.cancel(ref)
            raise


def _drain(ray, pending: dict, until: int) -> Iterator[tuple[Any, Any]]:
    while len(pending) > until:
        (ref,), _ = ray.wait(list(pending), num_returns=1)
        item = pending.pop(ref)
        yield item, ray.get(ref)
