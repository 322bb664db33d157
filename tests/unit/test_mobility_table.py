"""The full plant's mobility table against the direct assembly: values and the d-derivative
over six decades of surface gap, the clamped ends, bad input, and whole sub-steps of the
full plant (noise and friction on) with either source."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

from jaxpush.sim import mobility_table as MT
from jaxpush.sim import plant as P

_prepare = jax.jit(MT.prepare_mobility_table, static_argnames=("n",))


def _direct(p, ds):
    return jax.jit(jax.vmap(lambda d: P._direct(p, d)))(ds)


def _table(tb, ds):
    return jax.jit(jax.vmap(lambda d: MT.table_mobility(tb, d)))(ds)


@pytest.fixture
def lubricated64(x64):
    p = P.params_from_config(P.PlantConfig(kind="full"), jnp.float64)
    return p, _prepare(p)


def test_table_matches_direct_assembly(lubricated64):
    """Between the lubrication floor and s = 10⁴: M to 1e-8 of its largest entry, ∂M/∂d to
    1e-6 of max|M|/d (the drift's scale); a table 4× coarser is visibly worse, so the
    comparison resolves interpolation error."""
    p, tb = lubricated64
    two_a = 2 * float(p.radius)
    ds = jnp.asarray(two_a * (1 + np.logspace(np.log10(6e-4), 3.5, 300)))
    want = _direct(p, ds)
    scale = np.abs(np.asarray(want[0])).max(axis=(1, 2))
    errs = []
    for table in (tb, _prepare(p, n=193)):
        got = _table(table, ds)
        e_m = max(
            (np.abs(np.asarray(got[k]) - np.asarray(want[k])).max(axis=(1, 2)) / scale).max()
            for k in (0, 1)
        )
        e_d = (
            np.abs(np.asarray(got[2]) - np.asarray(want[2])).max(axis=(1, 2))
            * np.asarray(ds)
            / scale
        ).max()
        errs.append((e_m, e_d))
    assert errs[0][0] < 1e-8 and errs[0][1] < 1e-6, errs
    assert errs[1][0] > 20 * errs[0][0], errs


def test_ends_are_held(lubricated64):
    """Below the floor (overlap, or the touching pair after adhesion) and beyond s = 10⁴
    the end values are used, with zero d-derivative; inside, the derivative is not zero."""
    p, tb = lubricated64
    two_a = 2 * float(p.radius)
    ds = jnp.asarray([0.9 * two_a, two_a, float(tb.d_min), 3e4 * two_a, 1e6 * two_a])
    got = _table(tb, ds)
    m_e = np.asarray(got[0])
    np.testing.assert_allclose(m_e[0], m_e[2], rtol=1e-12)
    np.testing.assert_allclose(m_e[1], m_e[2], rtol=1e-12)
    np.testing.assert_allclose(m_e[3], m_e[4], rtol=1e-12)
    dm = np.asarray(got[2])
    assert np.all(dm[[0, 1, 3, 4]] == 0)
    inside = _table(tb, jnp.asarray([1.1 * two_a]))[2]
    assert np.abs(np.asarray(inside)).max() > 0


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="n: expected an int"):
        MT.prepare_mobility_table(P.PlantParams(), n=2)
    with pytest.raises(ValueError, match="params.hydro"):
        MT.prepare_mobility_table(P.PlantParams(hydro="rpb_effective"))


@pytest.mark.slow
def test_full_plant_steps_agree_with_either_source(lubricated64):
    """One control period (4 sub-steps, Brownian noise and friction on) from 64 starts
    s ∈ [1.01, 6] in random directions, commands up to 2 Hz: the tabulated plant ends
    where the directly assembled one does, to 1e-7 µm."""
    p, tb = lubricated64
    plant = P.FullPlant(substeps=4)
    rng = np.random.default_rng(0)
    n = 64
    ang = rng.uniform(0, 2 * np.pi, n)
    s = np.linspace(1.01, 6.0, n)
    x_u = jnp.asarray(2 * float(p.radius) * s[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
    u = jnp.asarray(rng.uniform(-4 * np.pi, 4 * np.pi, (n, 2)))
    keys = jr.split(jr.key(1), n)

    def run(prep, x_u, u, key):
        st = plant.init(prep, jnp.zeros(2), x_u)
        return plant.advance(prep, st, u, 0.1, key)[0]

    f = jax.jit(jax.vmap(run, in_axes=(None, 0, 0, 0)))
    a, b = f(p, x_u, u, keys), f(tb, x_u, u, keys)
    for name in ("x_a", "x_u", "phi"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), atol=1e-7, err_msg=name)
    assert np.array_equal(np.asarray(a.contact), np.asarray(b.contact))
