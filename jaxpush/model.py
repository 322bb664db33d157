"""Learned control-affine motion models ẋ_k = ĝ_k(x_r) u, k ∈ {u, r}.

Notation (paper §IV-A; docs/design.md §1):
  x_r ∈ R²     relative position x_u − x_a, µm (world frame)
  u ∈ R²       rolling command, rad/s (direction = rolling direction, norm = ω)
  s            = ‖x_r‖/(r_a + r_u), normalized distance (1 at contact)
  R(x_r)       global→local rotation, rows [normal n, tangential t] (geometry.rot)
  φ(s) ∈ R^p   shared RBF activation vector (rbf.RBF)
  N_k(s)       local-frame gain matrix, µm/rad
  ĝ_k(x_r)     world-frame input matrix, µm/rad; ẋ_k = ĝ_k u in µm/s

Three families behind one interface (:class:`AbstractModel`), so the paper's "model
error" comparison can be made:

  DecoupledModel  ĝ_k = Rᵀ diag(W_k φ(s)) R, W_k ∈ R^{2×p}
                  (paper eqs. (gu_equation), (gr_equation), (N_equation),
                  (estimated_equation)); the paper's model.
  CoupledModel    ĝ_k = Rᵀ N_k(s) R with N_k = reshape(W_k φ(s), 2×2), W_k ∈ R^{4×p}
                  (local frame, no decoupling of normal and tangential motion).
  GlobalModel     ĝ_k = reshape(W_k φ(x_r/(r_a + r_u)), 2×2) with planar RBFs
                  (no local frame: the direct estimate of paper eq. (whole_linear)).

The first two are rotation-equivariant, ĝ(Q x_r) = Q ĝ(x_r) Qᵀ for every rotation Q,
because N depends on s only and R(Q x_r) = R(x_r) Qᵀ. All three are linear in u.
ĝ is assembled in closed form from n = x_r/‖x_r‖ and t = ẑ × n:
  Rᵀ N R = N₀₀ nnᵀ + N₀₁ ntᵀ + N₁₀ tnᵀ + N₁₁ ttᵀ.
At x_r = 0 the frame falls back to R = I (geometry.rot); values stay finite.

Radii are static floats (structure, not trained); weights, centres and widths are array
fields, so ``eqx.tree_at(lambda m: m.W_u, model, W)`` replaces the weights online.

Files: ``jaxpush.io.save_model`` writes :func:`model_header` as a one-line JSON header and
then ``eqx.tree_serialise_leaves`` bytes; ``jaxpush.io.load_model`` rebuilds the
:func:`skeleton` from the header and reads the leaves back bit-exactly.
"""

import abc
import dataclasses
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import compiling, tree
from jaxpush import config as C
from jaxpush._types import Array, Float, Key, Mat2, Scalar, ScalarLike, Vec2
from jaxpush.config import ConfigError
from jaxpush.data import DataError, Dataset
from jaxpush.geometry import normalized_distance, rot, unit
from jaxpush.rbf import RBF, PlanarRBF

__all__ = [
    "AbstractModel",
    "CoupledModel",
    "DecoupledModel",
    "GlobalModel",
    "ModelConfig",
    "FORMAT",
    "VERSION",
    "build_model",
    "local_frame_gains",
    "model_config",
    "model_header",
    "skeleton",
]

