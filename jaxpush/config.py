"""Configuration: TOML files → frozen dataclasses, dotted overrides, resolved dumps.

Config objects fix *structure* (neuron counts, horizons, capacities, file names) and
hold the defaults of the traced parameters; they are hashable and never traced. Each
module that needs a config section defines its own frozen dataclass next to the code
that uses it; this module only knows how to read, check, override and write them.

Supported field types: ``bool``, ``int``, ``float`` (an int is accepted), ``str``,
``typing.Literal[...]`` of strings, ``tuple[T, ...]`` and fixed tuples, ``T | None``
and nested frozen dataclasses (TOML tables).

Every error is a :class:`ConfigError` whose message names the dotted key, the value and
what was expected, e.g. ``fit.lr: expected float, got 'fast' (str)``.

Range rules are declared on the fields and checked in one place: a section declares
``lr: float = spec(3e-2, gt=0)`` and calls ``check(self, "fit")`` first in its
``__post_init__``, which raises ``fit.lr: expected > 0, got -1.0``. An upper bound on a
size carries the reason it exists (``reason=``, named in the message when it is exceeded).
Rules between fields stay explicit code after ``check``; those that bound memory (a
product of sizes) go through :func:`check_memory`, which names the fields and the
estimated bytes against one budget (:func:`memory_budget_bytes`).
"""

import dataclasses
import functools
import math
import os
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = [
    "MEMORY_BUDGET_ENV",
    "ConfigError",
    "Range",
    "apply_overrides",
    "check",
    "check_memory",
    "dumps",
    "format_bytes",
    "from_dict",
    "loads",
    "memory_budget_bytes",
    "parse_override",
    "replace_path",
    "spec",
    "to_dict",
    "toml_value",
]


class ConfigError(ValueError):
    """A config file or override is malformed; the message names the key."""


# ---------------------------------------------------------------------------- range rules

_RANGE = "jaxpush.range"  # the dataclass field metadata key of a Range


@dataclasses.dataclass(frozen=True)
class Range:
    """Range rules of one config field (a number, or every number of a tuple field).

    Attributes:
      gt, ge, lt, le: bounds (None: none); a NaN fails every bound.
      min_items, max_items: item count of a tuple field (None: any).
      reason: why the upper bound (``lt``/``le``/``max_items``) exists: what it protects
        (memory, an index range) or what a lab would ask for; named in the message when the
        upper bound is exceeded.
    """

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    min_items: int | None = None
    max_items: int | None = None
    reason: str = ""

    def expectation(self, name: str) -> str:
        """``> 0``, ``<= 4096`` or ``1 <= seeds <= 4096`` for the field called ``name``."""
        lo = (">", self.gt) if self.gt is not None else (">=", self.ge)
        hi = ("<", self.lt) if self.lt is not None else ("<=", self.le)
        if lo[1] is not None and hi[1] is not None:
            flip = {">": "<", ">=": "<="}[lo[0]]
            return f"{lo[1]!r} {flip} {name} {hi[0]} {hi[1]!r}"
        op, bound = lo if lo[1] is not None else hi
        return f"{op} {bound!r}"

    def _fails_low(self, v) -> bool:
        return (self.gt is not None and not v > self.gt) or (
            self.ge is not None and not v >= self.ge
        )

    def _fails_high(self, v) -> bool:
        return (self.lt is not None and not v < self.lt) or (
            self.le is not None and not v <= self.le
        )

    def validate(self, value: Any, key: str) -> None:
        """Raise :class:`ConfigError` naming ``key`` unless ``value`` obeys the rules."""
        if value is None:  # an optional field left unset
            return
        if isinstance(value, tuple):
            n = len(value)
            if self.min_items is not None and n < self.min_items:
                items = "item" if self.min_items == 1 else "items"
                raise ConfigError(
                    f"{key}: expected at least {self.min_items} {items}, got {n}: {list(value)!r}"
                )
            if self.max_items is not None and n > self.max_items:
                why = f" ({self.reason})" if self.reason else ""
                raise ConfigError(f"{key}: expected at most {self.max_items} items{why}, got {n}")
            if self._has_bounds():
                for i, v in enumerate(value):
                    self._validate_number(v, f"{key}[{i}]")
            return
        if self._has_bounds():
            self._validate_number(value, key)

    def _has_bounds(self) -> bool:
        return any(b is not None for b in (self.gt, self.ge, self.lt, self.le))

    def _validate_number(self, v: Any, key: str) -> None:
        if isinstance(v, tuple):  # e.g. the (x, y) points of a tuple of points
            for i, x in enumerate(v):
                self._validate_number(x, f"{key}[{i}]")
            return
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise TypeError(f"{key}: range rules apply to numbers, got {v!r}")
        high = self._fails_high(v)
        if self._fails_low(v) or high:
            name = key.rsplit(".", 1)[-1].split("[", 1)[0]
            why = f" ({self.reason})" if high and self.reason else ""
            raise ConfigError(f"{key}: expected {self.expectation(name)}{why}, got {v!r}")


