"""Closed-loop rollout: record decimation, monitors, vmap = loop, jit = no-jit, gradients
at T = 0."""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from jaxpush import geometry
from jaxpush._types import Observation, Reference
from jaxpush.sim import camera as cam
from jaxpush.sim import plant as P
from jaxpush.sim.rollout import Episode, rollout


class ErrorMonitor(eqx.Module):
    """Test monitor: sum and max of ‖x_u − x_ref‖ and the smallest s over the periods."""

    def init(self, step):
        z = jnp.zeros((), step.x_u.dtype)
        return (z, z, jnp.asarray(jnp.inf, step.x_u.dtype))

    def update(self, m, step):
        e = geometry.safe_norm(step.x_u - step.ref.x_ref)
        return (m[0] + e, jnp.maximum(m[1], e), jnp.minimum(m[2], jnp.minimum(step.s, step.s_end)))

    def finish(self, m, final):
        return {"err_sum": m[0], "err_max": m[1], "s_min": m[2], "contact": final.contact}


class TowardsTarget(eqx.Module):
    """Tiny test policy: roll towards x_des at ω = gain·distance (capped), count calls."""

    gain: jax.Array
    omega_max: jax.Array

    def __call__(self, state, obs: Observation, ref: Reference):
        d = ref.x_des - obs.x_u
        w = jnp.minimum(self.gain * geometry.safe_norm(d), self.omega_max)
        u = jnp.where(obs.valid, w * geometry.unit(d), 0.0)
        return u, state + 1, {"w": w}


def _setup(
    dtype=jnp.float32, T=24, temperature=298.0, noise=0.5, dropout=0.05, kind="quasi_static"
):
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), P.PlantParams())
    p = eqx.tree_at(lambda q: q.temperature, p, jnp.asarray(temperature, dtype))
    plant = P.make_plant(P.PlantConfig(kind=kind, substeps=2, table_size=65))
    camera = cam.CameraParams(
        frame_rate=jnp.asarray(2.0, dtype),
        noise_px=jnp.asarray(noise, dtype),
        dropout=jnp.asarray(dropout, dtype),
        latency_frames=1,
    )
    x_des = jnp.stack([30.0 + jnp.arange(T, dtype=dtype), 5.0 * jnp.ones(T, dtype)], 1)
    refs = Reference(x_des=x_des, v_des=jnp.zeros_like(x_des), x_ref=x_des - 1.0)
    policy = TowardsTarget(gain=jnp.asarray(0.5, dtype), omega_max=jnp.asarray(2 * np.pi, dtype))
    st0 = plant.init(p, jnp.zeros(2, dtype), jnp.array([25.0, 0.0], dtype))
    return p, plant, camera, refs, policy, st0


_prepare = eqx.filter_jit(lambda plant, p: plant.prepare(p))  # the plant is static


@pytest.fixture(scope="module")
def qs():
    p, plant, camera, refs, policy, st0 = _setup()
    return _prepare(plant, p), plant, camera, refs, policy, st0


_TRACES = []  # the `every` of every trace of _run (counts compilations of _jrun)


def _run(qs, key, every=1, refs=None):
    _TRACES.append(every)
    tb, plant, camera, refs0, policy, st0 = qs
    refs = refs0 if refs is None else refs
    ep = Episode(policy, jnp.int32(0), tb, camera, refs, st0, key)
    return rollout(plant, ep, monitor=ErrorMonitor(), every=every)


_jrun = eqx.filter_jit(_run)


@eqx.filter_jit
def _jbatch(qs, tables, keys):
    """Metrics-only rollouts vmapped over (prepared plant, key): seeds and plant
    parameters share this one program."""
    return jax.vmap(lambda tb, k: _run((tb,) + tuple(qs[1:]), k, every=0))(tables, keys)


