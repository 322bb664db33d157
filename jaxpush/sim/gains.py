"""The quasi-static plant's linear responses: tables over ρ = 1/s built once
(:func:`prepare_tables`), the local-frame gains N_u(s), N_r(s) (:func:`local_gains`), the
ground-truth g_true(x_r) that the learned model approximates, and the speed-matched
standoff s* (:func:`standoff`, the paper's "relative state of rest"). Notation and units as
in :mod:`jaxpush.sim.plant`.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush import geometry
from jaxpush._types import Array, Float, Scalar, ScalarLike, Vec2
from jaxpush.sim import hydro, smallmat
from jaxpush.sim.mobility import (
    S_FAR,
    direct_local_gains,
    local_resistance,
    mixed_solve,
    positions,
    rpb_lone_robot,
    step_out_frequency,
)
from jaxpush.sim.params import (
    PlantParams,
)

__all__ = [
    "C_E",
    "C_O",
    "N_E",
    "N_O",
    "QuasiStaticTables",
    "g_true",
    "interp_tables",
    "local_gains",
    "prepare_tables",
    "standoff",
]


# ----------------------------------------------------------------------------------------
# Quasi-static tables and g_true.

# lubricated table columns (responses with linear friction, the robot's rotation
# prescribed): even free coordinates (U_ax, U_ux, Ω_uy) per unit rolling along the normal
# (N_e) and per unit generalized force (C_e, 3×3); odd free coordinates (U_ay, U_uy, Ω_ux,
# Ω_uz) per unit rolling along the tangent (N_o) and per unit force (C_o, 4×4).
N_E, C_E, N_O, C_O = slice(0, 3), slice(3, 12), slice(12, 16), slice(16, 32)
_LUBRICATED_COLUMNS = 32


class QuasiStaticTables(eqx.Module):
    """Quasi-static responses tabulated on ρ_k = k/(n−1), ρ = 1/s (s = ∞ at ρ = 0).

    Attributes:
      params: the PlantParams the tables were built from.
      table: rpb_effective: (n, 6) columns [N_u,nn, N_u,tt, N_a,nn, N_a,tt, k_u, k_a]
        (µm/rad for the gains; µm/(pN·s) for the normal responses to a unit repulsive
        pair force). lubricated: (n, 32) linear-friction responses of the free
        coordinates to the prescribed rotation and to generalized forces (see the
        column slices in the source).
      omega_so: lone-robot step-out frequency, rad/s.
      d_a, d_u: in-plane diffusivities (robot with locked rotation, object), µm²/s.
    """

    params: PlantParams
    table: Float[Array, "n k"]
    omega_so: Scalar
    d_a: Scalar
    d_u: Scalar


def _quasi_static_row(p: PlantParams, s: Scalar) -> Float[Array, "32"]:
    """lubricated table row at s: mixed problem with the robot's rotation prescribed."""
    r_even, r_odd = local_resistance(p, 2.0 * jnp.asarray(p.radius, s.dtype) * s)
    fe, fo = jnp.array([0, 2, 3]), jnp.array([0, 3, 4, 5])
    c_even = smallmat.spd_inverse(r_even[fe][:, fe])
    c_odd = smallmat.spd_inverse(r_odd[fo][:, fo])
    # Rolling along the normal: Ω_ay = ω; along the tangent: Ω_ax = −ω (Ω = ω ẑ × û).
    n_even = -c_even @ r_even[fe, 1]
    n_odd = c_odd @ r_odd[fo, 1]
    return jnp.concatenate([n_even, c_even.ravel(), n_odd, c_odd.ravel()])


def prepare_tables(params: PlantParams, n: int = 257, dtype=None) -> QuasiStaticTables:
    """Tabulate the quasi-static responses over s once (call outside the time loop)."""
    if not isinstance(n, int) or n < 3:
        raise ValueError(f"n: expected an int ≥ 3, got {n!r}")
    dtype = dtype or jnp.result_type(float)
    rho = jnp.linspace(0.0, 1.0, n, dtype=dtype)
    s = jnp.where(rho > 0, 1.0 / jnp.where(rho > 0, rho, 1.0), S_FAR)
    if not params.lubricated:

        def row(si):
            n_u, n_a, k_u, k_a = direct_local_gains(params, si)
            return jnp.stack([n_u[0, 0], n_u[1, 1], n_a[0, 0], n_a[1, 1], k_u, k_a])

        table = jax.vmap(row)(s)
        mu_rot, mu_a, mu_u = rpb_lone_robot(params, dtype)
        return QuasiStaticTables(
            params=params,
            table=table,
            omega_so=params.moment * params.field * mu_rot,
            d_a=params.kT * mu_a,
            d_u=params.kT * mu_u,
        )
    table = jax.vmap(lambda si: _quasi_static_row(params, si))(s)
    far = table[0]
    return QuasiStaticTables(
        params=params,
        table=table,
        omega_so=step_out_frequency(params),
        d_a=params.kT * far[C_E][0],  # robot U_ax per force on U_ax, rotation locked
        d_u=params.kT * far[C_E][4],  # object U_ux per force on U_ux, rotation free
    )


