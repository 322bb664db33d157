"""Figures of a ``bench.json``, and the ratios new/old of two runs.

A figure is a dict with a ``"unit"`` inside one of the :data:`SECTIONS` (``machine``
helpers :func:`~jaxpush.bench.machine.stats`, :func:`~jaxpush.bench.machine.rate`,
:func:`~jaxpush.bench.machine.value`); its statistics are its other numeric entries but
the sample counts ``n`` and ``repeats``. A comparison takes each figure's headline
statistics (:data:`HEADLINE`: median, p99, value) present in both runs at the same path,
and names the fields in which the two runs' machines differ
(:func:`jaxpush.host.machine_differences`): a ratio across machines measures the machine as
much as the code.
"""

import math

from jaxpush import host

__all__ = ["COUNTS", "HEADLINE", "SECTIONS", "compare_runs", "figures", "statistics"]

SECTIONS = ("tick", "throughput", "fit", "memory", "scaling", "main_job")
COUNTS = ("n", "repeats")
HEADLINE = ("median", "p99", "value")


def _walk(node, path: str):
    if isinstance(node, dict):
        if "unit" in node:
            yield path, node
            return
        for k, v in node.items():
            yield from _walk(v, f"{path}.{k}" if path else str(k))


def figures(metrics: dict) -> dict[str, dict]:
    """{dotted path: figure dict} of every figure in the sections of ``metrics``."""
    out = {}
    for s in SECTIONS:
        if s in metrics:
            out.update(dict(_walk(metrics[s], s)))
    return out


def statistics(fig: dict) -> dict[str, float]:
    """The numeric statistics of a figure (counts and the unit left out)."""
    return {
        k: v
        for k, v in fig.items()
        if k not in COUNTS and isinstance(v, int | float) and not isinstance(v, bool)
    }


def compare_runs(new: dict, old: dict) -> dict:
    """{"against": the old run's commit and quick flag, "machine_differs": the machine
    fields that differ (empty on the same machine), "ratios": {path.stat: {old, new, ratio,
    unit}}} for every headline statistic both runs have (old > 0, both finite)."""
    fn, fo = figures(new), figures(old)
    ratios = {}
    for path, f in fn.items():
        g = fo.get(path)
        if g is None or g.get("unit") != f["unit"]:
            continue
        sn, so = statistics(f), statistics(g)
        for k in HEADLINE:
            a, b = sn.get(k), so.get(k)
            if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
                continue
            ratios[f"{path}.{k}"] = {"old": b, "new": a, "ratio": a / b, "unit": f["unit"]}
    return {
        "against": {"commit": old.get("commit", "unknown"), "quick": old.get("quick")},
        "machine_differs": host.machine_differences(new.get("machine", {}), old.get("machine", {})),
        "ratios": ratios,
    }
