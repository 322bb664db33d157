"""The simulator's truth in the controller's terms: planted models and the oracle.

The simulator knows what the paper could not measure: the exact quasi-static input matrices
g_true(x_r) of its plant (``jaxpush.sim.plant.local_gains``). This module turns them into
what the learning and control code consumes:

  :func:`lstsq_model`     least-squares weights of a decoupled model for given local-gain
                          curves N_u(s), N_r(s) (the one planted-model fit: tests, the rig
                          comparison, the benchmark and the oracle all use it);
  :func:`planted_model`   that fit of the plant's own gains (the best the model family can
                          do: the closed-loop "oracle" with adaptation off, and fast set-ups
                          that skip data collection);
  :func:`truth_gains`     N_u(s), N_r(s) diagonals of the plant on a grid of s;
  :func:`standoff_um`     the speed-matched standoff 2a·s* where N_r,nn changes sign, or
                          None where the plant has none (the lubricated near-wall plant);
  :class:`TruthModel`     the plant's tabulated g_true(x_r) behind the model interface
                          (no weights: adaptation has nothing to change). The closed-loop
                          *oracle* is the adaptive QP controller with this model;
  :func:`truth_rows`      a data set's rows with the velocities the truth predicts for their
                          (x_r, u): ``fit.e_test`` of a model on them is its ground-truth
                          error e_true = mean ‖ĝ u − g_true u‖ / ‖g_true u‖, free of
                          Brownian and camera noise (what the paper could not measure).

Notation: s = ‖x_r‖/(r_a + r_u); N_k(s) = diag(normal, tangential) local gains, µm/rad.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush import compiling, rbf
from jaxpush._types import Array, Float, Mat2, ScalarLike, Vec2
from jaxpush.data import Dataset
from jaxpush.model import AbstractModel, DecoupledModel
from jaxpush.program_cache import persistent_jit
from jaxpush.sim import plant as pl

__all__ = [
    "LocalGains",
    "TruthModel",
    "lstsq_model",
    "planted_model",
    "standoff_um",
    "truth_gains",
    "truth_model",
    "truth_rows",
]


class LocalGains(NamedTuple):
    """Local-frame gain curves on a grid of s (each (n,), µm/rad)."""

    s: Float[Array, " n"]
    u_normal: Float[Array, " n"]
    u_tangential: Float[Array, " n"]
    r_normal: Float[Array, " n"]
    r_tangential: Float[Array, " n"]


def lstsq_model(
    features: rbf.RBF, gains: LocalGains, r_a: float, r_u: float, dtype=jnp.float32
) -> DecoupledModel:
    """The decoupled model whose W_k φ(s) best fits ``gains`` in least squares (float64 solve)."""
    s = jnp.asarray(gains.s, features.mu.dtype)
    phi = np.asarray(jax.vmap(features)(s), np.float64)
    targets = np.stack(
        [np.asarray(g, np.float64) for g in gains[1:]], axis=1
    )  # (n, 4): u normal, u tangential, r normal, r tangential
    W, *_ = np.linalg.lstsq(phi, targets, rcond=None)
    W = jnp.asarray(W.T, dtype)
    feats = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), features)
    return DecoupledModel(features=feats, W_u=W[:2], W_r=W[2:], r_a=float(r_a), r_u=float(r_u))


@persistent_jit
def _local_gains(params: pl.PlantParams, s: Float[Array, " n"]):
    """One jitted function for every call: planted_model and standoff_um on the same plant
    and grid share its compilation (a new jax.jit per call recompiled the gains each time)."""
    return jax.vmap(pl.local_gains, in_axes=(None, 0))(params, s)


def truth_gains(params: pl.PlantParams, s: Float[Array, " n"]) -> LocalGains:
    """The plant's quasi-static local gains (diagonals) at the normalized distances ``s``."""
    n_u, n_r = _local_gains(params, s)
    return LocalGains(s, n_u[:, 0, 0], n_u[:, 1, 1], n_r[:, 0, 0], n_r[:, 1, 1])


def planted_model(
    params: pl.PlantParams,
    neurons: int = 16,
    s_range: tuple[float, float] = (1.2, 8.0),
    n_grid: int = 200,
    activation: str = "multiquadric",
) -> DecoupledModel:
    """The plant's own gains fitted by a decoupled model of ``neurons`` RBFs on ``s_range``."""
    dtype = jnp.asarray(params.radius).dtype
    feats = rbf.RBF.init(neurons, *s_range, activation=activation, dtype=dtype)
    s = jnp.linspace(*s_range, n_grid, dtype=dtype)
    r = float(params.radius)
    return lstsq_model(feats, truth_gains(params, s), r, r, dtype)


def standoff_um(
    params: pl.PlantParams, s_range: tuple[float, float] = (1.2, 8.0), n_grid: int = 200
) -> float | None:
    """2a·s* (µm), s* where the relative normal gain N_r,nn(s) changes sign on ``s_range``
    (linear interpolation on the grid), or None when it keeps its sign there."""
    s = jnp.linspace(*s_range, n_grid, dtype=jnp.asarray(params.radius).dtype)
    f = np.asarray(truth_gains(params, s).r_normal, np.float64)
    sg = np.asarray(s, np.float64)
    cross = np.flatnonzero(np.sign(f[1:]) != np.sign(f[:-1]))
    if not cross.size:
        return None
    i = int(cross[0])
    s_star = sg[i] - f[i] * (sg[i + 1] - sg[i]) / (f[i + 1] - f[i])
    return float(2 * float(params.radius) * s_star)


class _NoFeatures(eqx.Module):
    """An empty feature vector φ (p = 0): the truth has no weights to adapt."""

    dtype: str = eqx.field(static=True)

    def __call__(self, s: ScalarLike) -> Float[Array, " 0"]:
        return jnp.zeros((0,), self.dtype)


class TruthModel(AbstractModel):
    """g_true(x_r) of the quasi-static plant (interpolated tables) as a model.

    Attributes:
      tables: ``sim.plant.prepare_tables`` of the plant parameters.
      W_u, W_r: empty (2, 0) weights, so the adaptive controller runs it unchanged (its
        update law then changes nothing).
      features: the empty feature map.
      r_a, r_u: radii, µm (static).
    """

    tables: pl.QuasiStaticTables
    W_u: Float[Array, "2 0"]
    W_r: Float[Array, "2 0"]
    features: _NoFeatures
    r_a: float = eqx.field(static=True)
    r_u: float = eqx.field(static=True)

    def gains(self, x_r: Vec2) -> tuple[Mat2, Mat2]:
        return pl.g_true(self.tables, x_r)


def truth_model(params: pl.PlantParams) -> TruthModel:
    """The :class:`TruthModel` of a plant (tables prepared once, here)."""
    tables = compiling.jit(pl.prepare_tables)(params)
    dtype = jnp.asarray(params.radius).dtype
    empty = jnp.zeros((2, 0), dtype)
    r = float(params.radius)
    return TruthModel(tables, empty, empty, _NoFeatures(str(dtype)), r, r)


@compiling.filter_jit
def _predict(truth: AbstractModel, x_r, u):
    return jax.vmap(truth)(x_r, u)


def truth_rows(truth: AbstractModel, data: Dataset) -> Dataset:
    """``data`` with v_u, v_r replaced by what ``truth`` predicts for each row's (x_r, u)."""
    v_u, v_r = _predict(truth, data.x_r, data.u)
    return Dataset.from_arrays(x_r=data.x_r, v_u=v_u, v_r=v_r, u=data.u)