def interp_tables(tables: QuasiStaticTables, s: Scalar) -> Float[Array, " k"]:
    n = tables.table.shape[0]
    rho = jnp.clip(jnp.where(s > 0, 1.0 / jnp.where(s > 0, s, 1.0), 1.0), 0.0, 1.0)
    pos = rho * (n - 1)
    i = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, n - 2)
    w = pos - i
    return (1.0 - w) * tables.table[i] + w * tables.table[i + 1]


def _gains_from_row(v: Float[Array, " k"], lubricated: bool):
    """(N_u, N_r) diagonal from a table row."""
    if lubricated:
        n_u = jnp.diag(jnp.stack([v[N_E][1], v[N_O][1]]))
        n_a = jnp.diag(jnp.stack([v[N_E][0], v[N_O][0]]))
        return n_u, n_u - n_a
    return jnp.diag(v[0:2]), jnp.diag(v[0:2] - v[2:4])


def local_gains(params_or_tables: PlantParams | QuasiStaticTables, s: ScalarLike):
    """Quasi-static local-frame gains (N_u(s), N_r(s)), 2×2 each, µm/rad.

    ẋ_k = Rᵀ N_k(s) R u, exact while the contact friction is in its linear range (below
    the Coulomb cap; above it the plants move slower than these gains say). With
    :class:`PlantParams` the mixed mobility problem is solved directly (rpb_effective: full
    2×2, off-diagonals included); with :class:`QuasiStaticTables` the tabulated diagonal
    is interpolated (off-diagonals vanish by mirror symmetry).
    """
    if isinstance(params_or_tables, QuasiStaticTables):
        v = interp_tables(params_or_tables, jnp.asarray(s))
        return _gains_from_row(v, params_or_tables.params.lubricated)
    p = params_or_tables
    s = jnp.asarray(s, jnp.result_type(s, float))
    if p.lubricated:
        return _gains_from_row(_quasi_static_row(p, s), True)
    n_u, n_a, _, _ = direct_local_gains(p, s)
    return n_u, n_u - n_a


def g_true(params_or_tables: PlantParams | QuasiStaticTables, x_r: Vec2):
    """World-frame input matrices (g_u, g_r) of the quasi-static plant, ẋ_k = g_k u (linear
    friction; see :func:`local_gains`).

    With PlantParams: direct solve at x_r; with tables: Rᵀ N_k(s) R interpolated.
    """
    if isinstance(params_or_tables, QuasiStaticTables) or params_or_tables.lubricated:
        p = getattr(params_or_tables, "params", params_or_tables)
        a = p.radius
        s = geometry.normalized_distance(x_r, a, a)
        n_u, n_r = local_gains(params_or_tables, s)
        r = geometry.rot(x_r)
        return r.T @ n_u @ r, r.T @ n_r @ r
    p = params_or_tables
    dt = x_r.dtype
    x_a = jnp.zeros((2,), dt)
    m = hydro.rpb_mobility(positions(p, x_a, x_r), p.radius, p.eta)
    # Columns: u = e_x → Ω = ŷ; u = e_y → Ω = −x̂.
    va_x, vu_x = mixed_solve(m, jnp.array([0.0, 1.0, 0.0], dt))
    va_y, vu_y = mixed_solve(m, jnp.array([-1.0, 0.0, 0.0], dt))
    g_u = jnp.stack([vu_x, vu_y], axis=1)
    g_a = jnp.stack([va_x, va_y], axis=1)
    return g_u, g_u - g_a


def standoff(
    params_or_tables: PlantParams | QuasiStaticTables,
    s_lo: float = 1.0,
    s_hi: float = 10.0,
    iters: int = 60,
) -> Scalar:
    """Speed-matched standoff s* (the paper's "relative state of rest", §III-A): where the
    relative normal gain N_r,nn(s) changes sign, by bisection on [s_lo, s_hi].

    NaN means "none": N_r,nn keeps one sign on [s_lo, s_hi], so no distance exists at which
    a pushed object keeps pace with the robot. That is the lubricated plant at a real gap
    (N_r,nn < 0 everywhere: the robot closes on the object unless the controller holds it
    apart). Offline helper.
    """
    f = lambda s: local_gains(params_or_tables, s)[1][0, 0]  # noqa: E731
    lo, hi = jnp.asarray(s_lo, float), jnp.asarray(s_hi, float)
    flo, fhi = f(lo), f(hi)

    def body(_, c):
        lo, hi, flo = c
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        same = jnp.sign(fm) == jnp.sign(flo)
        return jnp.where(same, mid, lo), jnp.where(same, hi, mid), jnp.where(same, fm, flo)

    lo, hi, _ = jax.lax.fori_loop(0, iters, body, (lo, hi, flo))
    return jnp.where(jnp.sign(flo) != jnp.sign(fhi), 0.5 * (lo + hi), jnp.nan)
