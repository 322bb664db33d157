"""Two-body in-plane mobility of both hydrodynamic models in the pair's frames, and the lone
robot (rolling with friction, step-out): the linear algebra the plants and the quasi-static
tables share. Notation, frames and units as in :mod:`jaxpush.sim.plant`.

* rpb_effective: the Rotne–Prager–Blake mobility at the effective heights, the mixed
  (rotation prescribed, forces free) solve and the pair-force response.
* lubricated: the pair's local frame (robot at the origin, object on +x), where mirror
  symmetry splits the ten in-plane coordinates into an even and an odd block; the
  resistance with linear friction, its inverse, and the contact-point slips.
* The lone robot far from the object: synchronous rolling, the driven (step-out) regime
  time-averaged over the slip cycle, and the step-out frequency.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxpush import geometry
from jaxpush._types import Array, Float, Scalar, ScalarLike, Vec2
from jaxpush.sim import friction, hydro, smallmat
from jaxpush.sim.params import (
    PlantParams,
    gravitational_lengths,
)

__all__ = [
    "A_ROT",
    "S_FAR",
    "A_XY",
    "U_XY",
    "contact_rows",
    "direct_local_gains",
    "effective_mobility",
    "friction_laws",
    "local_mobility",
    "local_resistance",
    "lone_robot_speed",
    "lone_robot_velocity",
    "mixed_solve",
    "nhat3",
    "positions",
    "rpb_lone_robot",
    "scatter_slip",
    "slip_from",
    "step_out_frequency",
]


# A pair at s = d/(2a) = S_FAR stands in for s = ∞ (pair terms there ≲ 1e-8 of the self
# terms): the far end of the quasi-static and the full plant's tables.
S_FAR = 1.0e4

# ----------------------------------------------------------------------------------------
# rpb_effective: RPB at the effective heights (the earlier model, unchanged).

_FREE = (0, 1, 3, 4, 5, 6, 7, 9, 10, 11)  # all rows but the two vertical translations
_VERT = (2, 8)
# Positions inside the free set: robot U_xy, robot Ω, object U_xy, object Ω.
A_XY = (0, 1)
A_ROT = (2, 3, 4)
U_XY = (5, 6)


def positions(p: PlantParams, x_a: Vec2, x_u: Vec2) -> Float[Array, "2 3"]:
    dt = x_a.dtype
    return jnp.stack(
        [
            jnp.concatenate([x_a, jnp.asarray(p.h_a, dt)[None]]),
            jnp.concatenate([x_u, jnp.asarray(p.h_u, dt)[None]]),
        ]
    )


def effective_mobility(p: PlantParams, x_a: Vec2, x_u: Vec2) -> Float[Array, "10 10"]:
    """In-plane mobility with both heights held (Schur complement over U_z rows)."""
    m = hydro.rpb_mobility(positions(p, x_a, x_u), p.radius, p.eta)
    free = jnp.array(_FREE)
    vert = jnp.array(_VERT)
    m_ff = m[free][:, free]
    m_fk = m[free][:, vert]
    m_kk = m[vert][:, vert]
    m_eff = m_ff - m_fk @ smallmat.inv2(m_kk) @ m_fk.T
    return 0.5 * (m_eff + m_eff.T)


def nhat3(uhat: Vec2) -> Float[Array, "3"]:
    """n̂ = ẑ × û as a 3-vector."""
    return jnp.stack([-uhat[1], uhat[0], jnp.zeros_like(uhat[0])])


def mixed_solve(m: Float[Array, "12 12"], omega_a: Float[Array, "3"]):
    """Prescribed robot rotation, heights held, object free: (U_a,xy, U_u,xy).

    Unknowns: vertical forces on both bodies and the robot's torque (5); equations:
    U_z = 0 for both, Ω_a = omega_a. All other generalized forces are zero.
    """
    k = jnp.array([2, 3, 4, 5, 8])
    v_k = jnp.concatenate([jnp.zeros((1,), m.dtype), omega_a, jnp.zeros((1,), m.dtype)])
    f_k = jnp.linalg.solve(m[k][:, k], v_k)
    v = m[:, k] @ f_k
    return v[0:2], v[6:8]


def _pair_force_response(m: Float[Array, "12 12"], e: Vec2):
    """Velocities (U_a,xy, U_u,xy) for in-plane forces +e on the object and −e on the
    robot, with the robot's rotation locked (Ω_a = 0) and heights held."""
    k = jnp.array([2, 3, 4, 5, 8])
    rest = jnp.array([0, 1, 6, 7, 9, 10, 11])
    f_rest = jnp.concatenate([-e, e, jnp.zeros((3,), m.dtype)])
    f_k = -jnp.linalg.solve(m[k][:, k], m[k][:, rest] @ f_rest)
    v = m[:, rest] @ f_rest + m[:, k] @ f_k
    return v[0:2], v[6:8]


