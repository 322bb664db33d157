"""Manual-like exploration and training-set collection (paper §IV-A: "we manually
manipulate the magnetic field's direction and angular velocity … to span a broad range
of relative distances from contacting to keeping away").

The :class:`ExplorationPolicy` plays the operator: every so often it picks a rolling
direction and a frequency ω ∈ [omega_min, omega_max] and holds them for a random number
of row intervals. Where it rolls depends on the observed normalized distance s:

  s > s_far          steer back towards the object (direction x_r/‖x_r‖ ± spread_far);
  s_push < s ≤ s_far any direction;
  s_near ≤ s ≤ s_push push: with probability ``push_prob`` straight at the object
                     (± push_spread), as an operator pushes at close range, else any
                     direction;
  s < s_near         back off sideways: 80°–120° from the object direction (a radial
                     retreat would close the gap on a plant whose relative normal gain is
                     positive at close range, a straight push would end in contact).

An operator watches the screen: a hold that rolls towards the object is cut short at the
next row boundary once s < s_near. Commands change only at multiples of the row interval,
so each data row (frame i → frame i + k, k = row_interval · frame_rate) has one command
held over it, as ``Dataset.from_tracks`` assumes. Rows use the *captured* frames (camera noise and
dropout, no latency: the data set is built offline from time-stamped frames).

Adhesion is never silent: frames at and after contact are marked unusable, the rows
lost to contact are counted in the :class:`CollectReport`, and episodes are short
independent tracks so one adhesion costs only the rest of its track.
"""

import dataclasses
import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import config as C
from jaxpush import geometry
from jaxpush._types import Array, Float, Int, Key, Observation, Reference, Vec2
from jaxpush.config import ConfigError
from jaxpush.data import Dataset, DropReport
from jaxpush.program_cache import persistent_jit
from jaxpush.sim import camera as cam
from jaxpush.sim.plant import AbstractPlant
from jaxpush.sim.rollout import Episode, Step, plant_radius, prepare, rollout

__all__ = [
    "RECORD_SCALARS_PER_PERIOD",
    "CollectConfig",
    "CollectReport",
    "ExplorationPolicy",
    "ExplorationState",
    "collect",
    "collect_many",
    "dataset_of_tracks",
    "explore_track",
    "exploration_policy",
    "frames_per_row",
    "record_bytes",
    "rows_per_track",
    "track_periods",
]


class ExplorationState(NamedTuple):
    u: Vec2  # command being held, rad/s
    left: Int[Array, ""]  # control periods left in the hold
    key: Key


