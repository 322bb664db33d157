"""Calibrating the lone robot's rolling to a measured speed-vs-frequency curve.

A lab rolls the robot alone (far from any object) at a series of field frequencies f and
measures its speed U(f); :func:`fit_rolling` finds the contact and magnetic parameters of
the lubricated plant that reproduce the curve through :func:`jaxpush.sim.plant.
lone_robot_speed` (step-out included). The calibrated parameters (``CALIBRATED``, config
keys of ``jaxpush.sim.params``) and what in the curve fixes each:

* ``friction`` ζ: the slope at low frequency (linear friction, κ = U/(aω) constant);
* ``friction_cap`` μ_c: where the speed bends over (friction saturates at μ_c W_a);
* ``gap_um`` δ: the slope once friction is saturated, U ≈ (F_cap + 6πηa² f_tr ω)/(6πηa
  f_tt), and the speed above step-out; only through ln δ (weakly: d ln U/d ln δ ≈ −0.1);
* ``moment_a_m2`` m: the step-out frequency (the peak of the curve) and the decay above it.
  Only the product m B enters, so the field ``field_mt`` must be the rig's.

Method. Residuals r_i = U_model(f_i)/Ũ_i − 1 on the median Ũ_i of the speeds measured at
each distinct frequency (robots at one frequency count once together), minimised over the
logarithms of the free parameters (positivity: the rules of ``PlantParams`` are ``> 0``
and ``>= 0``; a search box of ±``SEARCH_DECADES`` decades around the starting value keeps
the solver where the plant is meaningful) by SciPy's trust-region reflective
least squares with the exact Jacobian (``jax.jacfwd`` through ``lone_robot_speed``, in
float64). The speed is continuous at step-out but not differentiable there: below it
∂U/∂m = 0 exactly, just above it ∂U/∂ln m ∝ (ω/ω_so − 1)^(−1/2). So a model whose step-out
lies above every measured frequency cannot see the moment; the starts therefore place the
model's step-out at the peak of the measured curve (a Newton iteration on ln m), over a
small grid of the other free parameters, and the best few starts are refined. Everything
is deterministic.

The compiled evaluation (speeds, Jacobian and step-out at a padded set of frequencies, all
four parameters traced) is shared by every call with the same padded size.
"""

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float
from scipy.optimize import least_squares

from jaxpush import compiling
from jaxpush.config import ConfigError
from jaxpush.sim.params import PlantConfig, PlantParams, params_from_config
from jaxpush.sim.plant import lone_robot_speed, step_out_frequency

__all__ = [
    "CALIBRATED",
    "CalibrationFailed",
    "LONE_ROBOT_KEYS",
    "SEARCH_DECADES",
    "RollingFit",
    "SpeedCurve",
    "curve_problem",
    "distinct_frequencies",
    "fit_rolling",
    "lone_speeds",
]

# The config keys calibrate-rolling fits (or holds fixed when given).
CALIBRATED = ("friction", "friction_cap", "gap_um", "moment_a_m2")
# Every [plant] key the lone robot's deterministic speed depends on (lubricated).
LONE_ROBOT_KEYS = (
    "radius_um",
    "gap_um",
    "eta_mpa_s",
    "field_mt",
    "moment_a_m2",
    "friction",
    "friction_cap",
    "rho_water_kg_m3",
    "rho_silica_kg_m3",
    "rho_nickel_kg_m3",
    "ni_thickness_um",
)
SEARCH_DECADES = 3.0  # search box: start × 10^(±3) for every free parameter
_TWO_PI = 2.0 * math.pi
_BUCKET = 32  # frequencies are padded to a multiple of this (one compilation for all)
_GRID = (1.0 / 3.0, 1.0, 3.0)  # start factors of the free non-magnetic parameters
_REFINED = 4  # starts refined by least squares (the lowest-cost ones)

_FIELDS = {f.metadata["key"]: f for f in dataclasses.fields(PlantParams) if "key" in f.metadata}


class CalibrationFailed(RuntimeError):
    """The model gave no finite speeds at any start (the plant as configured cannot roll
    at the measured frequencies): a runtime fault, not malformed input."""


