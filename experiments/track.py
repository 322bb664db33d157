"""One closed-loop tracking experiment from a config; with several controllers, the
paper's Fig. "traj" comparison (adaptive QP vs the proportional baselines).

Per seed the pipeline learns its own model (``jaxpush.pipeline.learn``); every controller
kind listed in ``[track] controllers`` then tracks the same trajectory with the same seeds
(identical Brownian and camera noise: a paired comparison).

Fair baselines. The P controllers' gain (and, for ``p_pushpoint``, the pushing-point
standoff, as multiples of each seed's x_r^avg) are chosen by a small grid on *training*
trajectories (``[track] tune_trajectories``: circles and a Bézier curve, never the test
trajectory), by the mean time error over seeds; the whole grid is reported. The adaptive
QP runs with the paper's gains.
"""

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np

from jaxpush import config as C
from jaxpush import pipeline, plots, trajectories
from jaxpush.config import ConfigError
from jaxpush.progress import progress_bar
from jaxpush.report import TRACKING_COLUMNS, fmt, fmt_pm, markdown_table, tracking_cells
from jaxpush.trajectories import MAX_EXTENT_UM, MAX_HOLD_S, TrajectoryConfig

KINDS = ("adaptive_qp", "p", "p_pushpoint", "feedback_linearization")
LABEL = {
    "adaptive_qp": "adaptive QP",
    "p": "P (paper: u ∝ object error)",
    "p_pushpoint": "P to a pushing point",
    "feedback_linearization": "feedback lin.",
}
TUNED = ("p", "p_pushpoint")


@dataclasses.dataclass(frozen=True)
class TrackSection:
    """[track] section."""

    # controller kinds, same seeds each
    controllers: tuple[str, ...] = C.spec(("adaptive_qp",), min_items=1, max_items=len(KINDS))
    speed_band: tuple[float, float] = (0.5, 1.5)  # x_r^avg rows: object speed / nominal speed
    record_every: int = C.spec(5, ge=1, le=1000)  # keep every k-th period for plots
    # (rad/s)/µm, grid of the P baselines (one tracking run per value and standoff)
    p_gains: tuple[float, ...] = C.spec((0.1, 0.3, 1.0, 3.0), gt=0, min_items=1, max_items=64)
    # p_pushpoint: multiples of x_r^avg
    p_standoffs: tuple[float, ...] = C.spec((0.75, 1.0, 1.25), gt=0, min_items=1, max_items=64)
    # µm, training circles of the P grid
    tune_radii_um: tuple[float, ...] = C.spec(
        (30.0,), gt=0, le=MAX_EXTENT_UM, max_items=64, reason="1 cm"
    )
    tune_bezier_um: tuple[tuple[float, float], ...] = C.spec(
        ((0.0, 0.0), (30.0, 40.0), (60.0, 0.0)),
        ge=-MAX_EXTENT_UM,
        le=MAX_EXTENT_UM,
        max_items=64,
        reason="1 cm; 64 points",
    )
    # s, training trajectories are cut to this length
    tune_seconds: float = C.spec(120.0, gt=0, le=MAX_HOLD_S, reason="a day")

    def __post_init__(self):
        C.check(self, "track")
        for k in self.controllers:
            if k not in KINDS:
                raise ConfigError(f"track.controllers: expected kinds of {KINDS}, got {k!r}")
        lo, hi = self.speed_band
        if not 0 <= lo < hi:
            raise ConfigError(f"track.speed_band: expected 0 <= lo < hi, got {self.speed_band!r}")
        if not (self.tune_radii_um or len(self.tune_bezier_um) >= 2):
            raise ConfigError("track.tune_radii_um, track.tune_bezier_um: no training trajectory")


