"""Test-wide JAX settings, as equinox and diffrax do."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402
import pytest  # noqa: E402

# Catches the (n,) vs (n, 1) bug in G(x) @ u.
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(autouse=True)
def _no_program_store():
    """Tests trace their programs unless they ask for a store: running the CLI in-process
    (a test or a module fixture) sets jaxpush.program_cache's store for the process."""
    from jaxpush import program_cache

    program_cache.use_store(None)
    yield
    program_cache.use_store(None)


@pytest.fixture
def x64():
    """Switch double precision on for reference comparisons, and off afterwards."""
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", False)


@pytest.fixture
def key():
    """Deterministic key for this test."""
    return jax.random.key(0)
