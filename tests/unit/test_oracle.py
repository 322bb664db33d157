"""The oracle's planted model (``jaxpush.oracle.planted_model``): the least-squares fit of the
plant's own gains is close enough to them to stand for "the plant's exact gains"."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import oracle
from jaxpush.sim import plant as pl


@pytest.fixture(scope="module")
def truth():
    params = pl.params_from_config(pl.PlantConfig(kind="quasi_static"), jnp.float32)
    s = jnp.linspace(1.2, 8.0, 997, dtype=jnp.float32)  # off the fit's 200-point grid
    gains = oracle.truth_gains(params, s)
    return params, s, np.stack([np.asarray(g, np.float64) for g in gains[1:]], 1)


def _worst_relative_error(params, s, want, neurons: int) -> float:
    m = oracle.planted_model(params, neurons)
    phi = np.asarray(jax.vmap(m.features)(s), np.float64)
    W = np.concatenate([np.asarray(m.W_u), np.asarray(m.W_r)]).astype(np.float64)
    return float(np.max(np.abs(phi @ W.T - want).max(0) / np.abs(want).max(0)))


def test_planted_model_fits_the_lubricated_gains(truth):
    """Every gain (object and relative, normal and tangential) within 5 % of its largest
    value at the icra oracle's 32 neurons, closer with more; 8 neurons are not enough, so
    the check can fail."""
    errs = {p: _worst_relative_error(*truth, p) for p in (8, 32, 64)}
    assert errs[32] <= 0.05 and errs[64] < errs[32] < errs[8]
    assert errs[8] > 0.05
