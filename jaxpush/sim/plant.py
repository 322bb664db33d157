"""Plants: the ground-truth robot–object dynamics above a wall, from one RPB mobility.

Bodies: the robot ("a", actuated, index 0) and the object ("u", index 1) are equal
spheres of radius a at fixed centre heights h_a, h_u above the wall z = 0 (a vertical
constraint force keeps each height; its value is solved for, so the in-plane mobility is
the Schur complement of the RPB mobility over the two vertical rows).

Notation (DESIGN.md §1): x_a, x_u ∈ R² (µm), x_r = x_u − x_a, s = ‖x_r‖/(2a),
R = geometry.rot(x_r) with rows [normal, tangential]. Command u ∈ R² (rad/s): û = u/‖u‖
is the rolling direction, ω = ‖u‖ the field frequency; the field rotates about
n̂ = ẑ × û, so a synchronous robot has Ω = ω n̂ and rolls towards +û.

Field (paper eq. rotation magnetic, with e_x → û and e_z → −ẑ so that the rotation axis
is +n̂): B(t) = B [cos(ωt+θ) û − sin(ωt+θ) ẑ]; torque T = m × B (paper eq. magnetic
torque), |T| = mB sin Φ along n̂, Φ the lag of the moment behind the field. The moment is
assumed to stay in the field's plane of rotation (a change of û carries it along with
its lag).

Two plants share :class:`PlantParams` and :class:`PlantState`:

* :class:`FullPlant` — prescribed torque, Adler lag dynamics dΦ/dt = ω − ω_so sin Φ
  with ω_so = mB μ_nn (μ_nn the rotational mobility about n̂ in the current
  configuration), integrated in closed form (a Möbius map of e^{iΦ}), so the sub-step is
  set by the translational physics and not by 1/ω_so. Object force- and torque-free,
  pair steric repulsion, adhesion, Brownian increments with covariance 2 k_BT M_eff dt
  and the Itô drift k_BT ∇·M_eff dt computed *exactly* (forward-mode Jacobian over the
  four in-plane coordinates, no random finite differences).
* :class:`QuasiStaticPlant` — synchronous rotation Ω = ω n̂ prescribed (torque unknown),
  object free: ẋ = g_true(x_r) u exactly linear in u. The local-frame gains are tabulated
  once over ρ = 1/s ∈ [0, 1] by :func:`prepare_tables` and interpolated per step (a few
  dozen flops). Brownian increments are per body, wall-corrected at the fixed heights
  (pair correlations neglected; the robot's translational diffusivity is taken with its
  rotation locked to the field). Same steric repulsion and adhesion flag.

Adhesion (paper §V-B, the P-controller failure): when the surface gap
d − 2a (d the 3-D centre distance) falls below ``contact_gap`` the irreversible
``contact`` flag is set and from then on the two bodies move as one (equal in-plane
displacements, x_r frozen).

Effective heights. RPB has no lubrication; a settled 10 µm silica bead has a
gravitational length k_BT/W ≈ 1 nm (:func:`gravitational_lengths`), i.e. gaps of tens of
nm where RPB is meaningless. The default centre heights h_a = h_u = 1.5 a are an
*effective* height chosen so that the standoff s* (object speed = robot speed, the
paper's "relative state of rest", §III-A) lies in the paper's operating band
s ∈ [2.25, 4]: it gives s* ≈ 2.85 (h = 1.3 a gives 2.05, h = 1.7 a gives ≈ 3.5).

Units: µm, s, pN, mT, K; η in pN·s/µm²; moment in pN·µm/mT (1 pN·µm/mT = 1e-15 A·m²).
"""

import abc
import dataclasses
from typing import ClassVar, Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr

from jaxpush import geometry
from jaxpush._types import Array, Bool, Float, Key, Mat2, Scalar, ScalarLike, Vec2
from jaxpush.config import ConfigError
from jaxpush.sim import hydro

__all__ = [
    "BOLTZMANN_PN_UM",
    "AbstractPlant",
    "FullPlant",
    "PlantConfig",
    "PlantInfo",
    "PlantParams",
    "PlantState",
    "QuasiStaticPlant",
    "QuasiStaticTables",
    "adler_step",
    "g_true",
    "gravitational_lengths",
    "local_gains",
    "make_plant",
    "params_from_config",
    "prepare_tables",
    "standoff",
    "step_out_frequency",
]

BOLTZMANN_PN_UM = 1.380649e-5  # k_B in pN·µm/K (exact SI value 1.380649e-23 J/K)
_GRAVITY_UM_S2 = 9.80665e6  # µm/s², standard gravity


