"""Plants on the rpb_effective model (the earlier physics, kept for comparison): standoff,
curved motion, step-out, Brownian MSD, adhesion, jit/vmap; and what both models share:
Adler lag dynamics, config, dtypes. The lubricated default is tested in
test_plant_lubricated.py and test_rolling.py.

Compiling the full plant's period costs seconds, so the module compiles each plant's
``advance`` twice in float32 (one instance, and a batch of B) with every argument traced,
and the tests share those programs (fixtures ``full`` and ``qs``).
"""

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from jaxpush import config, geometry
from jaxpush.sim import mobility
from jaxpush.sim import plant as P
from jaxpush.sim.hydro import self_mobility_wall

_gains = jax.jit(P.local_gains)
_g_true = jax.jit(P.g_true)
_standoff = jax.jit(P.standoff)
_prepare = jax.jit(P.prepare_tables, static_argnames=("n", "dtype"))

B = 64  # batch of every vmapped advance in this module (one compile per plant)
F32 = jnp.float32


def _params(dtype, hydro="rpb_effective", **kw):
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), P.PlantParams(hydro=hydro))
    for k, v in kw.items():
        p = eqx.tree_at(lambda q, k=k: getattr(q, k), p, jnp.asarray(v, dtype))
    return p


class Compiled(NamedTuple):
    plant: P.AbstractPlant
    prepare: object  # PlantParams → what ``advance`` takes
    one: object  # jit(advance)(prepared, state, u, dt, key)
    batch: object  # jit(vmap(advance)) over (state, u, key), batch B


def _compile(plant, prepare):
    """``one`` compiles on its first call only: the default run uses the full plant's
    batch alone (the full plant's vmap = loop check is marked slow)."""
    return Compiled(
        plant,
        prepare,
        jax.jit(plant.advance),
        jax.jit(jax.vmap(plant.advance, in_axes=(None, 0, 0, None, 0))),
    )


@pytest.fixture(scope="module")
def full():
    plant = P.FullPlant(substeps=2)
    return _compile(plant, jax.jit(plant.prepare))  # lubricated: the mobility table


@pytest.fixture(scope="module")
def qs():
    return _compile(P.QuasiStaticPlant(substeps=2), lambda p: _prepare(p, n=257, dtype=F32))


@pytest.fixture
def compiled(request):
    return request.getfixturevalue({"full": "full", "quasi_static": "qs"}[request.param])


def _batch_state(plant, prepared, x_a, x_u, phi=0.0):
    """B initial states (x_a, x_u of shape (B, 2))."""
    return jax.vmap(lambda a, u: plant.init(prepared, a, u, phi))(
        jnp.asarray(x_a, F32), jnp.asarray(x_u, F32)
    )


def _tile(x):
    return jnp.broadcast_to(jnp.asarray(x, F32), (B,) + jnp.shape(x))


def _tile_tree(tree):
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), tree)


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


def test_pushing_converges_to_standoff(qs):
    """Simulated: pushing along the line of centres from B starting distances on either
    side of s* (1.4 … 6) ends at s* of the tabulated dynamics."""
    p = _params(F32, temperature=0.0)
    tb = qs.prepare(p)
    s_star = float(_standoff(tb))
    s0 = np.linspace(1.4, 6.0, B)
    st = _batch_state(qs.plant, tb, np.zeros((B, 2)), np.stack([10.0 * s0, 0 * s0], 1))
    u = _tile(jnp.array([2 * np.pi, 0.0]))
    for k in jr.split(jr.key(0), (600, B)):
        st, _ = qs.batch(tb, st, u, F32(1.0), k)
    s_end = np.asarray(geometry.safe_norm(st.x_u - st.x_a)) / 10.0
    assert np.abs(s_end - s_star).max() < 0.02, (s_end, s_star)
    assert not np.any(np.asarray(st.contact))


