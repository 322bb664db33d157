"""Offline fitting: planted recovery, gradients, jit = no-jit, vmap = loop, no retrace, I/O."""

import dataclasses
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from jaxpush import data as D
from jaxpush import fit as F
from jaxpush import io, rbf
from jaxpush import model as M
from jaxpush.config import ConfigError
from jaxpush.data import DataError

NOISE = 1.0  # µm/s per velocity component
R_SUM = 10.0  # r_a + r_u, µm


def true_model(dtype=jnp.float32):
    """A known decoupled model: smooth local gains fitted by an 8-neuron multiquadric RBF."""
    s = np.linspace(1.0, 6.5, 200)
    nu = 2.0 * np.exp(-(s - 1) / 1.2) + 0.1  # object pushed along the normal when close
    tu = 0.8 * np.exp(-(s - 1) / 0.8)
    nr = nu - 3.0 * (1 - 0.3 * np.exp(-(s - 1)))  # robot rolls at ≈ 3 µm/rad
    tr = tu - 3.0
    feats = rbf.RBF.init(8, 1.0, 6.5, "multiquadric", 1.0, dtype)
    Phi = np.asarray(jax.vmap(feats)(jnp.asarray(s, dtype)), np.float64)

    def W(*ys):
        return jnp.asarray(np.stack([np.linalg.lstsq(Phi, y, rcond=None)[0] for y in ys]), dtype)

    return M.DecoupledModel(features=feats, W_u=W(nu, tu), W_r=W(nr, tr), r_a=5.0, r_u=5.0)


def planted_data(true, n, seed, noise=NOISE):
    k = jr.split(jr.key(seed), 5)
    s = jr.uniform(k[0], (n,), minval=1.1, maxval=6.0)
    th = jr.uniform(k[1], (n,), maxval=2 * np.pi)
    x_r = (R_SUM * s)[:, None] * jnp.stack([jnp.cos(th), jnp.sin(th)], 1)
    w = jr.uniform(k[2], (n,), minval=5.0, maxval=30.0)
    a = jr.uniform(k[3], (n,), maxval=2 * np.pi)
    u = w[:, None] * jnp.stack([jnp.cos(a), jnp.sin(a)], 1)
    vu, vr = eqx.filter_jit(lambda m, x, u: jax.vmap(m)(x, u))(true, x_r, u)
    e = noise * jr.normal(k[4], (2, n, 2))
    return D.Dataset(
        x_r=x_r, v_u=vu + e[0], v_r=vr + e[1], u=u, t=0.1 * jnp.arange(n, dtype=x_r.dtype)
    )


@pytest.fixture(scope="module")
def planted():
    true = true_model()
    ds = planted_data(true, 1000, seed=1)
    train, test = D.split(ds, 0.2, by="time", seed=0)
    cfg = F.FitConfig()  # the default step count and learning rate
    model0 = M.build_model(M.ModelConfig(neurons=32), train, jr.key(0))
    fitted, hist = F.fit(model0, train, test, cfg)
    return dict(true=true, train=train, test=test, fitted=fitted, hist=hist, cfg=cfg)


def test_planted_recovery_reaches_the_noise_floor(planted):
    """e^test of the fit within 10 % of that of the true model on the same noisy test rows."""
    floor = F.e_test(planted["true"], planted["test"], planted["cfg"].speed_floor_um_s)
    got = F.e_test(planted["fitted"], planted["test"], planted["cfg"].speed_floor_um_s)
    assert got.n_u == floor.n_u > 100 and got.n_r == floor.n_r > 100
    assert got.e_u <= 1.10 * floor.e_u, (got, floor)
    assert got.e_r <= 1.10 * floor.e_r, (got, floor)
    h = planted["hist"]
    assert h.steps_run == planted["cfg"].steps and len(h.train_loss) == h.steps_run
    assert h.train_loss[-1] < 0.1 * h.train_loss[0]