@dataclasses.dataclass(frozen=True)
class Config(pipeline.LearnAndTrack):
    experiment: pipeline.ExperimentSection = pipeline.ExperimentSection(name="track")
    trajectory: TrajectoryConfig = TrajectoryConfig(speed_um_s=0.4, hold_s=10.0)
    track: TrackSection = TrackSection()

    def __post_init__(self):
        super().__post_init__()
        tc, ts, seeds = self.trajectory, self.track, self.experiment.seeds
        dt = 1.0 / self.camera.frame_rate_hz
        keys = ("experiment.seeds", "trajectory.*", "camera.frame_rate_hz")
        pipeline.check_tracking_memory(self, keys, tc.size(dt), seeds, ts.record_every)
        if not set(ts.controllers) & set(TUNED):
            return
        # the P grid's training trajectories, built whole and cut to tune_seconds
        lengths = [2 * math.pi * r for r in ts.tune_radii_um]
        sizes = [trajectories.trajectory_size(L, tc.speed_um_s, dt) for L in lengths]
        if len(ts.tune_bezier_um) >= 2:
            cp = np.asarray(ts.tune_bezier_um, float)
            polygon = float(np.sum(np.linalg.norm(np.diff(cp, axis=0), axis=1)))
            n_dense = trajectories.BEZIER_DENSE
            sizes.append(trajectories.trajectory_size(polygon, tc.speed_um_s, dt, 0.0, n_dense))
        cut = max(2, round(ts.tune_seconds * self.camera.frame_rate_hz))
        keys = ("experiment.seeds", "track.tune_*", "trajectory.speed_um_s", "camera.frame_rate_hz")
        for sz in sizes:
            run = trajectories.TrajectorySize(max(sz.periods, cut), sz.nbytes)
            pipeline.check_tracking_memory(self, keys, run, seeds, 0)


def training_trajectories(ts: TrackSection, speed: float, dt: float):
    """(label, trajectory) of the P grid's training set, each cut to ``tune_seconds``."""
    n = max(2, int(round(ts.tune_seconds / dt)))
    out = [(f"circle r={r:g}", trajectories.circle(r, speed, dt)) for r in ts.tune_radii_um]
    if len(ts.tune_bezier_um) >= 2:
        cp = np.asarray(ts.tune_bezier_um)
        out.append(("Bézier", trajectories.bezier_trajectory(cp, speed, dt)))
    return [(label, trajectories.cut(tr, n)) for label, tr in out]


def baseline_configs(cfg: Config, kind: str, gain: float, mult: float, x_r_avgs):
    """The per-seed [control] sections of a P baseline with gain ``gain`` and (for
    ``p_pushpoint``) a pushing point ``mult`` × that seed's x_r^avg behind the object."""
    base = dataclasses.replace(cfg.control, kind=kind, p_gain=gain)
    return [dataclasses.replace(base, p_standoff_um=float(mult * x)) for x in x_r_avgs]


def tune_baseline(cfg: Config, kind: str, learned, rig, progress: bool) -> dict:
    """Grid search of a P baseline on the training trajectories: the gain (and standoff
    multiple) with the lowest mean time error over seeds and training trajectories."""
    ts, tc = cfg.track, cfg.trajectory
    dtype = rig.params.radius.dtype
    train = training_trajectories(ts, tc.speed_um_s, rig.dt)
    la = tc.lookahead_steps(rig.dt)
    standoffs = ts.p_standoffs if kind == "p_pushpoint" else (1.0,)
    points = list(itertools.product(ts.p_gains, standoffs))
    grid = []
    with progress_bar(len(points), f"tune {kind}", disable=not progress) as bar:
        for gain, mult in points:
            cfgs = baseline_configs(cfg, kind, gain, mult, learned.x_r_avg_um)
            ctrl = pipeline.controllers(
                cfgs, learned.models, learned.x_r_avg_um, dtype, cfg.camera.latency_frames
            )
            results = pipeline.track_many(
                rig, ctrl, [tr for _, tr in train], la, learned.x_r_avg_um, learned.seeds, 0
            )
            errs = [res.metrics.mean_time_error_um.mean() for res in results]
            grid.append(
                {
                    "p_gain": gain,
                    "standoff_x_r_avg": mult,
                    "train_time_error_um": float(np.mean(errs)),
                }
            )
            bar.update()
    best = min(grid, key=lambda g: g["train_time_error_um"])
    return {"grid": grid, "best": best, "training": [label for label, _ in train]}