class SpeedCurve(NamedTuple):
    """Measured speeds, one entry per robot and frequency (repeated frequencies: several
    robots).

    Attributes:
      freq_hz: field rotation frequency f = ω/2π, Hz (> 0).
      speed_um_s: in-plane speed of the lone robot, µm/s (≥ 0).
    """

    freq_hz: Float[np.ndarray, " m"]
    speed_um_s: Float[np.ndarray, " m"]


class RollingFit(NamedTuple):
    """Result of :func:`fit_rolling` (config units throughout).

    Attributes:
      config: the fitted [plant] section (base config with the fitted values).
      fitted: free key → fitted value.
      fixed: calibrated key held fixed → its value.
      freq_hz: the distinct measured frequencies, ascending, Hz.
      median_um_s: median measured speed at each, µm/s.
      count: number of measurements (robots) at each.
      model_um_s: the fitted plant's speed at each, µm/s.
      rms_rel_error: √mean((model/median − 1)²) over the distinct frequencies.
      slip_ratio_1hz: κ = U/(aω) of the fitted plant at 1 Hz.
      step_out_hz: the fitted plant's step-out frequency, Hz.
      converged: the solver met its tolerance and no parameter ended on the search box.
      rel_std: free key → 1-σ relative uncertainty (σ of ln value) from the Gauss–Newton
        covariance s² (JᵀJ)⁻¹, s² = Σr²/(n − p); None where the data do not constrain it
        (n = p, or a singular JᵀJ).
      at_bound: free keys whose fitted value lies on the search box.
      notes: warnings on what the data cannot determine.
      seconds: wall time of the fit (compilation included), s.
    """

    config: PlantConfig
    fitted: dict[str, float]
    fixed: dict[str, float]
    freq_hz: Float[np.ndarray, " n"]
    median_um_s: Float[np.ndarray, " n"]
    count: np.ndarray
    model_um_s: Float[np.ndarray, " n"]
    rms_rel_error: float
    slip_ratio_1hz: float
    step_out_hz: float
    converged: bool
    rel_std: dict[str, float | None]
    at_bound: tuple[str, ...]
    notes: tuple[str, ...]
    seconds: float


def distinct_frequencies(curve: SpeedCurve):
    """(frequencies ascending, median speed, count) per distinct frequency (exact equality
    of the values: robots measured at one set frequency)."""
    f = np.asarray(curve.freq_hz, np.float64)
    u = np.asarray(curve.speed_um_s, np.float64)
    freqs, inverse, counts = np.unique(f, return_inverse=True, return_counts=True)
    medians = np.array([np.median(u[inverse == i]) for i in range(len(freqs))])
    return freqs, medians, counts


def curve_problem(curve: SpeedCurve, free_keys: Sequence[str]) -> str | None:
    """Why ``curve`` cannot determine the ``free_keys`` (None if it can): too few distinct
    frequencies, a frequency that is not finite and > 0, or a median speed that is not
    finite and > 0 (the fit compares relative speeds)."""
    freqs, medians, _ = distinct_frequencies(curve)
    if len(freqs) < len(free_keys):
        listed = ", ".join(f"{f:g}" for f in freqs)
        return (
            f"{len(freqs)} distinct frequencies ({listed} Hz), fewer than the "
            f"{len(free_keys)} free parameters ({', '.join(free_keys)}); measure more "
            "frequencies or hold parameters fixed with --set plant.KEY=V"
        )
    if not (np.all(np.isfinite(freqs)) and np.all(freqs > 0)):
        return "frequencies must be finite and > 0 Hz"
    bad = ~(np.isfinite(medians) & (medians > 0))
    if np.any(bad):
        return (
            f"the median speed at {freqs[bad][0]:g} Hz is {medians[bad][0]:g} µm/s; the fit "
            "compares relative speeds (a robot that does not move there says nothing about "
            "its rolling)"
        )
    return None


# ---------------------------------------------------------------------------- the model


