"""Exact resistance of one sphere near a plane wall: bispherical-coordinate series (NumPy).

The reference values behind :func:`jaxpush.sim.hydro.wall_resistance`. A sphere of radius a
with its centre at height h above a no-slip wall, ε = h/a − 1, α = arccosh(h/a). In
Goldman–Cox–Brenner normalisation (forces and torques exerted on the sphere to move it):

  f_tt   parallel translation, no rotation:        F = 6πηa f_tt U
  f_tr   translation–rotation coupling (≥ 0):      F = 6πηa² f_tr Ω,  T = 6πηa² f_tr U
  f_rr   rotation about a horizontal axis:         T = 8πηa³ f_rr Ω
  f_zz   translation normal to the wall:           F = 6πηa f_zz U_z
  f_rz   rotation about the wall normal:           T = 8πηa³ f_rz Ω_z

all → (1, 0, 1, 1, 1) far from the wall. Sources:

* f_tt and the torque on a translating sphere: O'Neill, Mathematika 11, 67 (1964); f_tr and
  f_rr: Dean & O'Neill, Mathematika 10, 13 (1963). Both reduce to the same tri-diagonal
  system for the coefficients A_n, with different right-hand sides; the recurrences are
  written as in GCB 1967 (Chem. Eng. Sci. 22, 637), cross-checked against the public
  MATLAB transcription in haloless/StupidCFD. Reciprocity (the torque on a translating
  sphere equals the force on a rotating one, in this normalisation) holds to round-off.
* f_zz: Brenner, Chem. Eng. Sci. 16, 242 (1961).
* f_rz: Jeffery, Proc. London Math. Soc. 14, 327 (1915): f_rz = Σ_{n≥1} (sinh α/sinh nα)³.

Terms: the A_n decay like e^{−2nα}, so ``terms(α)`` = ⌈40/α⌉ (≥ 60) leaves a truncation
error far below 1e-10 (the tests double it and compare at 1e-9). At ε = 1e-4 that is
2 830 terms of a banded solve: milliseconds.

:func:`spline_table` tabulates log f on a uniform grid of x = ln ε over [ln 1e-4, ln 20]
and returns the cubic-spline coefficients that ``hydro`` evaluates under jit. This module
is NumPy/SciPy only, float64, and is evaluated once per process (cached).
"""

import functools
from typing import NamedTuple

import numpy as np

# SciPy (≈ 0.6 s to import scipy.interpolate) is imported where the series is evaluated: a
# process whose traced programs all come from jaxpush.program_cache never needs it.

__all__ = [
    "EPS_MAX",
    "EPS_MIN",
    "FUNCTIONS",
    "SplineTable",
    "exact",
    "spline_table",
    "terms",
]

EPS_MIN = 1.0e-4  # table range of ε = h/a − 1; past it: asymptotes (near) and reflections (far)
EPS_MAX = 20.0
FUNCTIONS = ("f_tt", "f_tr", "f_rr", "f_zz", "f_rz")


def terms(alpha: float) -> int:
    """Number of series terms for α = arccosh(h/a)."""
    return int(max(60, np.ceil(40.0 / alpha)))


def _k(n: np.ndarray, al: float) -> np.ndarray:
    return (n + 0.5) / np.tanh((n + 0.5) * al) - 1.0 / np.tanh(al)


def _csch(y: np.ndarray) -> np.ndarray:
    """1/sinh y without overflow for large y."""
    return 2.0 * np.exp(-y) / -np.expm1(-2.0 * y)


def _tridiagonal_coefficients(al: float, n_terms: int, rhs: np.ndarray):
    from scipy.linalg import solve_banded

    """A_1 … A_N of the O'Neill / Dean–O'Neill tri-diagonal system (A_{N+1} = 0)."""
    i = np.arange(1, n_terms + 1, dtype=float)
    kn = _k(np.arange(0, n_terms + 2, dtype=float), al)
    ca = (2 * i - 1) * kn[:-2] - (2 * i - 3) * kn[1:-1]
    cb = (2 * i + 5) * kn[1:-1] - (2 * i + 3) * kn[2:]
    lower = ca * (i - 1) / (2 * i - 1)
    diag = -ca * i / (2 * i + 1) - cb * (i + 1) / (2 * i + 1)
    upper = cb * (i + 2) / (2 * i + 3)
    ab = np.zeros((3, n_terms))
    ab[0, 1:] = upper[:-1]
    ab[1] = diag
    ab[2, :-1] = lower[1:]
    return solve_banded((1, 1), ab, rhs), kn