def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def test_full_record_and_monitor(qs):
    res = _jrun(qs, jr.key(0))
    T = qs[3].x_des.shape[0]
    assert res.traj.x_u.shape == (T, 2) and res.traj.obs.valid.shape == (T,)
    assert int(res.policy_state) == T
    err = np.linalg.norm(np.asarray(res.traj.x_u - res.traj.ref.x_ref), axis=1)
    np.testing.assert_allclose(res.monitor["err_sum"], err.sum(), rtol=1e-5)
    np.testing.assert_allclose(res.monitor["err_max"], err.max(), rtol=1e-6)
    s = np.concatenate([np.asarray(res.traj.s), np.asarray(res.traj.s_end)])
    np.testing.assert_allclose(res.monitor["s_min"], s.min(), rtol=1e-6)
    # each period's end is the next period's start
    np.testing.assert_allclose(res.traj.x_u_end[:-1], res.traj.x_u[1:], rtol=1e-6)
    np.testing.assert_allclose(res.traj.x_u_end[-1], res.state.x_u, rtol=1e-6)
    # the object was pushed: it moved towards the targets
    assert float(res.state.x_u[0]) > float(qs[5].x_u[0]) + 0.5
    # latency: each obs is the frame captured one period earlier
    np.testing.assert_allclose(res.traj.obs.t[1:], res.traj.frame.t[:-1], rtol=1e-6)
    np.testing.assert_allclose(res.traj.obs.x_u[1:], res.traj.frame.x_u[:-1], rtol=1e-6)


@pytest.mark.parametrize("every", [0, 4])
def test_records_agree_with_full(qs, every):
    full = _jrun(qs, jr.key(1))
    other = _jrun(qs, jr.key(1), every=every)
    for a, b in zip(
        jax.tree_util.tree_leaves(full.monitor),
        jax.tree_util.tree_leaves(other.monitor),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-5)
    np.testing.assert_allclose(full.state.x_u, other.state.x_u, rtol=1e-6)
    if every == 0:
        assert other.traj is None
    else:
        np.testing.assert_allclose(other.traj.x_u, full.traj.x_u[3::4], rtol=1e-6)


def test_bad_record(qs):
    with pytest.raises(ValueError, match="every"):
        _run(qs, jr.key(0), every=5)  # 24 not divisible by 5
    with pytest.raises(ValueError, match="every"):
        _run(qs, jr.key(0), every=-1)


def test_vmap_over_seeds_equals_loop_and_no_retrace(qs):
    keys = jr.split(jr.key(5), 3)
    batched = _jbatch(qs, _stack([qs[0]] * 3), keys)
    for i in range(3):
        one = _jrun(qs, keys[i], every=0)
        if i == 0:
            n0 = _TRACES.count(0)
        np.testing.assert_allclose(one.state.x_u, batched.state.x_u[i], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(one.monitor["err_sum"], batched.monitor["err_sum"][i], rtol=1e-5)
    assert _TRACES.count(0) == n0  # the second and third calls did not retrace
    # different seeds really differ (Brownian motion + camera noise)
    assert float(jnp.abs(batched.state.x_u[0] - batched.state.x_u[1]).max()) > 1e-3


@pytest.mark.slow
def test_jit_equals_nojit(qs):
    refs = jax.tree_util.tree_map(lambda x: x[:2], qs[3])
    f = lambda key: _run(qs, key, refs=refs)  # noqa: E731
    jitted = jax.jit(f)(jr.key(2))
    with jax.disable_jit():
        ref = f(jr.key(2))
    np.testing.assert_allclose(ref.traj.x_u, jitted.traj.x_u, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ref.traj.u, jitted.traj.u, rtol=1e-5, atol=1e-5)


def test_vmap_over_plant_params(qs):
    """Plant parameters batch like seeds: three viscosities, one key."""
    p, plant = _setup()[:2]
    tables = [_prepare(plant, eqx.tree_at(lambda q: q.eta, p, p.eta * f)) for f in (1.0, 1.3, 1.6)]
    keys = jnp.stack([jr.key(0)] * 3)
    batched = _jbatch(qs, _stack(tables), keys)
    for i, tb in enumerate(tables):
        one = _jrun((tb,) + tuple(qs[1:]), keys[i], every=0)
        np.testing.assert_allclose(batched.state.x_u[i], one.state.x_u, rtol=1e-5, atol=1e-5)
    assert float(jnp.abs(batched.state.x_u[0] - batched.state.x_u[1]).max()) > 1e-3


@pytest.mark.slow
def test_gradient_through_prepared_rollout_matches_finite_differences(qs, x64):
    """T = 0 closed loop: d/d(policy gain) and d/d(scale of the plant's tabulated gains)
    of a loss of the final state and the mean error, against central differences (the
    rollout alone; the chain through ``prepare`` is the slow test below)."""
    _, plant, camera, refs, policy, st0 = _setup(
        jnp.float64, T=6, temperature=0.0, noise=0.0, dropout=0.0
    )
    st0 = st0._replace(x_u=jnp.array([22.0, 4.0]))
    # The module's tables at T = 0 (diffusivities are k_BT μ), in float64.
    tb = eqx.tree_at(
        lambda t: (t.d_a, t.d_u, t.params.temperature),
        qs[0],
        (jnp.float32(0), jnp.float32(0), jnp.float32(0)),
    )
    tb = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), tb)

    def loss(scale, gain):
        q = eqx.tree_at(lambda t: t.table, tb, tb.table * scale)
        pol = eqx.tree_at(lambda m: m.gain, policy, gain)
        ep = Episode(pol, jnp.int32(0), q, camera, refs, st0, jr.key(0))
        res = rollout(plant, ep, monitor=ErrorMonitor(), every=0)
        return jnp.sum(res.state.x_u) + jnp.sum(res.state.x_a) + res.monitor["err_sum"]

    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    args = (jnp.asarray(1.0), jnp.asarray(0.5))
    val, grads = vg(*args)
    assert np.isfinite(float(val))
    for i, eps in enumerate([1e-6, 1e-6]):
        up, dn = list(args), list(args)
        up[i], dn[i] = up[i] + eps, dn[i] - eps
        fd = (vg(*up)[0] - vg(*dn)[0]) / (2 * eps)
        np.testing.assert_allclose(float(grads[i]), float(fd), rtol=1e-5, atol=1e-8)
        assert abs(float(grads[i])) > 1e-3  # both matter


