"""Independent host-side calls side by side on a pool of threads, one per core.

XLA runs a small program (one fit, a tracking batch of a few lanes) on about one core and
releases the GIL while it runs, so independent programs overlap on a 2-core machine; their
tracing, which holds the GIL, does not. Each call's result is the one it gives alone, bit
for bit: nothing is shared between the calls but the jit caches.
"""

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import jax

__all__ = ["cores", "side_by_side"]

T = TypeVar("T")


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def side_by_side(calls: Sequence[Callable[[], T]], workers: int | None = None) -> list[T]:
    """Run ``calls`` (no arguments each) at most ``workers`` at a time (default: the cores),
    started in the order given; their results, in that order. The exception of the first
    failing call (in that order) is raised once every call has ended. One call, or one
    worker, runs on the calling thread. Each thread runs with the caller's
    ``jax_enable_x64`` (a thread does not inherit a caller's ``jax.enable_x64`` context)."""
    calls = list(calls)
    workers = cores() if workers is None else workers
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers: expected an int >= 1, got {workers!r}")
    if workers == 1 or len(calls) <= 1:
        return [call() for call in calls]
    x64 = bool(jax.config.jax_enable_x64)

    def run(call: Callable[[], T]) -> T:
        with jax.enable_x64(x64):
            return call()

    with ThreadPoolExecutor(max_workers=min(workers, len(calls))) as pool:
        futures = [pool.submit(run, call) for call in calls]
        return [f.result() for f in futures]