class ExplorationPolicy(eqx.Module):
    """Operator-like random exploration (policy protocol of ``sim.rollout``)."""

    radius: Float[Array, ""]  # µm, sphere radius (s = ‖x_r‖/(2a))
    omega_min: Float[Array, ""]  # rad/s
    omega_max: Float[Array, ""]  # rad/s
    s_near: Float[Array, ""]
    s_push: Float[Array, ""]
    s_far: Float[Array, ""]
    spread_far: Float[Array, ""]  # rad, half-width of the heading back to the object
    push_prob: Float[Array, ""]  # probability of a push in the push band
    push_spread: Float[Array, ""]  # rad, half-width of a push's heading
    row_frames: int = eqx.field(static=True)  # control periods per row interval
    hold_min_rows: int = eqx.field(static=True)
    hold_max_rows: int = eqx.field(static=True)

    def init(self, key: Key) -> ExplorationState:
        dt = jnp.result_type(self.radius)
        return ExplorationState(u=jnp.zeros((2,), dt), left=jnp.zeros((), jnp.int32), key=key)

    def __call__(self, state: ExplorationState, obs: Observation, ref: Reference):
        x_r = obs.x_u - obs.x_a
        s = geometry.safe_norm(x_r) / (2.0 * self.radius)
        key, k_dir, k_side, k_om, k_hold, k_push = jr.split(state.key, 6)
        base = jnp.arctan2(x_r[1], x_r[0])
        side = jnp.where(jr.bernoulli(k_side), 1.0, -1.0)
        r = jr.uniform(k_dir, (), x_r.dtype)
        far = base + self.spread_far * (2.0 * r - 1.0)
        near = base + side * (80.0 + 40.0 * r) * (jnp.pi / 180.0)
        anywhere = 2.0 * jnp.pi * r
        push = base + self.push_spread * (2.0 * r - 1.0)
        pushing = (s <= self.s_push) & jr.bernoulli(k_push, self.push_prob)
        ang = jnp.where(
            s > self.s_far,
            far,
            jnp.where(s < self.s_near, near, jnp.where(pushing, push, anywhere)),
        )
        omega = jr.uniform(k_om, (), x_r.dtype, self.omega_min, self.omega_max)
        u_new = omega * jnp.stack([jnp.cos(ang), jnp.sin(ang)])
        rows = jr.randint(k_hold, (), self.hold_min_rows, self.hold_max_rows + 1)
        at_row = jnp.mod(state.left, self.row_frames) == 0
        closing = (s < self.s_near) & (jnp.dot(state.u, x_r) > 0)
        change = (state.left <= 0) | (at_row & closing)
        u = jnp.where(change, u_new, state.u)
        left = jnp.where(change, rows * self.row_frames, state.left) - 1
        return u, ExplorationState(u=u, left=left, key=key), {"s_obs": s}


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """[collect] section."""

    # independent exploration episodes, simulated as one batched program
    n_tracks: int = C.spec(8, ge=1, le=4096, reason="tracks run as one batched program")
    # s per episode; the record holds every control period of every track
    track_duration_s: float = C.spec(50.0, gt=0, le=86_400, reason="a day of exploration")
    # s between the two frames of a row: 0.5 s keeps the change of x_r inside a row small at
    # the lubricated robot's speeds (≤ 6 µm/s): the finite difference of a noise-free row is
    # within ≈ 4 % (median) of g_true(x_r) u, against ≈ 7 % for 1 s rows.
    row_interval_s: float = C.spec(0.5, gt=0)
    omega_min: float = 0.5  # rad/s
    omega_max: float = C.spec(6.283185307179586, gt=0)  # rad/s (paper's u_max = 2π)
    hold_min_rows: int = 2  # shortest hold, in row intervals
    # longest hold, in row intervals; hold rows × frames per row count periods in int32
    hold_max_rows: int = C.spec(8, le=100_000, reason="a hold counts periods in int32")
    s_near: float = 1.6  # below: back off sideways
    s_push: float = 3.0  # from s_near up to this: push at close range (push_prob)
    s_far: float = 6.0  # above: roll back towards the object
    spread_far_deg: float = C.spec(40.0, ge=0, le=180)  # deg, heading spread steering back
    push_prob: float = C.spec(0.5, ge=0, le=1)  # probability that a hold in the push band pushes
    push_spread_deg: float = C.spec(20.0, ge=0, le=180)  # deg, heading spread of a push
    s0_min: float = 1.5  # initial normalized distance range
    s0_max: float = 5.0

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f"collect.{name}: {why}, got {getattr(self, name)!r}")

        C.check(self, "collect")
        if not 0 <= self.omega_min <= self.omega_max:
            bad("omega_min", f"expected in [0, omega_max = {self.omega_max}]")
        if not 1 <= self.hold_min_rows <= self.hold_max_rows:
            bad("hold_min_rows", f"expected in [1, hold_max_rows = {self.hold_max_rows}]")
        if not 1.0 < self.s_near < self.s_far:
            bad("s_near", f"expected in (1, s_far = {self.s_far})")
        if not self.s_near <= self.s_push <= self.s_far:
            bad("s_push", f"expected in [s_near = {self.s_near}, s_far = {self.s_far}]")
        if not 1.0 < self.s0_min <= self.s0_max:
            bad("s0_min", f"expected in (1, s0_max = {self.s0_max}]")
        if self.track_duration_s < 2 * self.row_interval_s:
            bad("track_duration_s", f"expected ≥ 2 row intervals ({2 * self.row_interval_s} s)")


# Scalars the exploration record holds per control period and track: the rollout's Step
# (35, ``jax.eval_shape`` of :func:`explore_track`) and the zero reference it reads (6).
RECORD_SCALARS_PER_PERIOD = 41


def frames_per_row(cfg: CollectConfig, frame_rate_hz: float) -> int:
    """Control periods per row interval (≥ 1)."""
    return max(1, int(round(cfg.row_interval_s * frame_rate_hz)))


