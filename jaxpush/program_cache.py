"""Traced programs kept on disk: :func:`persistent_jit`, a ``compiling.filter_jit`` whose traced
and lowered program survives the process.

JAX's persistent compilation cache skips XLA's compile, but every new process still traces
the Python function and lowers it to StableHLO before it can look the compile up: for the
main job's tracking and exploration programs that is 1.5–3 s each, most of a warm run. With
a store set (:func:`use_store`; the CLI sets a ``jaxpush.io.ProgramFolder`` inside its
compilation cache), :func:`persistent_jit` exports the traced program with ``jax.export``
the first time and, in a later process, calls the deserialized program without running the
Python function. Without a store, and inside another transformation (jit, vmap, grad), it
is ``compiling.filter_jit`` exactly.

A program is looked up by a SHA-256 key over everything that can change what tracing
would produce:

- the source of every module of the ``jaxpush`` package (the store's ``code_digest``, read
  once when it is made: editing any file of the package invalidates every stored program);
- the versions of jax, jaxlib, equinox and numpy, the backend platform, and the values of
  JAX's configuration (x64, matmul precision, PRNG implementation, …; not the options that
  only change logging or caching);
- the function's module and name;
- the static part of the arguments (everything that is not an array, as ``eqx.filter_jit``
  splits them), pickled, and the shapes, dtypes and weak types of the array leaves.

The static part must pickle, and every class and function it refers to must come from
jaxpush or the libraries whose versions are in the key (:data:`_TRUSTED_ROOTS`): a function
or a class defined in a notebook or a script, a lambda or a closure cannot be fingerprinted
(its code is not in the key), and such a call runs through ``compiling.filter_jit``
instead. A stored entry that does not load (damaged, another format) is traced again and
replaced. This module makes the bytes; the store (:class:`ProgramStore`) keeps them and
knows the code they came from; entries are pickles, trusted like the rest of the user's
cache folder. A store that cannot be written costs a warning, not the run. The exported
program is the StableHLO that the direct jit compiles, compiled with the same options
(``jaxpush.compiling``), so the results are bit for bit those of ``compiling.filter_jit``
(tests/unit/test_program_cache.py; the main job's metrics, compared leaf by leaf).
"""

from __future__ import annotations

import functools
import hashlib
import pickle
import re
import threading
import types
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import equinox as eqx
import jax
import numpy as np

from jaxpush import compiling

__all__ = [
    "STORE_SUBFOLDER",
    "CacheStats",
    "ProgramStore",
    "persistent_jit",
    "stats",
    "store",
    "use_store",
]

STORE_SUBFOLDER = "jaxpush-programs"  # the CLI's store: this subfolder of its XLA cache

_FORMAT = 1
_TRUSTED_ROOTS = frozenset(
    {"jaxpush", "jax", "jaxlib", "equinox", "numpy", "builtins", "collections", "typing",
     "functools", "operator", "math", "enum", "dataclasses", "copyreg"}
)  # fmt: skip

# JAX options that change logging, caching or error reports but not a traced program.
_IRRELEVANT_CONFIG = re.compile(
    r"jax_(log_compiles|explain_cache_misses|logging_level|debug_log_modules|"
    r"compilation_cache_.*|enable_compilation_cache|persistent_cache_.*|"
    r"raise_persistent_cache_errors|dump_ir_.*|include_debug_info_in_dumps|"
    r"traceback_.*|include_full_tracebacks_in_locations|pprint_use_color|"
    r"tracer_error_num_traceback_frames)$"
)


class ProgramStore(Protocol):
    """Where stored programs live: bytes by key (a hex string), and ``code_digest``, a
    digest of the jaxpush source they are traced from (part of every key)."""

    code_digest: bytes

    def get(self, key: str) -> bytes | None: ...

    def put(self, key: str, blob: bytes) -> None: ...


_store: ProgramStore | None = None
_lock = threading.Lock()


@dataclass
class CacheStats:
    """Counters of this process, per kind of lookup (for tests and diagnostics); ``reasons``
    says why the last calls that could not be keyed ran through ``compiling.filter_jit``."""

    memory_hits: int = 0
    store_hits: int = 0
    traced: int = 0
    uncacheable: int = 0
    reasons: deque[str] = field(default_factory=lambda: deque(maxlen=20))


_stats = CacheStats()


def stats() -> CacheStats:
    """This process's counters (a live object)."""
    return _stats


def use_store(where: ProgramStore | None) -> None:
    """Keep programs in ``where``; None turns the store off."""
    global _store
    _store = where


def store() -> ProgramStore | None:
    """The store in use, or None."""
    return _store


class _Uncacheable(Exception):
    pass


class _TrustedPickler(pickle.Pickler):
    """Pickles by reference only what the key's source digest and versions cover."""

    def reducer_override(self, obj):
        if isinstance(obj, (types.FunctionType, types.BuiltinFunctionType, type)):
            module = getattr(obj, "__module__", None) or ""
            if module.split(".")[0] not in _TRUSTED_ROOTS or "<locals>" in obj.__qualname__:
                raise _Uncacheable(f"{module}.{obj.__qualname__} is not fingerprintable")
        return NotImplemented


def _fingerprint(obj: Any) -> bytes:
    buf = _BytesSink()
    try:
        _TrustedPickler(buf, protocol=5).dump(obj)
    except _Uncacheable:
        raise
    except Exception as e:  # anything that does not pickle cannot be keyed
        raise _Uncacheable(f"static arguments do not pickle ({type(e).__name__}: {e})") from e
    return buf.digest()


