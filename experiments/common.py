"""Shared plumbing of the experiment scripts: output folders, metrics, tables, progress.

Every experiment writes into its output directory ``metrics.json`` (finite numbers or
null, never NaN), ``table.md`` (ours beside the paper's), its PNG figures and the resolved
``config.toml``. Numbers over seeds are reported as mean and std (population std).
"""

import json
import math
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "Progress",
    "jsonable",
    "markdown_table",
    "mean_std",
    "write_json",
    "write_text",
]


def jsonable(x: Any) -> Any:
    """Nested Python/NumPy/JAX values → JSON types; non-finite floats become None."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if hasattr(x, "shape") and getattr(x, "shape", None) != ():
        return [jsonable(v) for v in np.asarray(x).tolist()]
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, bool | int | str) or x is None:
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    raise TypeError(f"cannot write {type(x).__name__} to JSON: {x!r}")


def write_json(path: Path, obj: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)  # atomic: an interrupted write never leaves a half file
    return path


def write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def mean_std(values, axis=0) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(values, float)
    return v.mean(axis=axis), v.std(axis=axis)


def fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    x = float(x)
    if not math.isfinite(x):
        return "–"
    return f"{x:.{digits}g}"


def fmt_pm(mu, sd, digits: int = 3) -> str:
    return f"{fmt(mu, digits)} ± {fmt(sd, 2)}"


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        lines.append("| " + " | ".join(c if isinstance(c, str) else fmt(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


class Progress:
    """A text progress bar on stderr (no dependency), silent when disabled."""

    def __init__(self, total: int, label: str, enabled: bool = True, width: int = 28):
        self.total, self.label, self.enabled, self.width = max(total, 1), label, enabled, width
        self.n, self.t0 = 0, time.perf_counter()
        self._draw()

    def update(self, k: int = 1, note: str = "") -> None:
        self.n = min(self.total, self.n + k)
        self._draw(note)

    def _draw(self, note: str = "") -> None:
        if not self.enabled:
            return
        frac = self.n / self.total
        bar = "#" * int(frac * self.width)
        el = time.perf_counter() - self.t0
        sys.stderr.write(
            f"\r{self.label:<18} [{bar:<{self.width}}] {self.n}/{self.total} {el:6.1f}s {note:<24}"
        )
        if self.n >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.n < self.total:
            self.n = self.total
            self._draw()