def test_planted_recovery_of_local_gains(planted):
    """N̂_k(s) ≈ N_k(s) over the data's s range.

    Tolerance: a p-parameter least-squares fit of (R ẋ_k)_j = N_k,jj (R u)_j from n rows
    with noise σ has a data-averaged RMS error ≈ sqrt(p/n) σ / rms((R u)_j); we allow 3×.
    """
    true, fitted, train, test = (
        planted["true"],
        planted["fitted"],
        planted["train"],
        planted["test"],
    )
    p, n = fitted.features.neurons, len(train)
    local = eqx.filter_jit(lambda m, xs: jax.vmap(lambda x: m.local_gains(m.s(x)))(xs))
    n_hat = (local(true, train.x_r), local(fitted, train.x_r))
    x = np.asarray(train.x_r, np.float64)
    nrm = x / np.linalg.norm(x, axis=1, keepdims=True)
    uu = np.asarray(train.u, np.float64)
    u_loc = np.stack([np.sum(nrm * uu, 1), nrm[:, 0] * uu[:, 1] - nrm[:, 1] * uu[:, 0]], 1)
    tol = 3.0 * np.sqrt(p / n) * NOISE / np.sqrt(np.mean(u_loc**2, 0))
    for k in range(2):
        err = np.asarray(n_hat[1][k] - n_hat[0][k], np.float64)
        rms = np.sqrt(np.mean(err**2, 0))
        assert np.all(rms < tol), (k, rms, tol)
    # and pointwise on the test rows (unseen s values), 2× looser for the edges
    tt = (local(true, test.x_r), local(fitted, test.x_r))
    for k in range(2):
        err = np.abs(np.asarray(tt[1][k] - tt[0][k]))
        assert np.all(np.sqrt(np.mean(err**2, 0)) < 2 * tol)


@pytest.mark.slow
def test_loss_gradient_matches_finite_differences(x64):
    true = true_model(jnp.float64)
    ds = planted_data(true, 60, seed=2)
    m = M.build_model(M.ModelConfig(neurons=6), ds, jr.key(1))
    c = F.loss_normalizers(ds)
    params, static = eqx.partition(m, eqx.is_inexact_array)
    f = eqx.filter_jit(lambda p: F.loss(eqx.combine(p, static), ds, c))
    g = eqx.filter_jit(lambda p: jax.grad(lambda q: F.loss(eqx.combine(q, static), ds, c))(p))(
        params
    )
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(3):
        d = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=a.shape)), params)
        plus = jax.tree.map(lambda a, b: a + h * b, params, d)
        minus = jax.tree.map(lambda a, b: a - h * b, params, d)
        fd = (f(plus) - f(minus)) / (2 * h)
        an = sum(
            jnp.sum(a * b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(d), strict=True)
        )
        np.testing.assert_allclose(an, fd, rtol=1e-6)
    # and the objective is what the docstring says
    pu, pr = jax.vmap(m)(ds.x_r, ds.u)
    expect = 0.5 * (
        np.mean(np.sum((ds.v_u - pu) ** 2, 1)) / c[0]
        + np.mean(np.sum((ds.v_r - pr) ** 2, 1)) / c[1]
    )
    np.testing.assert_allclose(f(params), expect, rtol=1e-10)


@pytest.fixture(scope="module")
def small():
    true = true_model()
    ds = planted_data(true, 120, seed=3)
    train, test = D.split(ds, 0.25, by="time", seed=0, n_blocks=4)
    models = [M.build_model(M.ModelConfig(neurons=6), train, jr.key(s)) for s in range(3)]
    return dict(train=train, test=test, models=models)


def _leaves_close(a, b, rtol, atol):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)