def test_full_plant_matches_quasi_static_below_step_out(full):
    """In steady synchronous rolling the full plant moves like g_true (free Ω components
    other than about n̂ make a small difference only near contact). The objects start at
    the origin so float32 resolves their 1e-3 s displacements to ~1e-7."""
    p = _params(F32, temperature=0.0)
    u = _tile(jnp.array([3.0, 0.0]))
    phi0 = jnp.arcsin(3.0 / P.step_out_frequency(p))
    cases = [(1.5, 0.02), (2.85, 1e-3), (5.0, 1e-3)]
    s = np.array([c[0] for c in cases] + [cases[-1][0]] * (B - len(cases)))
    x_r = 10.0 * s[:, None] * np.array([np.cos(0.4), np.sin(0.4)])
    st0 = _batch_state(full.plant, p, -x_r, np.zeros((B, 2)), phi0)
    dt = F32(1e-3)
    st1, _ = full.batch(p, st0, u, dt, jr.split(jr.key(0), B))
    st2, _ = full.batch(p, st1, u, dt, jr.split(jr.key(1), B))
    v_u = np.asarray((st2.x_u - st1.x_u) / dt)
    for i, (_, tol) in enumerate(cases):
        g_u, _ = _g_true(p, jnp.asarray(x_r[i], F32))
        want = np.asarray(g_u @ u[i])
        np.testing.assert_allclose(v_u[i], want, rtol=tol, atol=tol * np.abs(want).max())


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
    tb = _prepare(p, n=257, dtype=jnp.float64)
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
    tb = _prepare(p, n=257, dtype=jnp.float64)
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


@pytest.mark.slow
def test_step_out_mean_rotation_follows_adler(full):
    """Lone robot (object far), T = 0, B frequencies ω/ω_so ∈ [0.2, 2.6]: mean rotation
    rate ⟨Ω⟩ = ω below ω_so and ω − √(ω² − ω_so²) above. Over a window L the phase Φ is
    within one slip (2π) of its asymptotic advance, so |⟨Ω⟩_L − ⟨Ω⟩| ≤ 2π/L. The
    translation is c τ and the rotation μ τ for the same torque: speed = (c/μ) ⟨Ω⟩_L."""
    p = _params(F32, temperature=0.0)
    w_so = float(P.step_out_frequency(p))
    ratios = np.linspace(0.2, 2.6, B)
    duration, dt = 20.0, 0.25  # dt·ω_so ≈ 8: far beyond an explicit integrator's limit
    n = int(duration / dt)
    st = _batch_state(full.plant, p, np.zeros((B, 2)), np.tile([1.0e5, 0.0], (B, 1)))
    w = jnp.asarray(ratios * w_so, F32)
    u = jnp.stack([w, jnp.zeros_like(w)], 1)
    rot = np.zeros(B)
    for k in jr.split(jr.key(0), (n, B)):
        st, info = full.batch(p, st, u, F32(dt), k)
        rot += np.asarray(info.omega_rot, np.float64)
    mean_rate, speed = rot / n, np.asarray(st.x_a[:, 0], np.float64) / duration
    w = np.asarray(w, np.float64)
    expect = np.where(w < w_so, w, w - np.sqrt(np.maximum(w * w - w_so * w_so, 0.0)))
    assert np.all(np.abs(mean_rate - expect) <= 2 * np.pi / duration + 1e-3 * w)
    assert expect[-1] < 0.3 * w[-1]  # the asynchronous cases really slow down
    mu_rot, _, _ = mobility.rpb_lone_robot(p, F32)
    _, _, _, _, c = self_mobility_wall(p.h_a, p.radius, p.eta)
    # float32 sums of 2n sub-step displacements: relative round-off ≲ 2n · 6e-8
    np.testing.assert_allclose(speed, float(c / mu_rot) * mean_rate, rtol=1e-4)


# ---------------------------------------------------------------------------- Brownian