def direct_local_gains(p: PlantParams, s: Scalar):
    """Local-frame gains N_u, N_a (2×2, columns = responses to u along normal and
    tangential) and the normal pair-force responses (k_u, k_a), by direct solves."""
    dt = jnp.result_type(s)
    a = jnp.asarray(p.radius, dt)
    x_a = jnp.zeros((2,), dt)
    x_u = jnp.stack([2.0 * a * s, jnp.zeros((), dt)])
    m = hydro.rpb_mobility(positions(p, x_a, x_u), p.radius, p.eta)
    # u = normal (+x) → Ω = ŷ; u = tangential (+y) → Ω = −x̂.
    va_n, vu_n = mixed_solve(m, jnp.array([0.0, 1.0, 0.0], dt))
    va_t, vu_t = mixed_solve(m, jnp.array([-1.0, 0.0, 0.0], dt))
    n_u = jnp.stack([vu_n, vu_t], axis=1)
    n_a = jnp.stack([va_n, va_t], axis=1)
    fa, fu = _pair_force_response(m, jnp.array([1.0, 0.0], dt))
    return n_u, n_a, fu[0], fa[0]


def rpb_lone_robot(p: PlantParams, dtype):
    """Lone-robot quantities: μ_nn (rotational mobility about a horizontal axis with
    the height held) and the rotation-locked translational mobility, from RPB self terms."""
    mu_par, _, mu_rot, _, c = hydro.self_mobility_wall(jnp.asarray(p.h_a, dtype), p.radius, p.eta)
    mu_u, _, _, _, _ = hydro.self_mobility_wall(jnp.asarray(p.h_u, dtype), p.radius, p.eta)
    return mu_rot, mu_par - c * c / mu_rot, mu_u


# ----------------------------------------------------------------------------------------
# lubricated: the pair's local frame (robot at the origin, object on +x).
#
# even coordinates: (U_ax, Ω_ay, U_ux, Ω_uy); odd: (U_ay, Ω_ax, Ω_az, U_uy, Ω_ux, Ω_uz).
# Contact-point slips v = U − a Ω × ẑ: v_x = U_x − a Ω_y (even), v_y = U_y + a Ω_x (odd);
# the slip vector of the friction solve is ordered (v_ax, v_ay, v_ux, v_uy).


def friction_laws(p: PlantParams) -> friction.FrictionLaw:
    """Robot and object contacts: drags ζ (pN·s/µm) and caps μ_c W (pN)."""
    w_a, w_u, _, _ = gravitational_lengths(p)
    return friction.FrictionLaw(
        drag=jnp.stack([p.friction, p.object_friction]),
        cap=jnp.stack([p.friction_cap * w_a, p.object_friction_cap * w_u]),
    )


def contact_rows(a: Scalar):
    """Slip rows (v_ax, v_ux) over the even and (v_ay, v_uy) over the odd coordinates."""
    dt = a.dtype
    one, z = jnp.ones((), dt), jnp.zeros((), dt)
    b_even = jnp.stack([jnp.stack([one, -a, z, z]), jnp.stack([z, z, one, -a])])
    b_odd = jnp.stack([jnp.stack([one, a, z, z, z, z]), jnp.stack([z, z, z, one, a, z])])
    return b_even, b_odd


