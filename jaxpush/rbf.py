"""Radial basis functions: the activation vector φ(s) of the RBF networks.

Notation (paper §IV-A, eq. (activation function)):
  s        network input: the normalized distance s = ‖x_r‖/(r_a + r_u) (dimensionless),
           or for the planar features a point y ∈ R² (x_r/(r_a + r_u), dimensionless)
  μ_i      centre of neuron i, same units as the input
  σ_i      width (inverse length) of neuron i, 1/input unit
  z_i²     = ‖σ_i (s − μ_i)‖², the squared scaled distance
  φ_i      = a(z_i²) with a one of
             multiquadric           a = sqrt(1 + z²)    (the paper's choice)
             gaussian               a = exp(−z²)
             inverse_multiquadric   a = 1/sqrt(1 + z²)

The activations are written as functions of z², so values and gradients are smooth
everywhere (no square root of a distance). Centres and widths are ordinary array fields:
the offline fit trains them, online adaptation leaves them alone.
"""

from typing import Literal, get_args

import equinox as eqx
import jax.numpy as jnp

from jaxpush._types import Array, Float, ScalarLike

__all__ = [
    "ACTIVATIONS",
    "Activation",
    "RBF",
    "PlanarRBF",
    "activate",
    "gaussian",
    "inverse_multiquadric",
    "multiquadric",
]

Activation = Literal["multiquadric", "gaussian", "inverse_multiquadric"]
ACTIVATIONS: tuple[str, ...] = get_args(Activation)


def multiquadric(z2: Float[Array, "..."]) -> Float[Array, "..."]:
    """sqrt(1 + z²), paper eq. (activation function)."""
    return jnp.sqrt(1.0 + z2)


def gaussian(z2: Float[Array, "..."]) -> Float[Array, "..."]:
    """exp(−z²)."""
    return jnp.exp(-z2)


def inverse_multiquadric(z2: Float[Array, "..."]) -> Float[Array, "..."]:
    """1/sqrt(1 + z²)."""
    return 1.0 / jnp.sqrt(1.0 + z2)


_FUNCS = {
    "multiquadric": multiquadric,
    "gaussian": gaussian,
    "inverse_multiquadric": inverse_multiquadric,
}


def activate(activation: str, z2: Float[Array, "..."]) -> Float[Array, "..."]:
    """Apply the named activation to squared scaled distances z²."""
    try:
        return _FUNCS[activation](z2)
    except KeyError:
        raise ValueError(
            f"activation: expected one of {', '.join(ACTIVATIONS)}, got {activation!r}"
        ) from None


def _check_activation(activation: str) -> None:
    if activation not in _FUNCS:
        raise ValueError(
            f"activation: expected one of {', '.join(ACTIVATIONS)}, got {activation!r}"
        )


class RBF(eqx.Module):
    """Scalar-input RBF layer φ: R → R^p (paper eq. (activation function)).

    Attributes:
      mu: centres μ_i, in units of s.
      sigma: widths σ_i, 1/(unit of s); the sign is irrelevant.
      activation: name of the radial function (static).
    """

    mu: Float[Array, " p"]
    sigma: Float[Array, " p"]
    activation: str = eqx.field(static=True)

    def __check_init__(self):
        _check_activation(self.activation)

    @staticmethod
    def init(
        neurons: int,
        s_lo: float,
        s_hi: float,
        activation: str = "multiquadric",
        width_factor: float = 1.0,
        dtype=None,
    ) -> "RBF":
        """Centres evenly spaced over [s_lo, s_hi], widths σ = width_factor / spacing.

        With this width neighbouring neurons overlap (z = width_factor at the next
        centre) whatever p is; a single neuron gets σ = width_factor/(s_hi − s_lo).
        """
        _check_activation(activation)
        if neurons < 1:
            raise ValueError(f"neurons: expected >= 1, got {neurons}")
        if not (s_hi > s_lo):
            raise ValueError(f"s range: expected s_lo < s_hi, got ({s_lo}, {s_hi})")
        dtype = jnp.zeros(()).dtype if dtype is None else dtype
        mu = jnp.linspace(s_lo, s_hi, neurons, dtype=dtype)
        spacing = (s_hi - s_lo) / max(neurons - 1, 1)
        sigma = jnp.full((neurons,), width_factor / spacing, dtype=dtype)
        return RBF(mu=mu, sigma=sigma, activation=activation)

    @property
    def neurons(self) -> int:
        return self.mu.shape[0]

    def __call__(self, s: ScalarLike) -> Float[Array, " p"]:
        """φ(s) ∈ R^p."""
        z = self.sigma * (s - self.mu)
        return activate(self.activation, z * z)


class PlanarRBF(eqx.Module):
    """Planar-input RBF layer φ: R² → R^p with isotropic widths.

    Used by the global (no local frame) model, whose input is the relative position
    scaled by r_a + r_u.

    Attributes:
      mu: centres μ_i ∈ R², dimensionless.
      sigma: widths σ_i, dimensionless inverse lengths.
      activation: name of the radial function (static).
    """

    mu: Float[Array, "p 2"]
    sigma: Float[Array, " p"]
    activation: str = eqx.field(static=True)

    def __check_init__(self):
        _check_activation(self.activation)

    @property
    def neurons(self) -> int:
        return self.mu.shape[0]

    def __call__(self, y: Float[Array, "2"]) -> Float[Array, " p"]:
        """φ(y) ∈ R^p."""
        d = y[None, :] - self.mu
        z2 = (self.sigma * self.sigma) * (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        return activate(self.activation, z2)
