"""The ``jaxpush`` command line.

Each subcommand is a thin parser that imports its implementation lazily (so
``jaxpush --help`` is fast and does not import jax) and calls it with the parsed
arguments.

Exit status. Every expected failure ends with one line on stderr, never a traceback:

  0    success (``plan``: a path was found)
  1    a runtime fault: a fit that diverged (``jaxpush.fit.FitDivergedError``), an
       operating-system error such as a full disk or a permission denied while writing
       (``OSError``), memory exhausted (``MemoryError``, XLA's RESOURCE_EXHAUSTED);
       ``plan``: no path found
  2    bad input: a config key or value (``ConfigError``, with the dotted key), a data
       set (``jaxpush.data.DataError``), a malformed file (``jaxpush.io.FileFormatError``),
       an unusable ``--out`` (``jaxpush.io.OutputDirError``), a missing file, a bad
       command line
  130  interrupted (Ctrl-C)

Any other exception is a bug and keeps its traceback. ``--debug`` re-raises the expected
ones too.

Compilation cache. Every command keeps JAX's persistent compilation cache in
``$JAXPUSH_COMPILATION_CACHE`` (default ``$XDG_CACHE_HOME/jaxpush/xla``, i.e.
``~/.cache/jaxpush/xla``), so a second run of the same config skips most compilation; set
it to ``off`` to disable. A ``JAX_COMPILATION_CACHE_DIR`` of the user's own wins. Every
program is cached, however quick its compile (JAX's default keeps only those over 1 s): the
main job compiles some seventy programs, many of them small ones of ≈ 50 ms, which a warm
cache serves too (``jaxpush bench`` measures the main job cold and warm). The folder's
``jaxpush-programs`` subfolder keeps the traced programs of the big entry points
(``jaxpush.program_cache``: the tracking and exploration batches, the plant's tables, the
oracle's gains), so a warm run does not trace them in Python either; ``off`` turns both off.
"""

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence

from jaxpush.config import ConfigError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAULT", "EXIT_INTERRUPTED", "compilation_cache_dir", "main"]

EXIT_FAULT = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

# name -> (help, "module:function" taking argparse.Namespace, parser builder)
_COMMANDS: dict[str, tuple[str, str, Callable[[argparse.ArgumentParser], None]]] = {}


def _command(name: str, help: str, target: str):
    def register(build: Callable[[argparse.ArgumentParser], None]):
        _COMMANDS[name] = (help, target, build)
        return build

    return register