def spec(
    default: Any = dataclasses.MISSING,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    min_items: int | None = None,
    max_items: int | None = None,
    reason: str = "",
) -> Any:
    """A dataclass field with a default and the :class:`Range` rules :func:`check` enforces.

    ``neurons: int = spec(32, ge=1, le=4096, reason="…")``; the field stays a plain field
    otherwise (``dataclasses.fields``, ``from_dict`` and ``dumps`` see no difference).
    """
    if gt is not None and ge is not None or lt is not None and le is not None:
        raise TypeError("spec: give at most one of gt/ge and one of lt/le")
    rng = Range(gt, ge, lt, le, min_items, max_items, reason)
    return dataclasses.field(default=default, metadata={_RANGE: rng})


@functools.cache
def _literal_choices(cls: type) -> dict[str, tuple]:
    """{field: allowed values} of the ``Literal[...]`` fields of a dataclass."""
    hints = typing.get_type_hints(cls)
    return {
        f.name: typing.get_args(hints[f.name])
        for f in dataclasses.fields(cls)
        if typing.get_origin(hints[f.name]) is typing.Literal
    }


def check(obj: Any, section: str) -> None:
    """Check every :func:`spec` field and every ``Literal`` field of the config dataclass
    ``obj`` (also when it is built in code, not read from a file); messages name
    ``section.field``. Call it first in ``__post_init__``, before the cross-field rules."""
    for name, choices in _literal_choices(type(obj)).items():
        v = getattr(obj, name)
        if v not in choices:
            listed = ", ".join(repr(a) for a in choices)
            raise ConfigError(f"{section}.{name}: expected one of {listed}, got {v!r}")
    for f in dataclasses.fields(obj):
        rng = f.metadata.get(_RANGE)
        if rng is not None:
            rng.validate(getattr(obj, f.name), f"{section}.{f.name}")


# ---------------------------------------------------------------------------- memory budget

MEMORY_BUDGET_ENV = "JAXPUSH_MEMORY_GIB"
# GiB. A quarter of a 16 GB laptop: the estimates count the main arrays of one program,
# and host copies, temporaries and XLA's own buffers come on top. A lab run asks for a few
# MiB; a machine with more memory raises the budget through the environment variable.
DEFAULT_MEMORY_GIB = 4.0


def memory_budget_bytes() -> float:
    """The memory a run may plan for, bytes: ``$JAXPUSH_MEMORY_GIB`` GiB (default 4)."""
    raw = os.environ.get(MEMORY_BUDGET_ENV, "").strip()
    if not raw:
        return DEFAULT_MEMORY_GIB * 2**30
    try:
        gib = float(raw)
    except ValueError:
        gib = float("nan")
    if not (math.isfinite(gib) and gib > 0):
        raise ConfigError(f"{MEMORY_BUDGET_ENV}: expected a size > 0 in GiB, got {raw!r}")
    return gib * 2**30


def format_bytes(n: float) -> str:
    """``512 B``, ``3.2 MiB``, ``1.5e+03 GiB``, …"""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            v = n / size
            return f"{v:.3g} {unit}" if v < 1e4 else f"{v:.2e} {unit}"
    return f"{n:.0f} B"


