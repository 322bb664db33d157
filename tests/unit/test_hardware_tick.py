"""The compiled controller tick: equal to control.step over a sequence, references by count,
time, constant or callable, never raising on bad input; the proxsuite backend within the
polygon bound of the exact one; every controller kind compiles; the named buffer layout."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import control, hardware
from jaxpush._types import Observation, Reference
from jaxpush.qp import QPSolution, polygon_error_bound, solve_disk_halfplane
from tests.support.inclass import true_model, x_r_avg


@pytest.fixture(scope="module")
def ctrl():
    return control.make_controller(control.ControlConfig(), true_model(16), x_r_avg())


@pytest.fixture(scope="module")
def exact_tick(ctrl):
    """One compiled tick shared by the tests (references, dt, t0 and state are host-side)."""
    return hardware.make_tick(ctrl, None, _inputs()[3])


_STEP = jax.jit(control.step)


def _inputs(T=40, seed=0):
    """A random walk of both bodies around the standoff, with lost frames (None)."""
    rng = np.random.default_rng(seed)
    x_a = np.cumsum(rng.normal(0, 0.4, (T, 2)), 0)
    x_u = x_a + np.array([15.0, 1.0]) + np.cumsum(rng.normal(0, 0.3, (T, 2)), 0)
    valid = rng.uniform(size=T) > 0.15
    valid[0] = True
    xd = np.stack([np.linspace(20, 40, T), np.linspace(0, 6, T)], 1)
    xd = jnp.asarray(xd, jnp.float32)
    refs = Reference(xd, jnp.zeros((T, 2), jnp.float32), xd)
    return x_a, x_u, valid, refs


def _reference_run(ctrl, x_a, x_u, valid, refs, dt=0.1):
    """control.step in a loop, fed what the tick promises: last valid positions when lost."""
    step = _STEP
    st = ctrl.init()
    last_a = last_u = np.zeros(2)
    us, states = [], []
    for k in range(len(x_a)):
        if valid[k]:
            last_a, last_u = x_a[k], x_u[k]
        obs = Observation(
            jnp.float32(dt * k),
            jnp.asarray(last_a, jnp.float32),
            jnp.asarray(last_u, jnp.float32),
            jnp.asarray(bool(valid[k])),
        )
        u, st, _ = step(ctrl, st, obs, Reference(refs.x_des[k], refs.v_des[k], refs.x_ref[k]))
        us.append(np.asarray(u))
        states.append(st)
    return np.array(us), states


def test_tick_equals_control_step_over_a_sequence(ctrl, exact_tick):
    x_a, x_u, valid, refs = _inputs()
    u_ref, states = _reference_run(ctrl, x_a, x_u, valid, refs)
    # the tick gets wall-clock times: it must subtract its t0 in float64
    tick = exact_tick
    tick.set_references(refs)
    tick.reset()
    t_wall = 1.0e5
    for k in range(len(x_a)):
        u, info = tick(t_wall + 0.1 * k, x_a[k] if valid[k] else None, x_u[k], bool(valid[k]))
        assert u.shape == (2,) and u.dtype == np.float64
        # Same XLA ops on the same float32 inputs: equal up to a few ulps of u_max.
        np.testing.assert_allclose(u, u_ref[k], rtol=0, atol=1e-5)
        assert info["valid"] == float(valid[k]) and info["k"] == k
        if not valid[k]:
            assert np.all(u == 0.0)
    st = tick.state
    np.testing.assert_allclose(st.adapt.W_u, states[-1].adapt.W_u, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(st.prev.x_r, states[-1].prev.x_r, rtol=0, atol=1e-4)
    assert tick.errors == 0 and tick.k == len(x_a)
    # reset() restarts the same sequence
    tick.reset()
    u0, _ = tick(7.0, x_a[0], x_u[0], True)
    np.testing.assert_allclose(u0, u_ref[0], atol=1e-5)


def test_tick_references_by_time_constant_and_callable(exact_tick):
    x_a, x_u, valid, refs = _inputs(T=10)
    tick = exact_tick
    tick.set_references(refs, dt=0.1, t0=0.0)
    tick.reset()
    _, info = tick(0.52, x_a[0], x_u[0], True)  # round(5.2) = 5
    assert info["k"] == 5.0
    _, info = tick(99.0, x_a[1], x_u[1], True)  # held at the last sample
    assert info["k"] == 9.0
    tick.set_references(Reference(refs.x_des[3], refs.v_des[3], refs.x_ref[3]))
    tick.reset()
    u, info = tick(0.0, x_a[0], x_u[0], True)
    np.testing.assert_allclose(info["dx_u"], x_u[0] - np.asarray(refs.x_des[3]), atol=1e-4)
    seen = []
    tick.set_references(lambda t, k: seen.append((t, k)) or (np.array([1.0, 2.0]), np.zeros(2)))
    tick.reset()
    tick(5.0, x_a[0], x_u[0], True)
    _, info = tick(5.25, x_a[1], x_u[1], True)
    assert seen == [(0.0, 0), (0.25, 1)]
    np.testing.assert_allclose(info["dx_u"], x_u[1] - np.array([1.0, 2.0]), atol=1e-4)


def test_tick_never_raises_on_bad_input(exact_tick):
    _, _, _, refs = _inputs(T=5)
    tick = exact_tick
    tick.set_references(refs)
    tick.reset()
    good = (np.array([0.0, 0.0]), np.array([15.0, 1.0]))
    u, _ = tick(0.0, *good, True)
    assert np.linalg.norm(u) > 0
    for x_a, x_u, valid in [
        (None, good[1], True),
        (np.array([np.nan, 0.0]), good[1], True),
        (np.zeros(3), good[1], True),
        ("garbage", good[1], True),
        (good[0], good[1], False),
    ]:
        u, info = tick(0.1, x_a, x_u, valid)
        assert np.all(u == 0.0) and info["valid"] == 0.0 and info["adapted"] == 0.0
    u, info = tick(float("nan"), *good, True)  # a broken clock: invalid, not an error
    assert np.all(u == 0.0)
    assert tick.errors == 0
    tick.set_references(lambda t, k: 1 / 0)  # a failing reference callable: u = 0, counted
    u, info = tick(0.2, *good, True)
    assert np.all(u == 0.0) and info == {"tick_error": 1.0} and tick.errors == 1
    assert "ZeroDivisionError" in tick.last_error


@jax.jit
def _pieces(c, st, obs, ref):
    qp, mid = c.problem(st, obs, ref)
    u, qi = solve_disk_halfplane(qp.H, qp.c, qp.u_max, qp.a, qp.b)
    return c.finish(st, obs, mid, QPSolution(u=u, active=qi.active, feasible=qi.feasible))


def test_aqp_pieces_mirror_the_controller(ctrl):
    """problem → exact QP → finish is control.step: guards the proxsuite backend's split
    (which mirrors control.AdaptiveQP.__call__) against changes of the controller."""
    x_a, x_u, valid, refs = _inputs(T=12)
    pieces = _pieces

    st = ctrl.init()
    for k in range(12):
        obs = Observation(
            jnp.float32(0.1 * k),
            jnp.asarray(x_a[k], jnp.float32),
            jnp.asarray(x_u[k], jnp.float32),
            jnp.asarray(True),
        )
        ref = Reference(refs.x_des[k], refs.v_des[k], refs.x_ref[k])
        u1, s1, i1 = _STEP(ctrl, st, obs, ref)
        u2, s2, i2 = pieces(ctrl, st, obs, ref)
        for a, b in zip(
            jax.tree_util.tree_leaves((u1, s1, i1)),
            jax.tree_util.tree_leaves((u2, s2, i2)),
            strict=True,
        ):
            np.testing.assert_allclose(
                np.asarray(a, float), np.asarray(b, float), rtol=1e-5, atol=1e-5
            )
        st = s1


def test_proxsuite_tick_matches_exact_within_the_polygon_bound(ctrl, exact_tick):
    """Per step from identical states: ‖u_P − u*‖ ≤ √(2·bound/λ_min(H)) (qp.polygon_error_bound)
    plus proxsuite's tolerance; the rest of the step (state, diagnostics) is the same code."""
    x_a, x_u, valid, refs = _inputs(T=25, seed=3)
    _, states = _reference_run(ctrl, x_a, x_u, valid, refs)
    prox = hardware.make_tick(ctrl, None, refs, backend="proxsuite", t0=0.0)
    exact = exact_tick
    exact.set_references(refs, t0=0.0)
    st = ctrl.init()
    for k in range(25):
        prox.reset(st)
        exact.reset(st)
        prox.k = exact.k = k
        pa = x_a[k] if valid[k] else None
        u_p, i_p = prox(0.1 * k, pa, x_u[k], bool(valid[k]))
        u_e, _ = exact(0.1 * k, pa, x_u[k], bool(valid[k]))
        if valid[k]:
            H, c, a, b = _qp_data(ctrl, st, x_a[k], x_u[k], refs, k)
            lam_min = float(np.linalg.eigvalsh(H)[0])
            bound = polygon_error_bound(H, c, float(ctrl.u_max), 64)
            tol = math.sqrt(2 * bound / lam_min) + 1e-3 if lam_min > 1e-9 else 0.05
            assert np.linalg.norm(u_p - u_e) <= tol, (k, u_p, u_e, tol)
            assert np.linalg.norm(u_p) <= float(ctrl.u_max) * (1 + 1e-6)
            assert i_p["qp_iterations"] >= 1
        else:
            assert np.all(u_p == 0) and np.all(u_e == 0)
        st = states[k]
    assert prox.errors == 0


