"""Offline fitting of the motion model: MSE of the prediction errors, Adam, many fits at once.

Notation (paper §IV-A, eq. (prediction_error); §V-A for e^test):
  e_k        = ẋ_k − ĝ_k(x_r) u, prediction error of row (x_r, ẋ_u, ẋ_r, u), µm/s
  c_k        = mean ‖ẋ_k‖² over the training rows, µm²/s² (normalizer)
  L          = ½ (mean ‖e_u‖² / c_u + mean ‖e_r‖² / c_r), the objective (dimensionless:
               1 for the zero model, 0 for a perfect fit)
  e_k^test   = ‖ẋ_k − ĝ_k u‖ / ‖ẋ_k‖, averaged over the test rows with ‖ẋ_k‖ above a
               stated floor (a fraction; the paper prints it as a percentage)

Conditioning: the objective is normalized by c_k, and every parameter array (W_u, W_r,
centres μ, widths σ) takes Adam steps of size ``lr`` × (its initial RMS value), which is
Adam on the parameters rescaled to unit size. The returned model is the plain model in
physical units.

Compiled program: one ``eqx.filter_jit`` around a chunk of ``cfg.chunk`` full-batch Adam
steps (``lax.scan``), followed by the test-set evaluation and the early-stopping
bookkeeping; the host loops over chunks and draws the progress bar in between. Steps
past ``cfg.steps`` or after an early stop are masked, so every chunk has the same shape
and the program is traced once. :func:`fit_many` runs the same chunk program under
``jax.vmap`` for every group of same-shaped models (seeds, learning rates, ... any models
with the same tree structure and shapes; the activation is structure, so each activation
is its own group), or on CPU runs the members through the single-fit program on a pool of
threads (one per core: XLA runs a small fit on one core and releases the GIL), which is
compiled once per group either way.
"""

import collections
import dataclasses
import functools
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import optax

from jaxpush import compiling, threads, tree
from jaxpush import config as C
from jaxpush._types import Array, Bool, Float, Int, Scalar
from jaxpush.data import DataError, Dataset, take_rows, validate
from jaxpush.model import AbstractModel
from jaxpush.progress import LossProgress

__all__ = [
    "FIT_SCALARS_PER_ROW_NEURON",
    "ETest",
    "FitConfig",
    "FitDivergedError",
    "History",
    "binned_gains",
    "e_test",
    "e_test_many",
    "failed",
    "fit",
    "fit_many",
    "loss",
    "loss_normalizers",
    "memory_bytes",
    "mse",
    "relative_errors",
]


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """The [fit] TOML section."""

    lr: float = C.spec(3e-2, gt=0)  # Adam step, relative to each parameter array's initial RMS, –
    # full-batch Adam steps (the history keeps one loss per step)
    steps: int = C.spec(1500, ge=1, le=1_000_000, reason="a million full-batch steps take hours")
    # steps per compiled chunk (progress and early-stopping granularity)
    chunk: int = C.spec(250, ge=1, le=1_000_000, reason="fit.steps' bound")
    # seed of the model initialization and of the split (used by cli_fit)
    seed: int = C.spec(0, ge=0, lt=2**31, reason="a 32-bit PRNG key; larger seeds wrap around")
    patience: int = C.spec(0, ge=0)  # chunks without test-loss improvement to stop; 0 = off
    min_delta: float = C.spec(0.0, ge=0, lt=1)  # relative test-loss decrease that counts, –
    test_fraction: float = C.spec(0.2, gt=0, lt=1)  # share of rows held out for testing, –
    split: Literal["auto", "track", "time"] = "auto"  # how rows are held out (data.split)
    # number of time blocks for split = "time"; the split lists every block in memory
    split_blocks: int = C.spec(10, ge=2, le=10_000, reason="blocks beyond the rows are empty")
    # rows with ‖ẋ_k‖ below this are left out of e_k^test, µm/s
    speed_floor_um_s: float = C.spec(1.0, ge=0)
    contact_tol: float = C.spec(0.0, ge=0, lt=1)  # accepted overlap: rows need s ≥ 1 − tol, –
    train_features: bool = True  # also train centres μ and widths σ (frozen online)
    b1: float = C.spec(0.9, ge=0, lt=1)  # Adam first-moment decay, –
    b2: float = C.spec(0.999, ge=0, lt=1)  # Adam second-moment decay, –

    def __post_init__(self):
        C.check(self, "fit")