def local_resistance(p: PlantParams, d: Scalar):
    """Near-wall resistance of the pair plus the linear part ζ BᵀB of the friction."""
    h_a, h_u = p.heights()
    r = hydro.in_plane_resistance_local(d, h_a, h_u, p.radius, p.eta)
    laws = friction_laws(p)
    zeta = jnp.where(laws.cap > 0, laws.drag, 0.0).astype(r.even.dtype)
    b_even, b_odd = contact_rows(jnp.asarray(p.radius, r.even.dtype))
    r_even = r.even + b_even.T @ (zeta[:, None] * b_even)
    r_odd = r.odd + b_odd.T @ (zeta[:, None] * b_odd)
    return r_even, r_odd


def local_mobility(p: PlantParams, d: Scalar):
    """M_lin in the local frame: (even 4×4, odd 6×6)."""
    r_even, r_odd = local_resistance(p, d)
    return smallmat.spd_inverse(r_even), smallmat.spd_inverse(r_odd)


def scatter_slip(even: Float[Array, "2 2"], odd: Float[Array, "2 2"]) -> Float[Array, "4 4"]:
    """A 4×4 on (v_ax, v_ay, v_ux, v_uy) from its (x, x) and (y, y) blocks."""
    z = jnp.zeros((), even.dtype)
    return jnp.stack(
        [
            jnp.stack([even[0, 0], z, even[0, 1], z]),
            jnp.stack([z, odd[0, 0], z, odd[0, 1]]),
            jnp.stack([even[1, 0], z, even[1, 1], z]),
            jnp.stack([z, odd[1, 0], z, odd[1, 1]]),
        ]
    )


def slip_from(v_even: Float[Array, "2"], v_odd: Float[Array, "2"]) -> Float[Array, "4"]:
    return jnp.stack([v_even[0], v_odd[0], v_even[1], v_odd[1]])


# ----------------------------------------------------------------------------------------
# The lone robot: rolling, friction, step-out.

_CYCLE_NODES = 256  # quadrature nodes over one slip cycle (step-out averages)
_CYCLE_CLUSTER = 0.95  # node density × 1/(1 − 0.95) at Φ = π/2, where the cycle lingers


class _Lone(NamedTuple):
    """The lone robot's rolling-plane problem: linear-friction resistance on (U, Ω),
    slip row b = (1, −a), the contact law and the maximal magnetic torque mB."""

    r_lin: Float[Array, "2 2"]
    b: Float[Array, "2"]
    law: friction.FrictionLaw
    torque_max: Scalar


def _lone(p: PlantParams, dtype) -> _Lone:
    h_a, _ = p.heights()
    r = hydro.lone_resistance(jnp.asarray(h_a, dtype), p.radius, p.eta, near_wall=p.lubricated)
    a = jnp.asarray(p.radius, dtype)
    b = jnp.stack([jnp.ones((), dtype), -a])
    laws = friction_laws(p)
    if p.lubricated:
        law = friction.FrictionLaw(drag=laws.drag[:1], cap=laws.cap[:1])
    else:
        law = friction.FrictionLaw(drag=jnp.zeros((1,), dtype), cap=jnp.zeros((1,), dtype))
    zeta = jnp.where(law.cap[0] > 0, law.drag[0], 0.0)
    r_lin = r + zeta * b[:, None] * b[None, :]
    return _Lone(r_lin, b, law, jnp.asarray(p.moment * p.field, dtype))


def _slip_1d(k_lin: Scalar, v_lin: Scalar, law: friction.FrictionLaw):
    """Excess friction g of one contact slipping along a line, and the tangent dg/dv_lin."""
    z = jnp.zeros_like(v_lin)
    k_inv = (1.0 / k_lin) * jnp.eye(2, dtype=v_lin.dtype)
    sol = friction.solve_slip(k_inv, jnp.stack([v_lin, z]), law)
    dv = smallmat.spd_solve(sol.hessian, k_inv[:, 0])
    return sol.excess[0], (sol.damping @ dv)[0]


def _lone_synchronous(lone: _Lone, omega: Scalar):
    """Prescribed Ω = ω: (U, torque needed), µm/s and pN·µm."""
    r = lone.r_lin
    c = 1.0 / r[0, 0]
    u_lin = -c * r[0, 1] * omega
    a = -lone.b[1]
    g, _ = _slip_1d(c, u_lin - a * omega, lone.law)
    u = u_lin + c * g
    return u, r[1, 0] * u + r[1, 1] * omega + a * g


