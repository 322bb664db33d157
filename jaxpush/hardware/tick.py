"""The controller tick: ``control.step`` compiled ahead of time behind a NumPy signature.

``tick(t, x_a_um | None, x_u_um | None, valid) -> (u (2,) rad/s, info)`` is what the loop
calls per frame (:data:`Tick`); :func:`make_tick` builds one from any controller of
:mod:`jaxpush.control` (:class:`ControllerTick`, with the exact QP or a proxsuite QP).

Every argument that crosses into the compiled step is a few flat vectors ("parts") whose
fields are named by a :class:`Layout` (built from a pytree's leaf paths and shapes): the
controller's arrays, the frame input :class:`TickInput`, the carry :class:`TickCarry`
(controller state, then u and the diagnostics of the last tick) and, for proxsuite, the QP
of :class:`QPStage` and :class:`jaxpush.qp.QPSolution`. Packing and unpacking go through the
same layout, so no offset is written by hand. A part holds at most
:data:`SEQUENTIAL_BUFFER_BYTES`: XLA's CPU runtime runs a program whose every buffer is that
small kernel after kernel on the calling thread instead of through its dataflow executor
(which, for the tick's ≈ 110 tiny kernels, cost a quarter of the executable's time). In
float32 that holds for controllers of up to 64 neurons; with 128 a weight matrix alone is
larger and the step runs through the dataflow executor again (same results, slower).

Units: s, µm, rad/s.
"""

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from jaxpush import compiling, control
from jaxpush._types import Observation, Reference, Scalar, Vec2
from jaxpush.qp import ProxsuiteDiskQP, QPProblem, QPSolution

__all__ = [
    "ControllerTick",
    "Layout",
    "QPStage",
    "SEQUENTIAL_BUFFER_BYTES",
    "Tick",
    "TickCarry",
    "TickInfo",
    "TickInput",
    "info_numbers",
    "make_tick",
]

Tick = Callable[[float, np.ndarray | None, np.ndarray | None, bool], tuple[np.ndarray, Mapping]]

# XLA:CPU's ThunkExecutor runs a program's kernels in sequence on the calling thread when no
# kernel touches a buffer larger than this (`execute_sequential_buffer_threshold`, xla/
# backends/cpu/runtime/thunk_executor.h); otherwise every kernel goes through its dataflow
# executor. The 32-neuron adaptive tick's executable, side by side in one process: 94 µs
# median with one vector per argument (204 and 162 float32), 71 µs in parts, the same bits.
SEQUENTIAL_BUFFER_BYTES = 512


def info_numbers(info) -> dict[str, float | list]:
    """The numeric entries of a tick's info (a mapping or NamedTuple) as floats / lists;
    entries that are not numbers are dropped."""
    out = {}
    if isinstance(info, Mapping):
        items = info.items()
    elif hasattr(info, "_asdict"):
        items = info._asdict().items()
    else:
        return out
    for k, v in items:
        try:
            a = np.asarray(v, float)
            out[str(k)] = float(a) if a.size == 1 else a.tolist()
        except (TypeError, ValueError):
            continue
    return out


# --------------------------------------------------------------------------- layouts


class Leaf(NamedTuple):
    """One field of a :class:`Layout`: its dotted name, shape, dtype, the part that holds it
    and its place in that part."""

    name: str
    shape: tuple[int, ...]
    dtype: np.dtype
    part: int
    slice: slice


def _path_name(path) -> str:
    parts = []
    for key in path:
        for attr in ("name", "key", "idx"):
            if hasattr(key, attr):
                parts.append(str(getattr(key, attr)))
                break
    return ".".join(parts)