def _qp_data(ctrl, st, x_a, x_u, refs, k):
    obs = Observation(
        jnp.float32(0.1 * k),
        jnp.asarray(x_a, jnp.float32),
        jnp.asarray(x_u, jnp.float32),
        jnp.asarray(True),
    )
    qp, _ = ctrl.problem(st, obs, Reference(refs.x_des[k], refs.v_des[k], refs.x_ref[k]))
    return np.asarray(qp.H, float), np.asarray(qp.c, float), np.asarray(qp.a, float), float(qp.b)


def test_every_controller_kind_compiles_to_a_tick():
    m = true_model(16)
    for kind in ("p", "feedback_linearization"):
        c = control.make_controller(control.ControlConfig(kind=kind), m, x_r_avg())
        x_a, x_u, valid, refs = _inputs(T=6)
        u_ref, states = _reference_run(c, x_a, x_u, valid, refs)
        tick = hardware.make_tick(c, None, refs, t0=0.0)
        prox = hardware.make_tick(c, None, refs, t0=0.0, backend="proxsuite")
        for k in range(6):
            args = (0.1 * k, x_a[k] if valid[k] else None, x_u[k], bool(valid[k]))
            u, _ = tick(*args)
            np.testing.assert_allclose(u, u_ref[k], atol=1e-5)
            u_p, _ = prox(*args)
            if valid[k]:
                # the projection QP has H = I (λ_min = 1): the polygon bound of qp.py
                st = states[k - 1] if k else c.init()
                H, cc, _, _ = _qp_data(c, st, x_a[k], x_u[k], refs, k)
                tol = math.sqrt(2 * polygon_error_bound(H, cc, float(c.u_max), 64)) + 1e-4
                assert np.linalg.norm(u_p - u_ref[k]) <= tol, (kind, k, u_p, u_ref[k])


