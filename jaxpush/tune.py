"""Gradient tuning of controller gains through deterministic closed loops.

The gains named in ``names`` (fields of :class:`jaxpush.control.AdaptiveQP`, e.g. α, λ, τ1,
τ2) are parameterized as θ = log g, so they stay positive, and tuned by optax Adam on

    L(θ) = mean over episodes of
           (1/T) Σ_k ‖x_u(t_k) − x_ref(t_k)‖ + w_b (1/T) Σ_k (δ softplus((s_b − s_k)/δ))²

through :func:`jaxpush.episode.run` (temperature 0, no camera noise or dropout: the episode
is then a differentiable function of θ; the exact QP differentiates by the implicit function
theorem). The first term is the time error of ``jaxpush.episode``; the second a smooth
barrier on s below s_b (:class:`Barrier`).
"""

import dataclasses
import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxpush import compiling, control, trajectories, tree
from jaxpush import episode as ep
from jaxpush.sim import camera as cam
from jaxpush.sim import plant as pl

__all__ = [
    "GAINS",
    "GRAD_SCALARS_PER_PERIOD",
    "Barrier",
    "Terms",
    "batch_loss",
    "deterministic",
    "episode_loss",
    "evaluate",
    "make_batch",
    "optimizer",
    "set_gains",
    "step",
    "trajectory_set",
]

GAINS = ("alpha", "lam", "tau1", "tau2")

# Scalars one gradient step holds per control period and episode: the residuals of the
# closed loop kept for backpropagation (XLA's temporary buffers of ``step`` measure ~5000 on
# the quasi-static lubricated plant, float32), rounded up (tests/unit/test_budgets.py).
GRAD_SCALARS_PER_PERIOD = 6144


def deterministic(plant_cfg: pl.PlantConfig, camera_cfg: cam.CameraConfig, dtype=jnp.float32):
    """(plant, prepared parameters, camera) at T = 0 with a noise-free, loss-free camera:
    the setting in which an episode is a differentiable function of the gains."""
    p = dataclasses.replace(plant_cfg, temperature_k=0.0)
    c = dataclasses.replace(camera_cfg, noise_px=0.0, dropout=0.0)
    plant = pl.make_plant(p)
    prepared = ep.prepare(plant, pl.params_from_config(p, dtype))
    return plant, prepared, cam.params_from_config(c, dtype)


class Barrier(NamedTuple):
    """The s-barrier of the loss: s_b, its weight w_b (µm per unit s²), its width δ (in s)."""

    s: float
    weight_um: float
    width: float


class Terms(NamedTuple):
    error: jax.Array  # mean time error, µm
    barrier: jax.Array  # barrier term before weighting
    s_min: jax.Array
    contact: jax.Array


def set_gains(ctrl: control.AdaptiveQP, names: tuple[str, ...], theta) -> control.AdaptiveQP:
    """The controller with gains exp(θ_i) for the fields ``names``."""
    g = jnp.exp(theta)
    vals = tuple(jnp.asarray(g[i], getattr(ctrl, n).dtype) for i, n in enumerate(names))
    return eqx.tree_at(lambda c: tuple(getattr(c, n) for n in names), ctrl, vals)


def episode_loss(theta, names, episode: ep.TrackingEpisode, plant, barrier: Barrier):
    """(loss, Terms) of one deterministic closed-loop episode (module docstring)."""
    ctrl = set_gains(episode.controller, names, theta)
    out = ep.run(plant, episode._replace(controller=ctrl), every=1)
    err = out.metrics.mean_time_error_um
    w = barrier.width
    term = jnp.mean((w * jax.nn.softplus((barrier.s - out.traj.s) / w)) ** 2)
    loss = err + barrier.weight_um * term
    return loss, Terms(err, term, out.metrics.min_s, out.metrics.contact)


def batch_loss(theta, names, batch: ep.TrackingEpisode, plant, barrier: Barrier):
    """Mean episode loss over the batch (episodes stacked); aux: per-episode Terms."""
    loss, terms = jax.vmap(lambda e: episode_loss(theta, names, e, plant, barrier))(batch)
    return jnp.mean(loss), terms


@functools.cache
def optimizer(lr: float) -> optax.GradientTransformation:
    """Adam with step ``lr``; one object per value, so compiled steps are reused."""
    return optax.adam(lr)


@compiling.filter_jit
def step(theta, opt_state, names, batch, plant, barrier: Barrier, opt):
    """One Adam step on θ: (θ_new, opt_state, loss at θ, Terms at θ, ∇L(θ))."""
    (loss, terms), g = jax.value_and_grad(batch_loss, has_aux=True)(
        theta, names, batch, plant, barrier
    )
    updates, opt_state = opt.update(g, opt_state, theta)
    return optax.apply_updates(theta, updates), opt_state, loss, terms, g


@compiling.filter_jit
def evaluate(theta, names, batch: ep.TrackingEpisode, plant):
    def one(e):
        ctrl = set_gains(e.controller, names, theta)
        return ep.run(plant, e._replace(controller=ctrl)).metrics

    return jax.vmap(one)(batch)


def trajectory_set(radii, bezier, speed: float, dt: float, n: int) -> list[tuple[str, object]]:
    """(label, trajectory) of circles of the given radii and one Bézier curve, n periods."""
    out = [
        (f"circle r={r:g}", trajectories.cut(trajectories.circle(r, speed, dt), n)) for r in radii
    ]
    if bezier:
        curve = trajectories.bezier_trajectory(np.asarray(bezier), speed, dt)
        out.append(("Bézier", trajectories.cut(curve, n)))
    return out


def make_batch(ctrls, x_r_avgs, trajs, lookahead: int, params, camera, keys) -> ep.TrackingEpisode:
    """Episodes (seed-major, stacked): every seed's controller on every trajectory, with
    the plant ``params`` (or prepared tables), ``camera`` and the raw key of each episode."""
    dtype = jnp.asarray(camera.frame_rate).dtype
    pairs = [(c, x, tr) for c, x in zip(ctrls, x_r_avgs, strict=True) for _, tr in trajs]
    eps = []
    for (ctrl, xr, tr), key in zip(pairs, keys, strict=True):
        x_a0, x_u0 = ep.initial_positions(tr, float(xr))
        eps.append(
            ep.TrackingEpisode(
                controller=ctrl,
                params=params,
                camera=camera,
                track=ep.make_track(tr, lookahead, dtype),
                x_a0=jnp.asarray(x_a0, dtype),
                x_u0=jnp.asarray(x_u0, dtype),
                key=jnp.asarray(key, jnp.uint32),
            )
        )
    return tree.stack(eps)