# Scalars a full-batch fit holds per data row and neuron: the features, their derivatives
# and the backward pass of one gradient (XLA's temporary buffers hold 5 for every model
# family), rounded up for the test-set evaluation that runs beside it.
FIT_SCALARS_PER_ROW_NEURON = 8


def memory_bytes(n_rows: int, neurons: int, itemsize: int) -> int:
    """Estimated bytes of one fit over ``n_rows`` rows of a model with ``neurons`` neurons in
    a dtype of ``itemsize`` bytes (``fit_many`` holds one such fit per model)."""
    return n_rows * neurons * FIT_SCALARS_PER_ROW_NEURON * itemsize


class FitDivergedError(RuntimeError):
    """The fit's loss or weights became non-finite (too large a step, or data whose squares
    overflow the dtype). A runtime fault, not malformed input: the config and the data were
    valid, the optimization was not (the CLI exits 1)."""


class History(NamedTuple):
    """Record of one fit (host arrays).

    Attributes:
      train_loss: (steps_run,) objective L on the training rows before each step.
      eval_step: (k,) step count at the end of each chunk.
      test_loss: (k,) objective L on the test rows at the end of each chunk (c_k of the
        training rows), or None without test data.
      best_step: step count of the returned parameters.
      steps_run: Adam steps taken.
      stopped_early: whether early stopping ended the fit.
      seconds: wall time of the fit (for fit_many: of its group), s.
    """

    train_loss: np.ndarray
    eval_step: np.ndarray
    test_loss: np.ndarray | None
    best_step: int
    steps_run: int
    stopped_early: bool
    seconds: float

    def to_dict(self) -> dict:
        def clean(a):
            return None if a is None else [None if not math.isfinite(x) else x for x in a.tolist()]

        return {
            "train_loss": clean(self.train_loss),
            "eval_step": self.eval_step.tolist(),
            "test_loss": clean(self.test_loss),
            "best_step": self.best_step,
            "steps_run": self.steps_run,
            "stopped_early": self.stopped_early,
            "seconds": self.seconds,
        }


# ---------------------------------------------------------------------------- objective


class _Rows(NamedTuple):
    x_r: Float[Array, "n 2"]
    v_u: Float[Array, "n 2"]
    v_r: Float[Array, "n 2"]
    u: Float[Array, "n 2"]
    w: Float[Array, " n"]  # 1 for a data row, 0 for padding (fit_many pads to a common n)


def _rows(ds: Dataset, n: int | None = None) -> _Rows:
    """The rows of ``ds``, padded to ``n`` with zero-weight copies of row 0 (on the host)."""
    k = len(ds)
    n = k if n is None else n
    w = tree.to_device(np.concatenate([np.ones(k), np.zeros(n - k)]), ds.x_r.dtype)
    if n > k:
        ds = _padded(ds, n)
    return _Rows(ds.x_r, ds.v_u, ds.v_r, ds.u, w)


def loss_normalizers(train: Dataset) -> Float[Array, "2"]:
    """(c_u, c_r) = mean ‖ẋ_k‖² over the rows, µm²/s², floored away from zero."""
    c = jnp.stack([jnp.mean(jnp.sum(train.v_u**2, -1)), jnp.mean(jnp.sum(train.v_r**2, -1))])
    return jnp.maximum(c, jnp.finfo(c.dtype).tiny)


def _sq_errors(model: AbstractModel, data) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    pu, pr = jax.vmap(model)(data.x_r, data.u)
    return jnp.sum((data.v_u - pu) ** 2, -1), jnp.sum((data.v_r - pr) ** 2, -1)


def loss(model: AbstractModel, data: Dataset, c: Float[Array, "2"]) -> Scalar:
    """Objective L = ½ (mean ‖e_u‖²/c_u + mean ‖e_r‖²/c_r), paper eq. (prediction_error)."""
    eu, er = _sq_errors(model, data)
    return 0.5 * (jnp.mean(eu) / c[0] + jnp.mean(er) / c[1])