@pytest.mark.slow  # through prepare_tables: ~10 s of compile; full plant: ~2.5 min
@pytest.mark.parametrize("kind", ["quasi_static", "full"])
def test_gradient_of_deterministic_rollout_matches_finite_differences(x64, kind):
    T = 6 if kind == "quasi_static" else 3
    p, plant, camera, refs, policy, st0 = _setup(
        jnp.float64, T=T, temperature=0.0, noise=0.0, dropout=0.0, kind=kind
    )
    st0 = st0._replace(x_u=jnp.array([22.0, 4.0]))

    def loss(gap, moment, gain):
        q = eqx.tree_at(lambda q: (q.gap, q.moment), p, (gap, moment))
        pol = eqx.tree_at(lambda m: m.gain, policy, gain)
        ep = Episode(pol, jnp.int32(0), q, camera, refs, st0, jr.key(0))
        res = rollout(plant, ep, monitor=ErrorMonitor(), every=0)
        return jnp.sum(res.state.x_u) + jnp.sum(res.state.x_a) + res.monitor["err_sum"]

    args = (
        jnp.asarray(0.05),
        jnp.asarray(10.0 if kind == "quasi_static" else 2.0),
        jnp.asarray(0.5),
    )
    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))  # one compile: FD reuses it
    val, grads = vg(*args)
    assert np.isfinite(float(val))
    f = lambda *a: vg(*a)[0]  # noqa: E731
    for i, eps in enumerate([1e-5, 1e-5, 1e-6]):
        up = list(args)
        dn = list(args)
        up[i] = up[i] + eps
        dn[i] = dn[i] - eps
        fd = (f(*up) - f(*dn)) / (2 * eps)
        np.testing.assert_allclose(float(grads[i]), float(fd), rtol=1e-5, atol=1e-8)
    assert abs(float(grads[0])) > 1e-4  # the gap matters
    if kind == "full":
        assert abs(float(grads[1])) > 1e-6  # the moment matters (lag transient, near step-out)


