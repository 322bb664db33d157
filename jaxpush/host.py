"""The machine a run executes on: what its results depend on besides the code and the seeds.

XLA compiles every program for the CPU it finds. The vector width it may use (AVX2's 8
float32 lanes or AVX-512's 16) sets the order in which its loops sum, so one commit, config
and seed give other bits on another CPU, and a closed loop carries a last-bit difference
into a different trajectory (README, *Results*: the main job's fits differed between an
AVX2 and an AVX-512 machine even with XLA's code held to AVX2, the closed loops did not).
:func:`describe` is the record every ``metrics.json`` and ``bench.json`` keeps, so that two
results can be told apart by machine before they are compared; ``jaxpush bench --compare``
names the fields in which two runs' machines differ.

Only the standard library and jax; nothing here starts a backend except :func:`describe`.
"""

import os
import platform

from jaxpush import io

__all__ = [
    "MACHINE_FIELDS",
    "VECTOR_FLAGS",
    "cpu_model",
    "describe",
    "machine_differences",
    "vector_flags",
]

# the CPU flags (Linux /proc/cpuinfo spelling) that change what XLA's CPU code may use
VECTOR_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "asimd",
    "sve",
    "sve2",
)
CPUINFO = "/proc/cpuinfo"
# fields of two records that make their timings and bits incomparable
MACHINE_FIELDS = ("cpu_model", "vector_flags", "cores", "jax", "jaxlib", "backend", "xla_flags")


def _cpuinfo() -> dict[str, str]:
    try:
        return io.read_key_values(CPUINFO)
    except OSError:  # not Linux
        return {}


def cpu_model(info: dict[str, str] | None = None) -> str:
    """The CPU's model name (``/proc/cpuinfo``, or its parsed ``info``), else what
    ``platform`` knows."""
    info = _cpuinfo() if info is None else info
    return info.get("model name") or platform.processor() or platform.machine() or "unknown"


def vector_flags(info: dict[str, str] | None = None) -> list[str]:
    """Those of :data:`VECTOR_FLAGS` the CPU reports (x86 ``flags``, Arm ``Features``) in
    ``/proc/cpuinfo`` (or its parsed ``info``), in that order; empty where it is not
    readable."""
    info = _cpuinfo() if info is None else info
    have = set((info.get("flags") or info.get("Features") or "").split())
    return [f for f in VECTOR_FLAGS if f in have]


def _memory_gib() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        return float("nan")


def describe() -> dict:
    """CPU model and vector flags, cores, memory (GiB), platform, Python, jax and jaxlib
    versions, backend, devices and ``XLA_FLAGS``."""
    import jax
    import jaxlib

    info = _cpuinfo()  # read once for both fields
    return {
        "cpu_model": cpu_model(info),
        "vector_flags": vector_flags(info),
        "cores": os.cpu_count(),
        "memory_gib": _memory_gib(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": getattr(jaxlib, "__version__", "unknown"),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def machine_differences(new: dict, old: dict) -> list[str]:
    """The :data:`MACHINE_FIELDS` in which two :func:`describe` records differ; a field one
    record lacks counts as different (an older record without ``vector_flags`` cannot show
    that its CPU was the same)."""
    return [k for k in MACHINE_FIELDS if new.get(k) != old.get(k)]