@pytest.mark.slow
def test_jit_equals_nojit(small):
    cfg = F.FitConfig(steps=8, chunk=4, patience=2)
    m_jit, h_jit = F.fit(small["models"][0], small["train"], small["test"], cfg)
    with jax.disable_jit():
        m_eager, h_eager = F.fit(small["models"][0], small["train"], small["test"], cfg)
    _leaves_close(m_jit, m_eager, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(h_jit.train_loss, h_eager.train_loss, rtol=1e-4)
    np.testing.assert_allclose(h_jit.test_loss, h_eager.test_loss, rtol=1e-4)


@pytest.mark.slow
def test_fit_many_vmap_equals_loop_of_fits(small):
    cfgs = [F.FitConfig(steps=60, chunk=20, lr=lr) for lr in (3e-2, 1e-2, 5e-2)]
    singles = [
        F.fit(m, small["train"], small["test"], c)
        for m, c in zip(small["models"], cfgs, strict=True)
    ]
    for batch in ("vmap", "loop"):
        ms, hs = F.fit_many(small["models"], small["train"], small["test"], cfgs, batch=batch)
        for (m1, h1), m2, h2 in zip(singles, ms, hs, strict=True):
            _leaves_close(m1, m2, rtol=1e-4, atol=1e-6)
            np.testing.assert_allclose(h1.train_loss, h2.train_loss, rtol=1e-4)
            np.testing.assert_allclose(h1.test_loss, h2.test_loss, rtol=1e-4)
    # a differently shaped model and another activation go into their own groups
    odd = [
        M.build_model(M.ModelConfig(neurons=4), small["train"], jr.key(0)),
        M.build_model(M.ModelConfig(neurons=6, activation="gaussian"), small["train"], jr.key(0)),
    ]
    ms, _ = F.fit_many(small["models"][:1] + odd, small["train"], None, cfgs[0], batch="vmap")
    assert [m.features.neurons for m in ms] == [6, 4, 6]
    assert ms[2].features.activation == "gaussian"


@pytest.mark.slow
def test_fit_many_per_model_data_equals_separate_fits(small):
    # one data set per model, of different sizes: padded rows must not change anything
    true = true_model()
    sets = [
        D.split(planted_data(true, n, seed=10 + n), 0.25, by="time", seed=0, n_blocks=4)
        for n in (120, 97, 64)
    ]
    models = [
        M.build_model(M.ModelConfig(neurons=7), tr, jr.key(i)) for i, (tr, _) in enumerate(sets)
    ]
    cfg = F.FitConfig(steps=40, chunk=20)
    singles = [F.fit(m, tr, te, cfg) for m, (tr, te) in zip(models, sets, strict=True)]
    for batch in ("vmap", "loop"):
        before = F._TRACES["one"]
        ms, hs = F.fit_many(
            models, [tr for tr, _ in sets], [te for _, te in sets], cfg, batch=batch
        )
        if batch == "loop":
            assert F._TRACES["one"] <= before + 1  # one program for the group, not per size
        for (m1, h1), m2, h2 in zip(singles, ms, hs, strict=True):
            _leaves_close(m1, m2, rtol=1e-4, atol=1e-6)
            np.testing.assert_allclose(h1.train_loss, h2.train_loss, rtol=1e-4)
            np.testing.assert_allclose(h1.test_loss, h2.test_loss, rtol=1e-4)
    with pytest.raises(ValueError, match="2 train"):
        F.fit_many(models, [tr for tr, _ in sets[:2]], None, cfg)


def test_no_retrace_on_second_step_or_second_fit(small):
    cfg = F.FitConfig(steps=30, chunk=10)
    m = M.build_model(M.ModelConfig(neurons=5), small["train"], jr.key(7))  # fresh shape
    before = F._TRACES["one"]
    F.fit(m, small["train"], small["test"], cfg)  # three chunks
    assert F._TRACES["one"] == before + 1
    other = M.build_model(M.ModelConfig(neurons=5), small["train"], jr.key(8))
    F.fit(other, small["train"], small["test"], dataclasses.replace(cfg, lr=1e-3))
    assert F._TRACES["one"] == before + 1  # new weights and learning rate: no retrace
    before = F._TRACES["many"]
    F.fit_many([m, other], small["train"], small["test"], cfg, batch="vmap")
    assert F._TRACES["many"] == before + 1


def test_early_stopping_returns_the_best_test_loss(small):
    cfg = F.FitConfig(steps=4000, chunk=20, patience=3, lr=0.1)
    big = M.build_model(
        M.ModelConfig(neurons=24), small["train"], jr.key(0)
    )  # 24 neurons, 90 rows: overfits
    m, h = F.fit(big, small["train"], small["test"], cfg)
    assert h.stopped_early and h.steps_run < cfg.steps
    i = int(np.argmin(h.test_loss))
    assert h.best_step == h.eval_step[i]
    assert h.steps_run - h.best_step == cfg.patience * cfg.chunk
    c = F.loss_normalizers(small["train"])
    np.testing.assert_allclose(F.loss(m, small["test"], c), h.test_loss[i], rtol=1e-5)
    d = h.to_dict()
    assert d["stopped_early"] and len(d["test_loss"]) == len(h.eval_step)


def test_frozen_features_and_progress_callback(small):
    calls = []
    cfg = F.FitConfig(steps=25, chunk=10, train_features=False)
    m0 = small["models"][0]
    m, h = F.fit(m0, small["train"], None, cfg, progress=lambda *a: calls.append(a))
    np.testing.assert_array_equal(m.features.mu, m0.features.mu)
    np.testing.assert_array_equal(m.features.sigma, m0.features.sigma)
    assert not np.allclose(m.W_u, m0.W_u)
    assert [c[0] for c in calls] == [10, 20, 25] and all(c[1] == 25 for c in calls)
    assert h.test_loss is None and h.steps_run == 25


def test_e_test_floor():
    x_r = np.array([[20.0, 0.0], [0.0, 20.0], [15.0, 15.0]])
    u = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    zero = M.DecoupledModel(
        features=rbf.RBF.init(2, 1.0, 3.0),
        W_u=jnp.zeros((2, 2)),
        W_r=jnp.zeros((2, 2)),
        r_a=5.0,
        r_u=5.0,
    )
    ds = D.Dataset.from_arrays(
        x_r=x_r,
        v_u=np.array([[3.0, 4.0], [0.1, 0.0], [0.0, 2.0]]),
        v_r=np.array([[0.0, 0.0], [6.0, 8.0], [0.5, 0.0]]),
        u=u,
    )
    e = F.e_test(zero, ds, speed_floor_um_s=1.0)
    # the zero model has relative error 1 on every row; rows under 1 µm/s are left out
    assert (e.e_u, e.n_u, e.e_r, e.n_r, e.n) == (1.0, 2, 1.0, 1, 3)
    none = F.e_test(zero, ds, speed_floor_um_s=100.0)
    assert np.isnan(none.e_u) and none.n_u == 0 and none.to_dict()["e_u"] is None


@pytest.mark.parametrize(
    "field, value",
    [
        ("lr", 0.0),
        ("steps", 0),
        ("chunk", 0),
        ("patience", -1),
        ("test_fraction", 1.0),
        ("speed_floor_um_s", -1.0),
        ("split_blocks", 1),
        ("b2", 1.0),
        ("contact_tol", 1.0),
    ],
)
def test_fit_config_validation_names_field(field, value):
    with pytest.raises(ConfigError, match=f"fit.{field}"):
        F.FitConfig(**{field: value})


def test_fit_rejects_bad_data(small):
    m = small["models"][0]
    ds = small["train"]
    close = eqx.tree_at(lambda d: d.x_r, ds, ds.x_r.at[3].set(jnp.array([4.0, 0.0])))
    with pytest.raises(DataError, match=r"train: x_r: row 3 has ‖x_r‖ = 4 µm"):
        F.fit(m, close, None, F.FitConfig(steps=1))
    nan = eqx.tree_at(lambda d: d.v_u, ds, ds.v_u.at[5, 1].set(jnp.nan))
    with pytest.raises(DataError, match="test: v_u: non-finite value"):
        F.fit(m, ds, nan, F.FitConfig(steps=1))


def test_fitted_model_file_round_trip(planted, tmp_path):
    path = io.save_model(tmp_path / "m.eqx", planted["fitted"])
    back = io.load_model(path)
    for a, b in zip(jax.tree.leaves(planted["fitted"]), jax.tree.leaves(back), strict=True):
        np.testing.assert_array_equal(a, b)
    x, u = planted["test"].x_r[0], planted["test"].u[0]
    np.testing.assert_array_equal(back(x, u)[0], planted["fitted"](x, u)[0])


def test_binned_gains_of_noise_free_data():
    """Binned least squares on noise-free data lies within the truth's range in each bin."""
    true = true_model()
    ds = planted_data(true, 2000, seed=5, noise=0.0)
    b = F.binned_gains(ds, 5.0, 5.0, bins=8)
    edges = np.linspace(*np.quantile(np.linalg.norm(np.asarray(ds.x_r), axis=1) / R_SUM, [0, 1]), 9)
    local = eqx.filter_jit(lambda m, s: jax.vmap(m.local_gains)(s))
    for i in range(8):
        s = jnp.linspace(edges[i], edges[i + 1], 20)
        for key, N in zip(("N_u", "N_r"), local(true, s), strict=True):
            N = np.asarray(N)
            assert np.all(b[key][i] >= N.min(0) - 1e-4) and np.all(b[key][i] <= N.max(0) + 1e-4)
    assert b["count"].sum() == 2000


# ---------------------------------------------------------------- batch helpers


def _rows(n, seed, tracks=3):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    s = rng.uniform(1.2, 5.0, n)
    x_r = (10.0 * s)[:, None] * np.stack([np.cos(th), np.sin(th)], 1)
    return D.Dataset.from_arrays(
        x_r=x_r,
        v_u=rng.normal(size=(n, 2)),
        v_r=rng.normal(size=(n, 2)),
        u=rng.normal(size=(n, 2)) * 3,
        t=np.tile(np.arange(-(-n // tracks)), tracks)[:n],
        track=np.repeat(np.arange(tracks), -(-n // tracks))[:n],
    )


def test_batched_e_tests_equal_fit_e_test():
    sets = [_rows(37, 0), _rows(50, 1), _rows(21, 2)]
    models = [M.build_model(M.ModelConfig(neurons=5), d, jr.key(i)) for i, d in enumerate(sets)]
    got = F.e_test_many(models, sets, 0.5)
    for m, d, g in zip(models, sets, got, strict=True):
        want = F.e_test(m, d, 0.5)
        assert (g.n_u, g.n_r, g.n) == (want.n_u, want.n_r, want.n)
        np.testing.assert_allclose([g.e_u, g.e_r], [want.e_u, want.e_r], rtol=1e-5)


def test_nested_subsets_are_nested_blocks_of_the_pool():
    ds = _rows(90, 3, tracks=3)
    subs = D.nested_subsets(ds, (10, 35, 80, 500), block_rows=10, seed=4)
    assert [len(s) for s in subs] == [10, 35, 80, 90]  # the last is clipped to the pool
    for a, b in zip(subs[:-1], subs[1:], strict=True):
        assert set(a) <= set(b)
    # the smallest subset is one whole block: 10 consecutive rows of one track
    tr, t = np.asarray(ds.track)[subs[0]], np.asarray(ds.t)[subs[0]]
    assert len(set(tr.tolist())) == 1 and np.all(np.diff(np.sort(t)) == 1)
    again = D.nested_subsets(ds, (10, 35, 80, 500), block_rows=10, seed=4)
    assert all(np.array_equal(a, b) for a, b in zip(subs, again, strict=True))


def test_failure_criterion():
    def hist(lo):
        lo = np.asarray(lo, float)
        return F.History(lo, np.array([len(lo)]), None, len(lo), len(lo), False, 0.0)

    assert not F.failed(hist([3.0, 1.0, 0.6]), 0.9)  # learned: below 0.9 × min(3, 1)
    assert F.failed(hist([3.0, 1.2, 0.95]), 0.9)  # no better than the zero model
    assert F.failed(hist([0.5, 0.49, 0.48]), 0.9)  # stuck near its initialization
    assert F.failed(hist([1.0, np.nan]), 0.9)


def test_fit_many_threads_equal_one_at_a_time_bit_for_bit(small):
    # two groups (fresh shapes), fits on two threads: the same bits as one thread, one
    # trace per group, and the progress summed over every fit
    cfg = F.FitConfig(steps=30, chunk=10)
    models = [
        M.build_model(M.ModelConfig(neurons=p), small["train"], jr.key(s))
        for p in (9, 11)
        for s in range(3)
    ]
    calls = []
    before = F._TRACES["one"]
    two, h2 = F.fit_many(
        models,
        small["train"],
        small["test"],
        cfg,
        batch="loop",
        workers=2,
        progress=lambda *a: calls.append(a),
    )
    assert F._TRACES["one"] == before + 2
    one, h1 = F.fit_many(models, small["train"], small["test"], cfg, batch="loop", workers=1)
    for a, b in zip(one + h1, two + h2, strict=True):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            if isinstance(x, (np.ndarray, jax.Array)):
                np.testing.assert_array_equal(x, y)
    assert [m.features.neurons for m in two] == [9, 9, 9, 11, 11, 11]
    done = [c[0] for c in calls]
    assert done == sorted(done) and done[-1] == 6 * 30 and all(c[1] == 6 * 30 for c in calls)
    with pytest.raises(ValueError, match="workers expected an int >= 1, got 0"):
        F.fit_many(models, small["train"], None, cfg, workers=0)


def test_a_failed_first_fit_does_not_leave_its_group_waiting(small, monkeypatch):
    # the group's first fit fails before its program compiles; the others must not wait on it
    init, calls = F._init_state, []

    def failing_first(model, cfg):
        calls.append(model)
        if len(calls) == 1:
            raise RuntimeError("first fit failed")
        return init(model, cfg)

    monkeypatch.setattr(F, "_init_state", failing_first)
    cfg = F.FitConfig(steps=20, chunk=10)
    models = [M.build_model(M.ModelConfig(neurons=6), small["train"], jr.key(s)) for s in range(3)]
    errors = []
    worker = threading.Thread(
        target=lambda: errors.append(
            pytest.raises(
                RuntimeError, F.fit_many, models, small["train"], None, cfg, batch="loop", workers=2
            )
        )
    )
    worker.start()
    worker.join(timeout=120)
    assert not worker.is_alive(), "fit_many hung after its first fit failed"
    assert errors and "first fit failed" in str(errors[0].value) and len(calls) == 3
    # a fit that diverges raises as it does alone
    cfg = F.FitConfig(steps=20, chunk=10, lr=1e6)
    monkeypatch.setattr(F, "_init_state", init)
    with pytest.raises(F.FitDivergedError, match="fit diverged"):
        F.fit_many(models, small["train"], small["test"], cfg, batch="loop", workers=2)
