"""The paper's pipeline as typed steps: collect → fit → x_r^avg → controllers → track.

Every experiment composes these. Seeds are independent replicas of the *whole* pipeline:
each seed collects its own training data on the simulator, fits its own model, and tracks
with its own Brownian and camera noise, so the reported spread covers all three sources of
variation. All seeds' exploration runs as one batched program (``sim.collect.collect_many``)
and all seeds' models fit through one ``fit.fit_many`` call; tracking runs every seed's
episode as one vmapped program (``jaxpush.episode``).

Config sections shared by the learn-then-track experiments live here
(:class:`ExperimentSection`, :class:`LearnAndTrack`). The plant's radius is the one
source of the body radii: the learned models take it from ``[plant]``.
"""

import dataclasses
import functools
from collections.abc import Sequence
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import config as C
from jaxpush import control, data, fit, model, threads, trajectories, tree
from jaxpush import episode as ep
from jaxpush.config import ConfigError
from jaxpush.control import ControlConfig
from jaxpush.fit import FitConfig
from jaxpush.model import ModelConfig
from jaxpush.progress import progress_bar
from jaxpush.sim import camera as cam
from jaxpush.sim import collect as col
from jaxpush.sim import plant as pl

__all__ = [
    "TRACK_RECORD_SCALARS",
    "TRACK_REF_SCALARS",
    "CollectOnly",
    "ExperimentSection",
    "Fitted",
    "Learn",
    "LearnAndTrack",
    "Learned",
    "Setup",
    "TrackResult",
    "check_collect_memory",
    "check_fit_memory",
    "check_tracking_memory",
    "collect",
    "controllers",
    "fit_models",
    "learn",
    "model_config",
    "setup",
    "summarize",
    "track",
    "track_many",
    "track_sets",
]


@dataclasses.dataclass(frozen=True)
class ExperimentSection:
    """[experiment] section."""

    name: str = "icra"  # which experiments/<name>.py runs this config
    # independent replicas (data, fit, noise), run as batched programs
    seeds: int = C.spec(8, ge=1, le=4096, reason="replicas run as one batched program")
    # first seed; replicas use seed, seed+1, … (and 1000 + seed, … for the tracking noise)
    seed: int = C.spec(0, ge=0, lt=2**31, reason="a 32-bit PRNG key; larger seeds wrap around")
    dtype: Literal["float32", "float64"] = "float32"

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise ConfigError(f"experiment.name: expected a string, got {self.name!r}")
        C.check(self, "experiment")

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seed, self.seed + self.seeds))

    @property
    def itemsize(self) -> int:
        """Bytes per scalar of the experiment's dtype."""
        return 8 if self.dtype == "float64" else 4


# Scalars a tracking episode holds per control period: its reference (x_des, v_des, x_ref)
# and, per recorded period, the rollout's Step with the controller's diagnostics (48,
# ``jax.eval_shape`` of ``jaxpush.episode.run``).
TRACK_REF_SCALARS = 6
TRACK_RECORD_SCALARS = 48


def check_collect_memory(cfg) -> None:
    """ConfigError unless the exploration record of every seed fits the memory budget
    (``cfg`` has [experiment], [camera] and [collect])."""
    e, cc = cfg.experiment, cfg.collect
    periods = col.track_periods(cc, col.frames_per_row(cc, cfg.camera.frame_rate_hz))
    C.check_memory(
        (
            "experiment.seeds",
            "collect.n_tracks",
            "collect.track_duration_s",
            "camera.frame_rate_hz",
        ),
        e.seeds * col.record_bytes(cc, cfg.camera.frame_rate_hz, e.itemsize),
        f"the exploration record ({e.seeds} seeds × {cc.n_tracks} tracks × {periods} periods)",
    )


def check_fit_memory(cfg, neurons: int, key: str = "model.neurons") -> None:
    """ConfigError unless fitting every seed's model of ``neurons`` neurons (named ``key``)
    to all the rows its collection can give fits the memory budget."""
    e, cc = cfg.experiment, cfg.collect
    rows = cc.n_tracks * col.rows_per_track(cc)
    C.check_memory(
        ("experiment.seeds", "collect.n_tracks", "collect.track_duration_s", key),
        e.seeds * fit.memory_bytes(rows, neurons, e.itemsize),
        f"fitting {e.seeds} models of {neurons} neurons to up to {rows} rows each",
    )


