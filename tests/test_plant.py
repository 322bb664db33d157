"""Plants: standoff, curved motion, step-out, Brownian MSD, adhesion, config, jit/vmap."""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from jaxpush import config, geometry
from jaxpush.sim import plant as P
from jaxpush.sim.hydro import self_mobility_wall

_gains = jax.jit(P.local_gains)
_g_true = jax.jit(P.g_true)
_standoff = jax.jit(P.standoff)
_prepare = jax.jit(P.prepare_tables, static_argnames=("n", "dtype"))


def _params(dtype, **kw):
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), P.PlantParams())
    for k, v in kw.items():
        p = eqx.tree_at(lambda q, k=k: getattr(q, k), p, jnp.asarray(v, dtype))
    return p


# ---------------------------------------------------------------------------- Adler


def _rk4(phi, w, k, dt, n=4000):
    h = dt / n
    f = lambda x: w - k * np.sin(x)  # noqa: E731
    for _ in range(n):
        k1 = f(phi)
        k2 = f(phi + h / 2 * k1)
        k3 = f(phi + h / 2 * k2)
        k4 = f(phi + h * k3)
        phi = phi + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return phi


@pytest.mark.parametrize(
    "phi0,w,k,dt",
    [
        (0.3, 10.0, 30.0, 0.1),  # synchronous, relaxing up
        (2.5, 10.0, 30.0, 1.0),  # synchronous, from near the unstable point
        (-2.0, 5.0, 30.0, 0.5),  # synchronous, from below
        (0.0, 40.0, 30.0, 1.0),  # asynchronous, several slips
        (3.0, 40.0, 30.0, 0.05),  # asynchronous, part of one slip
        (0.5, 31.0, 30.0, 2.0),  # just above step-out, long step
        (1.0, 0.0, 30.0, 0.3),  # no rotation: relaxes to 0
        (0.2, 6.0, 0.0, 1.0),  # no field: Φ drifts at ω
    ],
)
def test_adler_closed_form_matches_rk4(x64, phi0, w, k, dt):
    got = float(P.adler_step(phi0, w, k, dt))
    np.testing.assert_allclose(got, _rk4(phi0, w, k, dt), rtol=0, atol=1e-9)


def test_adler_stable_for_huge_k_dt():
    phi = P.adler_step(jnp.float32(0.1), jnp.float32(3.0), jnp.float32(3000.0), jnp.float32(10.0))
    assert phi.dtype == jnp.float32
    np.testing.assert_allclose(float(phi), np.arcsin(3.0 / 3000.0), atol=1e-6)


# ---------------------------------------------------------------------------- gains


def test_standoff_in_operating_band_and_stable(x64):
    p = _params(jnp.float64)
    s_star = float(_standoff(p))
    assert 2.25 <= s_star <= 4.0
    # closer: the object runs ahead (N_r,nn > 0); farther: the robot catches up.
    for s in [1.05, 1.5, 2.0, s_star - 0.2]:
        assert _gains(p, s)[1][0, 0] > 0
    for s in [s_star + 0.2, 4.0, 6.0, 10.0]:
        assert _gains(p, s)[1][0, 0] < 0


def test_pushing_converges_to_standoff(x64):
    """Simulated: pushing along the line of centres from either side ends at s*."""
    p = _params(jnp.float64, temperature=0.0)
    plant = P.QuasiStaticPlant(substeps=10)
    tb = jax.jit(plant.prepare)(p)
    s_star = float(_standoff(p))
    u = jnp.array([2 * np.pi, 0.0])

    @jax.jit
    def run_scan(st):
        body = lambda st, k: (plant.advance(tb, st, u, 1.0, k)[0], None)  # noqa: E731
        return jax.lax.scan(body, st, jr.split(jr.key(0), 600))[0]

    def run(s0):
        st = run_scan(plant.init(tb, jnp.zeros(2), jnp.array([10.0 * s0, 0.0])))
        return float(geometry.safe_norm(st.x_u - st.x_a) / 10.0), st

    for s0 in (1.4, 6.0):
        s_end, st = run(s0)
        assert abs(s_end - s_star) < 0.02, (s0, s_end, s_star)
        assert not bool(st.contact)