def _bcde(al: float, a_n: np.ndarray, kn: np.ndarray, e0: np.ndarray, c0: np.ndarray):
    """Coefficients B_n, C_n, D_n, E_n (n = 0 … N−1) from the A_n, and A_n itself."""
    n_terms = a_n.size
    n = np.arange(n_terms, dtype=float)
    padded = np.concatenate([[0.0, 0.0], a_n, [0.0, 0.0]])  # padded[m + 1] = A_m, A_0 = 0
    a_prev = np.where(n >= 2, padded[:-3][:n_terms], 0.0)  # A_{n−1}
    a_now = padded[1 : n_terms + 1]  # A_n
    a_next = padded[2 : n_terms + 2]  # A_{n+1}
    k = kn[:n_terms]
    e = e0 + k * (n - 1) * n / (2 * n - 1) * a_prev - k * (n + 1) * (n + 2) / (2 * n + 3) * a_next
    c = np.where(
        n >= 1,
        -2 * k * ((n - 1) / (2 * n - 1) * a_prev - a_now + (n + 2) / (2 * n + 3) * a_next) + c0,
        0.0,
    )
    b = np.where(n >= 1, (n - 1) * a_prev - (2 * n + 1) * a_now + (n + 2) * a_next, 0.0)
    d = -0.5 * (n - 1) * n * a_prev + 0.5 * (n + 1) * (n + 2) * a_next
    return n, a_now, b, c, d, e


def _torque_sum(al: float, n, a_now, b, c, d, e) -> float:
    coth = 1.0 / np.tanh(al)
    ea = np.exp(-(2 * n + 1) * al)
    return float(
        np.sum(
            (2 + ea) * (n * (n + 1) * (2 * a_now + c * coth) - (2 * n + 1 - coth) * e)
            + (2 - ea) * (n * (n + 1) * b * coth - (2 * n + 1 - coth) * d)
        )
    )


def _translation(al: float, n_terms: int) -> tuple[float, float]:
    """O'Neill (1964): (f_tt, torque on the translating sphere / (6πηa²U))."""
    i = np.arange(1, n_terms + 1, dtype=float)
    rhs = np.sqrt(2.0) * (
        2.0 / np.tanh((i + 0.5) * al)
        - 1.0 / np.tanh((i - 0.5) * al)
        - 1.0 / np.tanh((i + 1.5) * al)
    )
    a_n, kn = _tridiagonal_coefficients(al, n_terms, rhs)
    m = np.arange(n_terms, dtype=float)
    e0 = 2.0 * np.sqrt(2.0) * np.exp(-(m + 0.5) * al) * _csch((m + 0.5) * al)
    n, a_now, b, c, d, e = _bcde(al, a_n, kn, e0, 0.0)
    f_tt = np.sqrt(2.0) / 6.0 * np.sinh(al) * float(np.sum(e + n * (n + 1) * c))
    # O'Neill's torque is per 8πηa²U; × 4/3 gives GCB's 6πηa² normalisation.
    t_t = _torque_sum(al, n, a_now, b, c, d, e) * np.sinh(al) ** 2 / (12.0 * np.sqrt(2.0))
    return f_tt, t_t * 4.0 / 3.0


def _l(n: np.ndarray, al: float) -> np.ndarray:
    return -(
        np.exp(-(n - 0.5) * al) / (2 * n - 1) - np.exp(-(n + 1.5) * al) / (2 * n + 3)
    ) / np.sqrt(2.0)


def _rotation(al: float, n_terms: int) -> tuple[float, float]:
    """Dean & O'Neill (1963): (force on the rotating sphere / (6πηa²Ω), f_rr)."""
    sa = np.sinh(al)
    i = np.arange(1, n_terms + 1, dtype=float)
    r = (
        (2 * i + 1) ** 2
        * (np.exp(al) / (2 * i - 1) + np.exp(-al) / (2 * i + 3))
        * _csch((i + 0.5) * al)
    )
    r = r - (2 * i - 1) * _csch((i - 0.5) * al) - (2 * i + 3) * _csch((i + 1.5) * al)
    rhs = -np.sqrt(2.0) * np.exp(-(i + 0.5) * al) / (2 * i + 1) / sa * r
    a_n, kn = _tridiagonal_coefficients(al, n_terms, rhs)
    m = np.arange(n_terms, dtype=float)
    csm = _csch((m + 0.5) * al)
    e0 = (np.sqrt(2.0) * (2 * m + 1) * np.exp(-(m + 0.5) * al) - _l(m, al) / sa) * csm
    c0 = np.where(m >= 1, 4.0 * _l(m, al) / sa * csm, 0.0)
    n, a_now, b, c, d, e = _bcde(al, a_n, kn, e0, c0)
    f_rt = -np.sqrt(2.0) / 6.0 * sa**2 * float(np.sum(e + n * (n + 1) * c))
    f_rr = (1.0 - _torque_sum(al, n, a_now, b, c, d, e) * sa**3 / (4.0 * np.sqrt(2.0))) / 3.0
    return f_rt, f_rr


