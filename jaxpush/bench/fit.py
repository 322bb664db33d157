"""Section ``fit``: the Table I grid through :func:`jaxpush.fit.fit_many`, cold and warm.

The grid of ``experiments/table1.py``: 2 activations (multi-quadric, Gaussian) × the neuron
counts × the seeds, all in one ``fit_many`` call (one data set per seed, one program per
(activation, p), on CPU a thread per core), ``FitConfig()`` (1500 full-batch Adam steps;
``fit_steps`` overrides the steps). The rows (``fit_rows`` per seed, ten tracks, split by
track as the pipeline splits) are synthetic: random x_r and u on the quasi-static
lubricated plant's exact gains (``g_true``, the tables of
:func:`jaxpush.bench.rig.make_rig`) plus noise; the fitting time does not depend on their
values. Data and splits are made before the clock starts; the models are built inside it,
as the experiment builds them. The compile events of fits on several threads overlap, so
``compile`` can exceed the time they took.

Figures (s): ``cold`` — the first run of the grid in this process, compilation included;
``compile`` — the part of it JAX's compile events report (tracing, lowering, XLA);
``cold_cpu`` — the CPU seconds of this process (every thread) during the cold run: over
``cold``, the cores it kept busy;
``warm`` — the same grid again; and the Adam steps per second of the warm run.
"""

import dataclasses
import math

import numpy as np

import jaxpush.bench.machine as M
import jaxpush.bench.rig as R
from jaxpush import compiling

__all__ = ["ACTIVATIONS", "run"]

ACTIVATIONS = ("multiquadric", "gaussian")
_COMPILE_EVENTS = "/jax/core/compile/"


def _datasets(seeds: int, rows: int):
    import jax
    import jax.numpy as jnp

    from jaxpush import data
    from jaxpush.sim import plant as pl

    rig = R.make_rig("lubricated")
    params, tables = rig.params, rig.tables
    gains = compiling.jit(jax.vmap(lambda x: pl.g_true(tables, x)))
    rng = np.random.default_rng(0)
    out = []
    for _ in range(seeds):
        ang = rng.uniform(0, 2 * np.pi, rows)
        dist = 2 * float(params.radius) * rng.uniform(1.2, 5.0, rows)
        x_r = np.stack([dist * np.cos(ang), dist * np.sin(ang)], 1).astype(np.float32)
        u = rng.uniform(-2 * np.pi, 2 * np.pi, (rows, 2)).astype(np.float32)
        g_u, g_r = (np.asarray(g) for g in gains(jnp.asarray(x_r)))
        v_u = np.einsum("nij,nj->ni", g_u, u) + 0.05 * rng.normal(size=(rows, 2))
        v_r = np.einsum("nij,nj->ni", g_r, u) + 0.05 * rng.normal(size=(rows, 2))
        track = np.repeat(np.arange(10), -(-rows // 10))[:rows]
        out.append(data.Dataset.from_arrays(x_r=x_r, v_u=v_u, v_r=v_r, u=u, track=track))
    return out


def run(sizes) -> dict:
    """The section, in this process."""
    import jax
    import jax.monitoring
    import jax.random as jr

    from jaxpush import data, fit, model, threads

    cfg = fit.FitConfig()
    if sizes.fit_steps:
        cfg = dataclasses.replace(cfg, steps=sizes.fit_steps, chunk=min(cfg.chunk, sizes.fit_steps))
    datasets = _datasets(sizes.fit_seeds, sizes.fit_rows)
    splits = [
        data.split(ds, cfg.test_fraction, by=cfg.split, seed=s, n_blocks=cfg.split_blocks)
        for s, ds in enumerate(datasets)
    ]
    trains, tests = [tr for tr, _ in splits], [te for _, te in splits]

    def grid() -> int:
        models, cell_trains, cell_tests = [], [], []
        for act in ACTIVATIONS:
            for p in sizes.fit_neurons:
                mcfg = model.ModelConfig(activation=act, neurons=p)
                models += [model.build_model(mcfg, tr, jr.key(s)) for s, tr in enumerate(trains)]
                cell_trains += trains
                cell_tests += tests
        fitted, _ = fit.fit_many(models, cell_trains, cell_tests, cfg)
        jax.block_until_ready([m.W_u for m in fitted])
        return len(fitted)

    events: dict[str, float] = {}

    def listen(event, duration, **_):
        if event.startswith(_COMPILE_EVENTS):
            events[event] = events.get(event, 0.0) + duration

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        counted: list[int] = []
        cpu0 = M.cpu_seconds()
        cold = M.timed(lambda: counted.append(grid()))
        cold_cpu = M.cpu_seconds() - cpu0
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    warm = M.timed(grid)
    fits = counted[0]
    return {
        "setup": {
            "activations": list(ACTIVATIONS),
            "neurons": list(sizes.fit_neurons),
            "seeds": sizes.fit_seeds,
            "rows": sizes.fit_rows,
            "steps": cfg.steps,
            "fits": fits,
            "batch": "auto (" + jax.default_backend() + ")",
            "workers": threads.cores(),
            "table1_grid": _is_table1(sizes, cfg),
        },
        "cold": M.value(cold, "s"),
        "compile": M.value(sum(events.values()), "s"),
        "warm": M.value(warm, "s"),
        "adam_steps_per_s": M.value(fits * cfg.steps / warm, "steps/s"),
    } | ({"cold_cpu": M.value(cold_cpu, "s")} if math.isfinite(cold_cpu) else {})


def _is_table1(sizes, cfg) -> bool:
    """Whether the grid is the paper's: 4 neuron counts × 8 seeds, ~800 rows, default steps."""
    from jaxpush import fit

    return (
        tuple(sizes.fit_neurons) == (8, 16, 32, 64)
        and sizes.fit_seeds == 8
        and sizes.fit_rows >= 700
        and cfg.steps == fit.FitConfig().steps
    )