class _UsageError(Exception):
    """A malformed command line (argparse's error, as one line instead of usage + exit)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{message} (see {self.prog} --help)")


def _force(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--force", action="store_true", help="replace the outputs of an earlier run at --out"
    )


def _overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set fit.lr=3e-3 (repeatable)",
    )


@_command("run", "run an experiment config end to end", "jaxpush.commands.run:cli_run")
def _run(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="experiment TOML file, e.g. configs/icra.toml")
    p.add_argument("--out", default=None, help="output directory (default runs/<name>)")
    p.add_argument("--seeds", type=int, default=None, help="override experiment.seeds")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    _force(p)
    _overrides(p)


@_command("collect", "simulate a manual-like training data set", "jaxpush.commands.run:cli_collect")
def _collect(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="TOML with [plant], [camera], [collect]")
    p.add_argument("--out", required=True, help="output .npz or .csv file")
    p.add_argument("--seed", type=int, default=0)
    _force(p)
    _overrides(p)


@_command("fit", "fit a motion model to a data set", "jaxpush.commands.fit:cli_fit")
def _fit(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="data set (.npz or .csv, schema in jaxpush.data)")
    p.add_argument("--config", default=None, help="TOML with [model] and [fit] sections")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-progress", action="store_true")
    _force(p)
    _overrides(p)


@_command(
    "sweep", "run a config over a grid of parameters and seeds", "jaxpush.commands.sweep:cli_sweep"
)
def _sweep(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="base experiment TOML (a tracking config)")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,…",
        help="a grid axis, e.g. --grid control.lam=1,2,5 (repeatable)",
    )
    p.add_argument("--seeds", type=int, default=None, help="seeds per grid point")
    p.add_argument("--out", default=None, help="output directory (default runs/sweep)")
    p.add_argument("--chunk", type=int, default=0, help="episodes per compiled chunk (0: all)")
    p.add_argument("--no-progress", action="store_true")
    _force(p)
    _overrides(p)


@_command(
    "hardware",
    "run the real-time loop (simulated rig with --sim)",
    "jaxpush.experiments.hardware_sim:cli_hardware",
)
def _hardware(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sim",
        metavar="CONFIG",
        required=True,
        help="run against the simulated camera and coil driver on the full plant",
    )
    p.add_argument(
        "--out", default=None, help="output directory, new or empty (default runs/hardware)"
    )
    p.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT@FRAME",
        help="start a fault at a frame (repeatable): driver-raise, driver-nak, camera-raise, "
        "camera-none, camera-frozen or clock-stuck; the run must end with the field at zero",
    )
    _force(p)
    _overrides(p)


@_command(
    "calibrate-rolling",
    "fit the lone robot's friction, gap and moment to a measured speed-vs-frequency curve",
    "jaxpush.commands.calibrate:cli_calibrate_rolling",
)
def _calibrate_rolling(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "data", help="CSV with a header and columns freq_hz,speed_um_s (a row per robot)"
    )
    p.add_argument(
        "--radius-um", type=float, required=True, help="robot radius a, µm (plant.radius_um)"
    )
    p.add_argument(
        "--out", required=True, help="output .json; FILE.toml and FILE.png are written beside it"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="plant.KEY=VALUE",
        help="hold a fitted parameter fixed (plant.friction, plant.friction_cap, "
        "plant.gap_um, plant.moment_a_m2) or configure the plant, e.g. "
        "--set plant.field_mt=8 (repeatable)",
    )
    _force(p)


@_command(
    "bench",
    "measure controller tick, throughput, fitting, memory and scaling",
    "jaxpush.commands.bench:cli_bench",
)
def _bench(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out", default=None, help="output directory, new or empty (default runs/bench)"
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke run of every section")
    p.add_argument(
        "--compare",
        nargs="+",
        metavar="JSON",
        default=None,
        help="OLD.json: add the ratios new/old of every figure; OLD.json NEW.json: compare "
        "two earlier runs without running",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _force(p)


@_command(
    "plan", "plan an object path on a map (discs and/or an image)", "jaxpush.commands.plan:cli_plan"
)
def _plan(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="TOML with [plan] and [map] sections")
    p.add_argument("--out", required=True, help="output directory")
    _force(p)
    _overrides(p)


@_command(
    "reproduce",
    "regenerate every result the README reports (docs/results) and its tables",
    "jaxpush.commands.reproduce:cli_reproduce",
)
def _reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="docs/results", help="results folder (one per experiment)")
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke version)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="only these results")
    p.add_argument("--no-run", action="store_true", help="run nothing (with --readme)")
    p.add_argument("--readme", default=None, help="rewrite this README's generated blocks")
    p.add_argument("--no-progress", action="store_true")


def _debug(p: argparse.ArgumentParser, default) -> None:
    p.add_argument(
        "--debug",
        action="store_true",
        default=default,
        help="show the traceback of an expected failure instead of one line",
    )


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="jaxpush",
        description="Learned models, adaptive QP control, simulation and planning for "
        "magnetic micro-robots that push objects without contact.",
    )
    _debug(parser, False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (help, _, build) in _COMMANDS.items():
        p = sub.add_parser(name, help=help, description=help)
        build(p)
        _debug(p, argparse.SUPPRESS)  # after the command too; keeps the global one
    return parser


def _one_line(e: BaseException) -> str:
    """The exception's message on one line (a multi-line message keeps its first line)."""
    text = str(e).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def _out_of_memory(e: BaseException) -> bool:
    """XLA's allocation failure (a JaxRuntimeError / XlaRuntimeError, RESOURCE_EXHAUSTED)."""
    return type(e).__name__ in ("JaxRuntimeError", "XlaRuntimeError") and (
        "RESOURCE_EXHAUSTED" in str(e)
    )


def _bad_input_types() -> tuple[type[BaseException], ...]:
    # DataError and FileFormatError live in modules that import NumPy / JAX: only looked up
    # once an exception is being classified, so a plain ``jaxpush --help`` stays fast.
    from jaxpush.data import DataError
    from jaxpush.io import FileFormatError, OutputDirError

    return (ConfigError, DataError, FileFormatError, OutputDirError, FileNotFoundError)


def _classify(e: BaseException) -> tuple[int, str] | None:
    """(exit status, label) of an expected failure; None for a bug."""
    if isinstance(e, _bad_input_types()):
        return EXIT_BAD_INPUT, "config error" if isinstance(e, ConfigError) else "error"
    from jaxpush.fit import FitDivergedError

    if isinstance(e, FitDivergedError):
        return EXIT_FAULT, "runtime error"
    if isinstance(e, MemoryError) or _out_of_memory(e):
        return EXIT_FAULT, "out of memory"
    if isinstance(e, OSError):
        return EXIT_FAULT, f"runtime error: {type(e).__name__}"
    return None


def compilation_cache_dir() -> str | None:
    """The persistent compilation cache folder of this process (module docstring)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    value = os.environ.get("JAXPUSH_COMPILATION_CACHE", "")
    if value.lower() in ("off", "0", "false", "no"):
        return None
    if value:
        return value
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxpush", "xla")


def _use_compilation_cache() -> None:
    path = compilation_cache_dir()
    if path is None:
        return
    import jax

    from jaxpush import io, program_cache

    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    program_cache.use_store(io.ProgramFolder(os.path.join(path, program_cache.STORE_SUBFOLDER)))


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``jaxpush ARGV``; returns the exit status (module docstring)."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        print(f"jaxpush: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    module, func = _COMMANDS[args.command][1].split(":")
    try:
        # inside: a module's default configs are checked on import (e.g. against a
        # malformed $JAXPUSH_MEMORY_GIB)
        _use_compilation_cache()
        impl = getattr(importlib.import_module(module), func)
        return int(impl(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"jaxpush {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:
        kind = _classify(e)
        if kind is None or args.debug:
            raise
        status, label = kind
        print(f"jaxpush {args.command}: {label}: {_one_line(e)}", file=sys.stderr)
        return status


if __name__ == "__main__":
    sys.exit(main())
