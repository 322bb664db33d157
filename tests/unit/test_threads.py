"""jaxpush.threads: calls side by side give the results of the calls one after the other."""

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import threads


def test_results_in_order_and_calls_overlap():
    # two calls that each wait for the other to have started: they can only both finish
    # when they run at the same time
    started = [threading.Event(), threading.Event()]

    def call(k):
        started[k].set()
        assert started[1 - k].wait(timeout=30), "the calls did not run side by side"
        return k * 10

    assert threads.side_by_side([lambda: call(0), lambda: call(1)], workers=2) == [0, 10]


def test_same_bits_as_one_at_a_time():
    f = jax.jit(lambda x, k: jnp.cumsum(jnp.sin(x * k)) / (1.0 + x))
    x = jnp.linspace(0.0, 3.0, 4097)
    calls = [lambda k=k: np.asarray(f(x, k)) for k in range(6)]
    for a, b in zip(threads.side_by_side(calls, workers=2), [c() for c in calls], strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_callers_x64_reaches_the_threads():
    with jax.enable_x64(True):
        dtypes = threads.side_by_side([lambda: jnp.zeros(2).dtype] * 2, workers=2)
    assert dtypes == [jnp.float64, jnp.float64]
    with jax.enable_x64(False):
        dtypes = threads.side_by_side([lambda: jnp.zeros(2).dtype] * 2, workers=2)
    assert dtypes == [jnp.float32, jnp.float32]


def test_a_failing_call_raises_after_the_others_ended():
    ended = []

    def slow():
        threading.Event().wait(0.2)
        ended.append("slow")
        return 1

    def fails():
        raise RuntimeError("call 0 failed")

    with pytest.raises(RuntimeError, match="call 0 failed"):
        threads.side_by_side([fails, slow, slow], workers=2)
    assert ended == ["slow", "slow"]


@pytest.mark.parametrize("workers", [0, -1, 1.5, "2"])
def test_bad_workers_named(workers):
    with pytest.raises(ValueError, match=f"workers: expected an int >= 1, got {workers!r}"):
        threads.side_by_side([lambda: 1, lambda: 2], workers=workers)


def test_cores_is_positive():
    assert threads.cores() >= 1