def mse(model: AbstractModel, data: Dataset) -> tuple[Scalar, Scalar]:
    """(mean ‖e_u‖², mean ‖e_r‖²), µm²/s²."""
    eu, er = _sq_errors(model, data)
    return jnp.mean(eu), jnp.mean(er)


def relative_errors(
    model: AbstractModel, data: Dataset
) -> tuple[Float[Array, " n"], Float[Array, " n"], Float[Array, " n"], Float[Array, " n"]]:
    """Per row: (‖e_u‖/‖ẋ_u‖, ‖e_r‖/‖ẋ_r‖, ‖ẋ_u‖, ‖ẋ_r‖); the ratios are inf at zero speed."""
    eu, er = _sq_errors(model, data)
    su = jnp.sqrt(jnp.sum(data.v_u**2, -1))
    sr = jnp.sqrt(jnp.sum(data.v_r**2, -1))
    return jnp.sqrt(eu) / su, jnp.sqrt(er) / sr, su, sr


class ETest(NamedTuple):
    """Relative test errors (fractions) and the rows they average over."""

    e_u: float
    e_r: float
    n_u: int  # rows with ‖ẋ_u‖ > floor
    n_r: int  # rows with ‖ẋ_r‖ > floor
    n: int  # rows in the data set
    speed_floor_um_s: float

    def to_dict(self) -> dict:
        d = self._asdict()
        for k in ("e_u", "e_r"):
            d[k] = None if not math.isfinite(d[k]) else d[k]
        return d


def e_test(model: AbstractModel, data: Dataset, speed_floor_um_s: float = 1.0) -> ETest:
    """e_k^test of paper §V-A averaged over rows whose ‖ẋ_k‖ exceeds the floor (µm/s).

    NaN (with n_k = 0) when no row exceeds the floor.
    """
    return e_test_many([model], [data], speed_floor_um_s)[0]


def failed(hist: History, fail_fraction: float = 0.9) -> bool:
    """Did the fit fail to train? Its final training objective L is non-finite, or not below
    ``fail_fraction`` × min(L at initialization, 1) (L = 1 is the zero model by construction
    of the normalizers): it explains less than (1 − fail_fraction) of the variance the zero
    model leaves, or it barely moved from its initialization."""
    lo = np.asarray(hist.train_loss, float)
    if lo.size == 0 or not np.all(np.isfinite(lo[-1:])):
        return True
    first = lo[0] if math.isfinite(lo[0]) else 1.0
    return bool(lo[-1] >= fail_fraction * min(first, 1.0))


def _padded(ds: Dataset, n: int) -> Dataset:
    """The row fields of ``ds`` padded to ``n`` rows with copies of row 0 (on the host)."""
    idx = np.concatenate([np.arange(len(ds)), np.zeros(n - len(ds), int)])
    return Dataset(**{k: take_rows(getattr(ds, k), idx) for k in ("x_r", "v_u", "v_r", "u")})


@compiling.filter_jit
def _ratios(models, rows):
    return jax.vmap(relative_errors)(models, rows)


def e_test_many(models, sets, floor: float) -> list[ETest]:
    """:func:`e_test` of models[i] on sets[i], in one compiled call for same-shaped models.

    The data sets are padded to a common length (the padding is cut off before averaging),
    so the program is compiled once per model shape, not once per data-set size.
    """
    n = max(len(d) for d in sets)
    rows = tree.stack([_padded(d, n) for d in sets])
    ru, rr, su, sr = (np.asarray(a, np.float64) for a in _ratios(tree.stack(models), rows))
    out = []
    for i, d in enumerate(sets):
        k = len(d)
        mu, mr = su[i, :k] > floor, sr[i, :k] > floor
        out.append(
            ETest(
                e_u=float(ru[i, :k][mu].mean()) if mu.any() else float("nan"),
                e_r=float(rr[i, :k][mr].mean()) if mr.any() else float("nan"),
                n_u=int(mu.sum()),
                n_r=int(mr.sum()),
                n=k,
                speed_floor_um_s=float(floor),
            )
        )
    return out


# ---------------------------------------------------------------------------- compiled chunk


class _Static(NamedTuple):
    """Hashable part of the fit: fixes the compiled program."""

    chunk: int
    steps: int
    patience: int
    min_delta: float
    b1: float
    b2: float