class PlantParams(eqx.Module):
    """Physical parameters (a pytree of scalars; vmap over it for sweeps).

    Attributes (units; default and its source):
      radius: sphere radius a of robot and object, µm (5; the paper's 10 µm beads).
      h_a, h_u: centre heights of robot and object, µm (7.5 = 1.5 a; effective height,
        see the module docstring).
      eta: viscosity, pN·s/µm² (0.890e-3; water at 25 °C, CRC Handbook: 0.890 mPa·s).
      temperature: K (298; room temperature, the paper's setting). 0 → deterministic.
      field: field amplitude B, mT (10; paper §V "maintained at 10 mT").
      moment: robot moment m, pN·µm/mT (10 = 1e-14 A·m²). A saturated 480 nm Ni cap
        (paper §V) would carry M_s π a² t ≈ 4.85e5 A/m × 3.8e-17 m³ ≈ 1.8e-11 A·m²
        (M_s of Ni, CRC), i.e. step-out in the kHz; a soft Ni cap carries a much smaller
        effective remanent moment. 1e-14 A·m² puts step-out at ≈ 5 Hz, above the paper's
        u_max = 2π rad/s, consistent with its synchronous-rolling assumption (§III-A).
      steric_force, steric_length: soft pair repulsion F = F₀ exp(−gap/λ) along the
        line of centres, pN and µm (0.1 pN, 0.05 µm: a screened double layer with a
        Debye length of 50 nm, weak enough that hydrodynamic approach can reach
        adhesion as in the paper's P-controller run).
      contact_gap: surface gap δ below which the bodies adhere, µm (0.1).
      rho_water, rho_silica, rho_nickel: densities, kg/m³ (997 water at 25 °C, CRC;
        2000 Stöber-type silica beads; 8908 nickel, CRC). Used by
        :func:`gravitational_lengths`.
      ni_thickness: nickel cap thickness, µm (0.48; paper §V).
    """

    radius: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=5.0)
    h_a: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=7.5)
    h_u: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=7.5)
    eta: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.890e-3)
    temperature: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=298.0)
    field: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=10.0)
    moment: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=10.0)
    steric_force: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.1)
    steric_length: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.05)
    contact_gap: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.1)
    rho_water: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=997.0)
    rho_silica: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=2000.0)
    rho_nickel: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=8908.0)
    ni_thickness: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.48)

    @property
    def kT(self) -> Scalar:
        """k_B T, pN·µm."""
        return BOLTZMANN_PN_UM * self.temperature

    @property
    def r_a(self) -> Scalar:
        return self.radius

    @property
    def r_u(self) -> Scalar:
        return self.radius


class PlantState(NamedTuple):
    """Plant state (one instance).

    Attributes:
      t: time, s.
      x_a, x_u: robot and object centres in the wall plane, µm.
      phi: lag Φ of the robot's moment behind the field, rad (unwrapped).
      uhat: last non-zero rolling direction (unit vector); the field plane when u = 0.
      contact: irreversible adhesion flag.
    """

    t: Scalar
    x_a: Vec2
    x_u: Vec2
    phi: Scalar
    uhat: Vec2
    contact: Bool[Array, ""]


class PlantInfo(NamedTuple):
    """Per-step diagnostics.

    Attributes:
      s: normalized distance after the step.
      omega_so: step-out frequency ω_so = mB μ_nn at the start of the step, rad/s.
      stepped_out: True when the commanded ω exceeded ω_so (for the quasi-static plant
        this means its synchronous assumption was violated).
      omega_rot: mean rotation rate of the robot about n̂ over the step, rad/s.
    """

    s: Scalar
    omega_so: Scalar
    stepped_out: Bool[Array, ""]
    omega_rot: Scalar


# ----------------------------------------------------------------------------------------
# Mobility problems.

_FREE = (0, 1, 3, 4, 5, 6, 7, 9, 10, 11)  # all rows but the two vertical translations
_VERT = (2, 8)
# Positions inside the free set: robot U_xy, robot Ω, object U_xy, object Ω.
_A_XY = (0, 1)
_A_ROT = (2, 3, 4)
_U_XY = (5, 6)


def _positions(p: PlantParams, x_a: Vec2, x_u: Vec2) -> Float[Array, "2 3"]:
    dt = x_a.dtype
    return jnp.stack(
        [
            jnp.concatenate([x_a, jnp.asarray(p.h_a, dt)[None]]),
            jnp.concatenate([x_u, jnp.asarray(p.h_u, dt)[None]]),
        ]
    )


def _inv2(m: Mat2) -> Mat2:
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return jnp.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / det


