"""The performance goals of the benchmark, checked against a run's figures.

Each target names one figure of ``bench.json`` (a dotted path), a goal and its sense
(``<=``: at most, ``>=``: at least). ``applies`` says whether the run measured what the
goal is about (e.g. a batch of at least 4096, the full Table I grid); a ``--quick`` run
measures smaller sizes, so there ``applies`` is false and ``met`` is false. Otherwise
``met`` is the comparison of the measured figure with the goal.

A wall-time goal of work whose CPU time the run recorded also gets ``cpu_floor``: the CPU
seconds over the machine's cores, the least wall time that much work can take there however
well it overlaps (at the machine's speed during that run: a slower phase of the host costs
more CPU seconds for the same work). A goal below it cannot be met by running the same work
side by side; it needs less work (fewer or smaller compiles, less computation).
"""

from typing import NamedTuple

__all__ = ["CPU_OF", "MIN_QUIET_PASSES", "TARGETS", "Target", "cpu_floor", "evaluate", "lookup"]


class Target(NamedTuple):
    name: str
    goal: float
    sense: str  # "<=" or ">="
    unit: str
    what: str


TARGETS = (
    Target(
        "tick_median_us", 50.0, "<=", "us", "exact-QP tick (NumPy → NumPy), median, quiet passes"
    ),
    Target("tick_p99_us", 200.0, "<=", "us", "exact-QP tick (NumPy → NumPy), p99, quiet passes"),
    Target(
        "quasi_static_batched_steps_per_s",
        5e6,
        ">=",
        "episode_steps/s",
        "quasi-static lubricated plant, batch ≥ 4096, best median",
    ),
    Target(
        "batched_over_loop",
        100.0,
        ">=",
        "x",
        "quasi-static lubricated plant, best batch (≥ 4096 measured) over the Python loop",
    ),
    Target(
        "full_batched_substeps_per_s",
        2e5,
        ">=",
        "substeps/s",
        "full lubricated plant, batched, best median",
    ),
    Target("fit_grid_cold_s", 8.0, "<=", "s", "Table I grid, cold (compile included)"),
    Target("main_job_cold_s", 30.0, "<=", "s", "`jaxpush run configs/icra.toml`, empty cache"),
    Target("main_job_warm_s", 15.0, "<=", "s", "`jaxpush run configs/icra.toml`, warm cache"),
)

# wall-time target -> the CPU seconds of the same run
CPU_OF = {
    "fit_grid_cold_s": "fit.cold_cpu.value",
    "main_job_cold_s": "main_job.cold.cpu.value",
    "main_job_warm_s": "main_job.warm.cpu.value",
}

LARGE_BATCH = 4096
# The tick goals read the ticks of the passes the dispatch floor measured as quiet
# (jaxpush.bench.tick); they apply when at least this many of the exact tick's passes were.
MIN_QUIET_PASSES = 5


def lookup(metrics: dict, path: str):
    """The value at a dotted ``path`` of ``metrics``."""
    node = metrics
    for k in path.split("."):
        node = node[k]
    return node


def _best(rows: dict, stat: str, min_batch: int = 0) -> tuple[str, bool]:
    """(path below ``rows``, applies) of the batch with the best ``stat`` median, among the
    batches ≥ ``min_batch`` when there are any (applies), else among all."""
    big = {k: r for k, r in rows.items() if r["batch"] >= min_batch}
    pool = big or rows
    key = max(pool, key=lambda k: pool[k][stat]["median"])
    return f"{key}.{stat}.median", bool(big)


def _tick(metrics: dict, stat: str) -> tuple[str | None, bool]:
    """(path, applies) of the exact tick's ``stat`` over the quiet passes; a run from before
    the quiet passes were recorded reads the statistic over all ticks."""
    quiet = metrics["tick"].get("quiet")
    if quiet is None:
        return f"tick.exact.{stat}", True
    enough = quiet["passes"]["exact"]["quiet"] >= MIN_QUIET_PASSES
    return (f"tick.quiet.exact.{stat}" if quiet["exact"] else None), enough


def _where(metrics: dict) -> dict[str, tuple[str | None, bool]]:
    """Per target: (figure path, applies)."""
    qs = metrics["throughput"]["lubricated"]["quasi_static"]
    full = metrics["throughput"]["lubricated"]["full"]
    qs_path, qs_big = _best(qs["batched"], "episode_steps_per_s", LARGE_BATCH)
    full_path, _ = _best(full["batched"], "substeps_per_s")
    out = {
        "tick_median_us": _tick(metrics, "median"),
        "tick_p99_us": _tick(metrics, "p99"),
        "quasi_static_batched_steps_per_s": (
            "throughput.lubricated.quasi_static.batched." + qs_path,
            qs_big,
        ),
        "batched_over_loop": (
            "throughput.lubricated.quasi_static.batched_over_loop.value",
            qs_big,
        ),
        "full_batched_substeps_per_s": ("throughput.lubricated.full.batched." + full_path, True),
        "fit_grid_cold_s": ("fit.cold.value", bool(metrics["fit"]["setup"]["table1_grid"])),
    }
    job = metrics.get("main_job", {"skipped": True})
    for name, when in (("main_job_cold_s", "cold"), ("main_job_warm_s", "warm")):
        out[name] = (None, False) if job["skipped"] else (f"main_job.{when}.wall.value", True)
    return out


def cpu_floor(metrics: dict, name: str) -> float | None:
    """CPU seconds / cores of target ``name``'s work (module docstring), or None for a target
    that is not a wall time (:data:`CPU_OF`) or where the run recorded no CPU time for it (a
    section it skipped, a run from before CPU times)."""
    if name not in CPU_OF:
        return None
    try:
        cpu = float(lookup(metrics, CPU_OF[name]))
        cores = int(metrics["machine"]["cores"])
    except (KeyError, TypeError):
        return None
    return cpu / cores if cores > 0 else None


def evaluate(metrics: dict) -> dict:
    """{target name: {goal, sense, unit, what, figure, measured, applies, met, cpu_floor}}."""
    where = _where(metrics)
    out = {}
    for t in TARGETS:
        path, applies = where[t.name]
        v = None if path is None else float(lookup(metrics, path))
        ok = v is not None and (v <= t.goal if t.sense == "<=" else v >= t.goal)
        out[t.name] = {
            "goal": t.goal,
            "sense": t.sense,
            "unit": t.unit,
            "what": t.what,
            "figure": path,
            "measured": v,
            "applies": applies,
            "met": bool(applies and ok),
            "cpu_floor": cpu_floor(metrics, t.name),
        }
    return out