class _State(NamedTuple):
    params: AbstractModel  # trainable leaves (others None)
    opt: optax.ScaleByAdamState
    scales: AbstractModel  # per-leaf step scale, same structure as params
    lr: Scalar
    best: AbstractModel
    best_loss: Scalar
    best_step: Int[Array, ""]
    bad: Int[Array, ""]
    step: Int[Array, ""]
    stopped: Bool[Array, ""]


class _Problem(NamedTuple):
    train: _Rows
    test: _Rows | None
    c: Float[Array, "2"]


# Python-side trace counts of the chunk programs (a retrace shows up here).
_TRACES: collections.Counter = collections.Counter()


def _objective(params, frozen, data: _Rows, c) -> Scalar:
    """L over the weighted rows (padding rows have w = 0); equals :func:`loss` unpadded."""
    eu, er = _sq_errors(eqx.combine(params, frozen), data)
    return 0.5 * (jnp.sum(data.w * eu) / c[0] + jnp.sum(data.w * er) / c[1]) / jnp.sum(data.w)


def _run_chunk(state: _State, frozen, problem: _Problem, hp: _Static):
    """``hp.chunk`` masked Adam steps, then the test evaluation (one fit)."""
    adam = optax.scale_by_adam(b1=hp.b1, b2=hp.b2)

    def step(st: _State, _):
        value, grads = jax.value_and_grad(_objective)(st.params, frozen, problem.train, problem.c)
        upd, opt = adam.update(grads, st.opt)
        active = (st.step < hp.steps) & ~st.stopped
        params = jtu.tree_map(
            lambda p, u, s: jnp.where(active, p - st.lr * s * u, p), st.params, upd, st.scales
        )
        opt = jtu.tree_map(lambda new, old: jnp.where(active, new, old), opt, st.opt)
        return st._replace(
            params=params, opt=opt, step=st.step + active.astype(st.step.dtype)
        ), value

    state, losses = jax.lax.scan(step, state, None, length=hp.chunk)
    if problem.test is None:
        test_loss = jnp.full((), jnp.nan, losses.dtype)
    else:
        test_loss = _objective(state.params, frozen, problem.test, problem.c)
        ran = state.step > state.best_step  # a stopped or finished fit does not re-score
        improved = ran & (test_loss < state.best_loss * (1.0 - hp.min_delta))
        keep = lambda new, old: jtu.tree_map(lambda a, b: jnp.where(improved, a, b), new, old)  # noqa: E731
        bad = jnp.where(improved, 0, state.bad + ran.astype(state.bad.dtype))
        stopped = state.stopped | ((hp.patience > 0) & (bad >= hp.patience))
        state = state._replace(
            best=keep(state.params, state.best),
            best_loss=jnp.where(improved, test_loss, state.best_loss),
            best_step=jnp.where(improved, state.step, state.best_step),
            bad=bad,
            stopped=stopped,
        )
    return state, losses, test_loss


@compiling.filter_jit
def _chunk_one(state, frozen, problem, hp):
    _TRACES["one"] += 1
    return _run_chunk(state, frozen, problem, hp)


@compiling.filter_jit
def _chunk_many(state, frozen, problem, hp, shared: bool):
    _TRACES["many"] += 1
    axis = None if shared else 0
    return jax.vmap(lambda st, fz, pb: _run_chunk(st, fz, pb, hp), in_axes=(0, 0, axis))(
        state, frozen, problem
    )


# ---------------------------------------------------------------------------- drivers


ProgressFn = Callable[[int, int, float, float], None]


def _progress_fn(progress: bool | ProgressFn | None, label: str) -> ProgressFn | None:
    if progress is True:
        return LossProgress(label)
    if not progress:
        return None
    return progress


def _check_data(model: AbstractModel, ds: Dataset, name: str, cfg: FitConfig) -> None:
    try:
        validate(ds, model.r_a, model.r_u, cfg.contact_tol)
    except DataError as e:
        raise DataError(f"{name}: {e}") from None


def _filter_spec(model: AbstractModel, train_features: bool):
    spec = jtu.tree_map(eqx.is_inexact_array, model)
    if not train_features:
        spec = eqx.tree_at(
            lambda m: m.features, spec, replace_fn=lambda f: jtu.tree_map(lambda _: False, f)
        )
    return spec


