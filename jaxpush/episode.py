"""The closed-loop tracking episode and its metrics: the one composition of
camera → controller → plant → metrics that every experiment, sweep, tuning run, benchmark
and rig comparison uses.

A :class:`TrackingEpisode` holds a controller (``jaxpush.control``), plant parameters, a
camera and a :class:`Track` (the reference sequence plus its path as a polyline); :func:`run`
rolls it out (``jaxpush.sim.rollout``) with a :class:`TrackingMonitor` that folds the
metrics over the periods, so memory does not grow with the episode length.

Metrics (:class:`TrackingMetrics`), measured on the *true* object position x_u(t_k) at the
start of every control period k:
  time error    e_k = ‖x_u(t_k) − x_u^des(t_k)‖ against the reference point of the period's
                own time (``Reference.x_ref``; never the lookahead point the controller aims
                at): the headline, mean and max over the episode. A stalled object scores the
                distance the reference has run away from it.
  completion    the share of the path's arc length the object has reached: a progress index
                on the path polyline that only moves forward, each period to the vertex
                nearest to x_u among the next ``window`` vertices (so a path that returns to
                its start, a circle, is not "complete" for an object that never left).
  final error   ‖x_u(t_T) − x_u^des(t_{T−1})‖ after the last period (the reference holds at
                its end point).
  path error    distance from x_u(t_k) to the path polyline near the progress index
                (± ``window`` vertices): the paper's figures' measure, a secondary column
                (a stalled object at the start scores 0 on it).
  contact       whether and when the bodies adhered; min s over the period boundaries; the
                share of periods in which the controller imposed its s ≤ s_min (resp.
                s ≥ s_max) half-plane.

Written for one episode; vmap :func:`run` over stacked episodes (:func:`run_batch` does
that under one jit).

Units: µm, s; s = ‖x_r‖/(r_a + r_u).
"""

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import compiling, geometry, trajectories, tree
from jaxpush._types import Array, Bool, Float, Int, Reference, Scalar, ScalarLike, Vec2
from jaxpush.control import AbstractController, ControlInfo
from jaxpush.program_cache import persistent_jit
from jaxpush.sim import camera as cam
from jaxpush.sim import rollout as ro
from jaxpush.sim.plant import AbstractPlant, PlantState

__all__ = [
    "Outcome",
    "Sample",
    "Track",
    "TrackingEpisode",
    "TrackingMetrics",
    "TrackingMonitor",
    "initial_positions",
    "make_track",
    "metrics_from_positions",
    "pad_track",
    "prepare",
    "run",
    "run_batch",
]

prepare = ro.prepare
PATH_SPACING_UM = 0.5  # polyline spacing of the path metrics
WINDOW = 16  # path vertices searched ahead by the progress index (8 µm at 0.5 µm)


class Track(NamedTuple):
    """What an episode tracks.

    Attributes:
      refs: Reference sequence, leading axis T (``trajectories.references``).
      path: (M, 2) the path polyline, µm (``trajectories.path_geometry``).
      arc: (M,) arc length at the path vertices, µm.
    """

    refs: Reference
    path: Float[Array, "M 2"]
    arc: Float[Array, " M"]


def make_track(traj: trajectories.Trajectory, lookahead_steps: int, dtype=jnp.float32) -> Track:
    """The :class:`Track` of a trajectory for a controller aiming ``lookahead_steps`` ahead."""
    geo = trajectories.path_geometry(traj, PATH_SPACING_UM)
    return Track(
        refs=trajectories.references(traj, lookahead_steps, dtype=dtype),
        path=tree.to_device(geo.points, dtype),
        arc=tree.to_device(geo.arc, dtype),
    )


def pad_track(track: Track, periods: int, vertices: int) -> Track:
    """``track`` with its references and path repeated at their last entry to ``periods``
    and ``vertices``: the metrics of an episode run with its own ``n_periods`` are those of
    the unpadded track (the final reference point, path length and nearest vertices do not
    change)."""
    T, M = track.refs.x_ref.shape[0], track.path.shape[0]
    if periods < T or vertices < M:
        raise ValueError(f"pad_track: cannot pad (T={T}, M={M}) to ({periods}, {vertices})")

    def edge(x, n):  # on the host: no program per track length
        x = np.asarray(x)
        return tree.to_device(np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)]))

    return Track(
        refs=jax.tree_util.tree_map(lambda x: edge(x, periods), track.refs),
        path=edge(track.path, vertices),
        arc=edge(track.arc, vertices),
    )


def initial_positions(traj: trajectories.Trajectory, standoff_um: float):
    """(x_a0, x_u0), NumPy float64: the object on the trajectory's start, the robot
    ``standoff_um`` behind it along the initial direction of travel."""
    x_u0 = np.asarray(traj.x[0], float)
    d = traj.x[min(len(traj.x) - 1, 5)] - traj.x[0]
    d = d / max(np.linalg.norm(d), 1e-12)
    return x_u0 - standoff_um * d, x_u0


