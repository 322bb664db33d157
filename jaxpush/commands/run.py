"""``jaxpush run CONFIG`` and ``jaxpush collect``: run an experiment config end to end.

A config file names its experiment in ``[experiment] name = "icra"``; the module
``jaxpush.experiments.<name>`` (the top-level ``experiments/`` folder of the repository)
defines ``Config`` (its frozen top-level dataclass), ``run(cfg, out_dir, progress) ->
metrics dict`` (which writes its figures) and ``table(cfg, metrics) -> str`` (its Markdown
report, a function of the metrics alone). The runner validates the whole config and the
output folder before any work, runs the experiment into a staging folder, then writes
``metrics.json`` (with the git commit and the resolved config), ``table.md`` (rendered from
the metrics as written, so the report can always be regenerated from the file) and
``config.toml``; the staging folder replaces the output folder only when the run succeeded
(``jaxpush.io.staged_output``).
"""

import importlib
import sys
import time
import tomllib
from pathlib import Path

from jaxpush import config as C
from jaxpush import host, io
from jaxpush.config import ConfigError

__all__ = [
    "EXPERIMENTS",
    "cli_collect",
    "cli_run",
    "load_experiment",
    "render_table",
    "run_experiment",
]

EXPERIMENTS = (
    "icra",
    "track",
    "table1",
    "model_error",
    "table2",
    "navigation",
    "tune_gains",
    "adaptation",
    "hardware_sim",
    "plant",
)


def load_experiment(path: str | Path, overrides=(), seeds: int | None = None):
    """(module, cfg) for a config file, with overrides applied and validated."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from e
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a text file ({e.reason})") from e
    raw = C.apply_overrides(raw, list(overrides))
    section = raw.get("experiment", {})
    if not isinstance(section, dict):
        raise ConfigError(f"experiment: expected a table with a name, got {section!r}")
    name = section.get("name")
    if name not in EXPERIMENTS:
        raise ConfigError(
            f"experiment.name: expected one of {', '.join(EXPERIMENTS)}, got {name!r} in {path}"
        )
    try:
        module = importlib.import_module(f"jaxpush.experiments.{name}")
    except ModuleNotFoundError as e:
        if e.name != f"jaxpush.experiments.{name}":
            raise  # a dependency of the experiment is missing: not a config error
        raise ConfigError(
            f"experiment.name: {name!r} is not installed in this version ({path})"
        ) from None
    if seeds is not None:
        raw = C.apply_overrides(raw, [f"experiment.seeds={seeds}"])
    return module, C.from_dict(module.Config, raw)


def run_experiment(module, cfg, out_dir: str | Path, progress: bool = True, force=False) -> dict:
    """Run ``module.run`` into ``out_dir`` (staged: see the module docstring)."""
    with io.staged_output(out_dir, force=force) as stage:
        t0 = time.perf_counter()
        metrics = dict(module.run(cfg, stage, progress=progress))
        metrics.setdefault("wall_time_s", time.perf_counter() - t0)
        metrics["commit"] = io.git_commit()
        metrics["host"] = host.describe()  # results differ in their bits across CPUs
        metrics["config"] = C.to_dict(cfg)
        metrics = io.jsonable(metrics)  # what metrics.json holds, exactly
        io.write_text(stage / "config.toml", C.dumps(cfg))
        io.write_json(stage / "metrics.json", metrics)
        io.write_text(stage / "table.md", module.table(cfg, metrics))
    return metrics


def render_table(results_dir: str | Path) -> str:
    """The table.md of a finished run, rendered again from its metrics.json and config."""
    results_dir = Path(results_dir)
    metrics = io.read_json(results_dir / "metrics.json")
    module, cfg = load_experiment(results_dir / "config.toml")
    return module.table(cfg, metrics)


def cli_run(args) -> int:
    module, cfg = load_experiment(args.config, args.overrides, args.seeds)
    out = Path(args.out or Path("runs") / cfg.experiment.name)
    metrics = run_experiment(
        module, cfg, out, progress=not args.no_progress, force=getattr(args, "force", False)
    )
    table = out / "table.md"
    if table.is_file():
        print(table.read_text())
    print(f"wrote {out}/metrics.json ({metrics['wall_time_s']:.1f} s)", file=sys.stderr)
    return 0


def cli_collect(args) -> int:
    from jaxpush import pipeline

    cfg = (
        io.load_config(args.config, pipeline.CollectOnly, args.overrides)
        if args.config
        else C.loads("", pipeline.CollectOnly, args.overrides)
    )
    out = io.check_output_file(args.out, getattr(args, "force", False), (".npz", ".csv"))
    if not 0 <= args.seed < 2**31:
        raise ConfigError(
            f"--seed: expected 0 <= seed < 2**31 (a 32-bit PRNG key), got {args.seed}"
        )
    [(ds, report)] = pipeline.collect(cfg, [args.seed])
    path = io.save_dataset(ds, out)
    print(f"wrote {len(ds)} rows to {path}: {report.summary()}", file=sys.stderr)
    return 0