def _perpendicular(al: float, n_terms: int) -> float:
    """Brenner (1961): f_zz = (4/3) sinh α Σ n(n+1)/((2n−1)(2n+3)) [· − 1]."""
    n = np.arange(1, n_terms + 1, dtype=float)
    # num/den with both scaled by e^{−(2n+1)α} (no overflow at large nα).
    q = np.exp(-(2 * n + 1) * al)
    num = -np.expm1(-2.0 * (2 * n + 1) * al) + (2 * n + 1) * np.sinh(2 * al) * q
    den = np.expm1(-(2 * n + 1) * al) ** 2 - (2 * n + 1) ** 2 * np.sinh(al) ** 2 * q
    t = n * (n + 1) / ((2 * n - 1) * (2 * n + 3)) * (num / den - 1.0)
    return 4.0 / 3.0 * np.sinh(al) * float(np.sum(t))


def _spin(al: float, n_terms: int) -> float:
    """Jeffery (1915): f_rz = Σ_{n≥1} (sinh α / sinh nα)³. Near contact the terms fall like
    n⁻³ until nα ~ 1 and then like e^{−3nα}: summing to nα = 40 n_terms/terms(α) ≥ 40
    leaves a remainder below e^{−120}."""
    n_big = int(np.ceil(n_terms * 40.0 / (terms(al) * al))) + 1
    n = np.arange(1, n_big + 1, dtype=float)
    return float(np.sum((np.sinh(al) * _csch(n * al)) ** 3))


class Exact(NamedTuple):
    """Exact resistance functions at one height (see the module docstring), plus the
    torque on a translating sphere (``t_tr``; equals f_tr by reciprocity)."""

    f_tt: float
    f_tr: float
    f_rr: float
    f_zz: float
    f_rz: float
    t_tr: float


def exact(h_over_a: float, n_terms: int | None = None) -> Exact:
    """All five functions at h/a > 1 from the series (``n_terms`` default: ``terms(α)``)."""
    if not h_over_a > 1.0:
        raise ValueError(f"h_over_a: expected > 1 (centre above contact), got {h_over_a!r}")
    al = float(np.arccosh(h_over_a))
    n = n_terms or terms(al)
    f_tt, t_tr = _translation(al, n)
    f_rt, f_rr = _rotation(al, n)
    return Exact(
        f_tt=f_tt,
        f_tr=f_rt,
        f_rr=f_rr,
        f_zz=_perpendicular(al, n),
        f_rz=_spin(al, n),
        t_tr=t_tr,
    )


class SplineTable(NamedTuple):
    """Cubic spline of log f over x = ln ε on a uniform grid (NumPy float64).

    coeffs[k, i, :] are (c3, c2, c1, c0) of function k (order of ``FUNCTIONS``) on
    [x_i, x_{i+1}]: log f = ((c3 t + c2) t + c1) t + c0 with t = x − x_i.
    """

    x0: float
    dx: float
    coeffs: np.ndarray  # (5, n − 1, 4)
    values: np.ndarray  # (5, n): log f at the nodes


@functools.lru_cache(maxsize=4)
def spline_table(n_nodes: int = 241) -> SplineTable:
    """Evaluate the series on the grid once and fit not-a-knot cubic splines of log f."""
    from scipy.interpolate import CubicSpline

    x = np.linspace(np.log(EPS_MIN), np.log(EPS_MAX), n_nodes)
    vals = np.array([exact(1.0 + float(np.exp(xi)))[:5] for xi in x]).T  # (5, n)
    logs = np.log(vals)
    coeffs = np.stack([CubicSpline(x, lv).c.T for lv in logs])  # (5, n − 1, 4)
    return SplineTable(x0=float(x[0]), dx=float(x[1] - x[0]), coeffs=coeffs, values=logs)
