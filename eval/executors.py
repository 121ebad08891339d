"""Where work units run: in this process, in a local process pool, or on a Ray cluster.

An executor is a function ``map_unordered(fn, items)`` that yields ``fn(item)`` for every item as
each finishes. ``fn`` must be importable (a module-level function) and items picklable.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

from data.errors import UserError

EXECUTORS = ("local", "ray")


def _init_worker() -> None:
    # Each worker uses one core: parallelism comes from the pool, not from BLAS/torch threads. torch
    # reads the variable when a unit first imports it; importing it here would cost every worker
    # seconds of start-up, for units that mostly never score with a detector.
    os.environ["OMP_NUM_THREADS"] = "1"


def local(workers: int | None = None) -> Callable[[Callable, list], Iterator]:
    """A process pool of ``workers`` (default: the machine's cores); 1 runs in this process."""
    n = workers or os.cpu_count() or 1

    def map_unordered(fn: Callable, items: list) -> Iterator:
        if n == 1 or len(items) <= 1:
            for item in items:
                yield fn(item)
            return
        # spawn, not fork: forking a process that holds torch's thread pool can deadlock.
        with ProcessPoolExecutor(
            max_workers=min(n, len(items)), mp_context=get_context("spawn"), initializer=_init_worker
        ) as pool:
            futures = [pool.submit(fn, item) for item in items]
            for fut in as_completed(futures):
                yield fut.result()

    return map_unordered


def ray(address: str | None = None) -> Callable[[Callable, list], Iterator]:
    """Run units as Ray tasks: on a local Ray by default, or on the cluster at ``address``."""
    try:
        import ray as ray_mod
    except ImportError:
        raise UserError("the Ray executor needs Ray: pip install 'epsnode[ray]'") from None

    def map_unordered(fn: Callable, items: list) -> Iterator:
        if not ray_mod.is_initialized():
            ray_mod.init(
                address=address,
                include_dashboard=False,
                log_to_driver=False,
                runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}},
            )
        remote = ray_mod.remote(num_cpus=1)(fn)
        pending = [remote.remote(item) for item in items]
        while pending:
            ready, pending = ray_mod.wait(pending, num_returns=1)
            yield ray_mod.get(ready[0])

    return map_unordered


def make(name: str, workers: int | None = None, address: str | None = None):
    if name == "local":
        return local(workers)
    if name == "ray":
        return ray(address)
    raise UserError(f"unknown executor '{name}' (known: {', '.join(EXECUTORS)})")
