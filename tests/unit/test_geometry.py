import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import geometry as G


def test_rot_is_rotation_with_normal_row():
    for ang in np.linspace(-3, 3, 13):
        x = 7.0 * jnp.array([np.cos(ang), np.sin(ang)])
        R = G.rot(x)
        assert np.allclose(R @ R.T, np.eye(2), atol=1e-6)
        assert np.linalg.det(np.asarray(R)) == pytest.approx(1.0, abs=1e-6)
        assert np.allclose(R @ x, [7.0, 0.0], atol=1e-5)  # x_r is the local normal axis


def test_safe_at_zero_values_and_gradients():
    z = jnp.zeros(2)
    assert np.allclose(G.rot(z), np.eye(2))
    assert G.normalized_distance(z, 5.0, 5.0) == 0.0
    for f in (
        lambda x: G.rot(x).sum(),
        lambda x: G.normalized_distance(x, 5.0, 5.0),
        lambda x: G.unit(x).sum(),
    ):
        g = jax.grad(f)(z)
        assert np.all(np.isfinite(g))


def test_normalized_distance_contact_is_one():
    assert G.normalized_distance(jnp.array([6.0, 8.0]), 2.0, 3.0) == pytest.approx(2.0)


def test_curvature_polyline_circle_and_line():
    t = jnp.linspace(0, 2 * jnp.pi, 400)
    circ = 30.0 * jnp.stack([jnp.cos(t), jnp.sin(t)], 1)
    k = G.curvature_polyline(circ)
    assert np.allclose(k[1:-1], 1 / 30.0, rtol=1e-3)
    line = jnp.stack([t, 2 * t], 1)
    assert np.allclose(G.curvature_polyline(line), 0.0, atol=1e-5)


def test_wrap_angle():
    a = jnp.array([0.0, np.pi, -np.pi + 1e-3, 3 * np.pi, -2.5 * np.pi])
    w = G.wrap_angle(a)
    assert np.all(w <= np.pi + 1e-6) and np.all(w > -np.pi)
    assert np.allclose(np.cos(w), np.cos(a), atol=1e-5)


def test_safe_norm_keeps_nan_and_agrees_with_the_norm_elsewhere():
    x = jnp.array([[3.0, 4.0], [jnp.nan, 0.0], [jnp.inf, 1.0], [0.0, 0.0]], jnp.float32)
    n = np.asarray(G.safe_norm(x))
    assert n[0] == 5.0 and np.isnan(n[1]) and n[2] == np.inf and n[3] == 0.0
    y = np.random.default_rng(0).normal(size=(100, 2)).astype(np.float32)
    np.testing.assert_allclose(G.safe_norm(jnp.asarray(y)), np.linalg.norm(y, axis=1), rtol=1e-6)
