"""Section ``tick``: the controller tick from NumPy in to NumPy out, as the rig calls it.

The tick is :func:`jaxpush.hardware.tick.make_tick` (AOT-compiled, warmed up) on the exact
QP, on the exact QP with one vector per argument (``part_bytes=None``: what the parts gain;
their passes alternate with the default's) and on the proxsuite QP, side by side in one
worker process with asynchronous dispatch off, as ``make_tick`` recommends (the step runs
on the calling thread): the worker is started with ``JAX_CPU_ENABLE_ASYNC_DISPATCH=false``
and sets ``jax_cpu_enable_async_dispatch = False`` before any JAX work (jax 0.10 does not
read the variable); ``setup.async_dispatch`` records the setting the run had. The
observations are the frames of one closed-loop run of the same controller on the
quasi-static lubricated plant (the letter "C"), replayed with ``tick.reset()`` between
passes until ``ticks`` ticks are timed; a first pass warms up.
Beside them, the dispatch floor: a trivial AOT-compiled executable (one add on 40 floats,
a device array and a NumPy array in, NumPy out), the least any tick can cost.

Figures: latency stats (µs) of each backend and of the floor; the compile times (s).
"""

import functools

import numpy as np

import jaxpush.bench.machine as M
import jaxpush.bench.rig as R
from jaxpush import compiling

__all__ = ["ENV", "run", "worker"]

# What the worker's environment adds (make_tick's recommendation).
ENV = {"JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}
# name -> make_tick arguments; "exact_one_vector" is the exact step with one vector per
# argument (no parts): what cutting the arguments into parts gains, in the same run
VARIANTS = {
    "exact": {"backend": "exact"},
    "exact_one_vector": {"backend": "exact", "part_bytes": None},
    "proxsuite": {"backend": "proxsuite"},
}


def _frame(tick, t_obs, x_a, x_u, valid, i: int):
    return tick(t_obs[i], x_a[i], x_u[i], valid[i])


def worker(ticks: int, frames: int) -> dict:
    """The section's measurements (runs inside the worker process)."""
    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)  # before the first computation
    import jax.numpy as jnp

    from jaxpush.hardware.tick import make_tick

    rig = R.make_rig("lubricated", letter="C")
    shared = R.shared_episode(rig, frames)
    x_a0, keys = R.batch_inputs(shared, 1)
    _, rec = R.host(R.batch_program(rig.plant, every=1)(shared, x_a0, keys))
    t_obs = rec.obs.t[0].astype(np.float64)
    x_a, x_u = rec.obs.x_a[0].astype(np.float64), rec.obs.x_u[0].astype(np.float64)
    valid = rec.obs.valid[0].astype(bool)
    T = len(t_obs)

    def time_ticks(*tks) -> list[np.ndarray]:
        """Seconds per tick of each of ``tks``, their passes over the frames alternating
        (so a machine that drifts during the section shifts them alike)."""
        out, done = [[] for _ in tks], 0
        while done < ticks:
            m = min(T, ticks - done)
            for tick, o in zip(tks, out, strict=True):
                tick.reset()
                call = functools.partial(_frame, tick, t_obs, x_a, x_u, valid)
                o.append(M.time_calls(call, m))
            done += m
        return [np.concatenate(o) for o in out]

    res: dict = {
        "setup": {
            "plant": "quasi_static",
            "hydro": rig.hydro,
            "letter": "C",
            "frames": T,
            "ticks": ticks,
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
    for group in (("exact", "exact_one_vector"), ("proxsuite",)):
        time_ticks(*(tks[n] for n in group))  # a warm-up pass: allocations, caches
        for n, t in zip(group, time_ticks(*(tks[n] for n in group)), strict=True):
            res[n] = M.stats(t, 1e6, "us")
    for n, tick in tks.items():
        res["compile_s"][n] = M.value(tick.compile_s, "s")
        res["errors"][n] = int(tick.errors)

    floor = (
        compiling.jit(lambda c, x: c + x)
        .lower(jnp.zeros(40, jnp.float32), np.zeros(40, np.float32))
        .compile()
    )
    c, x = jnp.zeros(40, jnp.float32), np.zeros(40, np.float32)
    for _ in range(100):
        np.asarray(floor(c, x))
    res["dispatch_floor"] = M.stats(M.time_calls(lambda i: np.asarray(floor(c, x)), ticks), 1e6)
    return res


def run(sizes) -> dict:
    """The section, measured in a worker process (:data:`ENV`)."""
    return M.run_worker("tick", {"ticks": sizes.ticks, "frames": sizes.tick_frames}, ENV)