def _effective_mobility(p: PlantParams, x_a: Vec2, x_u: Vec2) -> Float[Array, "10 10"]:
    """In-plane mobility with both heights held (Schur complement over U_z rows)."""
    m = hydro.rpb_mobility(_positions(p, x_a, x_u), p.radius, p.eta)
    free = jnp.array(_FREE)
    vert = jnp.array(_VERT)
    m_ff = m[free][:, free]
    m_fk = m[free][:, vert]
    m_kk = m[vert][:, vert]
    m_eff = m_ff - m_fk @ _inv2(m_kk) @ m_fk.T
    return 0.5 * (m_eff + m_eff.T)


def _nhat3(uhat: Vec2) -> Float[Array, "3"]:
    """n̂ = ẑ × û as a 3-vector."""
    return jnp.stack([-uhat[1], uhat[0], jnp.zeros_like(uhat[0])])


def _mixed_solve(m: Float[Array, "12 12"], omega_a: Float[Array, "3"]):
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


def _direct_local(p: PlantParams, s: Scalar):
    """Local-frame gains N_u, N_a (2×2, columns = responses to u along normal and
    tangential) and the normal pair-force responses (k_u, k_a), by direct solves."""
    dt = jnp.result_type(s)
    a = jnp.asarray(p.radius, dt)
    x_a = jnp.zeros((2,), dt)
    x_u = jnp.stack([2.0 * a * s, jnp.zeros((), dt)])
    m = hydro.rpb_mobility(_positions(p, x_a, x_u), p.radius, p.eta)
    # u = normal (+x) → Ω = ŷ; u = tangential (+y) → Ω = −x̂.
    va_n, vu_n = _mixed_solve(m, jnp.array([0.0, 1.0, 0.0], dt))
    va_t, vu_t = _mixed_solve(m, jnp.array([-1.0, 0.0, 0.0], dt))
    n_u = jnp.stack([vu_n, vu_t], axis=1)
    n_a = jnp.stack([va_n, va_t], axis=1)
    fa, fu = _pair_force_response(m, jnp.array([1.0, 0.0], dt))
    return n_u, n_a, fu[0], fa[0]


def _lone_robot(p: PlantParams, dtype):
    """Lone-robot quantities: μ_nn (rotational mobility about a horizontal axis with
    the height held) and the rotation-locked translational mobility, from RPB self terms."""
    mu_par, _, mu_rot, _, c = hydro.self_mobility_wall(jnp.asarray(p.h_a, dtype), p.radius, p.eta)
    mu_u, _, _, _, _ = hydro.self_mobility_wall(jnp.asarray(p.h_u, dtype), p.radius, p.eta)
    return mu_rot, mu_par - c * c / mu_rot, mu_u


# ----------------------------------------------------------------------------------------
# Quasi-static tables and g_true.


class QuasiStaticTables(eqx.Module):
    """g_true's local-frame gains tabulated on ρ_k = k/(n−1), ρ = 1/s (s = ∞ at ρ = 0).

    Attributes:
      params: the PlantParams the tables were built from.
      table: (n, 6) columns [N_u,nn, N_u,tt, N_a,nn, N_a,tt, k_u, k_a] (µm/rad for the
        gains; µm/(pN·s) for the normal responses to a unit repulsive pair force).
      mu_rot: lone-robot rotational mobility about n̂, 1/(pN·µm·s).
      d_a, d_u: in-plane diffusivities (robot with locked rotation, object), µm²/s.
    """

    params: PlantParams
    table: Float[Array, "n 6"]
    mu_rot: Scalar
    d_a: Scalar
    d_u: Scalar


_S_FAR = 1.0e4  # stands in for s = ∞ at ρ = 0 (pair terms there ≲ 1e-8 of self terms)


def prepare_tables(params: PlantParams, n: int = 257, dtype=None) -> QuasiStaticTables:
    """Tabulate the quasi-static gains over s once (call outside the time loop)."""
    if not isinstance(n, int) or n < 3:
        raise ValueError(f"n: expected an int ≥ 3, got {n!r}")
    dtype = dtype or jnp.result_type(float)
    rho = jnp.linspace(0.0, 1.0, n, dtype=dtype)
    s = jnp.where(rho > 0, 1.0 / jnp.where(rho > 0, rho, 1.0), _S_FAR)

    def row(si):
        n_u, n_a, k_u, k_a = _direct_local(params, si)
        return jnp.stack([n_u[0, 0], n_u[1, 1], n_a[0, 0], n_a[1, 1], k_u, k_a])

    table = jax.vmap(row)(s)
    mu_rot, mu_a, mu_u = _lone_robot(params, dtype)
    return QuasiStaticTables(
        params=params, table=table, mu_rot=mu_rot, d_a=params.kT * mu_a, d_u=params.kT * mu_u
    )


