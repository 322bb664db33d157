"""Rotne–Prager–Blake mobility of N equal spheres above a no-slip wall.

The grand mobility M maps generalized forces to generalized velocities,

    [U_1, Ω_1, U_2, Ω_2, …] = M [F_1, T_1, F_2, T_2, …],    M ∈ R^{6N×6N},

ordered per body (xyz each). It is the Rotne–Prager–Yamakawa tensor with Blake's
image system for a wall at z = 0, in the form of Swan & Brady, "Simulation of
hydrodynamically interacting particles near a no-slip boundary", Phys. Fluids 19,
113306 (2007), appendix C (translation–force, translation–torque, rotation–force and
rotation–torque, self and pair terms). The pair corrections follow the component
form used by the RigidMultiblobsWall code of the same group.

Notation (inside this module, lengths are made dimensionless by the radius a):
  r_ij = (x_i − x_j)/a           free-space separation (target i, source j)
  R_ij = (x_i − x_j, y_i − y_j, z_i + z_j)/a     separation to the image of j
  e = R/|R|,  h_j = z_j/a,  ĥ = h_j/R_z
  M_UF = m_uf / (8πηa),  M_UT, M_ΩF = m / (8πηa²),  M_ΩT = m_ωt / (8πηa³)

Units: positions and radius in µm, η in pN·s/µm²; M_UF in µm/(pN·s), M_UT and M_ΩF in
1/(pN·s), M_ΩT in 1/(pN·µm·s).

Validity: spheres above the wall (z_i > a) and not overlapping (|x_i − x_j| ≥ 2a;
the overlapping RPY regularization is included so values stay finite, but the
wall corrections assume separated spheres). RPB has no lubrication: gaps much
smaller than a give unphysical (too mobile) values. M is symmetric; it is positive
definite for the separated, above-wall configurations used in the simulator (tested).
"""

import jax
import jax.numpy as jnp

from jaxpush._types import Array, Float, ScalarLike

__all__ = [
    "rpb_mobility",
    "self_mobility_wall",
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
