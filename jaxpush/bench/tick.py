"""Section ``tick``: the controller tick from NumPy in to NumPy out, as the rig calls it.

The tick is :func:`jaxpush.hardware.tick.make_tick` (AOT-compiled, warmed up) on the exact
QP, on the exact QP with one vector per argument (``part_bytes=None``: what the parts gain)
and on the proxsuite QP, side by side in one worker process with asynchronous dispatch off,
as ``make_tick`` recommends (the step runs on the calling thread): the worker is started
with ``JAX_CPU_ENABLE_ASYNC_DISPATCH=false`` and sets ``jax_cpu_enable_async_dispatch =
False`` before any JAX work (jax 0.10 does not read the variable); ``setup.async_dispatch``
records the setting the run had. The observations are the frames of one closed-loop run of
the same controller on the quasi-static lubricated plant (the letter "C"), walked through in
order (``tick.reset()`` when they run out); a first pass over them warms each tick up.

The dispatch floor, a trivial AOT-compiled executable (one add on 40 floats, a device array
and a NumPy array in, NumPy out), is the least any tick can cost, and it is the section's
gauge of the machine: the ticks are timed in passes of :data:`PASS_TICKS`, the backends in
turn, with a pass of :data:`FLOOR_CALLS` floor calls before and after each. On a shared
virtual machine the same executable runs 1.2–2× slower for seconds to minutes at a time
(measured here: the exact tick's pass medians 36 µs, ≈ 46 µs and 60–94 µs within one
process at one core's CPU, the floor's 9, ≈ 11 and 13–23 µs in the passes beside them),
which the load average does not see. A tick pass is *quiet* when the floor passes on both
sides of it are within :data:`QUIET_FACTOR` of the section's fastest floor pass
(:func:`quiet_passes`); ``quiet`` holds the statistics of the ticks of the quiet passes,
beside those of all ticks. The criterion is relative to the run's fastest floor pass, so a
run spent wholly in a slower phase shows it only in the floor's own figures.

Figures: latency stats (µs) of each backend and of the floor; the compile times (s).
"""

import functools
import math
import time
from typing import NamedTuple

import numpy as np

import jaxpush.bench.machine as M
import jaxpush.bench.rig as R

__all__ = [
    "ENV",
    "FLOOR_CALLS",
    "PASS_TICKS",
    "QUIET_FACTOR",
    "fast_passes",
    "quiet_passes",
    "run",
    "worker",
]