def test_layout_packs_and_unpacks_a_pytree_by_name():
    tree = {"a": jnp.arange(3, dtype=jnp.int32), "b": (jnp.full((2, 2), 0.5), jnp.array(True))}
    lay = hardware.Layout(tree)
    assert lay.names() == ["a", "b.0", "b.1"] and lay.names("b") == ["b.0", "b.1"]
    assert [lay[n].slice for n in ("a", "b.0", "b.1")] == [slice(0, 3), slice(3, 7), slice(7, 8)]
    (vec,) = lay.pack(tree, jnp.float32)
    assert vec.shape == (lay.size,) == (8,) and lay.part_sizes == (8,)
    np.testing.assert_array_equal(lay.pack_host(tree, np.float32)[0], np.asarray(vec))
    back = lay.unpack((vec,))
    for x, y in zip(jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(back), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError):
        lay.pack({"a": tree["a"]}, jnp.float32)  # a tree of another structure
    with pytest.raises(ValueError, match="parts"):
        lay.unpack((vec, vec))


def test_layout_cuts_parts_at_leaf_boundaries():
    """Leaves fill parts of at most max_part_size in order, are never cut, and one larger
    than a part is a part of its own; the tree comes back exactly."""
    tree = {"a": jnp.arange(3.0), "b": jnp.arange(4.0) + 10, "c": jnp.arange(9.0) + 20, "d": 1.5}
    lay = hardware.Layout(tree, max_part_size=7)
    assert lay.part_sizes == (7, 9, 1)
    assert [(lay[n].part, lay[n].slice) for n in "abcd"] == [
        (0, slice(0, 3)),
        (0, slice(3, 7)),
        (1, slice(0, 9)),
        (2, slice(0, 1)),
    ]
    parts = lay.pack(tree, jnp.float32)
    assert [p.shape for p in parts] == [(7,), (9,), (1,)]
    for p, q in zip(parts, lay.pack_host(tree, np.float32), strict=True):
        np.testing.assert_array_equal(np.asarray(p), q)
    back = lay.unpack(parts)
    for k in tree:
        np.testing.assert_array_equal(np.asarray(back[k]), np.asarray(tree[k]))
    with pytest.raises(ValueError, match="max_part_size"):
        hardware.Layout(tree, max_part_size=0)