def _with_values(
    base: PlantParams, log_values: Float[Array, "4"], free: Bool[Array, "4"]
) -> PlantParams:
    """``base`` with the CALIBRATED parameters that are ``free`` set to exp(log_values)
    (params units); the others keep their base value (zero Jacobian, no log of 0)."""
    names = [_FIELDS[k].name for k in CALIBRATED]
    old = [getattr(base, n) for n in names]
    new = [jnp.where(free[i], jnp.exp(log_values[i]), old[i]) for i in range(len(names))]
    return eqx.tree_at(lambda q: [getattr(q, n) for n in names], base, new)


@compiling.jit
def _evaluate(
    log_values: Float[Array, "4"],
    free: Bool[Array, "4"],
    base: PlantParams,
    omega_rad_s: Float[Array, " n"],
):
    """Speeds (µm/s) at ``omega_rad_s``, their Jacobian on log_values (n, 4), the step-out
    frequency ω_so (rad/s) and its gradient (4,)."""

    def model(lv):
        p = _with_values(base, lv, free)
        u = jax.vmap(lambda w: lone_robot_speed(p, w))(omega_rad_s)
        w_so = step_out_frequency(p)
        return (u, w_so), (u, w_so)

    (j_u, j_so), (u, w_so) = jax.jacfwd(model, has_aux=True)(log_values)
    return u, j_u, w_so, j_so