# What the worker's environment adds (make_tick's recommendation).
ENV = {"JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}
# name -> make_tick arguments; "exact_one_vector" is the exact step with one vector per
# argument (no parts): what cutting the arguments into parts gains, in the same run
VARIANTS = {
    "exact": {"backend": "exact"},
    "exact_one_vector": {"backend": "exact", "part_bytes": None},
    "proxsuite": {"backend": "proxsuite"},
}
PASS_TICKS = 400  # ticks of one backend between two floor passes (15–140 ms)
FLOOR_CALLS = 100  # floor calls of one floor pass (≈ 1 ms)
# Untimed pause after a tick pass: the XLA thread pool's workers that a dataflow-executor
# step (exact_one_vector) woke spin on for a while, and a floor pass right after measured up
# to 2.4× its quiet median.
SETTLE_S = 0.005
# A floor pass is quiet within this factor of the fastest: the slow phases measured here
# were 1.4–1.9× the fastest, quiet passes within 1.08×.
QUIET_FACTOR = 1.2


def fast_passes(floor_medians_us) -> np.ndarray:
    """Which floor passes are within :data:`QUIET_FACTOR` of the fastest (bool per pass)."""
    f = np.asarray(floor_medians_us, np.float64)
    if f.ndim != 1 or f.size < 2 or not np.all(np.isfinite(f) & (f > 0)):
        raise ValueError(
            f"floor_medians_us: expected two or more positive finite medians, got {f.tolist()!r}"
        )
    return f <= QUIET_FACTOR * f.min()


def quiet_passes(floor_medians_us) -> np.ndarray:
    """Which of the passes between consecutive floor passes are quiet: both floor passes
    beside it :func:`fast_passes` (bool, one shorter than the input)."""
    ok = fast_passes(floor_medians_us)
    return ok[:-1] & ok[1:]


class Frames(NamedTuple):
    """The observations the ticks are fed, one row per frame (s, µm, µm, bool)."""

    t: np.ndarray
    x_a: np.ndarray
    x_u: np.ndarray
    valid: np.ndarray


def _frame(tick, f: Frames, start: int, i: int):
    return tick(f.t[start + i], f.x_a[start + i], f.x_u[start + i], f.valid[start + i])


class _Replay:
    """One tick walking through the frames in order, restarted (``tick.reset()``, untimed)
    when they run out."""

    def __init__(self, tick, frames: Frames):
        self.tick, self.frames, self.next = tick, frames, 0

    def restart(self) -> None:
        self.tick.reset()
        self.next = 0

    def timed(self, n: int) -> np.ndarray:
        """Seconds of each of the next ``n`` ticks."""
        out, done, T = [], 0, len(self.frames.t)
        while done < n:
            if self.next == T:
                self.restart()
            m = min(n - done, T - self.next)
            out.append(
                M.time_calls(functools.partial(_frame, self.tick, self.frames, self.next), m)
            )
            self.next += m
            done += m
        return np.concatenate(out)


def worker(ticks: int, frames: int) -> dict:
    """The section's measurements (runs inside the worker process)."""
    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)  # before the first computation

    from jaxpush.hardware.tick import make_tick

    rig = R.make_rig("lubricated", letter="C")
    shared = R.shared_episode(rig, frames)
    x_a0, keys = R.batch_inputs(shared, 1)
    _, rec = R.host(R.batch_program(rig.plant, every=1)(shared, x_a0, keys))
    obs = Frames(
        t=rec.obs.t[0].astype(np.float64),
        x_a=rec.obs.x_a[0].astype(np.float64),
        x_u=rec.obs.x_u[0].astype(np.float64),
        valid=rec.obs.valid[0].astype(bool),
    )
    T = len(obs.t)

    res: dict = {
        "setup": {
            "plant": "quasi_static",
            "hydro": rig.hydro,
            "letter": "C",
            "frames": T,
            "ticks": ticks,
            "pass_ticks": PASS_TICKS,
            "floor_calls": FLOOR_CALLS,
            "neurons": R.NEURONS,
            "async_dispatch": bool(jax.config.read("jax_cpu_enable_async_dispatch")),
        },
        "compile_s": {},
        "errors": {},
    }
    tks = {
        n: make_tick(rig.controller, references=shared.track.refs, **kw)
        for n, kw in VARIANTS.items()
    }
    res["setup"]["part_sizes"] = {k: list(v) for k, v in tks["exact"].part_sizes.items()}
    floor = M.dispatch_floor()

    replays = {n: _Replay(tick, obs) for n, tick in tks.items()}
    for rp in replays.values():  # a warm-up pass over every frame: allocations, caches
        rp.timed(T)
        rp.restart()
    M.floor_times(floor, FLOOR_CALLS)  # a warm-up pass of the floor
    floors, passes = [M.floor_times(floor, FLOOR_CALLS)], {n: [] for n in tks}
    for r in range(math.ceil(ticks / PASS_TICKS)):
        m = min(PASS_TICKS, ticks - r * PASS_TICKS)
        for n, rp in replays.items():
            passes[n].append(rp.timed(m))
            time.sleep(SETTLE_S)
            floors.append(M.floor_times(floor, FLOOR_CALLS))

    floor_med = [float(np.median(f)) * 1e6 for f in floors]
    quiet = quiet_passes(floor_med).reshape(-1, len(tks))  # rounds × backends
    floor_ok = fast_passes(floor_med)
    res["quiet"] = {"factor": QUIET_FACTOR, "passes": {}}
    for j, (n, ps) in enumerate(passes.items()):
        res[n] = M.stats(np.concatenate(ps), 1e6, "us")
        q = [p for p, ok in zip(ps, quiet[:, j], strict=True) if ok]
        res["quiet"]["passes"][n] = {"quiet": len(q), "total": len(ps)}
        res["quiet"][n] = M.stats(np.concatenate(q), 1e6, "us") if q else None
    res["dispatch_floor"] = M.stats(np.concatenate(floors), 1e6, "us")
    res["quiet"]["passes"]["dispatch_floor"] = {"quiet": int(floor_ok.sum()), "total": len(floors)}
    res["quiet"]["dispatch_floor"] = M.stats(
        np.concatenate([f for f, ok in zip(floors, floor_ok, strict=True) if ok]), 1e6, "us"
    )
    res["pass_medians_us"] = {
        "dispatch_floor": floor_med,
        **{n: [float(np.median(p)) * 1e6 for p in ps] for n, ps in passes.items()},
    }
    for n, tick in tks.items():
        res["compile_s"][n] = M.value(tick.compile_s, "s")
        res["errors"][n] = int(tick.errors)
    return res


def run(sizes) -> dict:
    """The section, measured in a worker process (:data:`ENV`)."""
    return M.run_worker("tick", {"ticks": sizes.ticks, "frames": sizes.tick_frames}, ENV)