def _init_state(model: AbstractModel, cfg: FitConfig):
    params, frozen = eqx.partition(model, _filter_spec(model, cfg.train_features))

    def scale(p):
        rms = jnp.sqrt(jnp.mean(p * p))
        return jnp.where(rms > 0, rms, jnp.ones((), p.dtype))

    scales = jtu.tree_map(scale, params)
    dtype = jnp.asarray(model.W_u).dtype
    ints = jnp.zeros((), jnp.int32)
    state = _State(
        params=params,
        opt=optax.scale_by_adam(b1=cfg.b1, b2=cfg.b2).init(params),
        scales=scales,
        lr=jnp.asarray(cfg.lr, dtype),
        best=params,
        best_loss=jnp.asarray(jnp.inf, dtype),
        best_step=ints,
        bad=ints,
        step=ints,
        stopped=jnp.zeros((), bool),
    )
    return state, frozen


def _static(cfg: FitConfig) -> _Static:
    return _Static(cfg.chunk, cfg.steps, cfg.patience, cfg.min_delta, cfg.b1, cfg.b2)


def _group_key(model: AbstractModel, cfg: FitConfig):
    return (*tree.signature(model), _static(cfg), cfg.train_features)


def _problem(train: Dataset, test: Dataset | None, n_train=None, n_test=None) -> _Problem:
    return _Problem(
        _rows(train, n_train),
        None if test is None else _rows(test, n_test),
        loss_normalizers(train),
    )


