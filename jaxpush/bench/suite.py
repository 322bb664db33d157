"""One benchmark run: every section in turn, the machine, the load, the targets."""

import dataclasses
import time

import jaxpush.bench.machine as M
from jaxpush import host
from jaxpush.bench.fit import run as run_fit
from jaxpush.bench.main_job import run as run_main_job
from jaxpush.bench.memory import run as run_memory
from jaxpush.bench.scaling import run as run_scaling
from jaxpush.bench.sizes import BenchSizes
from jaxpush.bench.targets import evaluate
from jaxpush.bench.throughput import run as run_throughput
from jaxpush.bench.tick import run as run_tick
from jaxpush.progress import progress_bar

__all__ = ["SCHEMA", "run"]

SCHEMA = 1  # bump when the meaning of a bench.json entry changes


def run(sizes: BenchSizes, quick: bool = False, progress: bool = True) -> dict:
    """Run every section at ``sizes`` and return the metrics (the ``bench.json`` content
    but the commit). ``scaling`` is left out when ``sizes.scaling_devices`` is empty,
    ``main_job`` when ``sizes.main_job`` is 0."""
    sections = {
        "tick": run_tick,
        "throughput": run_throughput,
        "fit": run_fit,
        "memory": run_memory,
        "scaling": run_scaling,
        "main_job": run_main_job,
    }
    if not sizes.scaling_devices:
        del sections["scaling"]
    if not sizes.main_job:
        del sections["main_job"]
    import jax

    from jaxpush import program_cache

    t0 = time.perf_counter()
    out: dict = {
        "schema": SCHEMA,
        "quick": bool(quick),
        "sizes": dataclasses.asdict(sizes),
        "load_avg": {"start": M.load_avg()},
        "machine": host.describe(),
        "sections": list(sections),
        "compilation_cache": "off",
    }
    # Compile times are figures ("cold", "first call"): nothing here may come from the
    # user's persistent compilation cache or the traced programs the CLI keeps beside it
    # (the CLI turns both on). The workers start without either (machine.run_worker);
    # main_job gives its runs a cache of their own.
    from jax.experimental.compilation_cache import compilation_cache

    cached = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()  # JAX decides once per process whether to use it
    store = program_cache.store()
    program_cache.use_store(None)
    try:
        floor = M.dispatch_floor()
        with progress_bar(len(sections), "bench", disable=not progress, unit="section") as bar:
            for name, fn in sections.items():
                bar.set_postfix_str(name)

                def part(label, name=name):
                    bar.set_postfix_str(f"{name}: {label}")

                with M.Section(floor) as s:
                    res = fn(sizes, part) if name == "throughput" else fn(sizes)
                out[name] = {**s.record(), **res}
                bar.update()
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)
        compilation_cache.reset_cache()
        program_cache.use_store(store)
    out["load_avg"]["end"] = M.load_avg()
    out["seconds"] = time.perf_counter() - t0
    out["targets"] = evaluate(out)
    return out