def check_tracking_memory(
    cfg,
    keys: Sequence[str],
    size: trajectories.TrajectorySize,
    episodes: int,
    record_every: int = 1,
) -> None:
    """ConfigError unless tracking a trajectory of ``size`` with ``episodes`` episodes at
    once (each recording every ``record_every``-th period; 0: none) fits the memory budget.
    ``keys`` name the fields that set the size."""
    per_period = TRACK_REF_SCALARS + (TRACK_RECORD_SCALARS / record_every if record_every else 0)
    per_episode = size.periods * per_period * cfg.experiment.itemsize
    C.check_memory(
        tuple(keys),
        size.nbytes + episodes * per_episode,
        f"tracking {episodes} episodes of {size.periods:.3g} control periods",
    )


@dataclasses.dataclass(frozen=True)
class Learn:
    """The sections every learning experiment shares (collect on the simulator, fit);
    experiments subclass it, redeclare ``experiment`` with their name and add their own
    section. The body radii come from ``[plant]``: a [model] radius that differs is an error.
    The exploration record and the fits must fit the memory budget (``config.check_memory``)."""

    experiment: ExperimentSection = ExperimentSection()
    plant: pl.PlantConfig = pl.PlantConfig(kind="full")
    camera: cam.CameraConfig = cam.CameraConfig(frame_rate_hz=10.0)
    collect: col.CollectConfig = col.CollectConfig()
    model: ModelConfig = ModelConfig()
    fit: FitConfig = FitConfig(speed_floor_um_s=0.1)

    def __post_init__(self):
        r = self.plant.radius_um
        for name in ("radius_a_um", "radius_u_um"):
            v = getattr(self.model, name)
            if v != ModelConfig.radius_a_um and v != r:
                raise ConfigError(
                    f"model.{name}: the body radii come from plant.radius_um = {r} µm in a "
                    f"simulated experiment; got {v}"
                )
        check_collect_memory(self)
        check_fit_memory(self, self.model.neurons)


@dataclasses.dataclass(frozen=True)
class LearnAndTrack(Learn):
    """:class:`Learn` plus the [control] section of the tracking experiments."""

    control: ControlConfig = ControlConfig()


@dataclasses.dataclass(frozen=True)
class CollectOnly:
    """Config of ``jaxpush collect``: the plant, camera and exploration sections."""

    experiment: ExperimentSection = ExperimentSection(name="collect", seeds=1)
    plant: pl.PlantConfig = pl.PlantConfig(kind="full")
    camera: cam.CameraConfig = cam.CameraConfig()
    collect: col.CollectConfig = col.CollectConfig()

    def __post_init__(self):
        check_collect_memory(self)


def dtype_of(name: str):
    """The JAX dtype an ``experiment.dtype`` names (float64 needs JAX_ENABLE_X64=1)."""
    if name == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("experiment.dtype: float64 needs JAX_ENABLE_X64=1 in the environment")
    return jnp.float64 if name == "float64" else jnp.float32


class Setup(NamedTuple):
    """The simulated rig of a config: the plant (static), its parameters, the camera."""

    plant: pl.AbstractPlant
    params: pl.PlantParams
    camera: cam.CameraParams

    @property
    def dt(self) -> float:
        """The control (frame) period, s."""
        return float(self.camera.period)


def setup(plant_cfg: pl.PlantConfig, camera_cfg: cam.CameraConfig, dtype="float32") -> Setup:
    dt = dtype_of(dtype)
    return Setup(
        pl.make_plant(plant_cfg),
        pl.params_from_config(plant_cfg, dt),
        cam.params_from_config(camera_cfg, dt),
    )


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """One typed PRNG key per seed (data collection)."""
    return jnp.stack([jr.key(s) for s in seeds])


def noise_keys(seeds: Sequence[int]) -> np.ndarray:
    """Raw key data per seed (uint32, on the host: callers tile and repeat it) for the
    tracking episodes' noise (the same in every condition a seed is compared across, distinct
    from its collection key)."""
    return np.stack([np.asarray(jr.key_data(jr.key(1000 + s))) for s in seeds])