def _drive(
    state,
    frozen,
    problem,
    hp: _Static,
    batched: bool,
    progress: ProgressFn | None,
    shared: bool = True,
    compiled: threading.Event | None = None,
):
    """Host loop over chunks; returns the final state and per-chunk outputs (host arrays).
    ``compiled`` is set once the first chunk has run (its program is in the jit cache)."""
    n_chunks = -(-hp.steps // hp.chunk)
    losses, tests = [], []
    for _ in range(n_chunks):
        if batched:
            state, lo, te = _chunk_many(state, frozen, problem, hp, shared)
        else:
            state, lo, te = _chunk_one(state, frozen, problem, hp)
        if compiled is not None:
            compiled.set()
        lo, te = np.asarray(lo), np.asarray(te)
        losses.append(lo)
        tests.append(te)
        done = int(np.max(np.asarray(state.step)))
        if progress is not None:
            progress(done, hp.steps, float(np.mean(lo[..., -1])), float(np.mean(te)))
        if bool(np.all(np.asarray(state.stopped))):
            if progress is not None and done < hp.steps:
                progress(hp.steps, hp.steps, float(np.mean(lo[..., -1])), float(np.mean(te)))
            break
    return state, losses, tests


def _finish(state: _State, frozen, losses, tests, has_test: bool, cfg: FitConfig, seconds):
    """One fit's model and History from its (unbatched) final state."""
    steps_run = int(state.step)
    restore = has_test and cfg.patience > 0
    params = state.best if restore else state.params
    model = eqx.combine(params, frozen)
    n_eval = len(tests)
    eval_step = np.minimum(np.arange(1, n_eval + 1) * cfg.chunk, steps_run)
    test_loss = np.asarray(tests, np.float64) if has_test else None
    # a stopped fit keeps evaluating the same parameters; drop those repeats
    keep = np.concatenate([[True], eval_step[1:] > eval_step[:-1]]) if n_eval else np.zeros(0, bool)
    train_loss = np.concatenate(losses)[:steps_run].astype(np.float64)
    leaves = [np.asarray(x) for x in jtu.tree_leaves(eqx.filter(model, eqx.is_inexact_array))]
    if not (all(np.all(np.isfinite(x)) for x in leaves) and np.isfinite(train_loss[-1])):
        bad = np.flatnonzero(~np.isfinite(train_loss))
        at = f"first non-finite loss at step {int(bad[0])}" if bad.size else "non-finite weights"
        raise FitDivergedError(
            f"fit diverged ({at}; lr = {cfg.lr}): lower fit.lr or check the data's units "
            "(velocities in µm/s, commands in rad/s); no model was written"
        )
    hist = History(
        train_loss=train_loss,
        eval_step=eval_step[keep],
        test_loss=None if test_loss is None else test_loss[keep],
        best_step=int(state.best_step) if restore else steps_run,
        steps_run=steps_run,
        stopped_early=bool(state.stopped),
        seconds=seconds,
    )
    return model, hist


def fit(
    model: AbstractModel,
    train: Dataset,
    test: Dataset | None = None,
    cfg: FitConfig = FitConfig(),
    progress: bool | ProgressFn | None = False,
) -> tuple[AbstractModel, History]:
    """Fit ``model`` to ``train`` by full-batch Adam on the objective L.

    Args:
      model: an initialized model (e.g. model.build_model); its radii are used to check
        the data (rows must have s ≥ 1 − cfg.contact_tol).
      train: training rows.
      test: held-out rows for the test-loss history and early stopping (optional).
      cfg: FitConfig.
      progress: True for a text bar on stderr, or a callable
        ``(steps_done, steps_total, train_loss, test_loss)`` called after each chunk.

    Returns:
      (fitted model in physical units, History). With test data and ``cfg.patience > 0``
      the returned parameters are those of the best test loss seen at a chunk end.
    """
    _check_data(model, train, "train", cfg)
    if test is not None:
        _check_data(model, test, "test", cfg)
    t0 = time.perf_counter()
    state, frozen = _init_state(model, cfg)
    problem = _problem(train, test)
    state, losses, tests = _drive(
        state, frozen, problem, _static(cfg), False, _progress_fn(progress, "fit")
    )
    jax.block_until_ready(state)
    return _finish(state, frozen, losses, tests, test is not None, cfg, time.perf_counter() - t0)


def fit_many(
    models: Sequence[AbstractModel],
    train: Dataset | Sequence[Dataset],
    test: Dataset | Sequence[Dataset] | None = None,
    cfg: FitConfig | Sequence[FitConfig] = FitConfig(),
    progress: bool | ProgressFn | None = False,
    batch: Literal["auto", "vmap", "loop"] = "auto",
    workers: int | None = None,
) -> tuple[list[AbstractModel], list[History]]:
    """Fit several models to the same data; same-shaped ones share one compiled program.

    Models are grouped by tree structure, array shapes and the structural part of their
    FitConfig (steps, chunk, patience, min_delta, Adam decays, train_features); ``lr``
    may differ inside a group. With ``batch="vmap"`` each group runs as one jitted
    ``vmap`` of the chunk program of :func:`fit`; with ``batch="loop"`` every model runs
    through the single-fit program, compiled once per group, ``workers`` fits at a time on
    a pool of threads (XLA runs such a small fit on one core and releases the GIL): each
    group's first fit starts before the others (the groups' programs compile side by
    side) and the rest of its group waits until its first chunk has compiled. Either way
    the results equal one-at-a-time fits, bit for bit in "loop". ``"auto"`` picks "loop"
    on the CPU backend, where a batched program is no faster (2 cores, no idle lanes;
    XLA's batched dot products measured 2–3× slower than the loop at p = 64), and "vmap"
    on accelerators.

    Per-model data (e.g. one data set per seed): pass ``train`` (and ``test``) as
    sequences with one Dataset per model. Inside a group the rows are padded to the
    group's largest set with zero-weight rows, so members with different row counts
    still share one compiled program; the objective and its normalizers c_k use the real
    rows only, so each result equals the fit of that model on its own data.

    Args:
      models: initialized models.
      train, test: as for :func:`fit` (shared by all models), or one per model (``test``
        then None or a sequence of the same length).
      cfg: one FitConfig for all models or one per model.
      progress: as for :func:`fit`; in "loop" the steps are summed over all the fits.
      batch: "auto", "vmap" or "loop".
      workers: fits at once in "loop" (default: the cores this process may use).

    Returns:
      (fitted models, histories), in the order of ``models``. Each History's ``seconds``
      is the wall time of its group ("vmap") or of its own fit ("loop", which shares the
      cores with ``workers - 1`` others).
    """
    models = list(models)
    if not models:
        raise ValueError("fit_many: no models given")
    cfgs = [cfg] * len(models) if isinstance(cfg, FitConfig) else list(cfg)
    if len(cfgs) != len(models):
        raise ValueError(f"fit_many: got {len(cfgs)} configs for {len(models)} models")
    if batch == "auto":
        batch = "loop" if jax.default_backend() == "cpu" else "vmap"
    if batch not in ("vmap", "loop"):
        raise ValueError(f"fit_many: batch expected 'auto', 'vmap' or 'loop', got {batch!r}")
    if workers is not None and not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"fit_many: workers expected an int >= 1, got {workers!r}")
    shared = isinstance(train, Dataset)
    if shared:
        if not (test is None or isinstance(test, Dataset)):
            raise ValueError("fit_many: a shared train Dataset needs a shared test Dataset or None")
        trains, tests_ = [train] * len(models), [test] * len(models)
    else:
        trains = list(train)
        tests_ = [None] * len(models) if test is None else list(test)
        if len(trains) != len(models) or len(tests_) != len(models):
            raise ValueError(
                f"fit_many: got {len(trains)} train and {len(tests_)} test sets for "
                f"{len(models)} models"
            )
        if any(isinstance(t, Dataset) for t in tests_) and any(t is None for t in tests_):
            raise ValueError("fit_many: give a test set for every model or for none")
    has_test = tests_[0] is not None
    for i, (m, c) in enumerate(zip(models, cfgs, strict=True)):
        sfx = "" if shared else f"[{i}]"
        _check_data(m, trains[i], f"train{sfx}", c)
        if has_test:
            _check_data(m, tests_[i], f"test{sfx}", c)
    shared_problem = _problem(train, test) if shared else None
    groups: dict = {}
    for i, (m, c) in enumerate(zip(models, cfgs, strict=True)):
        groups.setdefault(_group_key(m, c), []).append(i)
    out_models: list = [None] * len(models)
    out_hist: list = [None] * len(models)
    bar = _progress_fn(progress, "fit_many")
    loop_jobs: list[_LoopJob] = []
    for g, idx in enumerate(groups.values()):
        if isinstance(bar, LossProgress) and batch == "vmap":
            bar.desc = f"fit_many group {g + 1}/{len(groups)} ({len(idx)} models)"
        n_tr = max(len(trains[i]) for i in idx)
        n_te = max(len(tests_[i]) for i in idx) if has_test else None

        def problem_of(i, n_tr=n_tr, n_te=n_te):
            if shared:
                return shared_problem
            return _problem(trains[i], tests_[i], n_tr, n_te)

        if batch == "loop":
            compiled = threading.Event()
            loop_jobs += [
                _LoopJob(i, models[i], problem_of(i), cfgs[i], compiled, j == 0)
                for j, i in enumerate(idx)
            ]
            continue
        t0 = time.perf_counter()
        inits = [_init_state(models[i], cfgs[i]) for i in idx]
        state = tree.stack([s for s, _ in inits])
        frozen = tree.stack([f for _, f in inits])
        problem = shared_problem if shared else tree.stack([problem_of(i) for i in idx])
        hp = _static(cfgs[idx[0]])
        state, losses, tests = _drive(state, frozen, problem, hp, True, bar, shared=shared)
        jax.block_until_ready(state)
        seconds = time.perf_counter() - t0
        for j, i in enumerate(idx):
            one = lambda t, j=j: jtu.tree_map(lambda x: x[j], t)  # noqa: E731
            out_models[i], out_hist[i] = _finish(
                one(state),
                one(frozen),
                [lo[j] for lo in losses],
                [te[j] for te in tests],
                has_test,
                cfgs[i],
                seconds,
            )
    if loop_jobs:
        if isinstance(bar, LossProgress):
            n, p = len(loop_jobs), len(groups)
            bar.desc = f"fit_many ({n} model{'s' * (n > 1)}, {p} program{'s' * (p > 1)})"
        results = _run_loop_jobs(loop_jobs, has_test, bar, workers)
        for job, (m, h) in zip(loop_jobs, results, strict=True):
            out_models[job.index], out_hist[job.index] = m, h
    return out_models, out_hist


