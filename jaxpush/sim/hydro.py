"""Hydrodynamics of spheres above a no-slip wall: RPB mobility, exact wall resistance,
lubrication, and their combination into the near-wall two-body resistance.

Three layers, from far to near:

1. **RPB** (:func:`rpb_mobility`): the grand mobility M of N equal spheres,

       [U_1, Ω_1, U_2, Ω_2, …] = M [F_1, T_1, F_2, T_2, …],    M ∈ R^{6N×6N},

   ordered per body (xyz each): the Rotne–Prager–Yamakawa tensor with Blake's image system
   for a wall at z = 0, in the form of Swan & Brady, "Simulation of hydrodynamically
   interacting particles near a no-slip boundary", Phys. Fluids 19, 113306 (2007),
   appendix C; the pair corrections follow the component form of the RigidMultiblobsWall
   code of the same group. Good far from the wall and from each other; no lubrication.
2. **Exact single sphere–wall resistance** (:func:`wall_resistance`): the bispherical series
   of O'Neill (1964), Dean & O'Neill (1963) and Brenner (1961) (``sim.wall_series``),
   tabulated once as cubic splines of log f over ln ε (ε = h/a − 1 ∈ [1e-4, 20]); below
   ε = 1e-4 the Goldman–Cox–Brenner lubrication asymptotes continue the table, above
   ε = 20 the method-of-reflections expansions (Faxén; Brenner) take over.
3. **Near-wall two-body resistance** (:func:`grand_resistance`, and the sub-step form
   :func:`in_plane_resistance_local`): the splitting of Swan & Brady (2007),

       R = M_RPB⁻¹ + Σ_i P_iᵀ (R_wall(ε_i) − M_RPB,self(h_i)⁻¹) P_i + R_lub,

   which keeps RPB's pair interactions, replaces each sphere's own wall interaction by the
   exact one, and adds the sphere–sphere lubrication R_lub of the pair's near-contact
   region (:func:`pair_lubrication`, Jeffrey & Onishi 1984). Positive definite for
   h/a ∈ [1.001, 10] and separated spheres (tested).

Notation (lengths in the RPB formulas are made dimensionless by the radius a):
  r_ij = (x_i − x_j)/a           free-space separation (target i, source j)
  R_ij = (x_i − x_j, y_i − y_j, z_i + z_j)/a     separation to the image of j
  e = R/|R|,  h_j = z_j/a,  ĥ = h_j/R_z
  M_UF = m_uf / (8πηa),  M_UT, M_ΩF = m / (8πηa²),  M_ΩT = m_ωt / (8πηa³)
  ε = h/a − 1 (sphere–wall gap / a),  ξ = g/a (sphere–sphere surface gap / a)

Units: positions and radius in µm, η in pN·s/µm²; M_UF in µm/(pN·s), M_UT and M_ΩF in
1/(pN·s), M_ΩT in 1/(pN·µm·s); resistances the inverses (pN·s/µm, pN·s, pN·µm·s).

Validity of RPB alone: spheres above the wall (z_i > a) and not overlapping (|x_i − x_j| ≥
2a; the overlapping RPY regularization is included so values stay finite, but the wall
corrections assume separated spheres). M is symmetric and positive definite for the
separated, above-wall configurations used in the simulator (tested).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpush._types import Array, Float, ScalarLike
from jaxpush.sim import smallmat, wall_series

__all__ = [
    "EVEN",
    "LUBRICATION_CUTOFF",
    "LUBRICATION_FLOOR",
    "ODD",
    "InPlaneResistance",
    "LubricationFunctions",
    "WallCorrection",
    "WallResistance",
    "grand_resistance",
    "in_plane_resistance_local",
    "lone_resistance",
    "pair_lubrication",
    "rpb_mobility",
    "self_mobility_wall",
    "wall_correction",
    "wall_resistance",
    "wall_spin_resistance",
]


def _outer(a: Float[Array, "3"], b: Float[Array, "3"]) -> Float[Array, "3 3"]:
    return a[:, None] * b[None, :]


def _cross_matrix(v: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """[v]_× with [v]_× w = v × w."""
    z = jnp.zeros_like(v[0])
    return jnp.stack(
        [
            jnp.stack([z, -v[2], v[1]]),
            jnp.stack([v[2], z, -v[0]]),
            jnp.stack([-v[1], v[0], z]),
        ]
    )


def _free_pair(r: Float[Array, "3"]):
    """Free-space RPY pair blocks (dimensionless), r = (x_i − x_j)/a ≠ 0."""
    eye = jnp.eye(3, dtype=r.dtype)
    r2 = jnp.sum(r * r)
    rn = jnp.sqrt(r2)
    rr = _outer(r, r)
    far = rn > 2.0
    # Translation–force.
    c1_far = (1.0 + 2.0 / (3.0 * r2)) / rn
    c2_far = (1.0 - 2.0 / r2) / (r2 * rn)
    c1_near = (4.0 / 3.0) * (1.0 - 9.0 * rn / 32.0)
    c2_near = (4.0 / 3.0) * (3.0 / 32.0) / rn
    uf = jnp.where(far, c1_far, c1_near) * eye + jnp.where(far, c2_far, c2_near) * rr
    # Rotation–force: Ω_i = F_j × r/(8πη r³) far; the transpose pair gives U from T.
    c_far = 1.0 / (r2 * rn)
    c_near = 0.5 * (1.0 - 0.375 * rn)
    wf = -jnp.where(far, c_far, c_near) * _cross_matrix(r)
    # Rotation–torque.
    d1_far = -0.5 / (r2 * rn)
    d2_far = 1.5 / (r2 * r2 * rn)
    d1_near = 1.0 - 27.0 / 32.0 * rn + 5.0 / 64.0 * r2 * rn
    d2_near = 9.0 / 32.0 / rn - 3.0 / 64.0 * rn
    wt = jnp.where(far, d1_far, d1_near) * eye + jnp.where(far, d2_far, d2_near) * rr
    return uf, wf, wt


def _wall_pair(rxy: Float[Array, "2"], z_i: Array, z_j: Array):
    """Blake-image corrections of the pair blocks (dimensionless), Swan & Brady app. C.

    rxy = (x_i − x_j)/a in the plane, z_i, z_j = heights/a. Returns (ΔUF, ΔΩF, ΔΩT);
    the translation–torque correction is ΔΩF of the swapped pair, transposed.
    """
    R = jnp.stack([rxy[0], rxy[1], z_i + z_j])
    Rn = jnp.sqrt(jnp.sum(R * R))
    e = R / Rn
    ex, ey, ez = e[0], e[1], e[2]
    hh = z_j / R[2]
    inv1 = 1.0 / Rn
    inv2 = inv1 * inv1
    inv3 = inv2 * inv1
    inv4 = inv2 * inv2
    inv5 = inv4 * inv1
    ez2 = ez * ez
    eye = jnp.eye(3, dtype=R.dtype)
    zhat = jnp.array([0.0, 0.0, 1.0], dtype=R.dtype)

    f1 = (
        -(
            3.0 * (1.0 + 2.0 * hh * (1.0 - hh) * ez2) * inv1
            + 2.0 * (1.0 - 3.0 * ez2) * inv3
            - 2.0 * (1.0 - 5.0 * ez2) * inv5
        )
        / 3.0
    )
    f2 = (
        -(
            3.0 * (1.0 - 6.0 * hh * (1.0 - hh) * ez2) * inv1
            - 6.0 * (1.0 - 5.0 * ez2) * inv3
            + 10.0 * (1.0 - 7.0 * ez2) * inv5
        )
        / 3.0
    )
    f3 = (
        ez
        * (
            3.0 * hh * (1.0 - 6.0 * (1.0 - hh) * ez2) * inv1
            - 6.0 * (1.0 - 5.0 * ez2) * inv3
            + 10.0 * (2.0 - 7.0 * ez2) * inv5
        )
        * 2.0
        / 3.0
    )
    f4 = ez * (3.0 * hh * inv1 - 10.0 * inv5) * 2.0 / 3.0
    f5 = -(3.0 * hh * hh * ez2 * inv1 + 3.0 * ez2 * inv3 + (2.0 - 15.0 * ez2) * inv5) * 4.0 / 3.0
    d_uf = (
        f1 * eye
        + f2 * _outer(e, e)
        + f3 * _outer(e, zhat)
        + f4 * _outer(zhat, e)
        + f5 * _outer(zhat, zhat)
    )

    g1 = inv2
    g2 = (6.0 * hh * ez2 * inv2 + (1.0 - 10.0 * ez2) * inv4) * 2.0
    g3 = -ez * (3.0 * hh * inv2 - 5.0 * inv4) * 2.0
    g4 = -ez * (hh * inv2 - inv4) * 2.0
    z = jnp.zeros_like(ex)
    d_wf = -jnp.stack(
        [
            jnp.stack(
                [-g3 * ex * ey, g1 * ez - g3 * ey * ey + g4, -g1 * ey - g2 * ey - g3 * ey * ez]
            ),
            jnp.stack(
                [-g1 * ez + g3 * ex * ex - g4, g3 * ex * ey, g1 * ex + g2 * ex + g3 * ex * ez]
            ),
            jnp.stack([g1 * ey, -g1 * ex, z]),
        ]
    )

    k1 = 0.5 * (1.0 - 6.0 * ez2) * inv3
    k2 = -1.5 * inv3
    k3 = 3.0 * ez * inv3
    k4 = 3.0 * inv3
    d_wt = jnp.stack(
        [
            jnp.stack([k1 + k2 * ex * ex + k4 * ey * ey, (k2 - k4) * ex * ey, k2 * ex * ez]),
            jnp.stack([(k2 - k4) * ex * ey, k1 + k2 * ey * ey + k4 * ex * ex, k2 * ey * ez]),
            jnp.stack([k2 * ez * ex + k3 * ex, k2 * ez * ey + k3 * ey, k1 + k2 * ez2 + k3 * ez]),
        ]
    )
    return d_uf, d_wf, d_wt


def _self_blocks(h: Array):
    """Dimensionless self blocks of one sphere at height h (= z/a), Swan & Brady eq. C."""
    dt = h.dtype
    i1 = 1.0 / h
    i3 = i1 * i1 * i1
    i4 = i3 * i1
    i5 = i4 * i1
    par = -(9.0 * i1 - 2.0 * i3 + i5) / 12.0
    perp = -(9.0 * i1 - 4.0 * i3 + i5) / 6.0
    uf = jnp.diag(jnp.stack([4.0 / 3.0 + par, 4.0 / 3.0 + par, 4.0 / 3.0 + perp]))
    c = 0.125 * i4
    zero = jnp.zeros((), dt)
    # Ω_y = +c F_x, Ω_x = −c F_y: a sphere dragged along the wall rotates as if rolling.
    wf = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=dt) * c + zero
    wt = jnp.diag(jnp.stack([1.0 - 0.3125 * i3, 1.0 - 0.3125 * i3, 1.0 - 0.125 * i3]))
    return uf, wf, wt


def _pair_blocks(p_i: Float[Array, "3"], p_j: Float[Array, "3"]):
    """Dimensionless (UF, UT, ΩF, ΩT) blocks of target i and source j ≠ i."""
    r = p_i - p_j
    uf0, wf0, wt0 = _free_pair(r)
    d_uf, d_wf, d_wt = _wall_pair(r[:2], p_i[2], p_j[2])
    # Translation–torque: transpose of the rotation–force block of the swapped pair.
    _, d_wf_ji, _ = _wall_pair(-r[:2], p_j[2], p_i[2])
    wf = wf0 + d_wf
    # Free part: ΩF_ji(−r)ᵀ = (−wf0)ᵀ = wf0, since wf0 is antisymmetric and odd in r.
    ut = wf0 + d_wf_ji.T
    return uf0 + d_uf, ut, wf, wt0 + d_wt


def rpb_mobility(
    positions: Float[Array, "N 3"], radius: ScalarLike, eta: ScalarLike
) -> Float[Array, "6N 6N"]:
    """Grand Rotne–Prager–Blake mobility of N equal spheres above the wall z = 0.

    Args:
      positions: sphere centres, µm; z is the centre height above the wall (> radius).
      radius: sphere radius a, µm.
      eta: viscosity, pN·s/µm².

    Returns:
      M of shape (6N, 6N) mapping [F_1, T_1, …] (pN, pN·µm) to [U_1, Ω_1, …]
      (µm/s, rad/s). Symmetric. Respects the dtype of ``positions``.
    """
    positions = jnp.asarray(positions)
    n = positions.shape[0]
    a = jnp.asarray(radius, positions.dtype)
    eta = jnp.asarray(eta, positions.dtype)
    p = positions / a
    idx = jnp.arange(n)

    def block(i, j):
        same = i == j
        p_i, p_j = p[i], p[j]
        # Double-where: keep the pair formulas away from r = 0 so gradients stay finite.
        shift = jnp.array([3.0, 0.0, 0.0], dtype=p.dtype)
        p_j_safe = jnp.where(same, p_i + shift, p_j)
        uf_p, ut_p, wf_p, wt_p = _pair_blocks(p_i, p_j_safe)
        uf_s, wf_s, wt_s = _self_blocks(p_i[2])
        uf = jnp.where(same, uf_s, uf_p)
        ut = jnp.where(same, wf_s.T, ut_p)
        wf = jnp.where(same, wf_s, wf_p)
        wt = jnp.where(same, wt_s, wt_p)
        top = jnp.concatenate([uf / a, ut / a**2], axis=1)
        bottom = jnp.concatenate([wf / a**2, wt / a**3], axis=1)
        return jnp.concatenate([top, bottom], axis=0)

    blocks = jax.vmap(lambda i: jax.vmap(lambda j: block(i, j))(idx))(idx)  # (n, n, 6, 6)
    m = jnp.transpose(blocks, (0, 2, 1, 3)).reshape(6 * n, 6 * n)
    return m / (8.0 * jnp.pi * eta)


def self_mobility_wall(h: ScalarLike, radius: ScalarLike, eta: ScalarLike):
    """Single-sphere RPB self mobilities at centre height h (µm).

    Returns (μ_par, μ_perp, μ_rot_par, μ_rot_perp, μ_coupling): translation parallel
    and normal to the wall (µm/(pN·s)), rotation about a horizontal axis and about ẑ
    (1/(pN·µm·s)), and the rotation–translation coupling c with U_x = c T_y, Ω_y = c F_x
    (1/(pN·s)).
    """
    h = jnp.asarray(h)
    a = jnp.asarray(radius, h.dtype)
    uf, wf, wt = _self_blocks(h / a)
    k = 1.0 / (8.0 * jnp.pi * eta)
    return (
        k * uf[0, 0] / a,
        k * uf[2, 2] / a,
        k * wt[0, 0] / a**3,
        k * wt[2, 2] / a**3,
        k * wf[1, 0] / a**2,
    )


# ----------------------------------------------------------------------------------------
# Exact single sphere–wall resistance (tabulated series, asymptotes beyond the table).


class WallResistance(NamedTuple):
    """Sphere–wall resistance functions (Goldman–Cox–Brenner normalisation, dimensionless).

    Attributes:
      f_tt: parallel translation without rotation, F = 6πηa f_tt U.
      f_tr: translation–rotation coupling (≥ 0, the magnitude; rolling fixes the sign):
        F = 6πηa² f_tr Ω on a rotating sphere, T = 6πηa² f_tr U on a translating one.
      f_rr: rotation about a horizontal axis, T = 8πηa³ f_rr Ω.
      f_zz: translation normal to the wall, F_z = 6πηa f_zz U_z.
    Far from the wall they tend to 1, 0, 1, 1.
    """

    f_tt: Array
    f_tr: Array
    f_rr: Array
    f_zz: Array


# Slopes d f/d ln(1/ε) of the near-wall asymptotes (Goldman, Cox & Brenner 1967; Cox &
# Brenner 1967 for f_zz = 1/ε + (1/5) ln(1/ε) + …): the table is continued below ε = 1e-4
# with these slopes from its first node. f_rz tends to ζ(3) (Jeffery 1915): held constant.
_NEAR_SLOPES = (8.0 / 15.0, 2.0 / 15.0, 2.0 / 5.0, 1.0 / 5.0, 0.0)
_EPS_FLOOR = 1.0e-12  # ε below this (overlap with the wall) is clamped


def _far_field(xi: Array) -> tuple[Array, ...]:
    """Method-of-reflections resistances at ξ = a/h ≪ 1 (used past ε = 20, ξ < 1/21).

    f_tt: Faxén's parallel mobility 1 − 9/16 ξ + 1/8 ξ³ − 45/256 ξ⁴ − 1/16 ξ⁵, inverted.
    f_zz: Brenner's series expanded in ξ (1 − 9/8 ξ + 1/2 ξ³ − 57/100 ξ⁴ + 1/5 ξ⁵ + 7/200 ξ¹¹
    − 1/25 ξ¹²; Schäffer, Nørrelykke & Howard, Langmuir 23, 3654 (2007)), inverted.
    f_rr = 1/(1 − 5/16 ξ³), f_rz = 1/(1 − 1/8 ξ³) (the RPB self terms' leading wall
    corrections), f_tr = ξ⁴/8 (1 − 3/8 ξ) (the inverse of the ξ⁴ coupling mobility, with the
    next order read off the exact series). Each matches the series at ε = 20 to < 2e-7.
    """
    x2 = xi * xi
    x3 = x2 * xi
    x4 = x2 * x2
    x5 = x4 * xi
    f_tt = 1.0 / (1.0 - 9.0 / 16.0 * xi + x3 / 8.0 - 45.0 / 256.0 * x4 - x5 / 16.0)
    x11 = x5 * x5 * xi
    f_zz = 1.0 / (
        1.0 - 9.0 / 8.0 * xi + x3 / 2.0 - 0.57 * x4 + 0.2 * x5 + 0.035 * x11 - 0.04 * x11 * xi
    )
    f_rr = 1.0 / (1.0 - 5.0 / 16.0 * x3)
    f_rz = 1.0 / (1.0 - x3 / 8.0)
    f_tr = x4 / 8.0 * (1.0 - 0.375 * xi)
    return f_tt, f_tr, f_rr, f_zz, f_rz


def _wall_functions_scalar(h_over_a: Array) -> Array:
    """(f_tt, f_tr, f_rr, f_zz, f_rz) at one height, stacked (5,)."""
    dtype = h_over_a.dtype
    tb = wall_series.spline_table()
    n_int = tb.coeffs.shape[1]
    x_lo = tb.x0
    x_hi = tb.x0 + n_int * tb.dx
    eps = jnp.maximum(h_over_a - 1.0, _EPS_FLOOR)
    x = jnp.log(eps)
    xc = jnp.clip(x, x_lo, x_hi)
    i = jnp.clip(jnp.floor((xc - x_lo) / tb.dx).astype(jnp.int32), 0, n_int - 1)
    t = xc - (x_lo + i.astype(dtype) * tb.dx)
    c = jnp.asarray(tb.coeffs, dtype)[:, i, :]  # (5, 4)
    tabulated = jnp.exp(((c[:, 0] * t + c[:, 1]) * t + c[:, 2]) * t + c[:, 3])
    # Below the table: asymptotic slopes in ln(1/ε) from the first node (xc = x_lo there).
    beyond = jnp.maximum(x_lo - x, 0.0)
    near = tabulated + jnp.asarray(_NEAR_SLOPES, dtype) * beyond
    near = near.at[3].add(1.0 / eps - 1.0 / wall_series.EPS_MIN)
    # Above the table: reflections, evaluated at a clamped ξ so the unused branch stays
    # finite (and its gradient zero) near the wall.
    xi = jnp.minimum(1.0 / h_over_a, 1.0 / (1.0 + wall_series.EPS_MAX))
    far = jnp.stack(_far_field(xi))
    return jnp.where(x < x_lo, near, jnp.where(x > x_hi, far, tabulated))


def _wall_functions(h_over_a: ScalarLike) -> Array:
    h = jnp.asarray(h_over_a)
    h = h.astype(jnp.result_type(h, float))
    return jnp.vectorize(_wall_functions_scalar, signature="()->(k)")(h)


def wall_resistance(h_over_a: ScalarLike) -> WallResistance:
    """Exact resistance of a sphere with its centre at h = h_over_a · a above a no-slip wall.

    Args:
      h_over_a: centre height over radius, > 1 (any shape; the gap ε = h/a − 1 is clamped
        at 1e-12).

    Returns:
      :class:`WallResistance` with arrays of the input's shape and float dtype. Smooth in
      h (cubic spline of log f in ln ε, relative error < 1e-7 against the series), so it
      can be jitted, vmapped and differentiated.
    """
    f = _wall_functions(h_over_a)
    return WallResistance(f[..., 0], f[..., 1], f[..., 2], f[..., 3])


def wall_spin_resistance(h_over_a: ScalarLike) -> Array:
    """f_rz: rotation about the wall normal, T = 8πηa³ f_rz Ω_z (Jeffery 1915; → 1 far,
    → ζ(3) ≈ 1.202 at contact). Same interpolation as :func:`wall_resistance`."""
    return _wall_functions(h_over_a)[..., 4]


class WallCorrection(NamedTuple):
    """Exact wall resistance minus the inverse of the RPB self mobility, one sphere at
    height h (Swan & Brady 2007 splitting), dimensional.

    Blocks of the correction ΔR on [U_x, U_y, U_z, Ω_x, Ω_y, Ω_z]: diag(tt, tt, zz) on
    translation (pN·s/µm), diag(rr, rr, rz) on rotation (pN·µm·s), and the coupling
    F_x = −tr Ω_y, F_y = +tr Ω_x (pN·s), symmetric. Positive semi-definite (tested).
    """

    tt: Array
    tr: Array
    rr: Array
    zz: Array
    rz: Array


def wall_correction(h: ScalarLike, radius: ScalarLike, eta: ScalarLike) -> WallCorrection:
    """:class:`WallCorrection` at centre height h (µm) for radius a (µm), viscosity η."""
    h = jnp.asarray(h)
    dt = jnp.result_type(h, float)
    h = h.astype(dt)
    a = jnp.asarray(radius, dt)
    eta = jnp.asarray(eta, dt)
    f = _wall_functions(h / a)
    uf, wf, wt = _self_blocks(h / a)
    k = 1.0 / (8.0 * jnp.pi * eta)
    m_t, m_z = k * uf[0, 0] / a, k * uf[2, 2] / a
    m_c = k * wf[1, 0] / a**2  # U_x = m_c T_y, Ω_y = m_c F_x
    m_r, m_rz = k * wt[0, 0] / a**3, k * wt[2, 2] / a**3
    det = m_t * m_r - m_c * m_c
    six = 6.0 * jnp.pi * eta
    eight = 8.0 * jnp.pi * eta
    return WallCorrection(
        tt=six * a * f[0] - m_r / det,
        tr=six * a**2 * f[1] - m_c / det,
        rr=eight * a**3 * f[2] - m_t / det,
        zz=six * a * f[3] - 1.0 / m_z,
        rz=eight * a**3 * f[4] - 1.0 / m_rz,
    )


def _wall_correction_block(w: WallCorrection) -> Float[Array, "6 6"]:
    z = jnp.zeros_like(w.tt)
    return jnp.stack(
        [
            jnp.stack([w.tt, z, z, z, -w.tr, z]),
            jnp.stack([z, w.tt, z, w.tr, z, z]),
            jnp.stack([z, z, w.zz, z, z, z]),
            jnp.stack([z, w.tr, z, w.rr, z, z]),
            jnp.stack([-w.tr, z, z, z, w.rr, z]),
            jnp.stack([z, z, z, z, z, w.rz]),
        ]
    )


# ----------------------------------------------------------------------------------------
# Sphere–sphere lubrication.

LUBRICATION_CUTOFF = 1.0  # ξ_c: the lubrication terms vanish (C¹) at surface gap ξ_c · a
LUBRICATION_FLOOR = 1.0e-3  # below a gap of 1e-3 a (5 nm for a = 5 µm) the terms are held constant


class LubricationFunctions(NamedTuple):
    """Dimensionless lubrication coefficients of two equal spheres at surface gap ξ = g/a.

    squeeze: normal approach, F = 6πηa · squeeze · (U_1 − U_2)·e (leading terms 1/(4ξ) +
      (9/40) ln(1/ξ), Jeffrey & Onishi 1984 X^A_11 for λ = 1; F ≈ 6πηa · a/(4g) · V).
    shear: sliding of the surfaces at the gap, F = 6πηa · shear · v_slide with
      v_slide = P_⊥[(U_1 − U_2) + a(Ω_1 + Ω_2) × e] (leading term (1/6) ln(1/ξ): this one
      quadratic form reproduces JO's Y^A_11 and Y^B_11 logarithms).
    rotation: counter-rotation, T = 8πηa³ · rotation · P_⊥(Ω_1 − Ω_2) (leading term
      (3/40) ln(1/ξ): with the shear term it gives JO's Y^C_11 = (1/5) ln(1/ξ) and
      Y^C_12 = (1/20) ln(1/ξ)).

    Each singular term f(ξ) enters as f(ξ) − f(ξ_c) − f'(ξ_c)(ξ − ξ_c) for ξ < ξ_c and 0
    beyond (ξ_c = LUBRICATION_CUTOFF): continuous with its first derivative, non-negative
    because f is convex, and removing the smooth part that RPB already carries at moderate
    gaps only approximately (the O(1) constants of the exact two-sphere functions and the
    twist mode X^C are left out). ξ is floored at 1e-3 (roughness scale).
    """

    squeeze: Array
    shear: Array
    rotation: Array


def pair_lubrication(gap_over_a: ScalarLike) -> LubricationFunctions:
    """:class:`LubricationFunctions` at surface gap ξ = g/a (any shape)."""
    xi = jnp.asarray(gap_over_a)
    xi = xi.astype(jnp.result_type(xi, float))
    xc = LUBRICATION_CUTOFF
    near = xi < xc
    x = jnp.clip(xi, LUBRICATION_FLOOR, xc)
    inv = (xc - x) ** 2 / (4.0 * x * xc * xc)  # tapered 1/(4ξ)
    log = jnp.log(xc / x) + x / xc - 1.0  # tapered ln(1/ξ)
    zero = jnp.zeros_like(x)
    return LubricationFunctions(
        squeeze=jnp.where(near, inv + 0.225 * log, zero),
        shear=jnp.where(near, log / 6.0, zero),
        rotation=jnp.where(near, 0.075 * log, zero),
    )


def _lubrication_matrix(
    p1: Float[Array, "3"], p2: Float[Array, "3"], a: Array, eta: Array
) -> Float[Array, "12 12"]:
    """R_lub on [U_1, Ω_1, U_2, Ω_2] of two spheres of radius a at centres p1, p2 (µm)."""
    r = p2 - p1
    d = jnp.sqrt(jnp.sum(r * r))
    e = r / d
    lub = pair_lubrication(d / a - 2.0)
    eye = jnp.eye(3, dtype=r.dtype)
    perp = eye - _outer(e, e)
    zero3 = jnp.zeros((3, 3), r.dtype)
    ex = _cross_matrix(e)
    # Rows map [U_1, Ω_1, U_2, Ω_2] to: normal approach, sliding velocity, counter-rotation.
    normal = jnp.concatenate([e, jnp.zeros(3, r.dtype), -e, jnp.zeros(3, r.dtype)])
    slide = jnp.concatenate([perp, -a * ex, -perp, -a * ex], axis=1)
    counter = jnp.concatenate([zero3, perp, zero3, -perp], axis=1)
    six = 6.0 * jnp.pi * eta * a
    eight = 8.0 * jnp.pi * eta * a**3
    return (
        six * lub.squeeze * _outer(normal, normal)
        + six * lub.shear * slide.T @ slide
        + eight * lub.rotation * counter.T @ counter
    )


# ----------------------------------------------------------------------------------------
# Near-wall grand resistance.


def grand_resistance(
    positions: Float[Array, "N 3"], radius: ScalarLike, eta: ScalarLike
) -> Float[Array, "6N 6N"]:
    """Near-wall grand resistance R = M_RPB⁻¹ + Σ_i P_iᵀ ΔR_wall(h_i) P_i + Σ_pairs R_lub.

    Dense reference (one ``jnp.linalg.inv`` of the 6N×6N RPB mobility); the plant uses the
    unrolled local-frame form :func:`in_plane_resistance_local`. Ordering and units as in
    :func:`rpb_mobility` (R maps velocities to the forces and torques that produce them).
    """
    positions = jnp.asarray(positions)
    n = positions.shape[0]
    a = jnp.asarray(radius, positions.dtype)
    eta = jnp.asarray(eta, positions.dtype)
    m = rpb_mobility(positions, a, eta)
    r = jnp.linalg.inv(m)
    r = 0.5 * (r + r.T)
    for i in range(n):
        blk = _wall_correction_block(wall_correction(positions[i, 2], a, eta))
        r = r.at[6 * i : 6 * i + 6, 6 * i : 6 * i + 6].add(blk)
    for i in range(n):
        for j in range(i + 1, n):
            lub = _lubrication_matrix(positions[i], positions[j], a, eta)
            idx = jnp.concatenate([jnp.arange(6 * i, 6 * i + 6), jnp.arange(6 * j, 6 * j + 6)])
            r = r.at[jnp.ix_(idx, idx)].add(lub)
    return r


# Two bodies in the pair's local frame (robot at the origin, object on +x): the mirror
# y → −y splits the ten in-plane coordinates (heights held) into two uncoupled sets.
# Indices into [U_1, Ω_1, U_2, Ω_2] (12, xyz each):
EVEN = (0, 4, 6, 10)  # U_1x, Ω_1y, U_2x, Ω_2y: motion along the line of centres
ODD = (1, 3, 5, 7, 9, 11)  # U_1y, Ω_1x, Ω_1z, U_2y, Ω_2x, Ω_2z: motion across it
_VERTICAL = (2, 8)


class InPlaneResistance(NamedTuple):
    """Resistance of the two bodies with both heights held, in the pair's local frame.

    even: 4×4 on (U_1x, Ω_1y, U_2x, Ω_2y); odd: 6×6 on (U_1y, Ω_1x, Ω_1z, U_2y, Ω_2x,
    Ω_2z). Body 1 at the origin, body 2 at (d, 0); units as in :func:`rpb_mobility`.
    """

    even: Float[Array, "4 4"]
    odd: Float[Array, "6 6"]


def _two_body_rpb(d: Array, h_1: Array, h_2: Array, a: Array, eta: Array) -> Array:
    """RPB grand mobility (12×12) of body 1 at (0, 0, h_1) and body 2 at (d, 0, h_2): the
    same values as :func:`rpb_mobility`, from two self blocks and one pair block
    (M_21 = M_12ᵀ) instead of four blocks with both branches."""

    def dimensional(uf, ut, wf, wt):
        top = jnp.concatenate([uf / a, ut / a**2], axis=1)
        bottom = jnp.concatenate([wf / a**2, wt / a**3], axis=1)
        return jnp.concatenate([top, bottom], axis=0)

    z = jnp.zeros_like(d)
    p1 = jnp.stack([z, z, h_1]) / a
    p2 = jnp.stack([d, z, h_2]) / a
    uf1, wf1, wt1 = _self_blocks(p1[2])
    uf2, wf2, wt2 = _self_blocks(p2[2])
    s1 = dimensional(uf1, wf1.T, wf1, wt1)
    s2 = dimensional(uf2, wf2.T, wf2, wt2)
    m12 = dimensional(*_pair_blocks(p1, p2))
    m = jnp.concatenate(
        [jnp.concatenate([s1, m12], axis=1), jnp.concatenate([m12.T, s2], axis=1)], axis=0
    )
    return m / (8.0 * jnp.pi * eta)


def _lubrication_local(d: Array, h_1: Array, h_2: Array, a: Array, eta: Array):
    """R_lub of :func:`_lubrication_matrix` restricted to the even and odd coordinates,
    written out in the local frame (line of centres e = (c_x, 0, c_z)): each mode is a
    rank-one term (squeeze along e, sliding along τ = (c_z, 0, −c_x) and along ŷ,
    counter-rotation about ŷ and about τ)."""
    dz = h_2 - h_1
    r = jnp.sqrt(d * d + dz * dz)
    cx, cz = d / r, dz / r
    lub = pair_lubrication(r / a - 2.0)
    six = 6.0 * jnp.pi * eta * a
    eight = 8.0 * jnp.pi * eta * a**3
    one, z = jnp.ones_like(d), jnp.zeros_like(d)
    # even: (U_1x, Ω_1y, U_2x, Ω_2y); odd: (U_1y, Ω_1x, Ω_1z, U_2y, Ω_2x, Ω_2z).
    normal = jnp.stack([cx, z, -cx, z])
    slide_e = jnp.stack([cz, a, -cz, a])
    counter_e = jnp.stack([z, one, z, -one])
    slide_o = jnp.stack([one, -a * cz, a * cx, -one, -a * cz, a * cx])
    counter_o = jnp.stack([z, cz, -cx, z, -cz, cx])
    even = (
        six * lub.squeeze * _outer(normal, normal)
        + six * lub.shear * _outer(slide_e, slide_e)
        + eight * lub.rotation * _outer(counter_e, counter_e)
    )
    odd = six * lub.shear * _outer(slide_o, slide_o) + eight * lub.rotation * _outer(
        counter_o, counter_o
    )
    return even, odd


def in_plane_resistance_local(
    d: ScalarLike,
    h_1: ScalarLike,
    h_2: ScalarLike,
    radius: ScalarLike,
    eta: ScalarLike,
    near_wall: bool = True,
) -> InPlaneResistance:
    """Two-body resistance with the heights h_1, h_2 (µm) held, centres d (µm) apart in
    the plane, in the local frame (see :class:`InPlaneResistance`).

    ``near_wall=False`` gives RPB alone (the inverse of the Schur complement of its
    mobility over the two vertical rows); ``True`` adds the exact wall corrections and the
    pair lubrication, i.e. the free–free block of :func:`grand_resistance`. Small unrolled
    solves only (sub-step code): one 2×2 closed-form inverse and two SPD inverses.
    """
    d = jnp.asarray(d)
    dt = jnp.result_type(d, float)
    d = d.astype(dt)
    a = jnp.asarray(radius, dt)
    eta = jnp.asarray(eta, dt)
    h_1 = jnp.asarray(h_1, dt)
    h_2 = jnp.asarray(h_2, dt)
    m = _two_body_rpb(d, h_1, h_2, a, eta)
    even, odd, vert = jnp.array(EVEN), jnp.array(ODD), jnp.array(_VERTICAL)
    m_ee = m[even][:, even]
    m_ez = m[even][:, vert]
    schur = m_ee - m_ez @ smallmat.inv2(m[vert][:, vert]) @ m_ez.T
    r_even = smallmat.spd_inverse(0.5 * (schur + schur.T))
    r_odd = smallmat.spd_inverse(m[odd][:, odd])
    if not near_wall:
        return InPlaneResistance(even=r_even, odd=r_odd)
    w1 = wall_correction(h_1, a, eta)
    w2 = wall_correction(h_2, a, eta)
    z = jnp.zeros((), dt)

    def even_block(w):
        return jnp.stack([jnp.stack([w.tt, -w.tr]), jnp.stack([-w.tr, w.rr])])

    def odd_block(w):
        return jnp.stack(
            [jnp.stack([w.tt, w.tr, z]), jnp.stack([w.tr, w.rr, z]), jnp.stack([z, z, w.rz])]
        )

    z2, z3 = jnp.zeros((2, 2), dt), jnp.zeros((3, 3), dt)
    wall_even = jnp.block([[even_block(w1), z2], [z2, even_block(w2)]])
    wall_odd = jnp.block([[odd_block(w1), z3], [z3, odd_block(w2)]])
    lub_even, lub_odd = _lubrication_local(d, h_1, h_2, a, eta)
    return InPlaneResistance(even=r_even + wall_even + lub_even, odd=r_odd + wall_odd + lub_odd)


def lone_resistance(h: ScalarLike, radius: ScalarLike, eta: ScalarLike, near_wall: bool = True):
    """Rolling-plane resistance of one sphere at height h (µm): the 2×2 matrix on
    (U along x, Ω about y), R = [[R_tt, R_tΩ], [R_tΩ, R_ΩΩ]] with R_tΩ < 0 (a sphere spun
    with Ω_y > 0 must be held back from rolling towards +x).

    ``near_wall=True``: the exact wall resistance; ``False``: the inverse of RPB's self
    mobility (the sphere alone, as in ``rpb_mobility`` for N = 1).
    """
    h = jnp.asarray(h)
    dt = jnp.result_type(h, float)
    h = h.astype(dt)
    a = jnp.asarray(radius, dt)
    eta = jnp.asarray(eta, dt)
    if near_wall:
        f = _wall_functions(h / a)
        six = 6.0 * jnp.pi * eta
        r_tt = six * a * f[0]
        r_tw = -six * a**2 * f[1]
        r_ww = 8.0 * jnp.pi * eta * a**3 * f[2]
        return jnp.stack([jnp.stack([r_tt, r_tw]), jnp.stack([r_tw, r_ww])])
    uf, wf, wt = _self_blocks(h / a)
    k = 1.0 / (8.0 * jnp.pi * eta)
    m = jnp.stack(
        [
            jnp.stack([k * uf[0, 0] / a, k * wf[1, 0] / a**2]),
            jnp.stack([k * wf[1, 0] / a**2, k * wt[0, 0] / a**3]),
        ]
    )
    return smallmat.inv2(m)