def test_an_episode_padded_past_its_length_holds_after_it(qs):
    # n_periods = 10 of 24 periods: the state, the policy state and the monitor are those
    # of the 10-period episode (period k's random numbers do not depend on T)
    tb, plant, camera, refs, policy, st0 = qs
    short = jax.tree_util.tree_map(lambda x: x[:10], refs)
    key = jr.key(7)
    a = _jrun(qs, key, every=0, refs=short)
    padded = Episode(policy, jnp.int32(0), tb, camera, refs, st0, key, jnp.int32(10))
    b = eqx.filter_jit(rollout)(plant, padded, ErrorMonitor(), 0)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(b.policy_state) == 10
    c = _jrun(qs, key, every=0)  # all 24 periods (the program of the vmap test)
    assert float(jnp.abs(c.state.x_u - b.state.x_u).max()) > 1e-3  # the rest would move it


def test_carries_tied_to_the_key_keep_their_bits_and_batch_like_it():
    from jaxpush.sim.rollout import _tied_to

    tree = {
        "f": jnp.array([-0.0, 0.0, jnp.nan, -jnp.inf, 1.5], jnp.float32),
        "i": jnp.array([3, -7], jnp.int32),
        "b": jnp.array(True),
    }
    keys = jr.split(jr.key(0), 3)
    out = jax.vmap(lambda k: _tied_to(tree, k))(keys)
    for name, x in tree.items():
        assert out[name].shape == (3,) + x.shape and out[name].dtype == x.dtype
        for lane in np.asarray(out[name]):
            assert np.asarray(lane).tobytes() == np.asarray(x).tobytes()  # bits: -0.0, NaN
    # the scan's batching rule sees every carry batched at once: one pass over the body
    from jax._src.interpreters import batching

    batch_jaxpr, passes = batching.batch_jaxpr, []

    def counting(*a, **kw):
        passes.append(1)
        return batch_jaxpr(*a, **kw)

    def episode_like(key, tie):
        c0 = (jnp.zeros(()), jnp.zeros(()), jnp.zeros(()))
        c0 = _tied_to(c0, key) if tie else c0

        def body(c, x):  # batched-ness reaches one more carry per pass: three waves
            return (c[1] + x, c[2] + x, jr.normal(key) + x), None

        return jax.lax.scan(body, c0, jnp.arange(4.0))[0]

    batching.batch_jaxpr = counting
    try:
        for tie, expect in ((False, 4), (True, 1)):
            passes.clear()
            jax.make_jaxpr(jax.vmap(lambda k, tie=tie: episode_like(k, tie)))(keys)
            assert len(passes) == expect, (tie, len(passes))
    finally:
        batching.batch_jaxpr = batch_jaxpr


_POLICY_TRACES = []


class CountingPolicy(eqx.Module):
    """TowardsTarget that counts how often its Python code runs (traces)."""

    inner: TowardsTarget

    def __call__(self, state, obs, ref):
        _POLICY_TRACES.append(1)
        return self.inner(state, obs, ref)


@pytest.mark.parametrize(
    "every", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(4, marks=pytest.mark.slow)]
)
def test_with_a_monitor_the_period_is_traced_once(qs, every):
    # The monitor's init needs the first period's shapes; the scan body replays that trace.
    # every = 0 is the tracking programs' case; 1 and 4 (two compiles each, ~7 s) are slow.
    def run(qs, key, monitor):
        tb, plant, camera, refs, policy, st0 = qs
        ep = Episode(CountingPolicy(policy), jnp.int32(0), tb, camera, refs, st0, key)
        return rollout(plant, ep, monitor=monitor, every=every)

    _POLICY_TRACES.clear()
    jax.make_jaxpr(lambda key: run(qs, key, ErrorMonitor()))(jr.key(3))
    assert len(_POLICY_TRACES) == 1
    # the replayed period computes what the period traced from Python (no monitor) does
    replayed = eqx.filter_jit(run)(qs, jr.key(3), ErrorMonitor())
    traced = eqx.filter_jit(run)(qs, jr.key(3), None)
    for name in ("state", "policy_state", "traj"):
        a, b = getattr(traced, name), getattr(replayed, name)
        assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            assert np.asarray(x).tobytes() == np.asarray(y).tobytes(), name
