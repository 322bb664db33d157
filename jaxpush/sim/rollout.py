"""Closed-loop episodes: camera → policy → plant, one ``lax.scan`` over control periods.

Per control period k (period Δ = 1/camera.frame_rate, time t_k = t_0 + kΔ):
  1. the camera captures the true state at t_k and delivers the frame captured
     ``latency_frames`` ago (``obs``);
  2. the policy maps (policy_state, obs, refs[k]) to u_k (rad/s);
  3. the plant advances Δ with u_k held (its own sub-steps).
The tracking error of period k is e_k = ‖x_u(t_k) − refs[k].x_des‖ (true position, µm).

Policy protocol: an ``eqx.Module`` with
``__call__(policy_state, obs: Observation, ref: Reference) -> (u (2,), new_state, info)``.
The controllers of ``jaxpush.control`` satisfy it; the simulator never imports them.

Written for one episode; ``jax.vmap`` it over keys, plant params, initial states or
policies. Jit at the call site, e.g. ``eqx.filter_jit(rollout)`` (the plant, the record
mode and the camera latency are static). With temperature 0 and no camera noise or
dropout the episode is deterministic and differentiable in the continuous parameters.

Recording (``record``):
  "full"        every period's :class:`Trajectory` entry;
  "decimate:k"  every k-th period (T must be a multiple of k): memory T/k per episode;
  "metrics"     only the running :class:`Metrics`: memory independent of T.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import jax.random as jr

from jaxpush import geometry
from jaxpush._types import Array, Bool, Float, Int, Key, Observation, Reference, Scalar, Vec2
from jaxpush.sim import camera as cam
from jaxpush.sim.plant import AbstractPlant, PlantInfo, PlantState

__all__ = ["Metrics", "RolloutResult", "Trajectory", "rollout"]


class Metrics(NamedTuple):
    """Running episode metrics.

    Attributes:
      err_mean, err_max: mean and max of e_k over the episode, µm.
      s_min: smallest normalized distance seen at the period boundaries.
      contact: whether the bodies adhered.
      contact_step: first period after which contact was set (−1 if never).
    """

    err_mean: Scalar
    err_max: Scalar
    s_min: Scalar
    contact: Bool[Array, ""]
    contact_step: Int[Array, ""]


class Trajectory(NamedTuple):
    """One recorded period (stacked over time by the rollout).

    Attributes:
      t: t_k, s.   x_a, x_u: true centres at t_k, µm.   u: command, rad/s.
      obs: what the policy saw.   frame: the frame captured at t_k (undelayed).
      s: normalized distance at t_k.   err: e_k, µm.   contact: flag after the period.
      plant_info, policy_info: per-period diagnostics.
    """

    t: Scalar
    x_a: Vec2
    x_u: Vec2
    u: Vec2
    obs: Observation
    frame: Observation
    s: Scalar
    err: Scalar
    contact: Bool[Array, ""]
    plant_info: PlantInfo
    policy_info: Any


class RolloutResult(NamedTuple):
    """Final plant and policy states, metrics, and the record (None for "metrics")."""

    state: PlantState
    policy_state: Any
    metrics: Metrics
    traj: Trajectory | None


class _Carry(NamedTuple):
    state: PlantState
    policy_state: Any
    camera: cam.CameraState
    k: Int[Array, ""]
    err_sum: Scalar
    err_max: Scalar
    s_min: Scalar
    contact_step: Int[Array, ""]


def _parse_record(record: str) -> tuple[str, int]:
    if record in ("full", "metrics"):
        return record, 1
    if record.startswith("decimate:"):
        try:
            k = int(record.split(":", 1)[1])
        except ValueError:
            k = 0
        if k >= 1:
            return "decimate", k
    raise ValueError(f"record: expected 'full', 'metrics' or 'decimate:k' (k ≥ 1), got {record!r}")


def rollout(
    policy,
    policy_state,
    refs: Reference,
    plant: AbstractPlant,
    params,
    state0: PlantState,
    camera: cam.CameraParams,
    key: Key,
    record: str = "full",
) -> RolloutResult:
    """Run one closed-loop episode of T = refs.x_des.shape[0] control periods.

    Args:
      policy: eqx.Module satisfying the policy protocol (module docstring).
      policy_state: its initial state.
      refs: Reference with a leading time axis T.
      plant: a FullPlant or QuasiStaticPlant.
      params: PlantParams, or the plant's prepared parameters (QuasiStaticTables);
        ``plant.prepare`` is applied once, outside the time loop.
      state0: initial PlantState (``plant.init``).
      camera: CameraParams; its frame period is the control period.
      key: PRNG key (camera noise, dropout, Brownian motion).
      record: "full", "decimate:k" or "metrics".

    Returns:
      RolloutResult(state, policy_state, metrics, traj).
    """
    mode, k_dec = _parse_record(record)
    T = refs.x_des.shape[0]
    if T < 1:
        raise ValueError(f"refs: expected at least one control period, got T = {T}")
    if mode == "decimate" and T % k_dec:
        raise ValueError(f"record: decimate:{k_dec} needs T divisible by {k_dec}, got T = {T}")
    prepared = plant.prepare(params)
    dtype = state0.x_a.dtype
    dt = jnp.asarray(camera.period, dtype)
    r_sum = 2.0 * plant_radius(prepared)

    def one(carry: _Carry, xs):
        ref, key_k = xs
        k_cam, k_plant = jr.split(key_k)
        st = carry.state
        obs, frame, cam_state = cam.observe(camera, carry.camera, st.t, st.x_a, st.x_u, k_cam)
        u, pol_state, pol_info = policy(carry.policy_state, obs, ref)
        u = jnp.asarray(u, dtype)
        new, p_info = plant.advance(prepared, st, u, dt, k_plant)
        s = geometry.safe_norm(st.x_u - st.x_a) / r_sum
        err = geometry.safe_norm(st.x_u - ref.x_des)
        s_end = geometry.safe_norm(new.x_u - new.x_a) / r_sum
        first = new.contact & (carry.contact_step < 0)
        carry = _Carry(
            state=new,
            policy_state=pol_state,
            camera=cam_state,
            k=carry.k + 1,
            err_sum=carry.err_sum + err,
            err_max=jnp.maximum(carry.err_max, err),
            s_min=jnp.minimum(carry.s_min, jnp.minimum(s, s_end)),
            contact_step=jnp.where(first, carry.k, carry.contact_step),
        )
        rec = Trajectory(
            t=st.t,
            x_a=st.x_a,
            x_u=st.x_u,
            u=u,
            obs=obs,
            frame=frame,
            s=s,
            err=err,
            contact=new.contact,
            plant_info=p_info,
            policy_info=pol_info,
        )
        return carry, rec

    carry0 = _Carry(
        state=state0,
        policy_state=policy_state,
        camera=cam.camera_init(camera, state0.t, state0.x_a, state0.x_u),
        k=jnp.zeros((), jnp.int32),
        err_sum=jnp.zeros((), dtype),
        err_max=jnp.zeros((), dtype),
        s_min=jnp.asarray(jnp.inf, dtype),
        contact_step=jnp.where(state0.contact, 0, -1).astype(jnp.int32),
    )
    keys = jr.split(key, T)
    xs = (refs, keys)
    if mode == "full":
        carry, traj = jax.lax.scan(one, carry0, xs)
    elif mode == "metrics":
        carry, _ = jax.lax.scan(lambda c, x: (one(c, x)[0], None), carry0, xs)
        traj = None
    else:
        blocks = jax.tree_util.tree_map(lambda x: x.reshape((T // k_dec, k_dec) + x.shape[1:]), xs)

        def block(c, xb):
            c, recs = jax.lax.scan(one, c, xb)
            return c, jax.tree_util.tree_map(lambda r: r[-1], recs)

        carry, traj = jax.lax.scan(block, carry0, blocks)
    metrics = Metrics(
        err_mean=carry.err_sum / T,
        err_max=carry.err_max,
        s_min=carry.s_min,
        contact=carry.state.contact,
        contact_step=carry.contact_step,
    )
    return RolloutResult(carry.state, carry.policy_state, metrics, traj)


def plant_radius(prepared) -> Float[Array, ""]:
    """Sphere radius from PlantParams or QuasiStaticTables."""
    return prepared.params.radius if hasattr(prepared, "table") else prepared.radius