class TrackingEpisode(NamedTuple):
    """One tracking episode (a pytree: stack episodes to vmap them).

    Attributes:
      controller: an :class:`~jaxpush.control.AbstractController` (gains as arrays).
      params: PlantParams (or the plant's prepared parameters).
      camera: CameraParams (its frame period is the control period).
      track: the :class:`Track`.
      x_a0, x_u0: initial robot and object centres, µm.
      key: raw PRNG key data (uint32, ``jax.random.key_data``); the same seed should get the
        same key in every condition it is compared across (a paired comparison).
      n_periods: None, or the episode's own number of periods when ``track`` is padded to
        a longer common length (``jaxpush.sim.rollout.Episode``; :func:`pad_track`).
    """

    controller: AbstractController
    params: Any
    camera: cam.CameraParams
    track: Track
    x_a0: Vec2
    x_u0: Vec2
    key: Array
    n_periods: Int[Array, ""] | None = None


class TrackingMetrics(NamedTuple):
    """Per-episode tracking metrics (module docstring), µm unless stated."""

    mean_time_error_um: Scalar
    max_time_error_um: Scalar
    final_error_um: Scalar
    completion: Scalar  # 0–1
    mean_path_error_um: Scalar
    max_path_error_um: Scalar
    contact: Bool[Array, ""]
    contact_step: Int[Array, ""]  # first period after which contact was set, −1 if never
    min_s: Scalar
    s_min_active_share: Scalar  # share of periods with the s ≤ s_min half-plane imposed
    s_max_active_share: Scalar  # share of periods with the s ≥ s_max half-plane imposed


class _Running(NamedTuple):
    n: Int[Array, ""]
    time_sum: Scalar
    time_max: Scalar
    path_sum: Scalar
    path_max: Scalar
    progress: Int[Array, ""]
    s_min: Scalar
    contact_step: Int[Array, ""]
    n_close: Int[Array, ""]
    n_far: Int[Array, ""]


class Sample(NamedTuple):
    """What the metrics need of one control period (from a rollout's Step, or from the
    positions logged by the rig: :func:`metrics_from_positions`).

    Attributes:
      k: period index.  x_u: true object centre at t_k, µm.  x_ref: reference point of t_k.
      s, s_end: normalized distance at t_k and t_{k+1}.  contact: adhesion after the period.
      constraint: the controller's imposed constraint (−1 s_min, +1 s_max, 0 none).
    """

    k: Int[Array, ""]
    x_u: Vec2
    x_ref: Vec2
    s: Scalar
    s_end: Scalar
    contact: Bool[Array, ""]
    constraint: Int[Array, ""]


def sample_of(step: ro.Step) -> Sample:
    info = step.policy_info
    constraint = info.constraint if isinstance(info, ControlInfo) else jnp.zeros((), jnp.int32)
    return Sample(
        k=step.k,
        x_u=step.x_u,
        x_ref=step.ref.x_ref,
        s=step.s,
        s_end=step.s_end,
        contact=step.contact,
        constraint=jnp.asarray(constraint, jnp.int32),
    )


def _segment_distance(p: Vec2, a: Float[Array, "m 2"], b: Float[Array, "m 2"]):
    ab = b - a
    l2 = jnp.sum(ab * ab, axis=1)
    w = jnp.clip(jnp.sum((p[None, :] - a) * ab, axis=1) / jnp.where(l2 > 0, l2, 1.0), 0.0, 1.0)
    d = p[None, :] - (a + w[:, None] * ab)
    return geometry.safe_norm(d)


