"""jaxpush.tree: host ↔ device without compiled programs, stack / concatenate / unstack."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import data, tree


def _compiled(caplog, fn):
    """The names of the programs ``fn()`` compiled (jax's compile log)."""
    caplog.clear()
    with caplog.at_level(logging.WARNING), jax.log_compiles():
        fn()
    return [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling")]


@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize(
    "x, dtype",
    [
        (np.random.default_rng(0).normal(size=(37, 2)) * 1e5, None),  # float64 → float32
        (np.arange(11), None),
        (np.array([True, False, True]), None),
        (np.float64(1.25), None),
        (np.linspace(0, 1, 9), np.float32),
        (np.arange(6).reshape(3, 2), jnp.int32),
        ([[1.5, 2.0]], None),
    ],
)
def test_to_device_is_jnp_asarray_bit_for_bit(x, dtype, x64):
    with jax.enable_x64(x64):
        want, got = jnp.asarray(x, dtype), tree.to_device(x, dtype)
        assert isinstance(got, jax.Array)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert got.weak_type == want.weak_type and not got.committed
        w, g = np.asarray(want), np.asarray(got)
        assert w.tobytes() == g.tobytes()


def test_to_device_compiles_nothing_where_jnp_asarray_does(caplog):
    shape = (23, 3)  # a shape no other test uses
    assert not _compiled(caplog, lambda: tree.to_device(np.ones(shape)))
    # the reason for it: jax's jnp.asarray of a NumPy array compiles a program per shape
    assert _compiled(caplog, lambda: jnp.asarray(np.ones(shape)))


def test_to_device_passes_jax_arrays_and_tracers_through():
    a = jnp.arange(3.0)
    assert tree.to_device(a) is a
    assert tree.to_device(a, jnp.int32).dtype == jnp.int32
    out = jax.jit(lambda x: tree.to_device(x) * 2)(a)
    np.testing.assert_array_equal(out, [0.0, 2.0, 4.0])


def test_stack_concatenate_unstack_round_trip_without_programs(caplog):
    rng = np.random.default_rng(1)
    trees = [
        {"a": jnp.asarray(rng.normal(size=(29, 2)), jnp.float32), "b": np.arange(4) + i}
        for i in range(5)
    ]
    jax.block_until_ready(trees)
    out = {}

    def run():
        out["s"] = tree.stack(trees)
        out["c"] = tree.concatenate([out["s"], out["s"]])
        out["u"] = tree.unstack(out["s"])

    assert not _compiled(caplog, run)
    assert out["s"]["a"].shape == (5, 29, 2) and out["c"]["b"].shape == (10, 4)
    for t, u in zip(trees, out["u"], strict=True):
        np.testing.assert_array_equal(u["a"], t["a"])
        np.testing.assert_array_equal(u["b"], t["b"])


def test_dataset_rows_and_subsets_compile_nothing(caplog):
    rng = np.random.default_rng(2)
    n = 41  # a row count no other test uses
    t = np.arange(n) * 0.1
    xa, xu = rng.normal(size=(n, 2)), rng.normal(size=(n, 2)) + 10.0
    u = rng.normal(size=(n, 2))
    out = {}

    def run():
        ds, _ = data.Dataset.from_tracks(t, xa, xu, u, max_gap_s=1.0)
        out["sub"] = ds.subset(np.arange(0, len(ds), 3))

    assert not _compiled(caplog, run)
    assert len(out["sub"]) == 14
