"""jaxpush.compiling: every program compiles with one set of XLA options, under which a
lane's bits are the same in batches of 16 to 4096 lanes."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import compiling

YNN = "xla_cpu_experimental_ynn_fusion_type"


def _lane(c, x):
    d = c - x[None, :]  # (32, 2)
    r2 = jnp.sum(d * d, axis=-1)  # a reduction over x, y: what YNNPACK summed width-dependently
    w = jnp.sqrt(1.0 + r2)
    return jnp.sum(w * jnp.sin(r2)), jnp.sum(d * w[:, None], axis=0)


def _lanes(width=4096):
    k1, k2 = jax.random.split(jax.random.key(0))
    return (
        10.0 * jax.random.normal(k1, (width, 32, 2)),
        10.0 * jax.random.normal(k2, (width, 2)),
    )


def _differing(f) -> dict[int, int]:
    """Elements of the first w lanes that differ from the same lanes in a batch of 4096."""
    c, x = _lanes()
    big = [np.asarray(a) for a in f(c, x)]
    out = {}
    for w in (16, 64, 256, 1024):
        small = [np.asarray(a) for a in f(c[:w], x[:w])]
        out[w] = sum(int(np.sum(b[:w] != s)) for b, s in zip(big, small, strict=True))
    return out


def test_a_lane_gives_the_same_bits_at_batch_widths_16_to_4096():
    assert set(_differing(compiling.jit(jax.vmap(_lane))).values()) == {0}


@pytest.mark.skipif(
    jax.default_backend() != "cpu" or YNN not in compiling.options(),
    reason="the option this checks is not in use on this backend",
)
def test_with_xla_defaults_the_same_program_depends_on_the_width():
    """Why the option is there (and that the test above can fail): XLA's default CPU
    compile of the same program rounds some lanes differently at another width."""
    assert sum(_differing(jax.jit(jax.vmap(_lane))).values()) > 0


def test_options_keep_only_what_the_backend_takes(monkeypatch):
    monkeypatch.setattr(compiling, "_options", None)
    monkeypatch.setitem(compiling.CANDIDATE_OPTIONS, "xla_no_such_option", "1")
    got = compiling.options()
    assert "xla_no_such_option" not in got
    assert set(got) <= set(compiling.CANDIDATE_OPTIONS)


def test_nested_calls_are_part_of_the_outer_program():
    """XLA takes options from a top-level program only: inside jit, vmap or grad a call is
    the plain function, as jax.jit nests."""
    f = compiling.filter_jit(lambda x: jnp.sin(x) * x)
    x = jnp.linspace(0.0, 1.0, 5)
    top = f(x)
    assert np.array_equal(jax.jit(lambda y: f(y))(x), top)
    assert np.array_equal(jax.vmap(f)(x), top)
    g = jax.grad(lambda y: f(y).sum())(x)
    assert np.allclose(g, np.cos(x) * x + np.sin(x))
    const = jax.jit(lambda: f(jnp.ones(3)))()  # concrete arguments inside a trace
    assert np.allclose(const, np.sin(1.0))


def test_wrappers_lower_and_bind_like_jax():
    j = compiling.jit(lambda x, n: x * n, static_argnames="n")
    assert float(j(jnp.float32(2.0), n=3)) == 6.0
    lowered = j.lower(jnp.float32(2.0), n=3)
    assert float(lowered.compile()(jnp.float32(2.0))) == 6.0

    class Scaled(eqx.Module):
        k: float

        @compiling.filter_jit
        def __call__(self, x):
            return self.k * x

    assert float(Scaled(4.0)(jnp.float32(0.5))) == 2.0


@pytest.mark.slow
def test_a_tracking_lane_is_the_same_in_batches_of_64_and_1024():
    """The benchmark's closed loop (quasi-static lubricated plant, planted model, exact QP):
    lanes 0..63 of a batch of 1024 episodes are those of a batch of 64, bit for bit."""
    import jaxpush.bench.rig as R

    rig = R.make_rig("lubricated")
    shared = R.shared_episode(rig, 40)
    x_a0, keys = R.batch_inputs(shared, 1024)
    f = R.batch_program(rig.plant)
    big = jax.tree_util.tree_leaves(f(shared, x_a0, keys))
    small = jax.tree_util.tree_leaves(f(shared, x_a0[:64], keys[:64]))
    assert all(np.array_equal(np.asarray(b)[:64], s) for b, s in zip(big, small, strict=True))