class Layout:
    """The leaves of a pytree ↔ named slices of a tuple of flat vectors ("parts") of one
    dtype.

    Built from an example tree (arrays or ``jax.ShapeDtypeStruct``); each leaf is named by
    its path (``"state.adapt.W_u"``, ``"u"``, ``"info.s"``) and keeps its shape and dtype, so
    :meth:`unpack` restores the tree exactly (casts to the vectors' float dtype are exact
    for bools and small ints). Leaves fill parts in tree order; a part takes at most
    ``max_part_size`` elements (None: everything is one part) and a leaf is never cut, so a
    leaf larger than that is a part of its own. An executable argument costs one buffer per
    part instead of one per pytree leaf.
    """

    def __init__(self, tree, max_part_size: int | None = None):
        if max_part_size is not None and max_part_size < 1:
            raise ValueError(f"max_part_size: expected a positive size, got {max_part_size!r}")
        with_paths, self.treedef = jtu.tree_flatten_with_path(tree)
        leaves, sizes = [], [0]
        for path, x in with_paths:
            shape = tuple(np.shape(x))
            n = math.prod(shape)
            if max_part_size is not None and sizes[-1] and sizes[-1] + n > max_part_size:
                sizes.append(0)
            i = sizes[-1]
            dtype = np.dtype(jnp.result_type(x))
            leaves.append(Leaf(_path_name(path), shape, dtype, len(sizes) - 1, slice(i, i + n)))
            sizes[-1] += n
        self.leaves: tuple[Leaf, ...] = tuple(leaves)
        self.part_sizes: tuple[int, ...] = tuple(sizes)
        self.size: int = sum(sizes)
        self._by_name = {leaf.name: leaf for leaf in leaves}
        self._host_plan = [(f.part, f.slice, len(f.shape)) for f in leaves]

    def __getitem__(self, name: str) -> Leaf:
        return self._by_name[name]

    def names(self, prefix: str = "") -> list[str]:
        """Leaf names (those under ``prefix.`` when given)."""
        if not prefix:
            return [leaf.name for leaf in self.leaves]
        return [leaf.name for leaf in self.leaves if leaf.name.startswith(prefix + ".")]

    def specs(self, dtype) -> tuple[jax.ShapeDtypeStruct, ...]:
        """The parts as abstract arrays of ``dtype`` (to compile against)."""
        return tuple(jax.ShapeDtypeStruct((n,), dtype) for n in self.part_sizes)

    def pack(self, tree, dtype) -> tuple[jax.Array, ...]:
        """``tree`` (same structure) → the parts, vectors of ``dtype`` (traceable)."""
        parts = [[] for _ in self.part_sizes]
        for leaf, x in zip(self.leaves, self.treedef.flatten_up_to(tree), strict=True):
            parts[leaf.part].append(jnp.ravel(jnp.asarray(x)).astype(dtype))
        return tuple(jnp.concatenate(p) if p else jnp.zeros((0,), dtype) for p in parts)

    def pack_host(self, tree, dtype) -> tuple[np.ndarray, ...]:
        """Like :meth:`pack`, in NumPy (the per-frame input on the host: a few µs)."""
        out = [np.empty(n, dtype) for n in self.part_sizes]
        leaves = self.treedef.flatten_up_to(tree)
        for (part, where, nd), x in zip(self._host_plan, leaves, strict=True):
            out[part][where] = x if nd <= 1 else np.ravel(x)
        return tuple(out)

    def unpack(self, parts):
        """The parts (JAX or NumPy vectors) → the tree, each leaf in its shape and dtype."""
        if len(parts) != len(self.part_sizes):
            raise ValueError(f"parts: expected {len(self.part_sizes)} vectors, got {len(parts)}")
        leaves = [parts[f.part][f.slice].reshape(f.shape).astype(f.dtype) for f in self.leaves]
        return jtu.tree_unflatten(self.treedef, leaves)


def _spec_of(x) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(np.shape(x), jnp.result_type(x))


def _host(parts) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(p) for p in parts)


def _zeros_like(spec):
    return jtu.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), spec)