@pytest.mark.parametrize("compiled", ["full", "quasi_static"], indirect=True)
def test_brownian_msd_lone_sphere(compiled):
    """Per-period displacements of the lone, force-free object (robot 1e5 µm away) are
    independent N(0, 2 D∥ Δt) per axis, D∥ = k_BT μ∥(h_u); n samples of Δx² estimate
    2 D∥ Δt with relative standard error √(2/n)."""
    p = _params(F32)
    prepared = compiled.prepare(p)
    n_steps, dt = 32, 0.05
    st = _batch_state(compiled.plant, prepared, np.tile([-1.0e5, 0.0], (B, 1)), np.zeros((B, 2)))
    u = jnp.zeros((B, 2), F32)
    incs = []
    for k in jr.split(jr.key(1), (n_steps, B)):
        new, _ = compiled.batch(prepared, st, u, F32(dt), k)
        incs.append(np.asarray(new.x_u, np.float64) - np.asarray(st.x_u, np.float64))
        st = new
    d = np.stack(incs)  # (n_steps, B, 2)
    mu_par, *_ = self_mobility_wall(p.h_u, p.radius, p.eta)
    d_par = float(p.kT * mu_par)
    n = d.size
    est = np.mean(d**2) / (2 * dt)
    tol = 4 * np.sqrt(2 / n)
    assert abs(est / d_par - 1) < tol, (est, d_par)
    d_bulk = float(p.kT / (6 * np.pi * p.eta * p.radius))
    assert abs(est / d_bulk - 1) > 2 * tol  # the wall correction is resolved
    assert abs(np.mean(d[..., 0])) < 4 * np.sqrt(2 * d_par * dt / (n // 2))  # no drift


def test_gravitational_length_is_nanometres():
    """Settled beads would sit ~1 nm from the wall: the gap (tens of nm) is set by the
    double layer, not by gravity, and RPB at such a gap is meaningless (hence the
    effective heights of rpb_effective)."""
    w_a, w_u, l_a, l_u = P.gravitational_lengths(P.PlantParams())
    assert 4.0 < float(w_u) < 6.0 and float(w_a) > float(w_u)
    assert float(l_u) < 0.002 and float(l_a) < float(l_u)


# ---------------------------------------------------------------------------- contact


@pytest.mark.parametrize("compiled", ["full", "quasi_static"], indirect=True)
def test_contact_sets_flag_and_bodies_move_together(compiled):
    """The robot rolls away from a close object (s < s*; B starting distances 1.1 … 1.4):
    the object is dragged faster than the robot rolls, reaches the adhesion gap, and from
    then on they move as one."""
    p = _params(F32, temperature=0.0)
    plant, prepared = compiled.plant, compiled.prepare(p)
    u = _tile(jnp.array([-2 * np.pi, 0.0]))  # rolling towards −x, objects at +x
    s0 = np.linspace(1.1, 1.4, B)
    phi = jnp.arcsin(F32(2 * np.pi) / P.step_out_frequency(p))
    st = _batch_state(plant, prepared, np.zeros((B, 2)), np.stack([10 * s0, 0 * s0], 1), phi)
    at = np.full(B, -1)
    x_r_c = np.zeros((B, 2))
    x_a_c = np.zeros((B, 2))
    for i, k in enumerate(jr.split(jr.key(0), (120, B))):
        st, _ = compiled.batch(prepared, st, u, F32(0.5), k)
        c = np.asarray(st.contact) & (at < 0)
        at[c] = i
        x_r_c[c] = np.asarray(st.x_u - st.x_a)[c]
        x_a_c[c] = np.asarray(st.x_a)[c]
    assert np.all(at >= 0)
    gap = np.linalg.norm(x_r_c, axis=1) - 2 * float(p.radius)
    assert np.all((-1e-4 <= gap) & (gap < float(p.contact_gap))), gap
    # afterwards: x_r frozen, both keep moving (together)
    u2 = _tile(jnp.array([0.0, 3.0]))
    for k in jr.split(jr.key(1), (10, B)):
        st, _ = compiled.batch(prepared, st, u2, F32(0.5), k)
    np.testing.assert_allclose(np.asarray(st.x_u - st.x_a), x_r_c, atol=1e-4)
    assert np.all(np.linalg.norm(np.asarray(st.x_a) - x_a_c, axis=1) > 0.1)
    assert np.all(np.asarray(st.contact))


# ---------------------------------------------------------------------------- transforms


def _leaves(t):
    return [np.asarray(x, float) for x in jax.tree_util.tree_leaves(t)]


@pytest.mark.parametrize(
    "compiled",
    [pytest.param("full", marks=pytest.mark.slow), "quasi_static"],  # full: one more compile
    indirect=True,
)
def test_jit_equals_nojit_and_vmap_equals_loop(compiled):
    p = _params(F32)
    plant, prepared = compiled.plant, compiled.prepare(p)
    st = plant.init(prepared, jnp.zeros(2, F32), jnp.array([24.0, 7.0], F32))
    u = jnp.array([2.0, 1.0], F32)
    dt = F32(1 / 30)
    keys = jr.split(jr.key(3), B)
    batched = compiled.batch(prepared, _tile_tree(st), _tile(u), dt, keys)
    for i in range(3):
        row = jax.tree_util.tree_map(lambda x, i=i: x[i], batched)
        for b, c in zip(
            _leaves(compiled.one(prepared, st, u, dt, keys[i])), _leaves(row), strict=True
        ):
            np.testing.assert_allclose(b, c, rtol=2e-5, atol=1e-5)
    # different keys really give different Brownian increments
    assert float(jnp.abs(batched[0].x_u[0] - batched[0].x_u[1]).max()) > 1e-4
    if isinstance(plant, P.FullPlant):
        return  # op-by-op evaluation of the full plant takes minutes; hydro is checked eagerly
    with jax.disable_jit():
        ref = plant.advance(prepared, st, u, dt, keys[0])
    for a, b in zip(_leaves(ref), _leaves(compiled.one(prepared, st, u, dt, keys[0])), strict=True):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-5)


def test_vmap_over_params_sweeps_standoff():
    """PlantParams is a pytree: vmapping the tables over heights is one compile and the
    standoff grows with the height, as the direct solves say."""
    hs = jnp.array([6.5, 7.5, 8.5])
    ps = jax.vmap(lambda h: eqx.tree_at(lambda q: q.h_a, _params(F32), h))(hs)
    ps = eqx.tree_at(lambda q: q.h_u, ps, hs)
    tbs = jax.jit(jax.vmap(lambda q: P.prepare_tables(q, n=257, dtype=F32)))(ps)
    s_star = [float(_standoff(jax.tree_util.tree_map(lambda x, i=i: x[i], tbs))) for i in range(3)]
    assert s_star[0] < s_star[1] < s_star[2]


def test_dtype_respected_float32(qs):
    p = _params(F32)
    tb = qs.prepare(p)
    assert tb.table.dtype == F32
    st = qs.plant.init(tb, jnp.zeros(2, F32), jnp.array([20.0, 0.0], F32))
    new, info = qs.one(tb, st, jnp.array([1.0, 0.0], F32), 0.1, jr.key(0))
    assert new.x_u.dtype == F32 and info.s.dtype == F32


def test_dtype_respected_float64(x64):
    dt = jnp.float64
    p = _params(dt)
    plant = P.QuasiStaticPlant(substeps=1)
    tb = _prepare(p, n=257, dtype=dt)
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
    assert p.hydro == "lubricated" and cfg.hydro == "lubricated"
    assert isinstance(P.make_plant(cfg), P.FullPlant)
    assert isinstance(P.make_plant(P.PlantConfig()), P.QuasiStaticPlant)
    assert P.params_from_config(P.PlantConfig(hydro="rpb_effective")).hydro == "rpb_effective"


def test_config_and_params_declared_once(x64):
    """Every traced field of PlantParams has exactly one unit-suffixed config key, and the
    defaults agree: params_from_config(PlantConfig()) == PlantParams() leaf by leaf."""
    fields = [f for f in dataclasses.fields(P.PlantParams) if f.name != "hydro"]
    keys = {f.metadata["key"] for f in fields}
    cfg_keys = {f.name for f in dataclasses.fields(P.PlantConfig)}
    assert keys <= cfg_keys and len(keys) == len(fields)
    assert cfg_keys - keys == {"kind", "hydro", "substeps", "table_size"}
    a = P.params_from_config(P.PlantConfig(), jnp.float64)
    b = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), P.PlantParams())
    for f in fields:
        assert float(getattr(a, f.name)) == float(getattr(b, f.name)), f.name
    assert "gap_um" in (P.PlantConfig.__doc__ or "") and "friction_cap" in P.PlantConfig.__doc__


@dataclasses.dataclass(frozen=True)
class _Wrap:
    plant: P.PlantConfig = P.PlantConfig()


@pytest.mark.parametrize(
    "text,field",
    [
        ("radius_um = -1.0", "plant.radius_um"),
        ("h_a_um = 4.0", "plant.h_a_um"),
        ("substeps = 0", "plant.substeps"),
        ('kind = "implicit"', "plant.kind"),
        ('hydro = "stokes"', "plant.hydro"),
        ("temperature_k = -3.0", "plant.temperature_k"),
        ("gap_um = 0.0", "plant.gap_um"),
        ("friction = -0.1", "plant.friction"),
        ("friction_cap = -1.0", "plant.friction_cap"),
    ],
)
def test_config_rejects_bad_values(text, field):
    with pytest.raises(config.ConfigError, match=field.split(".")[1]):
        config.loads(f"[plant]\n{text}\n", _Wrap)
