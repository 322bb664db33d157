"""``jaxpush sweep CONFIG --grid KEY=V1,V2 … [--seeds N] [--out DIR] [--chunk N]``.

A tracking config (``[experiment] name = "track"``, e.g. configs/sweep.toml) run over a
grid of parameters, every grid point with the same seeds. Per seed one model and one
standoff x_r^avg are learned once (jaxpush.pipeline.learn: collect → fit on the base
[plant] and [camera]); every grid point then tracks with those models, its own
controller gains / plant / camera / trajectory, and the seed's noise key (the same key
at every point: a paired comparison). The episodes run through :mod:`jaxpush.sweep`: one
vmapped, device-sharded program per group of equal shapes, in resumable chunks.

Re-learning. Models and x_r^avg depend on the data and fit sections only, so an axis on a
``collect.*``, ``model.*``, ``fit.*`` or ``experiment.dtype`` key, or on
``trajectory.speed_um_s`` / ``track.speed_band`` (the x_r^avg speed band), re-learns
per value (cached: each distinct learning configuration is learned once). Plant and
camera axes do *not* re-learn: the models come from the base conditions and are deployed
under the swept ones (a robustness sweep).

Outputs in DIR (default runs/sweep): ``sweep.json`` (one record per grid point: its
values, mean ± std over seeds and the per-seed values of every metric), ``table.md``,
``sweep.png`` (a heat map for two axes, lines otherwise), the resolved base
``config.toml``, and the resumable store ``points/*.json`` + ``manifest.json``: rerunning
the same command skips finished grid points (and their learning).

``--chunk N``: at most N episodes per program call, rounded down to whole grid points (at
least one point); 0 runs each shape group in one call. Records are written per chunk.

Metrics: the tracking-metric set of ``jaxpush.episode`` (time error mean/max, completion,
final error, path error, contact rate, min s, constraint shares), folded inside the program
(memory independent of the episode length).

Output folder: a fresh one, or an earlier run of the same sweep (resumed: the points it
stored at the same commit of the code are reused, those of another commit are recomputed —
a "+dirty" tree does not tell its edits apart —; a corrupt point record is recomputed and
named).
"""

import dataclasses
import math
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxpush import config as C
from jaxpush import control, host, io, pipeline, plots, trajectories
from jaxpush import episode as ep
from jaxpush import sweep as S
from jaxpush.commands.run import load_experiment
from jaxpush.config import ConfigError
from jaxpush.report import fmt, fmt_pm, markdown_table

__all__ = ["cli_sweep", "render_sweep_table", "run_sweep"]

RELEARN_PREFIXES = ("collect.", "model.", "fit.")
RELEARN_KEYS = ("experiment.dtype", "trajectory.speed_um_s", "track.speed_band")
FORBIDDEN = {
    "experiment.name": "the sweep runs tracking configs",
    "experiment.seeds": "use --seeds",
    "experiment.seed": "use --set experiment.seed=…",
    "track.controllers": "sweep control.kind instead",
}
METRICS = (
    "mean_time_error_um",
    "max_time_error_um",
    "completion",
    "final_error_um",
    "mean_path_error_um",
    "contact_rate",
    "min_s",
    "s_min_active_share",
)


def relearns(key: str) -> bool:
    return key.startswith(RELEARN_PREFIXES) or key in RELEARN_KEYS


def _learn_part(cfg_p, base):
    """The point's learning configuration: its data/fit sections, the base plant/camera."""
    return dataclasses.replace(
        base,
        experiment=cfg_p.experiment,
        collect=cfg_p.collect,
        model=cfg_p.model,
        fit=cfg_p.fit,
        trajectory=dataclasses.replace(base.trajectory, speed_um_s=cfg_p.trajectory.speed_um_s),
        track=dataclasses.replace(base.track, speed_band=cfg_p.track.speed_band),
    )


class _Learner:
    """Learns each distinct learning configuration once (lazily: resumed points need none)."""

    def __init__(self, progress: bool):
        self.cache: dict[str, tuple] = {}
        self.progress = progress
        self.seconds = 0.0

    def __call__(self, lcfg):
        key = C.dumps(lcfg)
        if key not in self.cache:
            t0 = time.perf_counter()
            learned = pipeline.learn(
                lcfg, lcfg.trajectory.speed_um_s, lcfg.track.speed_band, self.progress
            )
            self.seconds += time.perf_counter() - t0
            self.cache[key] = learned
        return self.cache[key]