class TickInput(NamedTuple):
    """One frame as the compiled step receives it (host → device).

    Attributes:
      t: time since the tick's t0, s.  x_a, x_u: observed centres, µm.
      valid: 1 for a valid observation, 0 otherwise.  x_des, v_des: the reference sample,
      µm and µm/s.
    """

    t: Scalar
    x_a: Vec2
    x_u: Vec2
    valid: Scalar
    x_des: Vec2
    v_des: Vec2

    @classmethod
    def spec(cls, dtype) -> "TickInput":
        shapes = {"t": (), "x_a": (2,), "x_u": (2,), "valid": (), "x_des": (2,), "v_des": (2,)}
        return cls(**{k: jax.ShapeDtypeStruct(s, dtype) for k, s in shapes.items()})

    def observation(self) -> Observation:
        return Observation(t=self.t, x_a=self.x_a, x_u=self.x_u, valid=self.valid > 0.5)

    def reference(self) -> Reference:
        # x_ref (the metrics' point) is not the controller's business: the lookahead point
        return Reference(x_des=self.x_des, v_des=self.v_des, x_ref=self.x_des)


class TickCarry(NamedTuple):
    """What stays on the device between ticks: the controller state, then the command
    and the diagnostics (:class:`jaxpush.control.ControlInfo`) of the last tick."""

    state: Any
    u: Vec2
    info: Any


class QPStage(NamedTuple):
    """The proxsuite backend's hand-over from ``pre`` to the host QP and ``post``: the QP
    in standard form (read back to the host) and what the controller's ``finish`` needs
    (it stays on the device); each field has a layout of its own."""

    problem: QPProblem
    pending: Any


class TickInfo(Mapping):
    """Per-tick diagnostics as a read-only mapping over the carry's parts read back.

    Keys are the :class:`jaxpush.control.ControlInfo` fields (``s``, ``active``,
    ``constraint``, ``feasible``, ``xdot_u_pred`` …, scalars as float, vectors as (n,)
    arrays; those chosen with ``make_tick(..., info=...)``) plus ``u``, ``k`` (the reference
    index used) and, for the proxsuite backend, ``qp_iterations``. Values are decoded on
    access, so building one costs nothing on the hot path. ``tick_error`` (1.0) is the only
    key when the tick failed.
    """

    __slots__ = ("_parts", "_leaves", "_extra")

    def __init__(self, parts: Mapping[int, np.ndarray], leaves: Mapping[str, Leaf], extra=None):
        self._parts, self._leaves, self._extra = parts, leaves, extra or {}

    def __getitem__(self, key):
        if key in self._extra:
            return self._extra[key]
        leaf = self._leaves[key]
        vec, s = self._parts[leaf.part], leaf.slice
        return float(vec[s.start]) if s.stop == s.start + 1 else vec[s].copy()

    def __iter__(self):
        yield from self._leaves
        yield from self._extra

    def __len__(self):
        return len(self._leaves) + len(self._extra)

    def __repr__(self):
        return f"TickInfo({dict(self)!r})"


# --------------------------------------------------------------------------- the tick


