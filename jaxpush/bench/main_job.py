"""Section ``main_job``: the README's main job (``jaxpush run configs/icra.toml``), cold and
warm, each in a fresh interpreter as a user runs it.

Cold: a new, empty persistent compilation cache (``JAXPUSH_COMPILATION_CACHE`` pointed at a
temporary folder); warm: the same command again with the cache the cold run left: XLA's
compiled programs and, in its ``jaxpush-programs`` subfolder, the traced programs of
``jaxpush.program_cache`` (``cache_entries`` and ``stored_programs`` count them). Each
figure is the wall time of the whole command (interpreter start, imports, collection,
fitting, tracking, report and figure); the run's own ``wall_time_s`` (``metrics.json``) is
recorded beside it, and the CPU seconds the command used (user + system, all its threads):
CPU over wall is the number of cores it kept busy (XLA's compiler runs on several threads, so
a cold run that keeps both cores of a 2-core machine busy is bound by the work of compiling,
not by waiting). The config is the repository's ``configs/icra.toml``; without it (an
installed package without the repository) the section is skipped.
"""

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jaxpush.bench.machine as M
from jaxpush.program_cache import STORE_SUBFOLDER

__all__ = ["CONFIG", "run"]

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "icra.toml"


def _once(out: Path, cache: Path) -> dict:
    from jaxpush import io

    env = {**os.environ, "JAXPUSH_COMPILATION_CACHE": str(cache)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [
        sys.executable,
        "-m",
        "jaxpush.cli",
        "run",
        str(CONFIG),
        "--out",
        str(out),
        "--no-progress",
    ]
    cpu0, t0 = M.cpu_seconds(children=True), time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    cpu = M.cpu_seconds(children=True) - cpu0
    if done.returncode != 0:
        raise RuntimeError(f"main job failed (exit {done.returncode}):\n{done.stderr[-4000:]}")
    inner = io.read_json(out / "metrics.json")["wall_time_s"]
    figures = {"wall": M.value(wall, "s"), "in_process": M.value(inner, "s")}
    return figures | ({"cpu": M.value(cpu, "s")} if math.isfinite(cpu) else {})


def run(sizes) -> dict:
    """The section, in child processes (``sizes.main_job`` = 0 skips it)."""
    if not sizes.main_job or not CONFIG.exists():
        return {"skipped": True, "config": str(CONFIG)}
    with tempfile.TemporaryDirectory(prefix="jaxpush-main-job-") as tmp:
        tmp = Path(tmp)
        cold = _once(tmp / "cold", tmp / "cache")
        warm = _once(tmp / "warm", tmp / "cache")
        compiled = sum(1 for p in (tmp / "cache").iterdir() if p.is_file())
        traced = len(list((tmp / "cache" / STORE_SUBFOLDER).glob("*.program")))
    return {
        "skipped": False,
        "config": "configs/icra.toml",
        "cold": cold,
        "warm": warm,
        "cache_entries": compiled,
        "stored_programs": traced,
    }
