"""The timing helpers every benchmark section shares (the machine record itself is
:func:`jaxpush.host.describe`).

Figures. Every measured figure of ``bench.json`` is a dict with a ``"unit"`` key (µs, s,
MiB, a rate per second, or ×), whose other numeric entries are the figure's statistics:

  :func:`stats`   latencies: median, p10, p90, p99, min, max over ``n`` samples;
  :func:`rate`    throughputs work/s over timed repeats: median, min (the slowest repeat),
                  max (the fastest);
  :func:`value`   one number (a cold run, a peak, a ratio).

``n`` and ``repeats`` count samples, they are not figures. Load averages (1, 5, 15 min) are
recorded at the start and end of every section: on a shared machine they inflate every
figure. So is the median of :data:`GAUGE_CALLS` calls of :func:`dispatch_floor`, the least a
call into a compiled program costs: on a shared virtual machine it rose 1.2–2× for seconds
to minutes at a load average near 1, and every figure with it.

Workers. Sections that need a fresh interpreter (the tick with synchronous dispatch, peak
memory, forced host devices) run ``python -m jaxpush.bench.worker KIND ARGS`` through
:func:`run_worker`, which returns the JSON object the worker prints last.
"""

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Mapping

import numpy as np

__all__ = [
    "GAUGE_CALLS",
    "Section",
    "dispatch_floor",
    "floor_times",
    "gauge_us",
    "load_avg",
    "rate",
    "run_worker",
    "stats",
    "time_calls",
    "timed",
    "value",
]


GAUGE_CALLS = 500  # calls of the floor per gauge reading (≈ 5 ms)


def dispatch_floor() -> Callable[[], np.ndarray]:
    """A trivial AOT-compiled executable, called with no arguments: one add on 40 float32,
    a device array and a NumPy array in, NumPy out. The least any call into a compiled
    program costs, and the benchmark's gauge of the machine's speed."""
    import jax.numpy as jnp

    from jaxpush import compiling

    c, x = jnp.zeros(40, jnp.float32), np.zeros(40, np.float32)
    exe = compiling.jit(lambda c, x: c + x).lower(c, x).compile()
    return lambda: np.asarray(exe(c, x))


def floor_times(floor: Callable[[], object], calls: int) -> np.ndarray:
    """Seconds of each of ``calls`` calls of ``floor``, after one untimed call (the first
    call after a pause wakes the thread)."""
    floor()
    return time_calls(lambda i: floor(), calls)


def gauge_us(floor: Callable[[], object], calls: int = GAUGE_CALLS) -> float:
    """Median µs of :func:`floor_times`: one reading of the machine's speed."""
    return float(np.median(floor_times(floor, calls))) * 1e6


def load_avg() -> list[float]:
    """The 1, 5 and 15 minute load averages."""
    return [float(x) for x in os.getloadavg()]


def stats(samples, scale: float = 1.0, unit: str = "us") -> dict:
    """Latency figure: median and spread of ``samples`` × ``scale`` (1e6: s → µs)."""
    x = np.asarray(samples, np.float64) * scale
    return {
        "unit": unit,
        "median": float(np.median(x)),
        "p10": float(np.percentile(x, 10)),
        "p90": float(np.percentile(x, 90)),
        "p99": float(np.percentile(x, 99)),
        "min": float(np.min(x)),
        "max": float(np.max(x)),
        "n": int(x.size),
    }


def rate(work: float, seconds, unit: str) -> dict:
    """Throughput figure ``work`` / s from the durations of timed repeats."""
    t = np.asarray(seconds, np.float64)
    return {
        "unit": unit,
        "median": float(work / np.median(t)),
        "min": float(work / np.max(t)),
        "max": float(work / np.min(t)),
        "repeats": int(t.size),
    }


def value(x: float, unit: str) -> dict:
    """A one-number figure."""
    return {"unit": unit, "value": float(x)}


def timed(fn: Callable[[], object]) -> float:
    """Seconds one call of ``fn`` takes."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def cpu_seconds(children: bool = False) -> float:
    """CPU seconds (user + system, every thread) this process has used so far, or with
    ``children`` its children that have ended and been waited for; NaN where the platform
    does not count them (no ``resource`` module: the sections then record no CPU figure).
    The difference over a timed run divided by
    its wall time is the number of cores it kept busy."""
    try:
        import resource
    except ImportError:  # Windows
        return float("nan")
    u = resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def time_calls(fn: Callable[[int], object], n: int) -> np.ndarray:
    """Seconds of each of ``n`` calls ``fn(i)``."""
    out = np.empty(n)
    clock = time.perf_counter
    for i in range(n):
        t0 = clock()
        fn(i)
        out[i] = clock() - t0
    return out


class Section:
    """``with Section(floor) as s: ...`` records the load average at the start and the end,
    the wall time and, given a :func:`dispatch_floor`, its :func:`gauge_us` reading at the
    start and the end; :meth:`record` is what a section's JSON carries."""

    def __init__(self, floor: Callable[[], object] | None = None):
        self.floor = floor

    def _gauge(self) -> float | None:
        return None if self.floor is None else gauge_us(self.floor)

    def __enter__(self):
        self.start, self.gauge_start = load_avg(), self._gauge()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self._t0
        self.end, self.gauge_end = load_avg(), self._gauge()
        return False

    def record(self) -> dict:
        out = {"load_avg": {"start": self.start, "end": self.end}, "seconds": self.seconds}
        if self.floor is not None:
            out["floor_us"] = {
                "start": self.gauge_start,
                "end": self.gauge_end,
                "calls": GAUGE_CALLS,
            }
        return out


def run_worker(
    kind: str, args: Mapping, env: Mapping[str, str] | None = None, fresh_rss: bool = False
) -> dict:
    """Run ``python -m jaxpush.bench.worker KIND ARGS`` in a fresh interpreter; returns the
    JSON object on its last stdout line (RuntimeError with its stderr when it fails).

    ``env`` is added to this process's environment for the child only (without
    ``JAX_COMPILATION_CACHE_DIR``: no persistent cache serves a worker). ``fresh_rss``
    starts the worker from an intermediate ``sh`` that forks it: Linux carries the peak
    resident set (``ru_maxrss``) across ``exec`` from the address space it replaces, so a
    worker exec'd straight from this (large) process would report this process's peak; a
    grandchild forked from the small shell starts from the shell's.
    """
    child_env = dict(os.environ)
    child_env.pop("JAX_COMPILATION_CACHE_DIR", None)  # a worker's compiles are all timed
    child_env.update(env or {})
    cmd = [sys.executable, "-m", "jaxpush.bench.worker", kind, json.dumps(dict(args))]
    if fresh_rss:
        cmd = ["sh", "-c", '"$@"; exit $?', "sh", *cmd]  # not the last command: sh forks
    p = subprocess.run(cmd, env=child_env, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"bench worker {kind} {dict(args)} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])