def run_sweep(
    cfg,
    axes,
    out_dir,
    chunk: int = 0,
    progress: bool = True,
    runner: S.Runner | None = None,
    force: bool = False,
) -> dict:
    """Run the sweep, write its outputs, return the sweep.json content."""
    t_start = time.perf_counter()
    if cfg.experiment.name != "track":
        raise ConfigError(
            f'experiment.name: the sweep runs tracking configs ("track"), got '
            f"{cfg.experiment.name!r}"
        )
    for a in axes:
        if a.key in FORBIDDEN:
            raise ConfigError(f"--grid {a.key}: not a sweep axis ({FORBIDDEN[a.key]})")
    if len(cfg.track.controllers) > 1 or cfg.track.controllers[0] != cfg.control.kind:
        print(
            f"sweep: runs control.kind = {cfg.control.kind!r}; [track] controllers "
            f"{list(cfg.track.controllers)} is ignored",
            file=sys.stderr,
        )
    out = Path(out_dir)
    points = S.grid_points(axes)
    cfgs = [S.resolve(cfg, p) for p in points]  # validates every point before any work
    seeds = cfg.experiment.seed_list
    _check_memory(cfgs, len(seeds), chunk)
    relearn = [a.key for a in axes if relearns(a.key)]
    if relearn:
        print(
            f"sweep: {', '.join(relearn)} change the learned models: re-learning per value",
            file=sys.stderr,
        )
    _check_out(out, cfg, force)
    io.save_config(cfg, out / "config.toml")
    learner = _Learner(progress)
    traj_cache: dict = {}

    def build(cfg_p):
        def f():
            learned = learner(_learn_part(cfg_p, cfg))
            rig = pipeline.setup(cfg_p.plant, cfg_p.camera, cfg_p.experiment.dtype)
            dtype = rig.params.radius.dtype
            tkey = (C.dumps(cfg_p.trajectory), rig.dt, cfg_p.experiment.dtype)
            if tkey not in traj_cache:
                traj = trajectories.from_config(cfg_p.trajectory, rig.dt)
                la = cfg_p.trajectory.lookahead_steps(rig.dt)
                traj_cache[tkey] = (traj, ep.make_track(traj, la, dtype))
            traj, track = traj_cache[tkey]
            keys = pipeline.noise_keys(seeds)
            eps = []
            for i in range(len(seeds)):
                xr = float(learned.x_r_avg_um[i])
                ctrl = control.make_controller(
                    cfg_p.control, learned.models[i], xr, dtype, cfg_p.camera.latency_frames
                )
                x_a0, x_u0 = ep.initial_positions(traj, xr)
                eps.append(
                    S.Episode(
                        controller=ctrl,
                        params=rig.params,
                        camera=rig.camera,
                        track=track,
                        x_a0=jnp.asarray(x_a0, dtype),
                        x_u0=jnp.asarray(x_u0, dtype),
                        key=keys[i],
                    )
                )
            return rig.plant, eps

        return f

    # the code's commit is part of a point's key: a folder of an earlier commit resumes nothing
    commit = io.git_commit()
    extra = {"seeds": seeds, "commit": commit}
    tasks = [S.Task(S.point_key(c, extra), p, build(c)) for c, p in zip(cfgs, points, strict=True)]
    store = S.Store(out)
    runner = runner or S.Runner()
    groups = []

    def on_group(i, n_points, size):
        groups.append({"points": n_points, "chunk_episodes": size})
        print(
            f"sweep: group {i + 1}: {n_points} grid points × {len(seeds)} seeds, chunks of "
            f"{size} episodes on {runner.n_devices} device(s)",
            file=sys.stderr,
        )

    n_done = sum(store.has(t.key) for t in tasks)
    store.corrupt.clear()  # named once, when run_tasks reads them again
    if n_done:
        print(
            f"sweep: {n_done}/{len(tasks)} grid points already on record in {out}", file=sys.stderr
        )
    t_run = time.perf_counter()
    recs = S.run_tasks(
        runner,
        tasks,
        store,
        chunk_episodes=chunk,
        progress=progress,
        on_group=on_group,
    )
    run_s = time.perf_counter() - t_run - learner.seconds
    records = []
    for t in tasks:
        m = {k: np.asarray(v, float) for k, v in recs[t.key]["metrics"].items()}
        per_seed = {k: m[k] for k in METRICS if k in m} | {"contact_rate": m["contact"]}
        summary = {}
        for k, v in per_seed.items():
            summary[k], summary[k + "_std"] = float(v.mean()), float(v.std())
        records.append(
            {
                "point": t.point,
                "key": t.key,
                "metrics": summary,
                "per_seed": {k: v.tolist() for k, v in per_seed.items()},
            }
        )
    primary = "mean_time_error_um"
    result = {
        "config": str(cfg.experiment.name),
        "axes": [{"key": a.key, "values": list(a.values)} for a in axes],
        "seeds": seeds,
        "primary_metric": primary,
        "relearned_on": relearn,
        "points": records,
        "devices": runner.n_devices,
        "groups_run": groups,
        "compiles": runner.n_compiles,
        "chunks_run": runner.n_calls,
        "points_resumed": n_done,
        "learn_time_s": learner.seconds,
        "sweep_time_s": run_s,
        "wall_time_s": time.perf_counter() - t_start,
    }
    result["commit"] = commit
    result["host"] = host.describe()
    io.write_json(out / "sweep.json", result)
    io.write_text(out / "table.md", _table(result, axes))
    _figure(result, axes, out / "sweep.png")
    return result