def _padded(omega: np.ndarray) -> np.ndarray:
    n = len(omega)
    size = _BUCKET * max(1, -(-n // _BUCKET))
    return np.concatenate([omega, np.full(size - n, _TWO_PI)])


class _Model:
    """The compiled evaluation at fixed frequencies, base parameters and free set, with a
    memo of the last point (SciPy asks for residuals and Jacobian at the same x)."""

    def __init__(self, base: PlantParams, freq_hz: np.ndarray, free: np.ndarray):
        self.n = len(freq_hz)
        self.omega = jnp.asarray(_padded(_TWO_PI * np.asarray(freq_hz, np.float64)))
        self.base = base
        self.free = jnp.asarray(free)
        self._last = None

    def __call__(self, log_values: np.ndarray):
        x = np.asarray(log_values, np.float64)
        if self._last is None or not np.array_equal(self._last[0], x):
            u, j_u, w_so, j_so = _evaluate(jnp.asarray(x), self.free, self.base, self.omega)
            out = (
                np.asarray(u)[: self.n],
                np.asarray(j_u)[: self.n],
                float(w_so),
                np.asarray(j_so),
            )
            self._last = (x.copy(), out)
        return self._last[1]


def lone_speeds(cfg: PlantConfig, freq_hz) -> tuple[np.ndarray, float]:
    """The lone robot's speed (µm/s) at each frequency (Hz) of the [plant] section ``cfg``,
    in float64, and its step-out frequency (Hz): the model curve of a fit."""
    freq_hz = np.atleast_1d(np.asarray(freq_hz, np.float64))
    fixed = np.zeros(len(CALIBRATED), bool)
    out, w_so = [], float("nan")
    with jax.enable_x64(True):
        base = params_from_config(cfg, jnp.float64)
        for i in range(0, max(len(freq_hz), 1), _BUCKET):  # chunks: one compiled size
            u, _, w_so, _ = _Model(base, freq_hz[i : i + _BUCKET], fixed)(np.zeros(len(fixed)))
            out.append(u)
    return np.concatenate(out), w_so / _TWO_PI


# ---------------------------------------------------------------------------- the fit


def _log_params(cfg: PlantConfig) -> np.ndarray:
    """ln of the CALIBRATED values of ``cfg`` in params units (a value of 0, allowed by a
    ``>= 0`` rule, is replaced by the key's default: a start needs a logarithm)."""
    out = []
    for k in CALIBRATED:
        m = _FIELDS[k].metadata
        v = getattr(cfg, k)
        out.append(math.log((v if v > 0 else m["default"]) * m["scale"]))
    return np.array(out)


def _starts(model: _Model, x0, free, freqs, medians) -> list[np.ndarray]:
    """Starting points: a grid of the free non-magnetic parameters around ``x0`` and, when
    the moment is free, ln m set so that the model's step-out lies at the measured peak
    (a Newton iteration on ln m per grid point)."""
    i_m = CALIBRATED.index("moment_a_m2")
    k = int(np.argmax(medians))
    if k < len(freqs) - 1:  # the curve drops after its peak: step-out in (f_k, f_k+1)
        targets = [1.02 * freqs[k], math.sqrt(freqs[k] * freqs[k + 1])]
    else:  # no step-out measured: keep the model synchronous over the data
        targets = [1.5 * freqs[-1]]
    axes = [np.log(_GRID) if free[i] and i != i_m else np.zeros(1) for i in range(len(CALIBRATED))]
    starts = []
    for shift in np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(CALIBRATED)):
        x = x0 + shift
        if not free[i_m]:
            starts.append(x)
            continue
        for f_so in targets:
            y = x.copy()
            for _ in range(6):
                _, _, w_so, j_so = model(y)
                slope = j_so[i_m] / w_so  # d ln ω_so / d ln m (> 0)
                step = (math.log(_TWO_PI * f_so) - math.log(w_so)) / max(slope, 0.1)
                y[i_m] += float(np.clip(step, -2.0, 2.0))
                if abs(step) < 1e-3:
                    break
            starts.append(y)
    return starts


def fit_rolling(points: SpeedCurve, base_cfg: PlantConfig, free_keys: Sequence[str]) -> RollingFit:
    """Fit the ``free_keys`` (a subset of ``CALIBRATED``) of the lubricated plant
    ``base_cfg`` to the measured curve ``points`` (module docstring). The other
    CALIBRATED keys are held at their ``base_cfg`` values; the free keys start there (the
    moment at the value that puts the step-out at the measured peak).

    Raises ConfigError for a plant or key set that cannot be calibrated, ValueError for
    data that cannot determine the free parameters.
    """
    t0 = time.perf_counter()
    free_keys = tuple(free_keys)
    unknown = [k for k in free_keys if k not in CALIBRATED]
    if unknown:
        raise ConfigError(
            f"plant.{unknown[0]}: not a calibrated parameter (those are {', '.join(CALIBRATED)})"
        )
    if not free_keys or len(set(free_keys)) != len(free_keys):
        raise ConfigError(f"free keys: expected distinct keys of {CALIBRATED}, got {free_keys}")
    if base_cfg.hydro != "lubricated":
        raise ConfigError(
            f"plant.hydro: calibrate-rolling fits the lubricated plant's contact (friction, "
            f"gap), got {base_cfg.hydro!r}"
        )
    problem = curve_problem(points, free_keys)
    if problem:
        raise ValueError(problem)
    freqs, medians, counts = distinct_frequencies(points)
    free = np.array([k in free_keys for k in CALIBRATED])
    cols = np.flatnonzero(free)

    with jax.enable_x64(True):
        base = params_from_config(base_cfg, jnp.float64)
        model = _Model(base, freqs, free)
        x0 = _log_params(base_cfg)

        def full(z):
            x = x0.copy()
            x[cols] = z
            return x

        def residuals(z):
            return model(full(z))[0] / medians - 1.0

        def jacobian(z):
            return model(full(z))[1][:, cols] / medians[:, None]

        starts = _starts(model, x0, free, freqs, medians)
        costs = np.array([np.sum(residuals(s[cols]) ** 2) for s in starts])
        costs = np.where(np.isfinite(costs), costs, np.inf)
        if not np.any(np.isfinite(costs)):
            raise CalibrationFailed(
                f"the plant gives no finite speeds at the measured frequencies from any of "
                f"{len(starts)} starting points"
            )
        order = [i for i in np.argsort(costs, kind="stable")[:_REFINED] if np.isfinite(costs[i])]
        best = None
        for i in order:
            s = starts[i][cols]
            lo, hi = s - SEARCH_DECADES * math.log(10), s + SEARCH_DECADES * math.log(10)
            sol = least_squares(
                residuals,
                s,
                jac=jacobian,
                bounds=(lo, hi),
                method="trf",
                x_scale=1.0,
                ftol=1e-14,
                xtol=1e-12,
                gtol=1e-14,
                max_nfev=300,
            )
            if best is None or sol.cost < best[0].cost:
                best = (sol, lo, hi)
        sol, lo, hi = best
        x = full(sol.x)
        u, j_u, w_so, _ = model(x)
        r = u / medians - 1.0
        j = j_u[:, cols] / medians[:, None]

    scale = {k: _FIELDS[k].metadata["scale"] for k in CALIBRATED}
    fitted = {k: float(math.exp(x[CALIBRATED.index(k)]) / scale[k]) for k in free_keys}
    fixed = {k: float(getattr(base_cfg, k)) for k in CALIBRATED if k not in free_keys}
    cfg = dataclasses.replace(base_cfg, **fitted)
    tol = 1e-6
    free_in_order = [CALIBRATED[c] for c in cols]
    at_bound = tuple(
        k
        for k, z, a, b in zip(free_in_order, sol.x, lo, hi, strict=True)
        if z - a < tol or b - z < tol
    )
    rel_std = _rel_std(j, r, free_in_order)
    notes = []
    if "moment_a_m2" in free_keys and not np.any(_TWO_PI * freqs > w_so):
        notes.append(
            "no measured frequency lies above the fitted step-out: moment_a_m2 is only bounded "
            f"below (step-out above {freqs[-1]:g} Hz); measure past the peak of the curve"
        )
    if not np.any(_TWO_PI * freqs < w_so):
        notes.append(
            f"every measured frequency lies above the fitted step-out ({w_so / _TWO_PI:.3g} "
            "Hz): the curve shows only the slip cycle, not synchronous rolling; measure below it"
        )
    for k in at_bound:
        notes.append(f"{k} ended on the search box (±{SEARCH_DECADES:g} decades): not determined")
    if len(freqs) <= len(free_keys):
        notes.append(
            f"{len(freqs)} frequencies for {len(free_keys)} free parameters: an exact fit, "
            "no uncertainty estimate"
        )
    else:
        for k, sd in rel_std.items():
            if k in at_bound:
                continue
            if sd is None:
                notes.append(
                    f"{k} is not determined by this curve (a flat direction of the fit); "
                    f"hold it fixed with --set plant.{k}=V"
                )
            elif sd > 0.5:
                notes.append(
                    f"{k} is poorly determined (1-σ relative uncertainty {sd:.2g}); hold it "
                    f"fixed with --set plant.{k}=V if it is known"
                )
    # κ at 1 Hz and the step-out of the fitted plant (same compiled evaluation)
    u1, so_hz = lone_speeds(cfg, [1.0])
    return RollingFit(
        config=cfg,
        fitted={k: fitted[k] for k in free_in_order},
        fixed=fixed,
        freq_hz=freqs,
        median_um_s=medians,
        count=counts,
        model_um_s=u,
        rms_rel_error=float(np.sqrt(np.mean(r * r))),
        slip_ratio_1hz=float(u1[0] / (cfg.radius_um * _TWO_PI)),
        step_out_hz=float(so_hz),
        converged=bool(sol.success) and not at_bound,
        rel_std=rel_std,
        at_bound=at_bound,
        notes=tuple(notes),
        seconds=time.perf_counter() - t0,
    )


def _rel_std(j: np.ndarray, r: np.ndarray, keys: list[str]) -> dict[str, float | None]:
    """1-σ of each fitted ln value from s² (JᵀJ)⁻¹ (s² = Σr²/(n − p)); None for a key on a
    flat direction of the fit (an eigenvalue of JᵀJ below 1e-10 of the largest) and for
    every key when n ≤ p."""
    n, p = j.shape
    if n <= p:
        return dict.fromkeys(keys)
    s2 = float(np.sum(r * r)) / (n - p)
    w, v = np.linalg.eigh(j.T @ j)
    flat = w <= 1e-10 * max(float(w[-1]), 1e-300)
    out: dict[str, float | None] = {}
    for i, k in enumerate(keys):
        if np.any(np.abs(v[i, flat]) > 1e-2):
            out[k] = None
        else:
            out[k] = float(math.sqrt(s2 * np.sum(v[i, ~flat] ** 2 / w[~flat])))
    return out
