"""How every jaxpush program is compiled: the XLA options, and :func:`jit` /
:func:`filter_jit`, ``jax.jit`` / ``eqx.filter_jit`` with those options.

One option today, on the CPU backend: XLA hands only matrix products (``dot``) to its
YNNPACK library fusions, not reductions or elementwise code
(``xla_cpu_experimental_ynn_fusion_type = LIBRARY_FUSION_TYPE_DOT``). With XLA's defaults a
YNNPACK reduction summed a small axis (the x, y of a distance) in an order that depends on
the batch width, so a lane of the benchmark's closed loop in a batch of 4096 episodes gave
other bits than the same lane in a batch of 256 (882 of 2816 metric values differed) or of
16; with this option the lanes of batches from 16 to 4096 are the same bits
(``tests/unit/test_compiling.py``). Narrower batches can still differ in the last bits (a
batch of one is a program of its own; a sweep's shards of 3 lanes differed from the same 12
lanes on one device). The
benchmark times the quasi-static loop compiled both ways side by side (``jaxpush bench``).

The options are found once per process, at the first compile of a jaxpush program (not at
import: the backend must not start before the CLI has configured it): a jaxlib that does
not know an option compiles without it. Every ``jax.jit`` and ``eqx.filter_jit`` of the
package goes through this module, so one computation compiled in two places gives the same
bits (``tests/unit/test_layering.py`` refuses a direct one).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax._src import core as _jax_core  # trace_state_clean: no public spelling

__all__ = ["CANDIDATE_OPTIONS", "export", "filter_jit", "jit", "options", "top_level"]

# option -> value, in the syntax of XLA's flags; each kept only where the backend takes it
CANDIDATE_OPTIONS: dict[str, str] = {
    "xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT",
}

_options: dict[str, str] | None = None
_lock = threading.Lock()


def _probe():
    return jnp.zeros(())


def options() -> dict[str, str]:
    """The compile options of this process (a copy): those of :data:`CANDIDATE_OPTIONS`
    that the default backend accepts, each tried once on a trivial program."""
    global _options
    with _lock:
        if _options is None:
            found = {}
            for name, value in CANDIDATE_OPTIONS.items():
                try:
                    jax.jit(_probe, compiler_options={name: value}).lower().compile()
                except Exception:  # an unknown option: this jaxlib compiles without it
                    continue
                found[name] = value
            _options = found
        return dict(_options)


def top_level(args) -> bool:
    """Whether a call with arguments ``args`` (any pytree) compiles a program of its own:
    not inside another jit, vmap or grad. XLA takes options from a top-level program only;
    a nested call is part of the outer program and compiles with its options."""
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(args)):
        return False
    clean = getattr(_jax_core, "trace_state_clean", None)  # also: no tracer among the args
    return True if clean is None else bool(clean())


class _Lazy:
    """A jitted function made at its first use, when the options can be read; inside
    another transformation the same function without options."""

    def __init__(self, make: Callable[[dict], Callable], fn: Callable, xla_defaults: bool):
        self._make = make
        self._xla_defaults = xla_defaults
        self._top: Callable | None = None
        self._nested: Callable | None = None
        self._lock = threading.Lock()
        functools.update_wrapper(self, fn)

    def _get(self, top: bool = True) -> Callable:
        with self._lock:  # threads side by side share one jitted function and its compiles
            if top and self._top is None:
                self._top = self._make({} if self._xla_defaults else options())
            if not top and self._nested is None:
                self._nested = self._make({})
            return self._top if top else self._nested

    def __call__(self, *args, **kwargs):
        return self._get(top_level((args, kwargs)))(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._get(top_level((args, kwargs))).lower(*args, **kwargs)

    def __get__(self, obj, objtype=None):  # a decorated method binds like a function
        return self if obj is None else functools.partial(self, obj)


def jit(fn: Callable | None = None, *, xla_defaults: bool = False, **jit_kwargs: Any):
    """``jax.jit(fn, **jit_kwargs)`` compiled with :func:`options` (with XLA's own defaults
    for ``xla_defaults``: the benchmark's comparison); a decorator with or without
    arguments."""
    if fn is None:
        return functools.partial(jit, xla_defaults=xla_defaults, **jit_kwargs)
    return _Lazy(lambda opts: jax.jit(fn, compiler_options=opts, **jit_kwargs), fn, xla_defaults)


def filter_jit(fn: Callable | None = None, *, xla_defaults: bool = False, **jit_kwargs: Any):
    """``eqx.filter_jit(fn, **jit_kwargs)`` compiled with :func:`options` (XLA's defaults
    for ``xla_defaults``); a decorator with or without arguments."""
    if fn is None:
        return functools.partial(filter_jit, xla_defaults=xla_defaults, **jit_kwargs)
    return _Lazy(
        lambda opts: eqx.filter_jit(fn, compiler_options=opts, **jit_kwargs), fn, xla_defaults
    )


def export(fn: Callable):
    """``jax.export.export(jax.jit(fn))``: lowering only (no compile, no options); the
    exported program compiles with the options through ``jit(exported.call)``."""
    return jax.export.export(jax.jit(fn))