def test_full_plant_matches_quasi_static_below_step_out(x64):
    """In steady synchronous rolling the full plant moves like g_true (free Ω components
    other than about n̂ make a small difference only near contact)."""
    p = _params(jnp.float64, temperature=0.0)
    fp = P.FullPlant(substeps=1)
    u = jnp.array([3.0, 0.0])
    phi0 = jnp.arcsin(3.0 / P.step_out_frequency(p))
    step = jax.jit(lambda st: fp.step_with_noise(p, st, u, 1e-3, jnp.zeros(5))[0])
    for s, tol in [(1.5, 0.02), (2.85, 1e-3), (5.0, 1e-3)]:
        x_r = 10.0 * s * jnp.array([np.cos(0.4), np.sin(0.4)])
        st1 = step(fp.init(p, jnp.zeros(2), x_r, phi=phi0))
        st2 = step(st1)
        v_u = (st2.x_u - st1.x_u) / 1e-3
        g_u, _ = _g_true(p, x_r)
        np.testing.assert_allclose(v_u, g_u @ u, rtol=tol, atol=tol * float(jnp.abs(g_u @ u).max()))


def test_local_gains_diagonal_by_mirror_symmetry(x64):
    p = _params(jnp.float64)
    for s in [1.0, 1.3, 2.0, 3.0, 5.0, 8.0]:
        n_u, n_r = _gains(p, s)
        for n in (n_u, n_r):
            assert abs(float(n[0, 1])) < 1e-12 * float(jnp.abs(n).max())
            assert abs(float(n[1, 0])) < 1e-12 * float(jnp.abs(n).max())
        assert n_u[0, 0] > 0 and n_u[1, 1] > 0


def test_offset_object_gets_tangential_velocity(x64):
    """Rolling along +x with the object 30° off the rolling line: the object's velocity
    has a component across the rolling direction (curved motion, paper §III-B), on the
    object's side, as N_u,tt > 0 says."""
    p = _params(jnp.float64)
    ang = np.deg2rad(30.0)
    x_r = 25.0 * jnp.array([np.cos(ang), np.sin(ang)])
    g_u, _ = _g_true(p, x_r)
    v = g_u @ jnp.array([1.0, 0.0])
    assert v[1] > 0.02 * v[0] > 0
    # mirrored offset → mirrored velocity
    g_m, _ = _g_true(p, x_r * jnp.array([1.0, -1.0]))
    np.testing.assert_allclose(g_m @ jnp.array([1.0, 0.0]), v * jnp.array([1.0, -1.0]), rtol=1e-12)