def collect(cfg, seeds: Sequence[int]) -> list[tuple[data.Dataset, col.CollectReport]]:
    """One training set per seed from ``cfg.plant``, ``cfg.camera``, ``cfg.collect``."""
    rig = setup(cfg.plant, cfg.camera, cfg.experiment.dtype)
    return col.collect_many(cfg.collect, rig.plant, rig.params, rig.camera, seed_keys(seeds))


def model_config(cfg) -> ModelConfig:
    """The [model] section with the body radii of the plant (the one source of radii)."""
    r = cfg.plant.radius_um
    return dataclasses.replace(cfg.model, radius_a_um=r, radius_u_um=r)


class Fitted(NamedTuple):
    """Per-seed fits: models, histories, e_test, and the (train, test) splits."""

    models: list[model.AbstractModel]
    histories: list[fit.History]
    etests: list[fit.ETest]
    splits: list[tuple[data.Dataset, data.Dataset]]


def fit_models(
    model_cfg: ModelConfig, fit_cfg: FitConfig, datasets, seeds: Sequence[int], progress=False
) -> Fitted:
    """Split each seed's data (by track), build its model, fit all with one ``fit_many``."""
    splits = [
        data.split(
            ds, fit_cfg.test_fraction, by=fit_cfg.split, seed=s, n_blocks=fit_cfg.split_blocks
        )
        for ds, s in zip(datasets, seeds, strict=True)
    ]
    init = [
        model.build_model(model_cfg, tr, jr.key(s))
        for (tr, _), s in zip(splits, seeds, strict=True)
    ]
    models, hists = fit.fit_many(
        init, [tr for tr, _ in splits], [te for _, te in splits], fit_cfg, progress=progress
    )
    etests = fit.e_test_many(models, [te for _, te in splits], fit_cfg.speed_floor_um_s)
    return Fitted(models, hists, etests, splits)


class Learned(NamedTuple):
    """What the learning half of the pipeline produced, per seed (lists in seed order).

    Attributes:
      seeds: the seeds.
      models: fitted decoupled models.
      etests: their e_test on held-out tracks.
      x_r_avg_um: the standoff of paper eq. (desire) estimated from each seed's data, µm.
      datasets: the collected data sets.  reports: what collection kept and dropped.
      fitted: the fits (histories, splits).
    """

    seeds: list[int]
    models: list[model.AbstractModel]
    etests: list[fit.ETest]
    x_r_avg_um: np.ndarray
    datasets: list[data.Dataset]
    reports: list[col.CollectReport]
    fitted: Fitted


def learn(cfg, speed_um_s: float, speed_band: tuple[float, float], progress: bool) -> Learned:
    """Collect, fit and estimate x_r^avg for every seed: the mean ‖x_r‖ over rows whose
    object speed lies in ``speed_band`` × ``speed_um_s`` (paper eq. desire)."""
    seeds = cfg.experiment.seed_list
    with progress_bar(total=3, desc="learn", disable=not progress) as bar:
        got = collect(cfg, seeds)
        datasets, reports = [d for d, _ in got], [r for _, r in got]
        bar.set_postfix_str(f"{np.mean([len(d) for d in datasets]):.0f} rows/seed")
        bar.update()
        fitted = fit_models(model_config(cfg), cfg.fit, datasets, seeds)
        bar.set_postfix_str(f"e_u {np.mean([e.e_u for e in fitted.etests]):.2f}")
        bar.update()
        lo, hi = speed_band[0] * speed_um_s, speed_band[1] * speed_um_s
        xr = []
        for s, ds in zip(seeds, datasets, strict=True):
            try:
                xr.append(data.relative_distance_avg(ds, (lo, hi)))
            except data.DataError as e:
                raise data.DataError(f"x_r^avg of seed {s}: {e} (widen the speed band)") from e
        bar.update()
    return Learned(seeds, fitted.models, fitted.etests, np.asarray(xr), datasets, reports, fitted)


