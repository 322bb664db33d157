"""The benchmark's fixed closed loop: one plant, one planted model, one controller, one track.

No training: the controller's model is the paper's decoupled multi-quadric RBF model whose
weights are the least-squares fit of the plant's own exact local gains
(:func:`jaxpush.oracle.planted_model`), in the paper's :class:`jaxpush.control.AdaptiveQP`
with the paper's gains (``ControlConfig()``, adaptation on). The standoff x_r^avg is the
plant's speed-matched one (:func:`jaxpush.oracle.standoff_um`) or, on a plant without one
(the lubricated default), :data:`STANDOFF_UM` (s = 3, the middle of the paper's band). The
camera is that of ``configs/icra.toml`` (10 fps, 0.5 px noise, 1 % dropout, one frame of
latency); the reference is a letter of Fig. "ICRA" (60 µm, 0.4 µm/s, 5 µm lookahead, 10 s
hold), cut to the episode length asked for. float32.

Episodes are :class:`jaxpush.episode.TrackingEpisode` run by :func:`jaxpush.episode.run`
(the one composition camera → controller → plant → metrics): :func:`batch_program` vmaps it
over initial robot positions and noise keys, the rest of the episode shared by every lane
(each plant's tables prepared once, outside the program, as ``jaxpush.sweep`` does);
:func:`step_program` is one control period of the same composition for a Python loop.
"""

import dataclasses
import functools
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import compiling, control, oracle, trajectories
from jaxpush import episode as ep
from jaxpush.sim import camera as cam
from jaxpush.sim import plant as pl
from jaxpush.sim import rollout as ro

__all__ = [
    "NEURONS",
    "STANDOFF_UM",
    "LoopState",
    "Rig",
    "batch_inputs",
    "batch_program",
    "host",
    "loop_keys",
    "make_rig",
    "periods",
    "sharded_program",
    "shared_episode",
    "step_program",
]

NEURONS = 32  # the paper's decoupled multi-quadric model of Fig. "ICRA"
STANDOFF_UM = 30.0  # s = 3 on a plant without a speed-matched standoff
SPEED_UM_S = 0.4
HEIGHT_UM = 60.0
LOOKAHEAD_UM = 5.0
HOLD_S = 10.0


class Rig(NamedTuple):
    """The fixed closed loop of one hydrodynamic model.

    Attributes:
      hydro: "lubricated" or "rpb_effective".
      plant, full_plant: the quasi-static and the full plant (static).
      params: PlantParams.  tables: the quasi-static plant's prepared tables.
      full_tables: the full plant's prepared parameters (lubricated: its mobility table).
      camera: CameraParams.  controller: the AdaptiveQP.  standoff_um: its x_r^avg.
      traj: the letter's trajectory (uncut).  lookahead: reference lookahead, periods.
    """

    hydro: str
    plant: pl.AbstractPlant
    full_plant: pl.AbstractPlant
    params: pl.PlantParams
    tables: Any
    full_tables: Any
    camera: cam.CameraParams
    controller: control.AbstractController
    standoff_um: float
    traj: trajectories.Trajectory
    lookahead: int


@functools.cache
def make_rig(hydro: str = "lubricated", letter: str = "I") -> Rig:
    """The benchmark's closed loop on the plant of ``hydro`` (module docstring); built once
    per process and arguments (its set-up compiles the plant's tables and gains)."""
    dtype = jnp.float32
    cfg = pl.PlantConfig(kind="quasi_static", hydro=hydro)
    params = pl.params_from_config(cfg, dtype)
    plant = pl.make_plant(cfg)
    full_plant = pl.make_plant(dataclasses.replace(cfg, kind="full"))
    tables = ro.prepare(plant, params)
    full_tables = ro.prepare(full_plant, params)
    camera_cfg = cam.CameraConfig(frame_rate_hz=10.0)
    camera = cam.params_from_config(camera_cfg, dtype)
    standoff = oracle.standoff_um(params) or STANDOFF_UM
    model = oracle.planted_model(params, NEURONS)
    ctrl = control.make_controller(
        control.ControlConfig(), model, standoff, dtype, camera_cfg.latency_frames
    )
    dt = float(camera.period)
    traj = trajectories.letter(letter, SPEED_UM_S, dt, HEIGHT_UM, hold_s=HOLD_S)
    la = trajectories.lookahead_steps(LOOKAHEAD_UM, SPEED_UM_S, dt)
    return Rig(
        hydro, plant, full_plant, params, tables, full_tables, camera, ctrl, standoff, traj, la
    )


def periods(rig: Rig, steps: int) -> int:
    """Episode length: ``steps`` periods, or the whole letter for 0."""
    return steps or len(rig.traj.t)