def _check_memory(cfgs, n_seeds: int, chunk: int) -> None:
    """ConfigError unless the largest program call (a whole shape group, or --chunk
    episodes rounded down to whole points) fits the memory budget, for the longest
    trajectory of the grid."""
    per_call = len(cfgs) * n_seeds if chunk <= 0 else max(n_seeds, chunk // n_seeds * n_seeds)
    sizes = [c.trajectory.size(1.0 / c.camera.frame_rate_hz) for c in cfgs]
    i = max(range(len(cfgs)), key=lambda j: sizes[j].periods)
    keys = ("--grid points", "--seeds", "--chunk", "trajectory.*", "camera.frame_rate_hz")
    pipeline.check_tracking_memory(cfgs[i], keys, sizes[i], per_call, 0)


def _check_out(out: Path, cfg, force: bool) -> None:
    """A fresh folder, an earlier run of this same base config (resumed), or --force."""
    io.check_output_dir(out, force=True)  # a folder we can write in; resuming is decided here
    if not out.is_dir() or not any(out.iterdir()) or force:
        out.mkdir(parents=True, exist_ok=True)
        return
    resolved = out / "config.toml"
    if not (resolved.is_file() and resolved.read_text() == C.dumps(cfg)):
        raise io.OutputDirError(
            f"--out {str(out)!r}: holds another run (not this sweep's base config); choose a "
            "new folder, or pass --force to resume into it anyway"
        )


def render_sweep_table(results_dir) -> str:
    """The table.md of a finished sweep, rendered again from its sweep.json."""
    result = io.read_json(Path(results_dir) / "sweep.json")
    return _table(result, [S.Axis(a["key"], tuple(a["values"])) for a in result["axes"]])


def _table(result: dict, axes) -> str:
    rows = []
    for r in result["points"]:
        m = r["metrics"]
        cells = [fmt(r["point"][a.key]) for a in axes]
        for k in METRICS:
            if k in m:
                cells.append(fmt(m[k]) if k == "contact_rate" else fmt_pm(m[k], m[k + "_std"]))
        rows.append(cells)
    head = [a.key for a in axes] + [k for k in METRICS if k in result["points"][0]["metrics"]]
    n = len(result["seeds"])
    text = (
        f"# Sweep over {' × '.join(a.key for a in axes) or 'seeds only'} "
        f"({len(result['points'])} points × {n} seeds)\n\n"
        + markdown_table(head, rows)
        + f"\nmean ± std over {n} seeds; errors in µm. {result['compiles']} compiled "
        f"program(s), {result['chunks_run']} chunk(s) run on {result['devices']} "
        f"device(s); sweep {result['sweep_time_s']:.1f} s, learning "
        f"{result['learn_time_s']:.1f} s.\n"
    )
    if result["relearned_on"]:
        text += f"Re-learned the models per value of {', '.join(result['relearned_on'])}.\n"
    return text


def _numeric(values) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _figure(result: dict, axes, path: Path) -> None:
    k = result["primary_metric"]
    mean = np.array([r["metrics"][k] for r in result["points"]])
    std = np.array([r["metrics"][k + "_std"] for r in result["points"]])
    if len(axes) == 2:
        a0, a1 = axes
        v = mean.reshape(len(a0.values), len(a1.values))
        fig = plots.heatmap(
            v,
            a0.values,
            a1.values,
            a0.key,
            a1.key,
            title=f"{k} (mean over {len(result['seeds'])} seeds)",
        )
        plots.save(fig, path)
        return
    fig, ax = plots.figure(figsize=(5.5, 3.8))
    if not axes:
        ax.hist(result["points"][0]["per_seed"][k], bins=max(5, len(result["seeds"]) // 3))
        ax.set_xlabel(k)
        ax.set_ylabel("seeds")
    else:
        a0, rest = axes[0], axes[1:]
        x = np.asarray(a0.values, float) if _numeric(a0.values) else np.arange(len(a0.values))
        n_rest = math.prod(len(a.values) for a in rest)
        m = mean.reshape(len(a0.values), n_rest)
        s = std.reshape(len(a0.values), n_rest)
        labels = (
            [", ".join(f"{a.key}={p[a.key]}" for a in rest) for p in result["points"][:n_rest]]
            if rest
            else [None]
        )
        for j in range(n_rest):
            ax.errorbar(x, m[:, j], yerr=s[:, j], marker="o", capsize=3, label=labels[j])
        if not _numeric(a0.values):
            ax.set_xticks(x, [str(v) for v in a0.values])
        ax.set_xlabel(a0.key)
        ax.set_ylabel(f"{k} (mean ± std)")
        if rest:
            ax.legend(fontsize=7)
    ax.set_title(f"{len(result['seeds'])} seeds")
    fig.tight_layout()
    plots.save(fig, path)


def cli_sweep(args) -> int:
    S.initialize_distributed()
    _, cfg = load_experiment(args.config, args.overrides, args.seeds)
    axes = [S.parse_axis(g) for g in args.grid]
    out = Path(args.out or Path("runs") / "sweep")
    result = run_sweep(
        cfg,
        axes,
        out,
        chunk=args.chunk,
        progress=not args.no_progress,
        force=getattr(args, "force", False),
    )
    print((out / "table.md").read_text())
    print(f"wrote {out}/sweep.json ({result['wall_time_s']:.1f} s)", file=sys.stderr)
    return 0