def rows_per_track(cfg: CollectConfig) -> int:
    """Row intervals of one track: the most data rows it can give."""
    return int(cfg.track_duration_s / cfg.row_interval_s) + 1


def record_bytes(cfg: CollectConfig, frame_rate_hz: float, itemsize: int) -> int:
    """Estimated bytes of one seed's exploration record (all its tracks, every period) in
    a dtype of ``itemsize`` bytes: what :func:`collect_many` holds per seed."""
    periods = track_periods(cfg, frames_per_row(cfg, frame_rate_hz))
    return cfg.n_tracks * periods * RECORD_SCALARS_PER_PERIOD * itemsize


class CollectReport(NamedTuple):
    """What the collection produced and what it dropped (rows = row-interval pairs).

    Attributes:
      n_rows: rows in the data set.
      n_contact_rows: rows dropped because the pair had adhered (or adhered during them).
      n_tracks_contact: tracks that ended in adhesion.
      n_invalid_rows: rows dropped for a lost detection (camera dropout).
      drop: the DropReport of ``Dataset.from_tracks``.
      s_range: (min, max) normalized distance over the kept rows.
    """

    n_rows: int
    n_contact_rows: int
    n_tracks_contact: int
    n_invalid_rows: int
    drop: DropReport
    s_range: tuple[float, float]

    def summary(self) -> str:
        return (
            f"{self.n_rows} rows; dropped {self.n_contact_rows} after contact "
            f"({self.n_tracks_contact} tracks adhered), {self.n_invalid_rows} for lost "
            f"detections; s in [{self.s_range[0]:.2f}, {self.s_range[1]:.2f}]"
        )


def exploration_policy(cfg: CollectConfig, radius, frame_rate: float) -> ExplorationPolicy:
    """The operator of ``cfg`` for spheres of ``radius`` (µm) at ``frame_rate`` (Hz)."""
    dtype = jnp.result_type(radius)
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return ExplorationPolicy(
        radius=f(radius),
        omega_min=f(cfg.omega_min),
        omega_max=f(cfg.omega_max),
        s_near=f(cfg.s_near),
        s_push=f(cfg.s_push),
        s_far=f(cfg.s_far),
        spread_far=f(np.deg2rad(cfg.spread_far_deg)),
        push_prob=f(cfg.push_prob),
        push_spread=f(np.deg2rad(cfg.push_spread_deg)),
        row_frames=frames_per_row(cfg, frame_rate),
        hold_min_rows=cfg.hold_min_rows,
        hold_max_rows=cfg.hold_max_rows,
    )


def track_periods(cfg: CollectConfig, row_frames: int) -> int:
    """Control periods of one exploration track (one extra interval closes the last row)."""
    return rows_per_track(cfg) * row_frames


def explore_track(
    cfg: CollectConfig, policy: ExplorationPolicy, plant: AbstractPlant, prepared, camera, key
) -> Step:
    """One exploration track from a random start (s0 ∈ [s0_min, s0_max], any bearing):
    the rollout's per-period record (the captured frames, commands, contact flags)."""
    a = plant_radius(prepared)
    dtype = jnp.result_type(a)
    T = track_periods(cfg, policy.row_frames)
    z = jnp.zeros((T, 2), dtype)
    k_init, k_pol, k_run = jr.split(key, 3)
    k_ang, k_s = jr.split(k_init)
    ang = jr.uniform(k_ang, (), dtype, 0.0, 2.0 * jnp.pi)
    s0 = jr.uniform(k_s, (), dtype, cfg.s0_min, cfg.s0_max)
    x_u = 2.0 * a * s0 * jnp.stack([jnp.cos(ang), jnp.sin(ang)])
    st0 = plant.init(prepared, jnp.zeros((2,), dtype), x_u)
    ep = Episode(policy, policy.init(k_pol), prepared, camera, Reference(z, z, z), st0, k_run)
    return rollout(plant, ep, every=1).traj