@pytest.fixture(scope="module")
def tick32():
    """A 32-neuron tick (the bench's): its flat arrays would exceed the sequential threshold."""
    c = control.make_controller(control.ControlConfig(), true_model(32), x_r_avg())
    return hardware.make_tick(c, None, _inputs()[3], warmup=False)


def test_tick_buffers_are_small_enough_to_run_in_sequence(tick32):
    """Every part of the tick's arguments and carry fits XLA:CPU's sequential threshold,
    though the parameters (204 float32) and the carry (162) as one vector each would not."""
    limit = hardware.SEQUENTIAL_BUFFER_BYTES
    item = np.dtype(tick32.dtype).itemsize
    sizes = tick32.part_sizes
    assert sizes == {"params": (128, 76), "carry": (128, 31), "input": (10,)}
    assert all(max(p) * item <= limit for p in sizes.values())
    assert sum(sizes["params"]) * item > limit and sum(sizes["carry"]) * item > limit
    # u and the diagnostics share the one part the host reads back per tick
    assert len(tick32._report_parts) == 1


_SEQUENTIAL_PROBE = """
import jax, numpy as np
from jaxpush import control, hardware
from tests.support.inclass import true_model, x_r_avg
c = control.make_controller(control.ControlConfig(), true_model(32), x_r_avg())
x = np.zeros((5, 2), np.float32)
print("COMPILE", flush=True)
hardware.make_tick(c, None, (x, x), warmup=False)
print("DONE", flush=True)
"""


@pytest.mark.slow
def test_xla_runs_the_tick_program_in_sequence():
    """XLA:CPU's own log (thunk_executor, verbosity 2): the tick's executable runs its
    kernels in sequence. Skipped on a jaxlib that does not write that line."""
    import os
    import re
    import subprocess
    import sys

    env = dict(os.environ, TF_CPP_VMODULE="thunk_executor=2", TF_CPP_MIN_LOG_LEVEL="0")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    log = subprocess.run(
        [sys.executable, "-c", _SEQUENTIAL_PROBE],
        env=env,
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=600,
        check=True,
    ).stdout
    tail = log[log.index("COMPILE") : log.index("DONE")]
    found = re.findall(r"ThunkExecutor with (\d+) (?:thunks|nodes).*is_sequential=(\w+)", tail)
    if not found:
        pytest.skip("this jaxlib's thunk executor does not log its execution mode")
    n, sequential = max(found, key=lambda f: int(f[0]))
    assert int(n) > 50 and sequential == "true", found


def test_tick_input_and_carry_layouts_name_every_field(exact_tick):
    inp = hardware.Layout(hardware.TickInput.spec(jnp.float32))
    assert inp.names() == list(hardware.TickInput._fields)
    assert [inp[n].slice for n in ("t", "x_a", "valid", "v_des")] == [
        slice(0, 1),
        slice(1, 3),
        slice(5, 6),
        slice(8, 10),
    ]
    exact_tick.reset()
    _, info = exact_tick(0.0, np.zeros(2), np.array([15.0, 1.0]), True)
    assert set(control.ControlInfo._fields) | {"u", "k"} == set(info)