class _LoopJob(NamedTuple):
    """One fit of :func:`fit_many` in "loop": model ``index``, its problem and config, its
    group's ``compiled`` event, and whether it is the group's first fit (``leader``)."""

    index: int
    model: AbstractModel
    problem: _Problem
    cfg: FitConfig
    compiled: threading.Event
    leader: bool


class _SummedProgress:
    """A progress callback per fit that reports the steps summed over all fits (threads)."""

    def __init__(self, bar: ProgressFn, totals: Sequence[int]):
        self._bar, self._total = bar, int(sum(totals))
        self._done = [0] * len(totals)
        self._lock = threading.Lock()

    def of(self, k: int) -> ProgressFn:
        def report(done: int, total: int, train_loss: float, test_loss: float) -> None:
            with self._lock:
                self._done[k] = done
                self._bar(sum(self._done), self._total, train_loss, test_loss)

        return report


def _run_loop_jobs(jobs: Sequence[_LoopJob], has_test: bool, bar, workers: int | None):
    """Each job's (model, History), in order; leaders start first, and a group's other fits
    wait for its program, so no program is traced twice."""
    summed = None if bar is None else _SummedProgress(bar, [j.cfg.steps for j in jobs])

    def one(k: int):
        job = jobs[k]
        if not job.leader:
            job.compiled.wait()
        try:
            t0 = time.perf_counter()
            state, frozen = _init_state(job.model, job.cfg)
            report = None if summed is None else summed.of(k)
            state, losses, tests = _drive(
                state, frozen, job.problem, _static(job.cfg), False, report, compiled=job.compiled
            )
            jax.block_until_ready(state)
            seconds = time.perf_counter() - t0
            return _finish(state, frozen, losses, tests, has_test, job.cfg, seconds)
        finally:
            job.compiled.set()  # a failed leader must not leave its group waiting

    order = sorted(range(len(jobs)), key=lambda k: not jobs[k].leader)
    results = threads.side_by_side([functools.partial(one, k) for k in order], workers)
    done = dict(zip(order, results, strict=True))
    return [done[k] for k in range(len(jobs))]