class _BytesSink:
    def __init__(self):
        self._h = hashlib.sha256()

    def write(self, b) -> int:
        self._h.update(b)
        return len(b)

    def digest(self) -> bytes:
        return self._h.digest()


_versions: bytes | None = None


def _environment_digest() -> bytes:
    """Library versions and platform (read once), and the JAX config as it is now (a test or
    a notebook may switch x64 on between two calls)."""
    global _versions
    if _versions is None:
        import equinox
        import jaxlib

        _versions = "\0".join(
            [
                f"format {_FORMAT}",
                f"jax={jax.__version__}",
                f"jaxlib={jaxlib.__version__}",
                f"equinox={equinox.__version__}",
                f"numpy={np.__version__}",
                f"platform={jax.default_backend()}",
            ]
        ).encode()
    values = jax.config.values
    config = "\0".join(
        f"{k}={values[k]!r}" for k in sorted(values) if not _IRRELEVANT_CONFIG.match(k)
    )
    return hashlib.sha256(_versions + b"\0" + config.encode()).digest()


def _spec(x) -> jax.ShapeDtypeStruct:
    weak = bool(getattr(x, "weak_type", False))
    return jax.ShapeDtypeStruct(np.shape(x), x.dtype, weak_type=weak)


def _aval(s: jax.ShapeDtypeStruct) -> tuple:
    return (tuple(s.shape), str(s.dtype), bool(s.weak_type))


class _Slot:
    """Where an array output goes in a stored output template."""


@dataclass(frozen=True)
class _Program:
    exported: jax.export.Exported
    call: Callable
    template: Any  # the output pytree, each array replaced by a _Slot (what is stored)
    out_leaves: list  # the template flattened in this process: a treedef does not survive
    out_tree: Any  # pickling (equinox's sentinels would not be its own), an object does

    def outputs(self, arrays: list) -> Any:
        it = iter(arrays)
        return jax.tree_util.tree_unflatten(
            self.out_tree, [next(it) if isinstance(x, _Slot) else x for x in self.out_leaves]
        )


def _program(exported: jax.export.Exported, template: Any) -> _Program:
    leaves, tree = jax.tree_util.tree_flatten(template)
    return _Program(exported, compiling.jit(exported.call), template, leaves, tree)


def _count(counter: str) -> None:
    with _lock:
        setattr(_stats, counter, getattr(_stats, counter) + 1)


def persistent_jit(fn: Callable) -> Callable:
    """``compiling.filter_jit(fn)`` whose traced program is kept in the store (module docstring).

    ``fn`` must be a module-level function of jaxpush (its code is in the key).
    """
    name = f"{fn.__module__}.{fn.__qualname__}"
    if fn.__module__.split(".")[0] != "jaxpush" or "<" in fn.__qualname__:
        raise TypeError(f"persistent_jit: {name} is not a module-level function of jaxpush")
    direct = compiling.filter_jit(fn)
    programs: dict[str, _Program] = {}

    def call(*args, **kwargs):
        where = _store
        if where is None:
            return direct(*args, **kwargs)
        dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
        leaves, tree = jax.tree_util.tree_flatten(dynamic)
        if not compiling.top_level(leaves):
            # inside another jit, vmap or grad: part of that program (an exported call
            # would not batch or differentiate), as a jit nests
            return direct(*args, **kwargs)
        specs = [_spec(x) for x in leaves]
        try:
            key = hashlib.sha256(
                where.code_digest
                + _environment_digest()
                + name.encode()
                + _fingerprint((static, tree, [_aval(s) for s in specs]))
            ).hexdigest()
        except _Uncacheable as e:
            _count("uncacheable")
            _stats.reasons.append(f"{name}: {e}")
            return direct(*args, **kwargs)
        program = programs.get(key)
        if program is not None:
            _count("memory_hits")
        else:
            program = _load(where, key)
            if program is None:
                program = _export(fn, tree, static, specs)
                _save(where, key, program)
                _count("traced")
            else:
                _count("store_hits")
            programs[key] = program
        return program.outputs(program.call(*leaves))

    return functools.update_wrapper(call, fn)


def _export(fn: Callable, tree, static, specs: list[jax.ShapeDtypeStruct]) -> _Program:
    box: dict[str, Any] = {}

    def flat(*xs):
        args, kwargs = eqx.combine(jax.tree_util.tree_unflatten(tree, xs), static)
        out = fn(*args, **kwargs)
        box["template"] = jax.tree_util.tree_map(lambda x: _Slot() if eqx.is_array(x) else x, out)
        return [x for x in jax.tree_util.tree_leaves(out) if eqx.is_array(x)]

    exported = compiling.export(flat)(*specs)
    return _program(exported, box["template"])


def _save(where: ProgramStore, key: str, program: _Program) -> None:
    try:
        blob = pickle.dumps(
            (_FORMAT, bytes(program.exported.serialize()), program.template), protocol=5
        )
    except Exception as e:  # a program that does not serialize is still used in memory
        warnings.warn(f"program_cache: not stored ({type(e).__name__}: {e})", stacklevel=3)
        return
    try:
        where.put(key, blob)
    except OSError as e:  # a full or read-only cache folder costs the next run a trace
        warnings.warn(f"program_cache: not stored ({e})", stacklevel=3)


def _load(where: ProgramStore, key: str) -> _Program | None:
    blob = where.get(key)
    if blob is None:
        return None
    try:
        fmt, serialized, template = pickle.loads(blob)
        if fmt != _FORMAT:
            return None
        exported = jax.export.deserialize(bytearray(serialized))
    except Exception:  # a damaged or foreign entry: trace again and replace it
        return None
    return _program(exported, template)