def controllers(
    ctrl_cfg: ControlConfig | Sequence[ControlConfig],
    models,
    x_r_avgs,
    dtype=jnp.float32,
    latency_frames: int = 0,
) -> control.AbstractController:
    """One controller per seed (its own model and standoff), stacked along axis 0;
    ``ctrl_cfg`` is one [control] section for all seeds or one per seed."""
    cfgs = [ctrl_cfg] * len(models) if isinstance(ctrl_cfg, ControlConfig) else list(ctrl_cfg)
    return tree.stack(
        [
            control.make_controller(c, m, float(x), dtype, latency_frames)
            for c, m, x in zip(cfgs, models, x_r_avgs, strict=True)
        ]
    )


class TrackResult(NamedTuple):
    """Per-seed outcome of :func:`track` (NumPy, leading axis = seeds).

    Attributes:
      metrics: :class:`jaxpush.episode.TrackingMetrics` of arrays over seeds.
      x_u, x_a: true positions every ``record_every``-th period, (seeds, T/k, 2), µm
        (None with ``record_every = 0``).
      s: normalized distance at those periods (None likewise).
      ref: the time-indexed reference at those periods, (T/k, 2), µm.
      path: the reference path polyline, (M, 2), µm.
    """

    metrics: ep.TrackingMetrics
    x_u: np.ndarray | None
    x_a: np.ndarray | None
    s: np.ndarray | None
    ref: np.ndarray
    path: np.ndarray


def track(
    rig: Setup,
    ctrls: control.AbstractController,
    traj: trajectories.Trajectory,
    lookahead_steps: int,
    standoffs_um,
    seeds: Sequence[int],
    record_every: int = 1,
) -> TrackResult:
    """Closed-loop tracking of ``traj`` by the stacked controllers (one per seed), each
    starting ``standoffs_um[i]`` behind the object, with seed i's noise. ``record_every``
    = 0 keeps no trajectories (metrics only); k ≥ 1 keeps every k-th period (the
    trajectory is cut to a multiple of k periods)."""
    return track_many(rig, ctrls, [traj], lookahead_steps, standoffs_um, seeds, record_every)[0]