def run(cfg: Config, out_dir: Path, progress: bool = True) -> dict:
    seeds = cfg.experiment.seed_list
    tc = cfg.trajectory
    learned = pipeline.learn(cfg, tc.speed_um_s, cfg.track.speed_band, progress)
    rig = pipeline.setup(cfg.plant, cfg.camera, cfg.experiment.dtype)
    dtype = rig.params.radius.dtype
    traj = trajectories.from_config(tc, rig.dt)
    out, panels, tuning = {}, {}, {}
    for kind in cfg.track.controllers:
        cfgs = dataclasses.replace(cfg.control, kind=kind)
        if kind in TUNED:
            tuning[kind] = tune_baseline(cfg, kind, learned, rig, progress)
            b = tuning[kind]["best"]
            cfgs = baseline_configs(
                cfg, kind, b["p_gain"], b["standoff_x_r_avg"], learned.x_r_avg_um
            )
        ctrl = pipeline.controllers(
            cfgs, learned.models, learned.x_r_avg_um, dtype, cfg.camera.latency_frames
        )
        res = pipeline.track(
            rig,
            ctrl,
            traj,
            tc.lookahead_steps(rig.dt),
            learned.x_r_avg_um,
            seeds,
            cfg.track.record_every,
        )
        entry = pipeline.summarize(res.metrics)
        contact = np.asarray(res.metrics.contact)
        steps = np.asarray(res.metrics.contact_step)
        first = float(steps[contact].min() * rig.dt) if contact.any() else None
        entry["contact_time_first_s"] = first
        out[kind] = entry
        title = f"{LABEL[kind]}: time error {res.metrics.mean_time_error_um[0]:.2f} µm"
        if contact[0]:
            title += ", contact"
        panels[title] = (res.path, res.x_u[0], res.x_a[0])
    radius = cfg.plant.radius_um
    plots.save(
        plots.tracking_grid(panels, radius, radius, suptitle=f"seed {seeds[0]}"),
        out_dir / "tracking.png",
    )
    e_u = [e.e_u for e in learned.etests]
    e_r = [e.e_r for e in learned.etests]
    metrics = {
        "controllers": out,
        "baseline_tuning": tuning,
        "model": pipeline.summarize({"e_u_test": e_u, "e_r_test": e_r}),
        "x_r_avg_um_per_seed": learned.x_r_avg_um.tolist(),
        "trajectory": {
            "kind": tc.kind,
            "length_um": traj.length_um,
            "speed_um_s": tc.speed_um_s,
            "periods": len(traj.t),
        },
        "seeds": seeds,
    }
    return metrics


def table(cfg: Config, metrics: dict) -> str:
    """The Markdown report of ``metrics`` (a function of the metrics and config alone)."""
    tc = cfg.trajectory
    n = len(metrics["seeds"])
    rows = [[LABEL[k]] + tracking_cells(v) for k, v in metrics["controllers"].items()]
    text = (
        f"# Tracking a {tc.kind} ({metrics['trajectory']['length_um']:.0f} µm at "
        f"{tc.speed_um_s} µm/s, {n} seeds)\n\n"
        + markdown_table(["controller"] + [c for _, c in TRACKING_COLUMNS], rows)
    )
    for kind, tune in metrics["baseline_tuning"].items():
        b = tune["best"]
        grid_rows = [
            [fmt(g["p_gain"]), fmt(g["standoff_x_r_avg"]), fmt(g["train_time_error_um"])]
            for g in tune["grid"]
        ]
        text += (
            f"\n{LABEL[kind]}: gain grid on the training trajectories "
            f"({', '.join(tune['training'])}); chosen k_p = {b['p_gain']:g} (rad/s)/µm"
            + (f", standoff {b['standoff_x_r_avg']:g} × x_r^avg" if kind == "p_pushpoint" else "")
            + "\n\n"
            + markdown_table(
                ["k_p ((rad/s)/µm)", "standoff / x_r^avg", "training time error (µm)"], grid_rows
            )
        )
    if "p" in metrics["controllers"]:
        text += (
            '\nPaper (Fig. "traj"): the adaptive QP controller completes the task; the P '
            "controller's error fails to converge and the robot touches the object, which "
            "adheres. Contact rates above; model e_u^test = "
            f"{fmt_pm(metrics['model']['e_u_test'], metrics['model']['e_u_test_std'])}.\n"
        )
    return text