def _interp(tables: QuasiStaticTables, s: Scalar) -> Float[Array, "6"]:
    n = tables.table.shape[0]
    rho = jnp.clip(jnp.where(s > 0, 1.0 / jnp.where(s > 0, s, 1.0), 1.0), 0.0, 1.0)
    pos = rho * (n - 1)
    i = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, n - 2)
    w = pos - i
    return (1.0 - w) * tables.table[i] + w * tables.table[i + 1]


def local_gains(params_or_tables: PlantParams | QuasiStaticTables, s: ScalarLike):
    """Quasi-static local-frame gains (N_u(s), N_r(s)), 2×2 each, µm/rad.

    ẋ_k = Rᵀ N_k(s) R u. With :class:`PlantParams` the mixed mobility problem is solved
    directly (full 2×2, off-diagonals included); with :class:`QuasiStaticTables` the
    tabulated diagonal is interpolated (off-diagonals vanish by mirror symmetry).
    """
    if isinstance(params_or_tables, QuasiStaticTables):
        v = _interp(params_or_tables, jnp.asarray(s))
        n_u = jnp.diag(v[0:2])
        n_r = jnp.diag(v[0:2] - v[2:4])
        return n_u, n_r
    s = jnp.asarray(s, jnp.result_type(s, float))
    n_u, n_a, _, _ = _direct_local(params_or_tables, s)
    return n_u, n_u - n_a


def g_true(params_or_tables: PlantParams | QuasiStaticTables, x_r: Vec2):
    """World-frame input matrices (g_u, g_r) of the quasi-static plant, ẋ_k = g_k u.

    With PlantParams: direct solve at x_r; with tables: Rᵀ N_k(s) R interpolated.
    """
    if isinstance(params_or_tables, QuasiStaticTables):
        a = params_or_tables.params.radius
        s = geometry.normalized_distance(x_r, a, a)
        n_u, n_r = local_gains(params_or_tables, s)
        r = geometry.rot(x_r)
        return r.T @ n_u @ r, r.T @ n_r @ r
    p = params_or_tables
    dt = x_r.dtype
    x_a = jnp.zeros((2,), dt)
    m = hydro.rpb_mobility(_positions(p, x_a, x_r), p.radius, p.eta)
    # Columns: u = e_x → Ω = ŷ; u = e_y → Ω = −x̂.
    va_x, vu_x = _mixed_solve(m, jnp.array([0.0, 1.0, 0.0], dt))
    va_y, vu_y = _mixed_solve(m, jnp.array([-1.0, 0.0, 0.0], dt))
    g_u = jnp.stack([vu_x, vu_y], axis=1)
    g_a = jnp.stack([va_x, va_y], axis=1)
    return g_u, g_u - g_a


def standoff(
    params_or_tables: PlantParams | QuasiStaticTables,
    s_lo: float = 1.0,
    s_hi: float = 10.0,
    iters: int = 60,
) -> Scalar:
    """Standoff s* where the relative normal gain N_r,nn(s) changes sign (bisection on
    [s_lo, s_hi]; NaN when it does not change sign there). Offline helper."""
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


def step_out_frequency(params: PlantParams, x_r: Vec2 | None = None) -> Scalar:
    """ω_so = mB μ_nn, rad/s; μ_nn about n̂ = ẑ × x̂ for a lone robot (x_r = None) or
    with the object at x_r (robot at the origin, rolling along +x)."""
    if x_r is None:
        mu_rot, _, _ = _lone_robot(params, jnp.result_type(float))
        return params.moment * params.field * mu_rot
    m_eff = _effective_mobility(params, jnp.zeros_like(x_r), x_r)
    return params.moment * params.field * m_eff[3, 3]


def gravitational_lengths(params: PlantParams):
    """(W_a, W_u, ℓ_a, ℓ_u): buoyant weights (pN) and gravitational lengths k_BT/W (µm)
    of robot (silica + Ni cap of volume π a² t) and object (silica)."""
    um3_to_m3 = 1e-18
    v = 4.0 / 3.0 * jnp.pi * params.radius**3
    v_ni = jnp.pi * params.radius**2 * params.ni_thickness
    g_pn = _GRAVITY_UM_S2 * 1e-6 * 1e12  # m/s² · (pN per N)
    w_u = (params.rho_silica - params.rho_water) * v * um3_to_m3 * g_pn
    w_a = w_u + (params.rho_nickel - params.rho_water) * v_ni * um3_to_m3 * g_pn
    return w_a, w_u, params.kT / w_a, params.kT / w_u


