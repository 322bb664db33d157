"""jaxpush.program_cache: a stored program is found again in a new process without running
the Python function, gives the bits of eqx.filter_jit, is keyed on what changes a trace,
and anything it cannot fingerprint or read runs through eqx.filter_jit instead."""

import pickle
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import geometry, io, program_cache
from jaxpush.sim import plant as P
from jaxpush.sim import rollout

PLANT = P.QuasiStaticPlant(substeps=1, table_size=17)
PARAMS = P.PlantParams(hydro="rpb_effective")  # the cheaper tables to compile


def _fresh(fn):
    """A new wrapper of ``fn``: an empty in-memory table, as in a new process."""
    return program_cache.persistent_jit(fn.__wrapped__ if hasattr(fn, "__wrapped__") else fn)


def _never_called(like):
    """A function with ``like``'s name whose body fails: a stored program must not run it."""

    def boom(*args, **kwargs):
        raise AssertionError("the Python function ran")

    boom.__module__, boom.__qualname__ = like.__module__, like.__qualname__
    return boom


@pytest.fixture
def store(tmp_path):
    program_cache.use_store(io.ProgramFolder(tmp_path / "programs"))
    yield tmp_path / "programs"
    program_cache.use_store(None)


def _counts():
    s = program_cache.stats()
    return s.traced, s.store_hits, s.memory_hits, s.uncacheable


def _files(store):
    return sorted(store.glob("*.program")) if store.exists() else []