def dataset_of_tracks(
    cfg: CollectConfig, traj: Step, row_frames: int, frame_rate: float, radius: float
) -> tuple[Dataset, CollectReport]:
    """The {x_r, v_u, v_r, u} data set of one seed's tracks (``traj`` stacked (tracks, T)).

    Rows pair every ``row_frames``-th *captured* frame with the next (camera noise and
    dropout, no latency: a data set is built offline from time-stamped frames). Frames at
    and after adhesion are unusable and counted in the report. Raises
    ``jaxpush.data.DataError`` if no row survives.
    """
    frame = jax.tree_util.tree_map(np.asarray, traj.frame)
    u = np.asarray(traj.u)
    contact = np.asarray(traj.contact)
    n_tracks, T = u.shape[:2]
    contact_before = np.concatenate([np.zeros((n_tracks, 1), bool), contact[:, :-1]], axis=1)
    idx = np.arange(0, T, row_frames)
    sel = lambda x: x[:, idx]  # noqa: E731
    t, xa, xu, uu = sel(frame.t), sel(frame.x_a), sel(frame.x_u), sel(u)
    cam_ok, clean = sel(frame.valid), ~sel(contact_before)
    valid = cam_ok & clean
    track = np.broadcast_to(np.arange(n_tracks)[:, None], t.shape)
    # Rows (i → i+1 inside a track) lost to contact, and to lost detections only.
    pair_cam = cam_ok[:, :-1] & cam_ok[:, 1:]
    pair_clean = clean[:, :-1] & clean[:, 1:]
    n_contact = int(np.sum(pair_cam & ~pair_clean))
    n_invalid = int(np.sum(~pair_cam))
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    ds, drop = Dataset.from_tracks(
        flat(t),
        flat(xa),
        flat(xu),
        flat(uu),
        valid=flat(valid),
        track=flat(track),
        max_gap_s=1.5 * row_frames / frame_rate,
    )
    s = np.linalg.norm(np.asarray(ds.x_r), axis=1) / (2.0 * float(radius))
    report = CollectReport(
        n_rows=len(ds),
        n_contact_rows=n_contact,
        n_tracks_contact=int(np.sum(contact[:, -1])),
        n_invalid_rows=n_invalid,
        drop=drop,
        s_range=(float(s.min()), float(s.max())),
    )
    if report.n_contact_rows:
        warnings.warn(f"collect: exploration adhered; {report.summary()}", stacklevel=2)
    return ds, report


@persistent_jit
def _explore_many(cfg, policy, plant, prepared, camera, keys):
    one = lambda k: explore_track(cfg, policy, plant, prepared, camera, k)  # noqa: E731
    return jax.vmap(jax.vmap(one))(keys)


def collect_many(
    cfg: CollectConfig,
    plant: AbstractPlant,
    params,
    camera: cam.CameraParams,
    keys: Key,
) -> list[tuple[Dataset, CollectReport]]:
    """One training set per key (a seed): ``cfg.n_tracks`` tracks each, all seeds' tracks
    simulated in one batched program. Seed i's data depend on ``keys[i]`` only."""
    prepared = prepare(plant, params)  # offline entry point: the one-time tables, jitted
    a = plant_radius(prepared)
    frame_rate = float(camera.frame_rate)
    policy = exploration_policy(cfg, a, frame_rate)
    track_keys = jax.vmap(lambda k: jr.split(k, cfg.n_tracks))(keys)
    traj = _explore_many(cfg, policy, plant, prepared, camera, track_keys)
    traj = jax.tree_util.tree_map(np.asarray, traj)
    out = []
    for i in range(track_keys.shape[0]):
        rec = jax.tree_util.tree_map(lambda x, i=i: x[i], traj)  # on the host: no program per slice
        out.append(dataset_of_tracks(cfg, rec, policy.row_frames, frame_rate, float(a)))
    return out


def collect(
    cfg: CollectConfig,
    plant: AbstractPlant,
    params,
    camera: cam.CameraParams,
    key: Key,
) -> tuple[Dataset, CollectReport]:
    """Simulate the manual exploration of one seed and build its {x_r, v_u, v_r, u} set.

    Args:
      cfg: the [collect] section.
      plant, params: the plant and its PlantParams (or prepared tables).
      camera: CameraParams (frame rate = control rate).
      key: PRNG key.

    Returns:
      (dataset, report). Raises ``jaxpush.data.DataError`` if no row survives.
    """
    [(ds, report)] = collect_many(cfg, plant, params, camera, jnp.stack([key]))
    return ds, report