# ----------------------------------------------------------------------------------------
# Adler lag dynamics in closed form.


def adler_step(phi: ScalarLike, omega: ScalarLike, k: ScalarLike, dt: ScalarLike) -> Scalar:
    """Exact solution Φ(t+dt) of dΦ/dt = ω − k sin Φ for constant ω, k ≥ 0 (unwrapped).

    z = e^{iΦ} obeys the Riccati equation ż = iωz − (k/2)(z² − 1), whose flow is the
    Möbius map of exp(dt·H), H = [[iω/2, k/2], [k/2, −iω/2]]. The winding number is
    restored from the monotonicity of Φ between fixed points (synchronous, k > |ω|) and
    from the slip period 2π/√(ω² − k²) (asynchronous). Stable for any k·dt.
    """
    phi = jnp.asarray(phi)
    dtype = jnp.result_type(phi, omega, k, dt, float)
    phi, omega, k, dt = (jnp.asarray(v, dtype) for v in (phi, omega, k, dt))
    lam = 0.25 * (k * k - omega * omega)
    x = lam * dt * dt
    small = jnp.abs(x) < 1e-4
    pos = x > 0
    sq = jnp.sqrt(jnp.where(small, 1.0, jnp.abs(x)))
    # Hyperbolic branch normalized by cosh (no overflow for large k·dt); circular branch raw.
    c_pos, s_pos = jnp.ones_like(x), jnp.tanh(sq) / sq
    c_neg, s_neg = jnp.cos(sq), jnp.sin(sq) / sq
    c_small, s_small = 1.0 + 0.5 * x, 1.0 + x / 6.0
    s_small_pos = 1.0 - x / 3.0  # tanh(√x)/√x, paired with c = 1
    c = jnp.where(small, jnp.where(pos, 1.0, c_small), jnp.where(pos, c_pos, c_neg))
    sdt = dt * jnp.where(small, jnp.where(pos, s_small_pos, s_small), jnp.where(pos, s_pos, s_neg))
    cos0, sin0 = jnp.cos(phi), jnp.sin(phi)
    # z1 = (A z0 + B)/(C z0 + D), A = c + i sdt ω/2, B = C = sdt k/2, D = c − i sdt ω/2.
    hw, hk = 0.5 * sdt * omega, 0.5 * sdt * k
    num_r = c * cos0 - hw * sin0 + hk
    num_i = c * sin0 + hw * cos0
    den_r = hk * cos0 + c
    den_i = hk * sin0 - hw
    # arg(z1 / z0) = arg(num) − arg(den) − Φ0, computed as one atan2 of num·conj(den)·conj(z0).
    w_r = num_r * den_r + num_i * den_i
    w_i = num_i * den_r - num_r * den_i
    q_r = w_r * cos0 + w_i * sin0
    q_i = w_i * cos0 - w_r * sin0
    dmod = jnp.arctan2(q_i, q_r)  # (−π, π]
    f0 = omega - k * sin0
    two_pi = 2.0 * jnp.pi
    sync = k > jnp.abs(omega)
    direction = jnp.where(sync, jnp.sign(f0), jnp.sign(omega))
    period = two_pi / jnp.sqrt(jnp.where(sync, 1.0, omega * omega - k * k + 1e-30))
    winds = jnp.where(sync, 0.0, jnp.floor(dt / period))
    forward = jnp.mod(direction * dmod, two_pi)
    delta = direction * (two_pi * winds + forward)
    # At a fixed point (f0 ≈ 0) the direction is undefined: Φ barely moves.
    at_fixed = jnp.abs(f0) <= 1e-6 * (jnp.abs(omega) + k + 1e-30)
    delta = jnp.where(at_fixed | (direction == 0), dmod, delta)
    return phi + delta


# ----------------------------------------------------------------------------------------
# Shared helpers.


def _steric(p: PlantParams, x_r: Vec2):
    """(F, e, gap): repulsion magnitude (pN), in-plane unit normal, 3-D surface gap (µm)."""
    d3 = jnp.sqrt(jnp.sum(x_r * x_r) + (p.h_u - p.h_a) ** 2)
    gap = d3 - 2.0 * p.radius
    f = p.steric_force * jnp.exp(-gap / p.steric_length)
    # Only the in-plane part acts: the vertical part is taken up by the height constraint.
    e = geometry.unit(x_r)
    horiz = geometry.safe_norm(x_r) / d3
    return f * horiz, e, gap