def _same_bits(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        if eqx.is_array(x):
            assert np.asarray(x).dtype == np.asarray(y).dtype
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        else:
            assert x == y


def test_without_a_store_it_is_filter_jit():
    assert program_cache.store() is None
    x = jnp.array([[3.0, 4.0], [0.0, 0.0]])
    before = _counts()
    got = _fresh(geometry.safe_norm)(x, axis=-1)
    _same_bits(got, eqx.filter_jit(geometry.safe_norm)(x, axis=-1))
    assert _counts() == before


def test_a_stored_program_is_found_without_tracing_and_gives_the_same_bits(store):
    direct = eqx.filter_jit(rollout.prepare.__wrapped__)(PLANT, PARAMS)
    t0, d0, _, _ = _counts()
    first = _fresh(rollout.prepare)(PLANT, PARAMS)
    assert _counts()[:2] == (t0 + 1, d0) and len(_files(store)) == 1
    again = program_cache.persistent_jit(_never_called(rollout.prepare.__wrapped__))
    second = again(PLANT, PARAMS)
    assert _counts()[:2] == (t0 + 1, d0 + 1)
    again(PLANT, PARAMS)  # the same wrapper: from memory
    assert _counts()[1] == d0 + 1
    # Tables with static fields and nested modules come back whole, bit for bit.
    assert isinstance(second, P.QuasiStaticTables)
    _same_bits(first, direct)
    _same_bits(second, direct)


def test_the_key_follows_static_arguments_shapes_dtypes_and_the_source(store):
    f = _fresh(geometry.safe_norm)
    x = jnp.ones((3, 2))
    f(x, axis=-1)
    f(x, axis=0)  # another static argument
    f(jnp.ones((4, 2)), axis=-1)  # another shape
    f(jnp.ones((3, 2), jnp.int32), axis=-1)  # another dtype
    f(np.ones((3, 2), np.float32), axis=-1)  # NumPy input: same aval as the first
    assert len(_files(store)) == 4
    # Editing any module of the package (the store's code digest) invalidates every program.
    edited = io.ProgramFolder(store)
    edited.code_digest = b"another source tree"
    program_cache.use_store(edited)
    t0 = _counts()[0]
    _fresh(geometry.safe_norm)(x, axis=-1)
    assert _counts()[0] == t0 + 1 and len(_files(store)) == 5
    # ... and so does another JAX configuration (here the PRNG implementation).
    before = jax.config.jax_default_prng_impl
    jax.config.update("jax_default_prng_impl", "rbg")
    try:
        _fresh(geometry.safe_norm)(x, axis=-1)
    finally:
        jax.config.update("jax_default_prng_impl", before)
    assert _counts()[0] == t0 + 2 and len(_files(store)) == 6


def test_the_source_digest_sees_every_module(tmp_path):
    import shutil

    pkg = Path(io.__file__).resolve().parent
    assert io.ProgramFolder(tmp_path).code_digest == io.package_source_digest(pkg)
    copy = tmp_path / "jaxpush"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__"))
    digest = io.package_source_digest.__wrapped__  # uncached: the copy changes below
    assert digest(copy) == digest(pkg)
    deep = copy / "sim" / "friction.py"
    deep.write_text(deep.read_text() + "\n# an edit\n")
    assert digest(copy) != digest(pkg)


class _NotebookPlant(P.QuasiStaticPlant):
    """A plant defined outside jaxpush: its code is not in the key."""


def test_what_cannot_be_fingerprinted_runs_through_filter_jit(store):
    plant = _NotebookPlant(substeps=1, table_size=17)
    u0 = _counts()[3]
    got = _fresh(rollout.prepare)(plant, PARAMS)
    assert _counts()[3] == u0 + 1 and not _files(store)
    assert "_NotebookPlant" in program_cache.stats().reasons[-1]
    _same_bits(got, eqx.filter_jit(rollout.prepare.__wrapped__)(plant, PARAMS))
    with pytest.raises(TypeError, match="module-level function of jaxpush"):
        program_cache.persistent_jit(lambda x: x)


def test_inside_a_transformation_it_is_part_of_the_outer_program(store):
    f = _fresh(geometry.safe_norm)
    x = jnp.array([[3.0, 4.0], [6.0, 8.0]])
    np.testing.assert_array_equal(jax.vmap(f)(x), [5.0, 10.0])
    g = jax.grad(lambda y: f(y).sum())(x)
    np.testing.assert_allclose(g, x / jnp.array([[5.0], [10.0]]), rtol=1e-6)
    np.testing.assert_array_equal(jax.jit(f)(x), [5.0, 10.0])
    np.testing.assert_array_equal(jax.jit(lambda: f(x))(), [5.0, 10.0])  # concrete args
    assert not _files(store)


class _ReadOnly:
    code_digest = b"any"

    def get(self, key):
        return None

    def put(self, key, blob):
        raise PermissionError(13, "Permission denied", key)


def test_a_store_that_cannot_be_written_costs_a_warning_not_the_result():
    program_cache.use_store(_ReadOnly())
    try:
        with pytest.warns(UserWarning, match="not stored.*Permission denied"):
            got = _fresh(geometry.safe_norm)(jnp.array([[3.0, 4.0]]))
    finally:
        program_cache.use_store(None)
    np.testing.assert_array_equal(got, [5.0])


def test_a_damaged_or_foreign_file_is_traced_again_and_replaced(store):
    x = jnp.array([[3.0, 4.0]])
    _fresh(geometry.safe_norm)(x)
    [path] = _files(store)
    for damage in (b"not a pickle", pickle.dumps((999, b"", None))):
        path.write_bytes(damage)
        t0 = _counts()[0]
        np.testing.assert_array_equal(_fresh(geometry.safe_norm)(x), [5.0])
        assert _counts()[0] == t0 + 1
    d0 = _counts()[1]
    _fresh(geometry.safe_norm)(x)  # the rewritten file loads
    assert _counts()[1] == d0 + 1


@pytest.mark.slow  # two compiles of a closed-loop tracking program (~15 s)
def test_a_tracking_batch_through_the_store_gives_the_bits_of_filter_jit(store):
    from jaxpush import oracle, pipeline, trajectories
    from jaxpush.sim import camera as cam

    rig = pipeline.setup(
        P.PlantConfig(kind="quasi_static", hydro="rpb_effective"),
        cam.CameraConfig(frame_rate_hz=10.0),
    )
    model = oracle.planted_model(rig.params)
    ctrl = pipeline.controllers(pipeline.ControlConfig(), [model] * 2, [28.7] * 2, latency_frames=1)
    traj = trajectories.circle(25.0, 0.4, 0.1, turns=0.05)
    la = trajectories.lookahead_steps(5.0, 0.4, rig.dt)
    t0 = _counts()[0]
    stored = pipeline.track(rig, ctrl, traj, la, [28.7] * 2, [0, 1], 3)
    assert _counts()[0] > t0 and _files(store)  # the tracking program (and the tables)
    program_cache.use_store(None)
    direct = pipeline.track(rig, ctrl, traj, la, [28.7] * 2, [0, 1], 3)
    _same_bits(stored.metrics, direct.metrics)
    for name in ("x_u", "x_a", "s", "ref"):
        np.testing.assert_array_equal(getattr(stored, name), getattr(direct, name), err_msg=name)
    assert float(np.abs(direct.x_u[:, -1] - direct.x_u[:, 0]).max()) > 1.0  # not idle