class ControllerTick:
    """The compiled controller step behind the loop's NumPy tick signature.

    ``tick(t, x_a_um | None, x_u_um | None, valid) -> (u (2,) float64 rad/s, TickInfo)``.

    Backends:
      "exact"      ``control.step`` (the exact closed-form QP inside) compiled ahead of
                   time as ONE XLA executable ``carry' = f(params, carry, input)`` over
                   the parts of three layouts (module docstring): the controller's
                   arrays, the :class:`TickCarry` (it stays on the device between ticks;
                   the host reads back the part that holds u and the diagnostics) and the
                   :class:`TickInput` of this frame. Any controller of
                   :mod:`jaxpush.control` works.
      "proxsuite"  any controller (``problem`` → host QP → ``finish``): two compiled
                   pieces around a :class:`jaxpush.qp.ProxsuiteDiskQP` solve in NumPy —
                   ``pre`` (the prediction errors, the online weight update, the ideal
                   velocities and the :class:`jaxpush.qp.QPProblem`, as a
                   :class:`QPStage`) and ``post`` (command, next state, diagnostics). The
                   QP is the inscribed-64-gon problem, so u differs from the exact step by
                   at most the polygon bound of :func:`jaxpush.qp.polygon_error_bound`
                   (plus proxsuite's tolerance); if proxsuite fails (not solved) its
                   fallback value is used and ``feasible`` = 0.

    Time: the controller sees t − t0 (t0 = the first tick's t unless given), subtracted in
    float64 on the host, so a float32 controller keeps sub-millisecond frame intervals
    even on a clock that reads 10⁵ s.

    References: a :class:`Reference` with a leading time axis (the sequence of
    :func:`jaxpush.trajectories.references`) is indexed by the tick count k (the frame
    index, as in the simulator's rollout) or, when ``dt`` is given, by round((t − t0)/dt);
    the index is held at the last sample. A Reference without time axis is constant. A
    callable ``references(t_rel, k) -> (x_des, v_des)`` is called per tick.

    Bad data never raises: a missing, non-finite or wrongly shaped position or
    ``valid = False`` gives an invalid observation (last valid positions, u = 0 by the
    controller, no adaptation); any other failure returns u = 0 with
    ``info = {"tick_error": 1.0}`` and is counted in ``errors`` (``last_error`` keeps it).

    Attributes:
      state: the controller state after the last tick (a :class:`ControlState`, on host).
      k: ticks so far.  t0: the time origin (None before the first tick).
      compile_s: ahead-of-time compile time.  backend, dtype.
    """

    def __init__(
        self,
        controller,
        state0=None,
        references=None,
        *,
        backend: str = "exact",
        dtype=None,
        dt: float | None = None,
        t0: float | None = None,
        n_sides: int = 64,
        eps_abs: float = 1e-9,
        warmup: bool = True,
        info: Sequence[str] | None = None,
        part_bytes: int | None = SEQUENTIAL_BUFFER_BYTES,
    ):
        if backend not in ("exact", "proxsuite"):
            raise ValueError(f"backend: expected 'exact' or 'proxsuite', got {backend!r}")
        self._info_fields = None if info is None else tuple(info)
        for name in self._info_fields or ():
            if name not in control.ControlInfo._fields:
                raise ValueError(
                    f"info: {name!r} is not a ControlInfo field "
                    f"({', '.join(control.ControlInfo._fields)})"
                )
        arrays, self._static = eqx.partition(controller, eqx.is_array)
        p_leaves = jtu.tree_leaves(arrays)
        floats = [x for x in p_leaves if jnp.issubdtype(jnp.result_type(x), jnp.floating)]
        self.dtype = jnp.dtype(dtype or (jnp.result_type(*floats) if floats else jnp.float32))
        state0 = controller.init() if state0 is None else state0
        self.backend = backend
        self.controller = controller
        self.set_references(references, dt=dt, t0=t0)

        dtype_ = self.dtype
        if part_bytes is not None and not (isinstance(part_bytes, int) and part_bytes > 0):
            raise ValueError(f"part_bytes: expected a positive int or None, got {part_bytes!r}")
        part = None if part_bytes is None else max(1, part_bytes // np.dtype(dtype_).itemsize)
        self._params = Layout(arrays, part)
        self._input = Layout(TickInput.spec(dtype_), part)
        state_s = jtu.tree_map(_spec_of, state0)
        in_s = self._input.specs(dtype_)
        p_s = self._params.specs(dtype_)

        def info_of(p, s, i):
            return control.step(self._controller(p), s, *self._frame(i))[2]

        info_s = self._emitted(jax.eval_shape(info_of, p_s, state_s, in_s))
        self._carry_spec = TickCarry(state_s, jax.ShapeDtypeStruct((2,), dtype_), info_s)
        self._carry = Layout(self._carry_spec, part)
        info_keys = [n.split(".", 1)[1] for n in self._carry.names("info")]
        self._info_leaves = {
            "u": self._carry["u"],
            **{k: self._carry["info." + k] for k in info_keys},
        }
        # the parts the host reads after every tick (u and the diagnostics follow the state)
        self._report_parts = sorted({leaf.part for leaf in self._info_leaves.values()})
        self._u_leaf = self._carry["u"]

        self._pvec = jax.device_put(self._params.pack(arrays, dtype_))
        self._carry0 = jax.device_put(self._carry_of_state(state0))
        self._cvec = self._carry0
        t_c = time.perf_counter()
        if backend == "exact":
            self._f = compiling.jit(self._exact).lower(self._pvec, self._cvec, in_s).compile()
        else:
            self._qp = ProxsuiteDiskQP(n_sides=n_sides, eps_abs=eps_abs)
            stage_s = jax.eval_shape(self._stage, self._pvec, self._cvec, in_s)
            self._problem_layout = Layout(stage_s.problem, part)
            self._pending_layout = Layout(stage_s.pending, part)
            self._solution = Layout(
                QPSolution(
                    u=jax.ShapeDtypeStruct((2,), dtype_),
                    active=jax.ShapeDtypeStruct((), jnp.int32),
                    feasible=jax.ShapeDtypeStruct((), jnp.bool_),
                ),
                part,
            )
            self._pre = compiling.jit(self._pre_fn).lower(self._pvec, self._cvec, in_s).compile()
            pending_s = self._pending_layout.specs(dtype_)
            sol_s = self._solution.specs(dtype_)
            self._post = (
                compiling.jit(self._post_fn)
                .lower(self._pvec, self._cvec, in_s, pending_s, sol_s)
                .compile()
            )
        self.compile_s = time.perf_counter() - t_c
        self.k = 0
        self.errors = 0
        self.last_error: str | None = None
        self._last_xa = np.zeros(2)
        self._last_xu = np.zeros(2)
        self._last_t = 0.0
        self._np_dtype = np.dtype(dtype_)
        if warmup:
            self._warmup()

    def set_references(
        self, references, *, dt: float | None = None, t0: float | None = None
    ) -> None:
        """Track other references (host-side only: nothing is recompiled); see the class
        doc for the forms, ``dt`` and ``t0``. Does not reset the controller state."""
        if dt is not None and not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")
        self._refs = self._reference_table(references)
        self.dt = dt
        self._t0_given = t0
        self.t0 = t0

    # -- construction helpers
    def _reference_table(self, references):
        if references is None:
            raise ValueError("references: expected a Reference (sequence) or a callable")
        if callable(references) and not isinstance(references, tuple):
            self._ref_fn = references
            return None
        self._ref_fn = None
        x = np.asarray(references[0], np.float64)
        v = np.asarray(references[1], np.float64)
        if x.shape == (2,):
            x, v = x[None], v.reshape(1, 2)
        if x.ndim != 2 or x.shape[1] != 2 or v.shape != x.shape or len(x) == 0:
            raise ValueError(
                f"references: expected x_des, v_des of shape (T, 2) or (2,), got {x.shape}, "
                f"{v.shape}"
            )
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            raise ValueError("references: non-finite x_des or v_des")
        return np.concatenate([x, v], axis=1)

    def _carry_of_state(self, state) -> tuple[jax.Array, ...]:
        """A carry holding ``state``, with u and the diagnostics zero."""
        spec = self._carry_spec
        return self._carry.pack(
            TickCarry(state, _zeros_like(spec.u), _zeros_like(spec.info)), self.dtype
        )

    # -- the compiled pieces (traced)
    def _emitted(self, info):
        """The diagnostics the compiled step outputs: every ControlInfo field, or the chosen
        ones (each output is materialized, so fewer outputs compile to fewer kernels)."""
        if self._info_fields is None:
            return info
        return {name: getattr(info, name) for name in self._info_fields}

    def _controller(self, pvec):
        return eqx.combine(self._params.unpack(pvec), self._static)

    def _frame(self, ivec) -> tuple[Observation, Reference]:
        inp = self._input.unpack(ivec)
        return inp.observation(), inp.reference()

    def _exact(self, pvec, cvec, ivec):
        state = self._carry.unpack(cvec).state
        u, state, info = control.step(self._controller(pvec), state, *self._frame(ivec))
        carry = TickCarry(state, u.astype(self.dtype), self._emitted(info))
        return self._carry.pack(carry, self.dtype)

    def _stage(self, pvec, cvec, ivec) -> QPStage:
        state = self._carry.unpack(cvec).state
        return QPStage(*self._controller(pvec).problem(state, *self._frame(ivec)))

    def _pre_fn(self, pvec, cvec, ivec):
        stage = self._stage(pvec, cvec, ivec)
        return (
            self._problem_layout.pack(stage.problem, self.dtype),
            self._pending_layout.pack(stage.pending, self.dtype),
        )

    def _post_fn(self, pvec, cvec, ivec, pending, sol):
        ctrl = self._controller(pvec)
        state = self._carry.unpack(cvec).state
        obs, _ = self._frame(ivec)
        pending = self._pending_layout.unpack(pending)
        u, state, info = ctrl.finish(state, obs, pending, self._solution.unpack(sol))
        carry = TickCarry(state, u.astype(self.dtype), self._emitted(info))
        return self._carry.pack(carry, self.dtype)

    def _warmup(self):
        x_des = self._refs[0, :2] if self._refs is not None else np.zeros(2)
        z = np.zeros(2)
        inp = self._input.pack_host(TickInput(0.0, z, z, 0.0, x_des, z), self._np_dtype)
        for _ in range(3):  # the first calls build the C++ fast path and allocate
            if self.backend == "exact":
                _host(self._f(self._pvec, self._carry0, inp))
            else:
                problem, pending = self._pre(self._pvec, self._carry0, inp)
                self._solve(problem)
                q = self._solution.pack_host(
                    QPSolution(u=z, active=0, feasible=0.0), self._np_dtype
                )
                _host(self._post(self._pvec, self._carry0, inp, pending, q))

    def _solve(self, problem) -> tuple[np.ndarray, ...]:
        u, qi = self._qp.solve(*self._problem_layout.unpack(_host(problem)))
        self._qp_iter = qi.iterations
        sol = QPSolution(u=u, active=qi.active, feasible=float(qi.feasible))
        return self._solution.pack_host(sol, self._np_dtype)

    # -- the tick
    def _position(self, x, last):
        if x is None:
            return last, False
        try:
            a = np.asarray(x, np.float64).reshape(-1)
        except (TypeError, ValueError):
            return last, False
        # math.isfinite on the two floats: a tenth of np.isfinite(a).all() per frame
        if a.shape != (2,) or not (math.isfinite(a[0]) and math.isfinite(a[1])):
            return last, False
        return a, True

    def __call__(self, t, x_a=None, x_u=None, valid=True):
        try:
            t = float(t)
            if self.t0 is None:
                self.t0 = t if math.isfinite(t) else 0.0
            t_rel = t - self.t0
            ok_t = math.isfinite(t_rel)
            if not ok_t:
                t_rel = self._last_t
            xa, ok_a = self._position(x_a, self._last_xa)
            xu, ok_u = self._position(x_u, self._last_xu)
            ok = bool(valid) and ok_a and ok_u and ok_t
            if ok:
                self._last_xa, self._last_xu, self._last_t = xa, xu, t_rel
            k = self.k
            if self._ref_fn is not None:
                r = self._ref_fn(t_rel, k)
                ref = np.concatenate(
                    [
                        np.asarray(r[0], np.float64).reshape(2),
                        np.asarray(r[1], np.float64).reshape(2),
                    ]
                )
                k_ref = k
            else:
                n = len(self._refs)
                k_ref = k if self.dt is None else int(round(t_rel / self.dt))
                k_ref = min(max(k_ref, 0), n - 1)
                ref = self._refs[k_ref]
            frame = TickInput(t_rel, xa, xu, 1.0 if ok else 0.0, ref[:2], ref[2:])
            inp = self._input.pack_host(frame, self._np_dtype)
            extra = {"k": float(k_ref)}
            if self.backend == "exact":
                cvec = self._f(self._pvec, self._cvec, inp)
            else:
                problem, pending = self._pre(self._pvec, self._cvec, inp)
                q = self._solve(problem)
                cvec = self._post(self._pvec, self._cvec, inp, pending, q)
                extra["qp_iterations"] = float(self._qp_iter)
            out = {i: np.asarray(cvec[i]) for i in self._report_parts}
            u_leaf = self._u_leaf
            u = out[u_leaf.part][u_leaf.slice].astype(np.float64)
            if not (math.isfinite(u[0]) and math.isfinite(u[1])):
                raise FloatingPointError("non-finite command")
            self._cvec = cvec
            self.k = k + 1
            return u, TickInfo(out, self._info_leaves, extra)
        except Exception as e:  # the loop must never see an exception from the tick
            self.errors += 1
            self.last_error = f"{type(e).__name__}: {e}"
            self.k += 1
            return np.zeros(2), {"tick_error": 1.0}

    def reset(self, state0=None) -> None:
        """Back to the initial (or a given) controller state, tick count 0, t0 unset."""
        if state0 is None:
            self._cvec = self._carry0
        else:
            self._cvec = jax.device_put(self._carry_of_state(state0))
        self.k = 0
        self.t0 = self._t0_given
        self._last_xa, self._last_xu, self._last_t = np.zeros(2), np.zeros(2), 0.0

    @property
    def part_sizes(self) -> dict[str, tuple[int, ...]]:
        """Elements per part of each argument of the exact step (``params``, ``carry``,
        ``input``): the step runs its kernels in sequence when every part, times the item
        size, is at most :data:`SEQUENTIAL_BUFFER_BYTES` (and no intermediate is larger)."""
        return {
            "params": self._params.part_sizes,
            "carry": self._carry.part_sizes,
            "input": self._input.part_sizes,
        }

    @property
    def state(self):
        """The controller state after the last tick (host NumPy leaves)."""
        return self._carry.unpack(_host(self._cvec)).state


def make_tick(
    controller,
    state0=None,
    references=None,
    dtype=None,
    *,
    backend: str = "exact",
    dt: float | None = None,
    t0: float | None = None,
    n_sides: int = 64,
    warmup: bool = True,
    info: Sequence[str] | None = None,
    part_bytes: int | None = SEQUENTIAL_BUFFER_BYTES,
) -> ControllerTick:
    """A :class:`ControllerTick` (AOT-compiled, warmed up) for the real-time loop.

    Args:
      controller: a controller of :mod:`jaxpush.control` (``make_controller``).
      state0: its initial state (default ``controller.init()``).
      references: Reference sequence (T, 2)/(T, 2), a constant Reference, or a callable
        ``(t_rel, k) -> (x_des, v_des)``; see :class:`ControllerTick`.
      dtype: the compiled dtype (default: the controller's float dtype).
      backend: "exact" or "proxsuite".
      dt: index references by time (s per sample) instead of by tick count.
      t0: time origin subtracted from t (default: the first tick's t).
      n_sides: polygon sides of the proxsuite backend.
      info: the :class:`jaxpush.control.ControlInfo` fields the tick reports (None: all).
        Every reported field is one more output of the compiled step; on the exact
        backend all eleven cost 15 of its 109 fused kernels (a 16-neuron adaptive QP),
        the six scalars ``("s", "active", "constraint", "feasible", "valid", "adapted")``
        cost 5.
      part_bytes: the most bytes of one part of an argument (module docstring); None: one
        vector per argument (the benchmark's comparison; same results, slower above 512
        bytes).

    Latency: a tick costs one executable call (exact) — the floor of an XLA CPU dispatch —
    plus a few µs of NumPy. Call ``jax.config.update("jax_cpu_enable_async_dispatch",
    False)`` before the first JAX computation (jax 0.10 does not read the environment
    variable JAX_CPU_ENABLE_ASYNC_DISPATCH): the step then runs on the calling thread
    instead of being handed to a worker thread and waited for, which halves the tick on a
    CPU.
    """
    return ControllerTick(
        controller,
        state0,
        references,
        backend=backend,
        dtype=dtype,
        dt=dt,
        t0=t0,
        n_sides=n_sides,
        warmup=warmup,
        info=info,
        part_bytes=part_bytes,
    )