def _sqrt_pos(x: Scalar) -> Scalar:
    """√x with a zero (not infinite) gradient at x = 0, so T = 0 rollouts differentiate."""
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def _update_uhat(u: Vec2, uhat: Vec2) -> tuple[Vec2, Scalar]:
    omega = geometry.safe_norm(u)
    return jnp.where(omega > 0, geometry.unit(u), uhat), omega


def _resolve_contact(p: PlantParams, state: PlantState, x_a: Vec2, x_u: Vec2):
    """Set the adhesion flag; on first contact pull an overlapping pair back to touching."""
    x_r = x_u - x_a
    _, _, gap = _steric(p, x_r)
    new = (~state.contact) & (gap < p.contact_gap)
    dz2 = (p.h_u - p.h_a) ** 2
    touch = jnp.sqrt(jnp.maximum((2.0 * p.radius) ** 2 - dz2, 0.0))
    dist = geometry.safe_norm(x_r)
    fix = new & (dist < touch)
    e = geometry.unit(x_r)
    mid = 0.5 * (x_a + x_u)
    x_a = jnp.where(fix, mid - 0.5 * touch * e, x_a)
    x_u = jnp.where(fix, mid + 0.5 * touch * e, x_u)
    return x_a, x_u, state.contact | new


class AbstractPlant(eqx.Module):
    """A plant: ``prepare`` its parameters once, ``init`` a state, ``advance`` one control
    period (``substeps`` sub-steps with the command held)."""

    substeps: eqx.AbstractVar[int]
    n_noise: eqx.AbstractClassVar[int]

    def prepare(self, params):
        return params

    def init(self, params, x_a: Vec2, x_u: Vec2, phi: ScalarLike = 0.0) -> PlantState:
        x_a = jnp.asarray(x_a)
        dt = x_a.dtype
        return PlantState(
            t=jnp.zeros((), dt),
            x_a=x_a,
            x_u=jnp.asarray(x_u, dt),
            phi=jnp.asarray(phi, dt),
            uhat=jnp.array([1.0, 0.0], dt),
            contact=jnp.zeros((), bool),
        )

    def advance(self, prepared, state: PlantState, u: Vec2, dt: ScalarLike, key: Key):
        """One control period dt (s) with u held: ``substeps`` sub-steps.

        Returns the new state and the info of the last sub-step, with ``omega_rot``
        averaged and ``stepped_out`` or-ed over the sub-steps.
        """
        h = jnp.asarray(dt, state.x_a.dtype) / self.substeps
        xi = jr.normal(key, (self.substeps, self.n_noise), state.x_a.dtype)

        def body(st, x):
            return self.step_with_noise(prepared, st, u, h, x)

        state, infos = jax.lax.scan(body, state, xi)
        last = jax.tree_util.tree_map(lambda x: x[-1], infos)
        return state, last._replace(
            omega_rot=jnp.mean(infos.omega_rot), stepped_out=jnp.any(infos.stepped_out)
        )

    def step(self, prepared, state: PlantState, u: Vec2, dt: ScalarLike, key: Key):
        """One sub-step of dt (s) with command u (rad/s): (new state, PlantInfo)."""
        xi = jr.normal(key, (self.n_noise,), state.x_a.dtype)
        return self.step_with_noise(prepared, state, u, dt, xi)

    @abc.abstractmethod
    def step_with_noise(self, prepared, state: PlantState, u: Vec2, dt, xi):
        """:meth:`step` with the standard normal draws ``xi`` (``n_noise``,) given."""


class QuasiStaticPlant(AbstractPlant):
    """Synchronous-rotation plant with tabulated gains (see module docstring)."""

    substeps: int = eqx.field(static=True, default=4)
    table_size: int = eqx.field(static=True, default=257)
    n_noise: ClassVar[int] = 4

    def prepare(self, params: PlantParams | QuasiStaticTables) -> QuasiStaticTables:
        if isinstance(params, QuasiStaticTables):
            return params
        return prepare_tables(params, self.table_size, dtype=jnp.result_type(params.radius, float))

    def step_with_noise(self, prepared: QuasiStaticTables, state: PlantState, u: Vec2, dt, xi):
        tb = prepared
        p = tb.params
        uhat, omega = _update_uhat(u, state.uhat)
        x_r = state.x_u - state.x_a
        a = p.radius
        s = geometry.normalized_distance(x_r, a, a)
        v = _interp(tb, s)
        n = geometry.unit(x_r)
        t = jnp.stack([-n[1], n[0]])
        un, ut = n @ u, t @ u
        f, _, _ = _steric(p, x_r)
        v_u = (v[0] * un + v[4] * f) * n + v[1] * ut * t
        v_a = (v[2] * un + v[5] * f) * n + v[3] * ut * t
        dx_u = v_u * dt + _sqrt_pos(2.0 * tb.d_u * dt) * xi[0:2]
        dx_a = v_a * dt + _sqrt_pos(2.0 * tb.d_a * dt) * xi[2:4]
        mean = 0.5 * (dx_u + dx_a)
        dx_u = jnp.where(state.contact, mean, dx_u)
        dx_a = jnp.where(state.contact, mean, dx_a)
        x_a, x_u, contact = _resolve_contact(p, state, state.x_a + dx_a, state.x_u + dx_u)
        omega_so = p.moment * p.field * tb.mu_rot
        ratio = jnp.where(omega_so > 0, omega / jnp.where(omega_so > 0, omega_so, 1.0), 1.0)
        phi = jnp.arcsin(jnp.clip(ratio, -1.0, 1.0))
        new = PlantState(t=state.t + dt, x_a=x_a, x_u=x_u, phi=phi, uhat=uhat, contact=contact)
        info = PlantInfo(
            s=geometry.normalized_distance(x_u - x_a, a, a),
            omega_so=omega_so,
            stepped_out=omega > omega_so,
            omega_rot=omega,
        )
        return new, info


