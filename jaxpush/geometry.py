"""Planar geometry: the local frame of the robot–object pair, normalized distance, angles.

Notation (paper §IV-A):
  x_r = x_u − x_a            relative position robot → object, µm
  s   = ‖x_r‖ / (r_a + r_u)  normalized distance; s = 1 is contact
  R(x_r)                     global→local rotation; local axis 1 ("normal") is
                             x_r/‖x_r‖, local axis 2 ("tangential") is ẑ × normal.
                             A world vector v has local coordinates R v.

Every function is safe at x_r → 0: values and gradients stay finite (the frame falls
back to the world frame, R = I, at exactly zero).
"""

import jax.numpy as jnp

from jaxpush._types import Array, Float, Mat2, Scalar, ScalarLike, Vec2

__all__ = [
    "curvature_polyline",
    "normalized_distance",
    "rot",
    "rotation",
    "safe_norm",
    "unit",
    "wrap_angle",
]

_TINY = 1e-12


def safe_norm(x: Float[Array, "... d"], axis: int = -1) -> Float[Array, "..."]:
    """Euclidean norm whose gradient at 0 is 0 instead of NaN; NaN stays NaN (a diverged
    state must not score a distance of 0)."""
    sq = jnp.sum(x * x, axis=axis)
    zero = sq == 0
    return jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, sq)))


def unit(x: Vec2, fallback: Vec2 | None = None) -> Vec2:
    """x/‖x‖, or ``fallback`` (default +x̂) where ‖x‖ = 0; finite gradients everywhere."""
    n = safe_norm(x)
    pos = n > _TINY
    fb = jnp.array([1.0, 0.0], dtype=x.dtype) if fallback is None else fallback
    return jnp.where(pos, x / jnp.where(pos, n, 1.0), fb)


def rotation(angle: ScalarLike) -> Mat2:
    """Active rotation matrix by ``angle`` (rad), counter-clockwise."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.array([[c, -s], [s, c]])


def rot(x_r: Vec2) -> Mat2:
    """Global→local rotation R(x_r) of paper eqs. (gu_equation, gr_equation).

    Rows are the local axes expressed in world coordinates: row 0 the normal
    x_r/‖x_r‖, row 1 the tangential ẑ × normal. R = I at x_r = 0.
    """
    n = unit(x_r)
    return jnp.stack([n, jnp.stack([-n[1], n[0]])])


def normalized_distance(x_r: Vec2, r_a: ScalarLike, r_u: ScalarLike) -> Scalar:
    """s = ‖x_r‖/(r_a + r_u) (paper §IV-A); dimensionless, 1 at contact."""
    return safe_norm(x_r) / (r_a + r_u)


def wrap_angle(a: Float[Array, "..."]) -> Float[Array, "..."]:
    """Angle wrapped to (−π, π]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)


def curvature_polyline(points: Float[Array, "n 2"]) -> Float[Array, " n"]:
    """Discrete curvature (rad/µm) at the vertices of a polyline (Menger curvature).

    κ_i = 4·area(p_{i−1}, p_i, p_{i+1}) / (|a||b||c|), 0 at the two end points and where
    consecutive points coincide. A circle of radius ρ sampled densely gives 1/ρ.
    """
    p0, p1, p2 = points[:-2], points[1:-1], points[2:]
    a = safe_norm(p1 - p0)
    b = safe_norm(p2 - p1)
    c = safe_norm(p2 - p0)
    d1, d2 = p1 - p0, p2 - p0
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    denom = a * b * c
    ok = denom > _TINY
    k = jnp.where(ok, 2.0 * jnp.abs(cross) / jnp.where(ok, denom, 1.0), 0.0)
    zero = jnp.zeros((1,), points.dtype)
    return jnp.concatenate([zero, k, zero])