FORMAT = "jaxpush-model"  # the "format" of a model file header
VERSION = 1


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The [model] TOML section."""

    kind: Literal["decoupled", "coupled", "global"] = "decoupled"  # model family
    activation: Literal["multiquadric", "gaussian", "inverse_multiquadric"] = "multiquadric"
    # p, number of RBF neurons. The fit holds a rows × p feature matrix and its gradient per
    # seed, and the paper's models use p ≤ 64.
    neurons: int = C.spec(32, ge=1, le=4096, reason="the fit holds rows × neurons features")
    radius_a_um: float = C.spec(5.0, gt=0)  # robot radius r_a, µm
    radius_u_um: float = C.spec(5.0, gt=0)  # object radius r_u, µm
    width_factor: float = C.spec(1.0, gt=0)  # initial σ = width_factor / centre spacing, –
    s_range: tuple[float, float] | None = None  # centre range in s, –; None: the data's range

    def __post_init__(self):
        C.check(self, "model")
        if self.s_range is not None and not (0 <= self.s_range[0] < self.s_range[1]):
            raise ConfigError(f"model.s_range: expected 0 <= lo < hi, got {self.s_range}")


def _assemble(n: Vec2, N00, N01, N10, N11) -> Mat2:
    """Rᵀ N R for R with rows [n, t], t = ẑ × n, in closed form."""
    c, d = n[0], n[1]
    # t = (-d, c)
    g00 = N00 * c * c - (N01 + N10) * c * d + N11 * d * d
    g01 = N00 * c * d + N01 * c * c - N10 * d * d - N11 * c * d
    g10 = N00 * c * d - N01 * d * d + N10 * c * c - N11 * c * d
    g11 = N00 * d * d + (N01 + N10) * c * d + N11 * c * c
    return jnp.stack([jnp.stack([g00, g01]), jnp.stack([g10, g11])])


def _matvec(g: Mat2, u: Vec2) -> Vec2:
    return jnp.stack([g[0, 0] * u[0] + g[0, 1] * u[1], g[1, 0] * u[0] + g[1, 1] * u[1]])


def _wphi(W: Float[Array, "m p"], phi: Float[Array, " p"]) -> Float[Array, " m"]:
    # a dot (not sum(W * phi)) so that a vmap over rows becomes one matrix product
    return W @ phi


class AbstractModel(eqx.Module):
    """ẋ_u = ĝ_u(x_r) u, ẋ_r = ĝ_r(x_r) u, both ĝ in the world frame, µm/rad."""

    r_a: eqx.AbstractVar[float]
    r_u: eqx.AbstractVar[float]

    @abc.abstractmethod
    def gains(self, x_r: Vec2) -> tuple[Mat2, Mat2]:
        """(ĝ_u(x_r), ĝ_r(x_r)), sharing one evaluation of the features."""

    def g_u(self, x_r: Vec2) -> Mat2:
        """ĝ_u(x_r), µm/rad (paper eq. (gu_equation))."""
        return self.gains(x_r)[0]

    def g_r(self, x_r: Vec2) -> Mat2:
        """ĝ_r(x_r), µm/rad (paper eq. (gr_equation))."""
        return self.gains(x_r)[1]

    def s(self, x_r: Vec2) -> Scalar:
        """Normalized distance s = ‖x_r‖/(r_a + r_u)."""
        return normalized_distance(x_r, self.r_a, self.r_u)

    def __call__(self, x_r: Vec2, u: Vec2) -> tuple[Vec2, Vec2]:
        """Predicted (ẋ_u, ẋ_r), µm/s, for command u (rad/s) at x_r (µm)."""
        g_u, g_r = self.gains(x_r)
        return _matvec(g_u, u), _matvec(g_r, u)


class DecoupledModel(AbstractModel):
    """The paper's model: ĝ_k = Rᵀ diag(W_k φ(s)) R (paper eq. (estimated_equation)).

    Attributes:
      features: the shared RBF layer φ(s).
      W_u, W_r: weights, µm/rad per unit activation; row 0 normal, row 1 tangential.
      r_a, r_u: robot and object radii, µm (static).
    """

    features: RBF
    W_u: Float[Array, "2 p"]
    W_r: Float[Array, "2 p"]
    r_a: float = eqx.field(static=True)
    r_u: float = eqx.field(static=True)

    def phi(self, s: ScalarLike) -> Float[Array, " p"]:
        return self.features(s)

    def local_gains(self, s: ScalarLike) -> tuple[Vec2, Vec2]:
        """Diagonals of N_u(s), N_r(s) (paper eq. (N_equation)): [normal, tangential], µm/rad."""
        phi = self.features(s)
        return _wphi(self.W_u, phi), _wphi(self.W_r, phi)

    def gains(self, x_r: Vec2) -> tuple[Mat2, Mat2]:
        n = unit(x_r)
        a, b = self.local_gains(self.s(x_r))
        zero = jnp.zeros((), a.dtype)
        return _assemble(n, a[0], zero, zero, a[1]), _assemble(n, b[0], zero, zero, b[1])

    def __call__(self, x_r: Vec2, u: Vec2) -> tuple[Vec2, Vec2]:
        # ẋ = a (n·u) n + b (t·u) t: cheaper than forming ĝ.
        n = unit(x_r)
        t = jnp.stack([-n[1], n[0]])
        un, ut = n[0] * u[0] + n[1] * u[1], t[0] * u[0] + t[1] * u[1]
        a, b = self.local_gains(self.s(x_r))
        return a[0] * un * n + a[1] * ut * t, b[0] * un * n + b[1] * ut * t


class CoupledModel(AbstractModel):
    """Local frame without decoupling: ĝ_k = Rᵀ N_k(s) R, N_k a full 2×2 matrix.

    Attributes:
      features: the shared RBF layer φ(s).
      W_u, W_r: weights; rows are N₀₀, N₀₁, N₁₀, N₁₁ (local axes 0 normal, 1 tangential).
      r_a, r_u: robot and object radii, µm (static).
    """

    features: RBF
    W_u: Float[Array, "4 p"]
    W_r: Float[Array, "4 p"]
    r_a: float = eqx.field(static=True)
    r_u: float = eqx.field(static=True)

    def phi(self, s: ScalarLike) -> Float[Array, " p"]:
        return self.features(s)

    def local_gains(self, s: ScalarLike) -> tuple[Mat2, Mat2]:
        """N_u(s), N_r(s) as 2×2 matrices, µm/rad."""
        phi = self.features(s)
        return _wphi(self.W_u, phi).reshape(2, 2), _wphi(self.W_r, phi).reshape(2, 2)

    def gains(self, x_r: Vec2) -> tuple[Mat2, Mat2]:
        n = unit(x_r)
        phi = self.features(self.s(x_r))
        a, b = _wphi(self.W_u, phi), _wphi(self.W_r, phi)
        return _assemble(n, a[0], a[1], a[2], a[3]), _assemble(n, b[0], b[1], b[2], b[3])


class GlobalModel(AbstractModel):
    """No local frame: ĝ_k = reshape(W_k φ(x_r/(r_a + r_u)), 2×2), world frame.

    Attributes:
      features: planar RBF layer on y = x_r/(r_a + r_u).
      W_u, W_r: weights; rows are g₀₀, g₀₁, g₁₀, g₁₁ (world axes x, y).
      r_a, r_u: robot and object radii, µm (static).
    """

    features: PlanarRBF
    W_u: Float[Array, "4 p"]
    W_r: Float[Array, "4 p"]
    r_a: float = eqx.field(static=True)
    r_u: float = eqx.field(static=True)

    def phi(self, x_r: Vec2) -> Float[Array, " p"]:
        return self.features(x_r / (self.r_a + self.r_u))

    def gains(self, x_r: Vec2) -> tuple[Mat2, Mat2]:
        phi = self.phi(x_r)
        return _wphi(self.W_u, phi).reshape(2, 2), _wphi(self.W_r, phi).reshape(2, 2)


_KINDS: dict[str, type] = {
    "decoupled": DecoupledModel,
    "coupled": CoupledModel,
    "global": GlobalModel,
}


def _rows(kind: str) -> int:
    return 2 if kind == "decoupled" else 4


def _kind_of(model: AbstractModel) -> str:
    for k, cls in _KINDS.items():
        if type(model) is cls:
            return k
    raise TypeError(f"unknown model type {type(model).__name__}")


@compiling.filter_jit  # one program per row count, not one per operation
def _features_at(features, points):
    return jax.vmap(features)(points)


def build_model(cfg: ModelConfig, data: Dataset, key: Key) -> AbstractModel:
    """A model of ``cfg.kind`` initialized for ``data`` (not yet fitted).

    Centres: evenly spaced over the data's range of s (or ``cfg.s_range``), widths
    σ = width_factor / spacing; for the global model, centres are ``p`` data points drawn
    with ``key`` and σ = width_factor / (typical centre spacing). Weights: i.i.d. normal,
    scaled so that W_k φ has the magnitude of the data's gain
    G_k = sqrt(mean ‖ẋ_k‖² / mean ‖u‖²) (µm/rad). The dtype is that of ``data.x_r``.
    """
    if cfg.kind not in _KINDS:
        raise ConfigError(f"model.kind: expected one of {', '.join(_KINDS)}, got {cfg.kind!r}")
    dtype = jnp.asarray(data.x_r).dtype
    x_r = np.asarray(data.x_r, np.float64)
    if x_r.ndim != 2 or x_r.shape[0] == 0:
        raise DataError(f"build_model: data.x_r must be a non-empty (n, 2) array, got {x_r.shape}")
    d = cfg.radius_a_um + cfg.radius_u_um
    s = np.linalg.norm(x_r, axis=1) / d
    p = cfg.neurons
    k_mu, k_u, k_r = jr.split(key, 3)
    if cfg.kind == "global":
        y = x_r / d
        idx = jr.choice(k_mu, y.shape[0], (p,), replace=y.shape[0] < p)
        mu = jnp.asarray(y[np.asarray(idx)], dtype)
        extent = max(float(np.ptp(y[:, 0])), float(np.ptp(y[:, 1])), 1e-6)
        spacing = extent / np.sqrt(p)
        features = PlanarRBF(
            mu=mu,
            sigma=jnp.full((p,), cfg.width_factor / spacing, dtype),
            activation=cfg.activation,
        )
        phi = np.asarray(_features_at(features, tree.to_device(y, dtype)), np.float64)
    else:
        lo, hi = cfg.s_range if cfg.s_range is not None else (float(s.min()), float(s.max()))
        if not hi > lo:
            raise DataError(
                f"build_model: the data's s range [{lo:.4g}, {hi:.4g}] is empty; set model.s_range"
            )
        features = RBF.init(p, lo, hi, cfg.activation, cfg.width_factor, dtype)
        phi = np.asarray(_features_at(features, tree.to_device(s, dtype)), np.float64)
    phi_rms = max(float(np.sqrt(np.mean(phi**2))), 1e-12)
    u2 = max(float(np.mean(np.sum(np.asarray(data.u, np.float64) ** 2, 1))), 1e-12)

    def weights(k, v):
        g = np.sqrt(float(np.mean(np.sum(np.asarray(v, np.float64) ** 2, 1))) / u2)
        scale = max(g, 1e-6) / (phi_rms * np.sqrt(p))
        return (scale * jr.normal(k, (_rows(cfg.kind), p))).astype(dtype)

    return _KINDS[cfg.kind](
        features=features,
        W_u=weights(k_u, data.v_u),
        W_r=weights(k_r, data.v_r),
        r_a=float(cfg.radius_a_um),
        r_u=float(cfg.radius_u_um),
    )


def model_config(model: AbstractModel) -> ModelConfig:
    """The structural part of the ModelConfig a model was built with."""
    return ModelConfig(
        kind=_kind_of(model),
        activation=model.features.activation,
        neurons=int(model.features.mu.shape[0]),
        radius_a_um=float(model.r_a),
        radius_u_um=float(model.r_u),
    )


def model_header(model: AbstractModel) -> dict[str, Any]:
    c = model_config(model)
    return {
        "format": FORMAT,
        "version": VERSION,
        "kind": c.kind,
        "activation": c.activation,
        "neurons": c.neurons,
        "radius_a_um": c.radius_a_um,
        "radius_u_um": c.radius_u_um,
        "dtype": str(jnp.asarray(model.W_u).dtype),
    }


def skeleton(cfg: ModelConfig, dtype=None) -> AbstractModel:
    """A zero-valued model with the structure of ``cfg`` (for deserialization)."""
    dtype = jnp.zeros(()).dtype if dtype is None else dtype
    p = cfg.neurons
    mu = jnp.zeros((p, 2) if cfg.kind == "global" else (p,), dtype)
    ftype = PlanarRBF if cfg.kind == "global" else RBF
    features = ftype(mu=mu, sigma=jnp.zeros((p,), dtype), activation=cfg.activation)
    W = jnp.zeros((_rows(cfg.kind), p), dtype)
    return _KINDS[cfg.kind](
        features=features, W_u=W, W_r=W, r_a=float(cfg.radius_a_um), r_u=float(cfg.radius_u_um)
    )


def local_frame_gains(model: AbstractModel, s, n_angles: int = 16):
    """(N_u(s), N_r(s)) as (len(s), 2, 2) NumPy arrays: R ĝ_k Rᵀ averaged over directions.

    For the local-frame models this is exactly N_k(s); for the global model it is the
    direction-averaged local-frame view of ĝ_k.
    """
    s = jnp.asarray(s)
    th = jnp.linspace(0.0, 2 * jnp.pi, n_angles, endpoint=False)
    d = model.r_a + model.r_u

    def at(si, t):
        x = si * d * jnp.stack([jnp.cos(t), jnp.sin(t)])
        R = rot(x)
        g_u, g_r = model.gains(x)
        return R @ g_u @ R.T, R @ g_r @ R.T

    Nu, Nr = jax.vmap(lambda si: jax.vmap(lambda t: at(si, t))(th))(s)
    return np.asarray(Nu.mean(1)), np.asarray(Nr.mean(1))