class FullPlant(AbstractPlant):
    """Prescribed-torque Brownian plant with Adler lag dynamics (see module docstring)."""

    substeps: int = eqx.field(static=True, default=4)
    n_noise: ClassVar[int] = 5

    def prepare(self, params: PlantParams | QuasiStaticTables) -> PlantParams:
        if isinstance(params, QuasiStaticTables):
            return params.params
        return params

    def step_with_noise(self, prepared: PlantParams, state: PlantState, u: Vec2, dt, xi):
        p = prepared
        dtype = state.x_a.dtype
        uhat, omega = _update_uhat(u, state.uhat)
        nhat = _nhat3(uhat)
        x_r = state.x_u - state.x_a
        m_eff = _effective_mobility(p, state.x_a, state.x_u)
        a_rot = jnp.array(_A_ROT)
        a_xy, u_xy = jnp.array(_A_XY), jnp.array(_U_XY)

        f_mag, e, _ = _steric(p, x_r)
        f_s = jnp.zeros((10,), dtype).at[a_xy].set(-f_mag * e).at[u_xy].set(f_mag * e)
        v_s = m_eff @ f_s
        col_t = m_eff[:, a_rot] @ nhat  # velocities per unit torque about n̂
        mu_nn = nhat @ col_t[a_rot]
        omega_eff = omega - nhat @ v_s[a_rot]
        k = p.moment * p.field * mu_nn
        phi_det = adler_step(state.phi, omega_eff, k, dt)
        tau = (omega_eff - (phi_det - state.phi) / dt) / mu_nn
        disp = (v_s + tau * col_t) * dt

        # Brownian: covariance 2 k_BT M_eff dt on (U_a,xy, Ω_a·n̂, U_u,xy); Itô drift exact.
        proj = jnp.zeros((10, 5), dtype)
        proj = proj.at[0, 0].set(1.0).at[1, 1].set(1.0).at[a_rot, 2].set(nhat)
        proj = proj.at[5, 3].set(1.0).at[6, 4].set(1.0)
        cov = proj.T @ m_eff @ proj
        chol = jnp.linalg.cholesky(cov)
        kT = p.kT
        noise5 = _sqrt_pos(2.0 * kT * dt) * (chol @ xi)
        drift = kT * self._divergence(p, state.x_a, state.x_u) * dt
        disp = disp + drift + proj @ noise5

        # Adhesion: an internal force pair makes the in-plane displacements equal.
        blk = lambda i, j: m_eff[i][:, j]  # noqa: E731
        amat = blk(u_xy, u_xy) + blk(a_xy, a_xy) - blk(u_xy, a_xy) - blk(a_xy, u_xy)
        f_int = -_inv2(amat) @ (disp[u_xy] - disp[a_xy])
        corr = (m_eff[:, u_xy] - m_eff[:, a_xy]) @ f_int
        disp = jnp.where(state.contact, disp + corr, disp)

        rot_n = nhat @ disp[a_rot]  # rotation angle of the robot about n̂ over the step
        phi = state.phi + omega * dt - rot_n
        x_a, x_u, contact = _resolve_contact(
            p, state, state.x_a + disp[a_xy], state.x_u + disp[u_xy]
        )
        new = PlantState(t=state.t + dt, x_a=x_a, x_u=x_u, phi=phi, uhat=uhat, contact=contact)
        info = PlantInfo(
            s=geometry.normalized_distance(x_u - x_a, p.radius, p.radius),
            omega_so=k,
            stepped_out=omega_eff > k,
            omega_rot=rot_n / dt,
        )
        return new, info

    @staticmethod
    def _divergence(p: PlantParams, x_a: Vec2, x_u: Vec2) -> Float[Array, "10"]:
        """(∇_q · M_eff)_i = Σ_j ∂M_eff[i, j]/∂q_j over the in-plane coordinates q."""
        cols = jnp.array(_A_XY + _U_XY)

        def m_cols(q):
            return _effective_mobility(p, q[0:2], q[2:4])[:, cols]

        q = jnp.concatenate([x_a, x_u])
        jac = jax.jacfwd(m_cols)(q)  # (10, 4, 4): ∂M[i, cols[j]]/∂q_l
        return jnp.trace(jac, axis1=1, axis2=2)


