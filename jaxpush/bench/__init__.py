"""Performance benchmark (``jaxpush bench``; docs/benchmark.md): one run, one machine, every
comparison side by side in the same process and run, measured after warm-up.

Sections (one module each; each a key of ``bench.json``):

  :mod:`~jaxpush.bench.tick`        the controller tick NumPy → NumPy (``make_tick``, exact
                                    and proxsuite QP) and the dispatch floor, in a worker
                                    with synchronous dispatch;
  :mod:`~jaxpush.bench.throughput`  batched closed-loop episode-steps/s over batch sizes,
                                    quasi-static and full plant, both hydrodynamic models,
                                    against the same step in a Python loop;
  :mod:`~jaxpush.bench.fit`         the Table I grid through ``fit_many``, cold and warm;
  :mod:`~jaxpush.bench.memory`      peak RSS of tracking batches in fresh processes, full
                                    record vs metrics only;
  :mod:`~jaxpush.bench.scaling`     sweep throughput on forced host devices;
  :mod:`~jaxpush.bench.main_job`    ``jaxpush run configs/icra.toml`` cold and warm, each
                                    in a fresh interpreter.

Shared pieces: :mod:`~jaxpush.bench.rig` (the fixed closed loop: planted model, AdaptiveQP,
letter track), :mod:`~jaxpush.bench.machine` (host, load, timing statistics, workers),
:mod:`~jaxpush.bench.targets` (the goals), :mod:`~jaxpush.bench.compare` (ratios of two
runs), :mod:`~jaxpush.bench.report` (``table.md``), :mod:`~jaxpush.bench.suite` (the run).
Files are written by ``jaxpush.commands.bench``.

Units in the JSON: µs for latencies, s for durations, per-second rates, MiB, ×.
"""

from jaxpush.bench.compare import HEADLINE, compare_runs, figures, statistics
from jaxpush.bench.report import compare_table, table
from jaxpush.bench.sizes import BenchSizes
from jaxpush.bench.suite import SCHEMA, run
from jaxpush.bench.targets import MIN_QUIET_PASSES, TARGETS, evaluate

__all__ = [
    "MIN_QUIET_PASSES",
    "SCHEMA",
    "TARGETS",
    "BenchSizes",
    "HEADLINE",
    "compare_runs",
    "compare_table",
    "evaluate",
    "figures",
    "run",
    "statistics",
    "table",
]