def track_many(
    rig: Setup,
    ctrls: control.AbstractController,
    trajs: Sequence[trajectories.Trajectory],
    lookahead_steps: int,
    standoffs_um,
    seeds: Sequence[int],
    record_every: int = 1,
) -> list[TrackResult]:
    """:func:`track` of each of ``trajs`` by the same controllers and seeds, in one compiled
    program: the tracks are padded to the longest and every episode stops at its own length
    (``jaxpush.episode.pad_track``), so the results are those of one :func:`track` per
    trajectory at one compile instead of one per length (the same arithmetic per lane; under
    ``jaxpush.compiling``'s options a lane's bits did not depend on the batch width in
    tests/unit/test_compiling.py, widths 16 to 4096, but narrower batches may round the
    last bit differently, which a long closed loop can amplify)."""
    dt = rig.dt
    k = max(record_every, 1)
    cut = []
    for traj in trajs:
        if abs(traj.dt - dt) > 1e-6 * dt:
            raise ConfigError(f"trajectory dt {traj.dt} differs from the camera period {dt}")
        if record_every > 1:
            T = len(traj.t) - (len(traj.t) % record_every)
            traj = trajectories.Trajectory(
                *(x[:T] if isinstance(x, np.ndarray) else x for x in traj)
            )
        cut.append(traj)
    dtype = jnp.asarray(rig.camera.frame_rate).dtype
    tracks = [ep.make_track(traj, lookahead_steps, dtype) for traj in cut]
    periods = [len(traj.t) for traj in cut]
    T = max(periods)  # a multiple of k: every trajectory was cut to one
    M = max(t.path.shape[0] for t in tracks)
    n, n_traj = len(seeds), len(cut)
    if len(standoffs_um) != n:
        raise ValueError(f"standoffs_um: expected one per seed ({n}), got {len(standoffs_um)}")
    contact_um = 2.0 * float(np.asarray(rig.params.radius))
    for i, d in enumerate(standoffs_um):
        if not float(d) > contact_um:
            raise ConfigError(
                f"standoffs_um[{i}] (seed {seeds[i]}): expected a start farther apart than the "
                f"touching distance {contact_um:g} µm, got {float(d)!r}"
            )
    starts = [[ep.initial_positions(traj, float(d)) for d in standoffs_um] for traj in cut]
    episodes = ep.TrackingEpisode(
        controller=tree.concatenate([ctrls] * n_traj),
        params=tree.stack([ep.prepare(rig.plant, rig.params)] * (n * n_traj)),  # tables once
        camera=tree.stack([rig.camera] * (n * n_traj)),
        track=tree.stack([ep.pad_track(t, T, M) for t in tracks for _ in range(n)]),
        x_a0=tree.to_device(np.stack([a for s in starts for a, _ in s]), dtype),
        x_u0=tree.to_device(np.stack([u for s in starts for _, u in s]), dtype),
        key=tree.to_device(np.tile(noise_keys(seeds), (n_traj, 1))),
        n_periods=None if n_traj == 1 else tree.to_device(np.repeat(periods, n), np.int32),
    )
    out = ep.run_batch(rig.plant, episodes, record_every)
    metrics = jax.tree_util.tree_map(np.asarray, out.metrics)
    rec = out.traj
    results = []
    for i, (traj, trk, T_i) in enumerate(zip(cut, tracks, periods, strict=True)):
        lanes = slice(i * n, (i + 1) * n)

        def mine(x, T_i=T_i, lanes=lanes):
            return None if x is None else np.asarray(x)[lanes, : T_i // k]

        results.append(
            TrackResult(
                metrics=jax.tree_util.tree_map(lambda x, lanes=lanes: x[lanes], metrics),
                x_u=mine(None if rec is None else rec.x_u),
                x_a=mine(None if rec is None else rec.x_a),
                s=mine(None if rec is None else rec.s),
                ref=np.asarray(traj.x[k - 1 :: k]),
                path=np.asarray(trk.path),
            )
        )
    return results


def _lanes(r: TrackResult, lanes: slice) -> TrackResult:
    cut = lambda x: None if x is None else x[lanes]  # noqa: E731
    return r._replace(
        metrics=jax.tree_util.tree_map(cut, r.metrics), x_u=cut(r.x_u), x_a=cut(r.x_a), s=cut(r.s)
    )


def track_sets(
    rig: Setup,
    ctrl_sets: Sequence[control.AbstractController],
    trajs: Sequence[trajectories.Trajectory],
    lookahead_steps: int,
    standoffs_um,
    seeds: Sequence[int],
    record_every: int = 1,
) -> list[list[TrackResult]]:
    """:func:`track_many` of several controller sets (each stacked over ``seeds``: a learned
    controller and the oracle, say) on the same trajectories, standoffs and seeds, paired:
    seed i of every set gets the same noise. Sets of one structure and shapes (the same
    controller class and neuron count) are lanes of one program, one compile for all of
    them; sets of other shapes run in programs of their own, side by side. Returns, per set,
    its list of :class:`TrackResult` per trajectory."""
    n = len(seeds)
    groups: dict = {}
    for i, c in enumerate(ctrl_sets):
        groups.setdefault(tree.signature(c), []).append(i)

    def run(members):
        got = track_many(
            rig,
            tree.concatenate([ctrl_sets[i] for i in members]),
            trajs,
            lookahead_steps,
            list(standoffs_um) * len(members),
            list(seeds) * len(members),
            record_every,
        )
        blocks = [slice(j * n, (j + 1) * n) for j in range(len(members))]
        return {i: [_lanes(r, b) for r in got] for i, b in zip(members, blocks, strict=True)}

    out: dict = {}
    for part in threads.side_by_side([functools.partial(run, m) for m in groups.values()]):
        out.update(part)
    return [out[i] for i in range(len(ctrl_sets))]


def summarize(per_seed) -> dict[str, float | list]:
    """{name: mean, name_std: std, name_per_seed: [...]} over seeds, for a mapping or a
    NamedTuple of per-seed arrays (booleans become rates: ``contact`` → ``contact_rate``)."""
    items = per_seed._asdict().items() if hasattr(per_seed, "_asdict") else per_seed.items()
    out: dict = {}
    for k, v in items:
        v = np.asarray(v)
        if v.dtype == bool:
            k = "contact_rate" if k == "contact" else f"{k}_rate"
        v = v.astype(float)
        out[k], out[k + "_std"] = float(v.mean()), float(v.std())
        out[k + "_per_seed"] = v.tolist()
    return out