# ----------------------------------------------------------------------------------------
# Config.


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """[plant] section: which plant and the defaults of :class:`PlantParams`."""

    kind: Literal["full", "quasi_static"] = "quasi_static"
    substeps: int = 4  # sub-steps per control period
    table_size: int = 257  # quasi-static: nodes of the s-table (uniform in 1/s)
    radius_um: float = 5.0  # µm, robot and object radius
    h_a_um: float = 7.5  # µm, robot centre height (effective, 1.5 a)
    h_u_um: float = 7.5  # µm, object centre height (effective, 1.5 a)
    eta_mpa_s: float = 0.890  # mPa·s, water at 25 °C
    temperature_k: float = 298.0  # K; 0 for deterministic runs
    field_mt: float = 10.0  # mT, field amplitude B
    moment_a_m2: float = 1.0e-14  # A·m², robot magnetic moment m
    steric_force_pn: float = 0.1  # pN, repulsion amplitude F₀ at zero gap
    steric_length_um: float = 0.05  # µm, repulsion decay length
    contact_gap_um: float = 0.1  # µm, adhesion below this surface gap
    rho_water_kg_m3: float = 997.0  # kg/m³
    rho_silica_kg_m3: float = 2000.0  # kg/m³
    rho_nickel_kg_m3: float = 8908.0  # kg/m³
    ni_thickness_um: float = 0.48  # µm

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f"plant.{name}: {why}, got {getattr(self, name)!r}")

        if self.kind not in ("full", "quasi_static"):
            bad("kind", "expected 'full' or 'quasi_static'")
        if self.substeps < 1:
            bad("substeps", "expected ≥ 1")
        if self.table_size < 3:
            bad("table_size", "expected ≥ 3")
        for name in (
            "radius_um",
            "eta_mpa_s",
            "steric_length_um",
            "contact_gap_um",
            "rho_water_kg_m3",
            "rho_silica_kg_m3",
            "rho_nickel_kg_m3",
        ):
            if not getattr(self, name) > 0:
                bad(name, "expected > 0")
        for name in (
            "temperature_k",
            "field_mt",
            "moment_a_m2",
            "steric_force_pn",
            "ni_thickness_um",
        ):
            if not getattr(self, name) >= 0:
                bad(name, "expected ≥ 0")
        for name in ("h_a_um", "h_u_um"):
            if not getattr(self, name) > self.radius_um:
                bad(
                    name, f"expected a centre height above the wall, > radius_um = {self.radius_um}"
                )


def params_from_config(cfg: PlantConfig, dtype=None) -> PlantParams:
    """PlantParams from the [plant] section (unit conversions to µm, s, pN, mT)."""
    dtype = dtype or jnp.result_type(float)
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return PlantParams(
        radius=f(cfg.radius_um),
        h_a=f(cfg.h_a_um),
        h_u=f(cfg.h_u_um),
        eta=f(cfg.eta_mpa_s * 1e-3),  # 1 mPa·s = 1e-3 pN·s/µm²
        temperature=f(cfg.temperature_k),
        field=f(cfg.field_mt),
        moment=f(cfg.moment_a_m2 * 1e15),  # 1 A·m² = 1e15 pN·µm/mT
        steric_force=f(cfg.steric_force_pn),
        steric_length=f(cfg.steric_length_um),
        contact_gap=f(cfg.contact_gap_um),
        rho_water=f(cfg.rho_water_kg_m3),
        rho_silica=f(cfg.rho_silica_kg_m3),
        rho_nickel=f(cfg.rho_nickel_kg_m3),
        ni_thickness=f(cfg.ni_thickness_um),
    )


def make_plant(cfg: PlantConfig) -> AbstractPlant:
    """The plant object named by ``cfg.kind``."""
    if cfg.kind == "full":
        return FullPlant(substeps=cfg.substeps)
    return QuasiStaticPlant(substeps=cfg.substeps, table_size=cfg.table_size)