def check_memory(keys: Sequence[str], nbytes: float, what: str) -> None:
    """Refuse a config whose estimated memory ``nbytes`` exceeds the budget.

    Args:
      keys: the dotted keys whose product sets the size (named in the message).
      nbytes: the estimate, bytes.
      what: what holds the memory and how the estimate is made up, e.g.
        ``"the exploration record (8 seeds × 8 tracks × 1001 periods × 140 B)"``.
    """
    budget = memory_budget_bytes()
    if not nbytes <= budget:
        raise ConfigError(
            f"{' × '.join(keys)}: {what} needs about {format_bytes(nbytes)}, more than the "
            f"{format_bytes(budget)} memory budget; lower one of them (or raise "
            f"{MEMORY_BUDGET_ENV})"
        )


# ---------------------------------------------------------------------------- reading


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _check_value(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _check_value(arg, value, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{key}: expected {_type_name(tp)}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(f"{key}: expected one of {choices}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(
                f"{key}: expected a list ({_type_name(tp)}), got {value!r} ({type(value).__name__})"
            )
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_check_value(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} items, got {len(value)}: {value!r}")
        return tuple(
            _check_value(a, v, f"{key}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=False))
        )
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a table, got {value!r} ({type(value).__name__})")
        return from_dict(tp, value, prefix=key + ".")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected bool, got {value!r} ({type(value).__name__})")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected int, got {value!r} ({type(value).__name__})")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected float, got {value!r} ({type(value).__name__})")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite float, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected str, got {value!r} ({type(value).__name__})")
        return value
    raise ConfigError(f"{key}: unsupported config field type {_type_name(tp)}")


def from_dict(cls: type[T], data: Mapping[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and wrong types.

    Missing keys take the dataclass defaults; a missing key without default is an error.
    After construction, ``__post_init__`` of the dataclass may raise ``ConfigError`` for
    out-of-range values.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known keys: {known})")
    kwargs = {}
    for name, f in fields.items():
        key = prefix + name
        if name in data:
            kwargs[name] = _check_value(hints[name], data[name], key)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{key}: required key is missing")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {e}") from e


def to_dict(obj: Any) -> dict[str, Any]:
    """Plain nested dict of a config dataclass (tuples become lists, None is dropped)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None:
            continue
        if dataclasses.is_dataclass(v):
            v = to_dict(v)
        elif isinstance(v, tuple):
            v = [to_dict(x) if dataclasses.is_dataclass(x) else x for x in v]
        out[f.name] = v
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``"fit.lr=3e-3"`` into ``(["fit", "lr"], 0.003)``.

    The value is read as a TOML value (numbers, booleans, quoted strings, arrays); a bare
    word that is not valid TOML is taken as a string, so ``--set plant.kind=full`` works.
    """
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY=VALUE, e.g. fit.lr=3e-3")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"override {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Return a deep copy of ``data`` with each ``KEY=VALUE`` override applied."""
    out = _deepcopy(data)
    for text in overrides:
        keys, value = parse_override(text)
        node = out
        for i, k in enumerate(keys[:-1]):
            nxt = node.setdefault(k, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{'.'.join(keys[: i + 1])}: is a value, not a table")
            node = nxt
        node[keys[-1]] = value
    return out


def _deepcopy(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _deepcopy(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def loads(text: str, cls: type[T], overrides: Sequence[str] = (), source: str = "<string>") -> T:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: invalid TOML: {e}") from e
    return from_dict(cls, apply_overrides(data, overrides))


def replace_path(obj: T, dotted: str, value: Any) -> T:
    """``dataclasses.replace`` along a dotted path, type-checked like an override."""
    data = apply_overrides(to_dict(obj), [])
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return from_dict(type(obj), data)


def toml_value(v: Any) -> str:
    """One value as TOML text (bool, number, string, or a list of them)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def _dump_table(data: Mapping[str, Any], prefix: str, lines: list[str]) -> None:
    scalars = {k: v for k, v in data.items() if not isinstance(v, Mapping)}
    tables = {k: v for k, v in data.items() if isinstance(v, Mapping)}
    if prefix and scalars:
        lines.append(f"[{prefix}]")
    for k, v in scalars.items():
        lines.append(f"{k} = {toml_value(v)}")
    if scalars:
        lines.append("")
    for k, v in tables.items():
        _dump_table(v, f"{prefix}.{k}" if prefix else k, lines)


def dumps(obj: Any) -> str:
    """TOML text of a config dataclass; ``loads(dumps(c), type(c)) == c``."""
    lines: list[str] = []
    _dump_table(to_dict(obj), "", lines)
    return "\n".join(lines).rstrip() + "\n"