class TrackingMonitor(eqx.Module):
    """Folds :class:`TrackingMetrics` over the periods (monitor protocol of the rollout).

    Attributes:
      path, arc: the path polyline and its arc lengths (:class:`Track`).
      x_end: the reference's last point (for the final error), µm.
      window: path vertices searched ahead by the progress index (static).
    """

    path: Float[Array, "M 2"]
    arc: Float[Array, " M"]
    x_end: Vec2
    window: int = eqx.field(static=True, default=WINDOW)

    def init(self, step: ro.Step | Sample) -> _Running:
        dt = step.x_u.dtype
        zi = jnp.zeros((), jnp.int32)
        zf = jnp.zeros((), dt)
        return _Running(
            n=zi,
            time_sum=zf,
            time_max=zf,
            path_sum=zf,
            path_max=zf,
            progress=zi,
            s_min=jnp.asarray(jnp.inf, dt),
            contact_step=jnp.asarray(-1, jnp.int32),
            n_close=zi,
            n_far=zi,
        )

    def update(self, m: _Running, step: ro.Step) -> _Running:
        return self.fold(m, sample_of(step))

    def fold(self, m: _Running, step: Sample) -> _Running:
        """One period into the running metrics."""
        m_pts = self.path.shape[0]
        x = step.x_u
        err = geometry.safe_norm(x - step.x_ref)
        # progress: the nearest of the next `window` vertices, never backwards
        ahead = jnp.minimum(m.progress + jnp.arange(self.window, dtype=jnp.int32), m_pts - 1)
        d_ahead = geometry.safe_norm(self.path[ahead] - x[None, :])
        progress = jnp.maximum(m.progress, ahead[jnp.argmin(d_ahead)]).astype(jnp.int32)
        # path error: segments within ± window of the progress index
        j = jnp.clip(
            progress + jnp.arange(-self.window, self.window, dtype=jnp.int32), 0, m_pts - 2
        )
        d_path = jnp.min(_segment_distance(x, self.path[j], self.path[j + 1]))
        s_lo = jnp.minimum(step.s, step.s_end)
        constraint = step.constraint
        first = step.contact & (m.contact_step < 0)
        return _Running(
            n=(m.n + 1).astype(jnp.int32),
            time_sum=m.time_sum + err,
            time_max=jnp.maximum(m.time_max, err),
            path_sum=m.path_sum + d_path,
            path_max=jnp.maximum(m.path_max, d_path),
            progress=progress,
            s_min=jnp.minimum(m.s_min, s_lo),
            contact_step=jnp.where(first, step.k, m.contact_step).astype(jnp.int32),
            n_close=m.n_close + (constraint == -1).astype(jnp.int32),
            n_far=m.n_far + (constraint == 1).astype(jnp.int32),
        )

    def finish(self, m: _Running, final: PlantState) -> TrackingMetrics:
        return self.result(m, final.x_u, final.contact)

    def result(self, m: _Running, x_u_final: Vec2, contact) -> TrackingMetrics:
        """The metrics, given the object's position after the last period."""
        n = jnp.maximum(m.n, 1).astype(m.time_sum.dtype)
        length = self.arc[-1]
        reached = self.arc[m.progress] / jnp.where(length > 0, length, 1.0)
        completion = jnp.where(length > 0, reached, 1.0)
        return TrackingMetrics(
            mean_time_error_um=m.time_sum / n,
            max_time_error_um=m.time_max,
            final_error_um=geometry.safe_norm(x_u_final - self.x_end),
            completion=completion,
            mean_path_error_um=m.path_sum / n,
            max_path_error_um=m.path_max,
            contact=jnp.asarray(contact),
            contact_step=m.contact_step,
            min_s=m.s_min,
            s_min_active_share=m.n_close / n,
            s_max_active_share=m.n_far / n,
        )


class Outcome(NamedTuple):
    """What :func:`run` returns: the metrics, the record (None with ``every = 0``) and the
    final plant state."""

    metrics: TrackingMetrics
    traj: ro.Step | None
    final: PlantState


def run(plant: AbstractPlant, episode: TrackingEpisode, every: int = 0) -> Outcome:
    """Roll out one tracking episode; ``every`` as in ``jaxpush.sim.rollout``."""
    tr = episode.track
    ctrl = episode.controller
    key = episode.key
    if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jr.wrap_key_data(key)
    state0 = plant.init(episode.params, episode.x_a0, episode.x_u0)
    monitor = TrackingMonitor(tr.path, tr.arc, tr.refs.x_ref[-1])
    res = ro.rollout(
        plant,
        ro.Episode(
            ctrl,
            ctrl.init(),
            episode.params,
            episode.camera,
            tr.refs,
            state0,
            key,
            episode.n_periods,
        ),
        monitor=monitor,
        every=every,
    )
    return Outcome(metrics=res.monitor, traj=res.traj, final=res.state)


@persistent_jit
def run_batch(plant: AbstractPlant, episodes: TrackingEpisode, every: int = 0) -> Outcome:
    """:func:`run` vmapped over episodes stacked along a leading axis, under one jit."""
    return jax.vmap(lambda ep: run(plant, ep, every))(episodes)


@compiling.filter_jit
def metrics_from_positions(
    track: Track,
    x_a: Float[Array, "T+1 2"],
    x_u: Float[Array, "T+1 2"],
    radius_sum_um: ScalarLike,
    contact: Bool[Array, " T"] | None = None,
    constraint: Int[Array, " T"] | None = None,
) -> TrackingMetrics:
    """The :class:`TrackingMetrics` of logged true positions at t_0 … t_T (one more than the
    T periods of ``track.refs``): the same fold as :func:`run`, for the rig's episodes."""
    T = track.refs.x_ref.shape[0]
    d = geometry.safe_norm(x_u - x_a) / radius_sum_um
    zb = jnp.zeros((T,), bool)
    samples = Sample(
        k=jnp.arange(T, dtype=jnp.int32),
        x_u=x_u[:T],
        x_ref=track.refs.x_ref,
        s=d[:T],
        s_end=d[1 : T + 1],
        contact=zb if contact is None else jnp.asarray(contact, bool),
        constraint=jnp.zeros((T,), jnp.int32) if constraint is None else constraint,
    )
    mon = TrackingMonitor(track.path, track.arc, track.refs.x_ref[-1])
    first = jax.tree_util.tree_map(lambda x: x[0], samples)
    m, _ = jax.lax.scan(lambda c, s: (mon.fold(c, s), None), mon.init(first), samples)
    return mon.result(m, x_u[T], samples.contact[-1])