def _lone_driven(lone: _Lone, tau: Scalar):
    """Prescribed torque τ about n̂: (U, Ω), µm/s and rad/s."""
    m = smallmat.inv2(lone.r_lin)
    q_lin = m[:, 1] * tau
    k_lin = lone.b @ m @ lone.b
    g, _ = _slip_1d(k_lin, lone.b @ q_lin, lone.law)
    q = q_lin + (m @ lone.b) * g
    return q[0], q[1]


def _lone_speed(lone: _Lone, omega: Scalar) -> Scalar:
    u_sync, _ = _lone_synchronous(lone, omega)
    _, w_so = _lone_driven(lone, lone.torque_max)
    # Above step-out: average over one slip cycle of dΦ/dt = ω − Ω(mB sin Φ), nodes
    # clustered at Φ = π/2 (Φ = x + γ cos x, dΦ/dx = 1 − γ sin x) where the cycle lingers.
    dt = omega.dtype
    x = jnp.arange(_CYCLE_NODES, dtype=dt) * (2.0 * jnp.pi / _CYCLE_NODES)
    phi = x + _CYCLE_CLUSTER * jnp.cos(x)
    jac = 1.0 - _CYCLE_CLUSTER * jnp.sin(x)
    u, w = jax.vmap(lambda t: _lone_driven(lone, t))(lone.torque_max * jnp.sin(phi))
    async_ = omega > w_so
    w_safe = jnp.where(async_, omega, jnp.max(w) + 1.0)
    weight = jac / (w_safe - w)
    u_async = jnp.sum(weight * u) / jnp.sum(weight)
    return jnp.where(async_, u_async, u_sync)


def lone_robot_speed(params: PlantParams, omega: ScalarLike) -> Scalar:
    """Rolling speed (µm/s) of the robot far from the object at field frequency ω (rad/s).

    Below step-out the robot turns with the field and its speed follows from the force
    balance with friction (κ = U/(aω)); above it the speed is the average over one slip
    cycle of the lag dynamics. Differentiable in the parameters (for calibration).
    """
    omega = jnp.asarray(omega)
    dt = jnp.result_type(omega, params.radius, float)
    omega = omega.astype(dt)
    sign = jnp.where(omega < 0, -1.0, 1.0)
    return sign * _lone_speed(_lone(params, dt), jnp.abs(omega))


def lone_robot_velocity(params: PlantParams, u: Vec2) -> Vec2:
    """Deterministic in-plane velocity (µm/s) of the robot far from the object under
    command u (rad/s): speed(‖u‖) along û, step-out included (above it, the average over
    the slip cycle). Zero for u = 0."""
    u = jnp.asarray(u)
    return lone_robot_speed(params, geometry.safe_norm(u)) * geometry.unit(u)


def step_out_frequency(params: PlantParams, x_r: Vec2 | None = None) -> Scalar:
    """ω_so, rad/s: the highest field frequency the robot follows synchronously.

    Lone robot (x_r = None): the rotation rate at the maximal torque mB (with friction the
    torque balance is not linear in ω). With the object at x_r (robot at the origin,
    rolling along +x): mB μ_nn with μ_nn the rotational mobility about ŷ (lubricated: with
    linear friction, exact while friction is linear).
    """
    if not params.lubricated:
        if x_r is None:
            mu_rot, _, _ = rpb_lone_robot(params, jnp.result_type(float))
            return params.moment * params.field * mu_rot
        m_eff = effective_mobility(params, jnp.zeros_like(x_r), x_r)
        return params.moment * params.field * m_eff[3, 3]
    if x_r is None:
        lone = _lone(params, jnp.result_type(params.radius, float))
        return _lone_driven(lone, lone.torque_max)[1]
    d = geometry.safe_norm(x_r)
    e = geometry.unit(x_r)
    m_even, m_odd = local_mobility(params, d)
    # n̂ = ŷ in the local frame: (ŷ·e, ŷ·t) with t = ẑ × e.
    nx, ny = e[1], e[0]
    return params.moment * params.field * (nx * nx * m_odd[1, 1] + ny * ny * m_even[1, 1])