def test_tables_match_direct_solve(x64):
    """Linear interpolation on 257 nodes in 1/s: relative error < 2e-3 for s ≤ 10 and an
    absolute error < 1e-4 of the largest gain everywhere (far away N_u → 0)."""
    p = _params(jnp.float64)
    tb = _prepare(p, n=257, dtype=jnp.float64)
    ang = np.random.default_rng(0).uniform(0, 2 * np.pi, 41)
    s = np.concatenate([np.linspace(1.0, 10.0, 37), [15.0, 40.0, 100.0, 1000.0]])
    x_r = jnp.asarray(10.0 * s[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
    gd = jnp.stack(jax.jit(jax.vmap(lambda x: jnp.stack(P.g_true(p, x))))(x_r))
    gt = jnp.stack(jax.jit(jax.vmap(lambda x: jnp.stack(P.g_true(tb, x))))(x_r))
    err = np.asarray(jnp.abs(gd - gt).max(axis=(2, 3)))
    scale = np.asarray(jnp.abs(gd).max(axis=(2, 3)))
    near = s <= 10.0
    assert (err[near] / scale[near]).max() < 2e-3
    assert err.max() < 1e-4 * scale.max()


def test_rotation_equivariance(x64):
    p = _params(jnp.float64)
    tb = _prepare(p, n=65, dtype=jnp.float64)
    x = jnp.array([21.0, 13.0])
    q = geometry.rotation(0.77)
    for src in (p, tb):
        g0, g1 = _g_true(src, x)
        h0, h1 = _g_true(src, q @ x)
        np.testing.assert_allclose(h0, q @ g0 @ q.T, atol=1e-12)
        np.testing.assert_allclose(h1, q @ g1 @ q.T, atol=1e-12)


def test_quasi_static_exactly_linear_in_u(x64):
    p = _params(jnp.float64, temperature=0.0, steric_force=0.0)
    plant = P.QuasiStaticPlant(substeps=1)
    tb = jax.jit(plant.prepare)(p)
    st = plant.init(tb, jnp.zeros(2), jnp.array([22.0, 9.0]))
    x_r = st.x_u - st.x_a
    g_u, g_r = _g_true(tb, x_r)
    for u in (jnp.array([1.0, 0.5]), jnp.array([-2.0, 3.0])):
        new, _ = plant.step(tb, st, u, 0.01, jr.key(0))
        np.testing.assert_allclose((new.x_u - st.x_u) / 0.01, g_u @ u, rtol=1e-12, atol=1e-11)
        dxr = (new.x_u - new.x_a) - x_r
        # ~20 µm positions carry ~5e-15 µm of round-off into the differences
        np.testing.assert_allclose(dxr / 0.01, g_r @ u, rtol=1e-12, atol=1e-11)


# ---------------------------------------------------------------------------- step-out


def test_step_out_mean_rotation_follows_adler():
    """Lone robot (object far), T = 0: mean rotation rate ⟨Ω⟩ = ω below ω_so and
    ω − √(ω² − ω_so²) above; the translation speed follows ⟨Ω⟩ (U ∝ torque)."""
    p = _params(jnp.float32, temperature=0.0)
    fp = P.FullPlant(substeps=4)
    w_so = float(P.step_out_frequency(p))
    ratios = np.array([0.5, 0.9, 1.3, 2.0])
    duration, dt = 20.0, 0.25  # dt·ω_so ≈ 8: far beyond an explicit integrator's limit
    n = int(duration / dt)
    st0 = fp.init(p, jnp.zeros(2), jnp.array([1.0e5, 0.0]))

    def run(w):
        def body(st, k):
            st, info = fp.advance(p, st, jnp.stack([w, 0.0]), dt, k)
            return st, info.omega_rot

        st, rates = jax.lax.scan(body, st0, jr.split(jr.key(0), n))
        return jnp.mean(rates), st.x_a[0] / duration

    w = jnp.asarray(ratios * w_so, jnp.float32)
    mean_rate, speed = (np.asarray(x) for x in jax.jit(jax.vmap(run))(w))
    w = np.asarray(w)
    expect = np.where(w < w_so, w, w - np.sqrt(np.maximum(w * w - w_so * w_so, 0.0)))
    # a window of L seconds resolves the slip phase to 2π/L
    assert np.all(np.abs(mean_rate - expect) <= 2 * np.pi / duration + 1e-3 * w)
    assert expect[-1] < 0.3 * w[-1]  # the asynchronous cases really slow down
    mu_rot, _, _ = P._lone_robot(p, jnp.float32)
    _, _, _, _, c = self_mobility_wall(p.h_a, p.radius, p.eta)
    v_sync = float(c / mu_rot) * w  # U = c τ, Ω = μ τ
    np.testing.assert_allclose(
        speed, v_sync * expect / w, rtol=0.02 + 2 * np.pi / duration / w.min()
    )


# ---------------------------------------------------------------------------- Brownian


@pytest.mark.parametrize("kind", ["full", "quasi_static"])
def test_brownian_msd_lone_sphere(kind):
    """MSD per horizontal axis of the (lone, force-free) object = 2 D∥ t with
    D∥ = k_BT μ∥(h_u); n samples of Δx² have relative standard error √(2/n)."""
    p = _params(jnp.float32)
    plant = P.make_plant(P.PlantConfig(kind=kind, substeps=2))
    prepared = jax.jit(plant.prepare)(p)
    n_traj, n_steps, dt = 2048, 6, 0.05
    x_u0 = jnp.array([1.0e5, 0.0])

    def one(key):
        st = plant.init(prepared, jnp.zeros(2), x_u0)

        def body(st, k):
            return plant.advance(prepared, st, jnp.zeros(2), dt, k)[0], None

        st, _ = jax.lax.scan(body, st, jr.split(key, n_steps))
        return st.x_u - x_u0

    d = np.asarray(jax.jit(jax.vmap(one))(jr.split(jr.key(1), n_traj)), np.float64)
    t = n_steps * dt
    mu_par, *_ = self_mobility_wall(p.h_u, p.radius, p.eta)
    d_par = float(p.kT * mu_par)
    est = np.mean(d**2) / (2 * t)  # pools both axes: n = 2 n_traj samples
    tol = 4 * np.sqrt(2 / (2 * n_traj))
    assert abs(est / d_par - 1) < tol, (est, d_par)
    d_bulk = float(p.kT / (6 * np.pi * p.eta * p.radius))
    assert abs(est / d_bulk - 1) > 2 * tol  # the wall correction is resolved
    assert abs(np.mean(d[:, 0])) < 4 * np.sqrt(2 * d_par * t / n_traj)  # no drift


def test_gravitational_length_is_nanometres():
    """Why the heights are effective: settled beads would sit ~1 nm from the wall."""
    w_a, w_u, l_a, l_u = P.gravitational_lengths(P.PlantParams())
    assert 4.0 < float(w_u) < 6.0 and float(w_a) > float(w_u)
    assert float(l_u) < 0.002 and float(l_a) < float(l_u)


# ---------------------------------------------------------------------------- contact


@pytest.mark.parametrize("kind", ["full", "quasi_static"])
def test_contact_sets_flag_and_bodies_move_together(kind):
    """The robot rolls away from a close object (s < s*): the object is dragged faster
    than the robot rolls, reaches the adhesion gap, and from then on they move as one."""
    p = _params(jnp.float32, temperature=0.0)
    plant = P.make_plant(P.PlantConfig(kind=kind, substeps=4))
    prepared = jax.jit(plant.prepare)(p)
    u = jnp.array([-2 * np.pi, 0.0])  # rolling towards −x, object at +x
    st = plant.init(prepared, jnp.zeros(2), jnp.array([12.0, 0.0]))
    st = st._replace(phi=jnp.arcsin(jnp.float32(2 * np.pi) / P.step_out_frequency(p)))
    adv = jax.jit(lambda st, k: plant.advance(prepared, st, u, 0.5, k)[0])
    contact_at = None
    for i in range(120):
        st = adv(st, jr.key(i))
        if bool(st.contact) and contact_at is None:
            contact_at = i
            x_r_c, x_a_c = st.x_u - st.x_a, st.x_a
    assert contact_at is not None
    gap = float(geometry.safe_norm(x_r_c)) - 2 * float(p.radius)
    assert -1e-4 <= gap < float(p.contact_gap)
    # afterwards: x_r frozen, both keep moving (together)
    u2 = jnp.array([0.0, 3.0])
    adv2 = jax.jit(lambda st, k: plant.advance(prepared, st, u2, 0.5, k)[0])
    for i in range(10):
        st = adv2(st, jr.key(100 + i))
    np.testing.assert_allclose(st.x_u - st.x_a, x_r_c, atol=1e-4)
    assert float(geometry.safe_norm(st.x_a - x_a_c)) > 0.1
    assert bool(st.contact)


# ---------------------------------------------------------------------------- transforms


@pytest.mark.parametrize("kind", ["full", "quasi_static"])
def test_jit_equals_nojit_and_vmap_equals_loop(kind):
    p = _params(jnp.float32)
    plant = P.make_plant(P.PlantConfig(kind=kind, substeps=2))
    prepared = jax.jit(plant.prepare)(p)
    st = plant.init(prepared, jnp.zeros(2), jnp.array([24.0, 7.0]))
    u = jnp.array([2.0, 1.0])
    f = lambda st, k: plant.advance(prepared, st, u, 1 / 30, k)  # noqa: E731
    keys = jr.split(jr.key(3), 3)
    batched = jax.jit(jax.vmap(f, (None, 0)))(st, keys)
    leaves = lambda t: [np.asarray(x, float) for x in jax.tree_util.tree_leaves(t)]  # noqa: E731
    for i in range(3):
        jitted = jax.jit(f)(st, keys[i])
        row = jax.tree_util.tree_map(lambda x, i=i: x[i], batched)
        for b, c in zip(leaves(jitted), leaves(row), strict=True):
            np.testing.assert_allclose(b, c, rtol=2e-5, atol=1e-5)
    if kind == "full":
        return  # op-by-op evaluation of the full plant takes minutes; hydro is checked eagerly
    xi = jr.normal(keys[0], (plant.n_noise,))
    g = lambda st: plant.step_with_noise(prepared, st, u, 1 / 60, xi)  # noqa: E731
    with jax.disable_jit():
        ref = g(st)
    for a, b in zip(leaves(ref), leaves(jax.jit(g)(st)), strict=True):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-5)


def test_vmap_over_params_sweeps_standoff():
    """PlantParams is a pytree: vmapping the tables over heights is one compile and the
    standoff grows with the height, as the direct solves say."""
    hs = jnp.array([6.5, 7.5, 8.5])
    ps = jax.vmap(lambda h: eqx.tree_at(lambda q: q.h_a, _params(jnp.float32), h))(hs)
    ps = eqx.tree_at(lambda q: q.h_u, ps, hs)
    tbs = jax.jit(jax.vmap(lambda q: P.prepare_tables(q, n=129, dtype=jnp.float32)))(ps)
    s_star = [float(_standoff(jax.tree_util.tree_map(lambda x, i=i: x[i], tbs))) for i in range(3)]
    assert s_star[0] < s_star[1] < s_star[2]


@pytest.mark.parametrize("dt", [jnp.float32, jnp.float64])
def test_dtype_respected(x64, dt):
    p = _params(dt)
    plant = P.QuasiStaticPlant(table_size=33)
    tb = jax.jit(plant.prepare)(p)
    assert tb.table.dtype == dt
    st = plant.init(tb, jnp.zeros(2, dt), jnp.array([20.0, 0.0], dt))
    new, info = jax.jit(plant.advance)(tb, st, jnp.array([1.0, 0.0], dt), 0.1, jr.key(0))
    assert new.x_u.dtype == dt and info.s.dtype == dt


# ---------------------------------------------------------------------------- config


def test_config_roundtrip_and_params():
    cfg = P.PlantConfig(kind="full", h_a_um=8.0)
    assert config.loads(config.dumps(cfg), P.PlantConfig) == cfg
    p = P.params_from_config(cfg)
    np.testing.assert_allclose(float(p.eta), 0.89e-3, rtol=1e-6)
    np.testing.assert_allclose(float(p.moment), 10.0, rtol=1e-6)
    np.testing.assert_allclose(float(p.h_a), 8.0)
    assert isinstance(P.make_plant(cfg), P.FullPlant)
    assert isinstance(P.make_plant(P.PlantConfig()), P.QuasiStaticPlant)


@pytest.mark.parametrize(
    "text,field",
    [
        ("radius_um = -1.0", "plant.radius_um"),
        ("h_a_um = 4.0", "plant.h_a_um"),
        ("substeps = 0", "plant.substeps"),
        ('kind = "implicit"', "plant.kind"),
        ("temperature_k = -3.0", "plant.temperature_k"),
    ],
)
def test_config_rejects_bad_values(text, field):
    with pytest.raises(config.ConfigError, match=field.split(".")[1]):
        config.loads(f"[plant]\n{text}\n", _Wrap)


import dataclasses  # noqa: E402


@dataclasses.dataclass(frozen=True)
class _Wrap:
    plant: P.PlantConfig = P.PlantConfig()