def shared_episode(rig: Rig, steps: int, params=None) -> ep.TrackingEpisode:
    """The episode every lane shares: the first ``steps`` periods of the letter (0: all) and
    ``params`` (default: the quasi-static tables; the full plant takes ``rig.full_tables``);
    x_a0 and key are per lane (:func:`batch_inputs`)."""
    traj = trajectories.cut(rig.traj, periods(rig, steps))
    track = ep.make_track(traj, rig.lookahead, jnp.float32)
    x_a0, x_u0 = ep.initial_positions(rig.traj, rig.standoff_um)
    return ep.TrackingEpisode(
        controller=rig.controller,
        params=rig.tables if params is None else params,
        camera=rig.camera,
        track=track,
        x_a0=jnp.asarray(x_a0, jnp.float32),
        x_u0=jnp.asarray(x_u0, jnp.float32),
        key=jr.key_data(jr.key(0)),
    )


def batch_inputs(shared: ep.TrackingEpisode, batch: int, seed: int = 0):
    """(x_a0 (B, 2), keys (B, 2) uint32): every lane its own start (0.5 µm apart, normal)
    and noise, so every lane does its own work."""
    keys = jr.key_data(jr.split(jr.key(seed), batch))
    jitter = 0.5 * jr.normal(jr.key(seed + 1), (batch, 2), jnp.float32)
    return shared.x_a0[None, :] + jitter, keys


def batch_program(plant: pl.AbstractPlant, every: int = 0, xla_defaults: bool = False):
    """``f(shared, x_a0, keys)``: :func:`jaxpush.episode.run` vmapped over the lanes, jitted
    (with XLA's default options for ``xla_defaults``, else ``jaxpush.compiling``'s);
    returns the metrics (``every`` = 0) or (metrics, record)."""

    def one(shared, x_a0, key):
        return ep.run(plant, shared._replace(x_a0=x_a0, key=key), every)

    @compiling.filter_jit(xla_defaults=xla_defaults)
    def f(shared, x_a0, keys):
        out = jax.vmap(one, in_axes=(None, 0, 0))(shared, x_a0, keys)
        return out.metrics if every == 0 else (out.metrics, out.traj)

    return f


def sharded_program(plant: pl.AbstractPlant, shared: ep.TrackingEpisode, mesh):
    """(``f(arrays, x_a0, keys)``, arrays): :func:`batch_program`'s lanes laid over ``mesh``
    (axis "batch") with ``shard_map``, as ``jaxpush.sweep.Runner`` lays its programs (each
    device runs its slice of the lanes, no communication), metrics only; ``arrays`` are the
    shared episode's arrays (its static part is fixed in ``f``). Place the inputs with
    ``NamedSharding``: ``arrays`` replicated, ``x_a0`` and ``keys`` split along "batch"."""
    from jax.sharding import PartitionSpec as P

    arrays, static = eqx.partition(shared, eqx.is_array)

    def local(arrays, x_a0, keys):
        sh = eqx.combine(arrays, static)
        return jax.vmap(lambda x, k: ep.run(plant, sh._replace(x_a0=x, key=k)).metrics)(x_a0, keys)

    spec = (P(), P("batch"), P("batch"))
    f = jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=P("batch"), check_vma=False)
    return compiling.jit(f), arrays


class LoopState(NamedTuple):
    """What a Python loop over single periods carries: plant and controller state."""

    plant: pl.PlantState
    policy: Any


def step_program(plant: pl.AbstractPlant, shared: ep.TrackingEpisode):
    """(``step(carry, ref, key) -> carry``, carry0, refs): one control period of the same
    composition (``jaxpush.sim.rollout`` with the episode's tracking monitor, a reference
    sequence of one period), jitted with the episode's controller, plant parameters and
    camera as constants — what a user without vmap would write. The camera's latency
    pipeline restarts at every call (it is not part of the carry), which costs what
    carrying it would. ``refs``: the per-period references (a list, on the device)."""
    track = shared.track
    monitor = ep.TrackingMonitor(track.path, track.arc, track.refs.x_ref[-1])
    ctrl = shared.controller

    def step(carry: LoopState, ref, key) -> LoopState:
        res = ro.rollout(
            plant,
            ro.Episode(ctrl, carry.policy, shared.params, shared.camera, ref, carry.plant, key),
            monitor=monitor,
            every=0,
        )
        return LoopState(res.state, res.policy_state)

    carry0 = LoopState(plant.init(shared.params, shared.x_a0, shared.x_u0), ctrl.init())
    T = int(track.refs.x_des.shape[0])
    refs = [jax.tree_util.tree_map(lambda x, i=i: x[i : i + 1], track.refs) for i in range(T)]
    return compiling.jit(step), carry0, refs


def loop_keys(n: int, seed: int = 0) -> list:
    """One typed PRNG key per period of a Python loop."""
    return list(jr.split(jr.key(seed), n))


def host(tree):
    """A result as the user gets it: NumPy leaves."""
    return jax.tree_util.tree_map(np.asarray, tree)