# ---------------------------------------------------------------------------- analysis


def binned_gains(
    ds: Dataset, r_a: float, r_u: float, bins: int | Sequence[float] = 12
) -> dict[str, np.ndarray]:
    """Data-only estimates of the local-frame gains per s bin (for plots against N_k(s)).

    In each bin, the local components of ẋ_k are regressed on those of u with the
    decoupled model's structure, (R ẋ_k)_j = N_k,jj (R u)_j, by least squares:
    N_k,jj = Σ (R ẋ_k)_j (R u)_j / Σ (R u)_j². Bins with fewer than 3 rows give NaN.

    Returns:
      dict with ``s_mid`` (b,), ``count`` (b,), ``N_u`` (b, 2) and ``N_r`` (b, 2) in µm/rad
      (columns: normal, tangential).
    """
    x_r = np.asarray(ds.x_r, np.float64)
    dist = np.linalg.norm(x_r, axis=1)
    s = dist / (r_a + r_u)
    n = x_r / np.where(dist > 0, dist, 1.0)[:, None]
    n[dist == 0] = (1.0, 0.0)
    t = np.stack([-n[:, 1], n[:, 0]], 1)

    def local(v):
        v = np.asarray(v, np.float64)
        return np.stack([np.sum(n * v, 1), np.sum(t * v, 1)], 1)

    lu, lvu, lvr = local(ds.u), local(ds.v_u), local(ds.v_r)
    edges = np.linspace(s.min(), s.max(), bins + 1) if isinstance(bins, int) else np.asarray(bins)
    which = np.clip(np.digitize(s, edges) - 1, 0, len(edges) - 2)
    nb = len(edges) - 1
    out = {
        "s_mid": 0.5 * (edges[1:] + edges[:-1]),
        "count": np.zeros(nb, int),
        "N_u": np.full((nb, 2), np.nan),
        "N_r": np.full((nb, 2), np.nan),
    }
    for b in range(nb):
        sel = which == b
        out["count"][b] = int(sel.sum())
        if sel.sum() < 3:
            continue
        den = np.sum(lu[sel] ** 2, 0)
        ok = den > 0
        out["N_u"][b, ok] = (np.sum(lvu[sel] * lu[sel], 0) / np.where(ok, den, 1.0))[ok]
        out["N_r"][b, ok] = (np.sum(lvr[sel] * lu[sel], 0) / np.where(ok, den, 1.0))[ok]
    return out
