"""Reference trajectories for the pushed object: the letters "ICRA", circles, Bézier curves.

A path is a sequence of primitives (straight segments and circular arcs, in µm, world
frame). It is sampled densely, then time-parameterized at a constant nominal object
speed v (µm/s) and control period dt (s), giving a :class:`Trajectory` with position,
velocity and curvature (rad/µm) at every control period. Sharp corners (the apex of
"A", the joints of "R") are kept sharp: the curvature there is reported as the turn
angle divided by the sample spacing, and the sample is flagged in ``corner``.

Construction happens offline in NumPy (it fixes array shapes); the result is converted
to a :class:`jaxpush._types.Reference` sequence for the compiled controller with
:func:`references`.
"""

import dataclasses
import math
import numbers
from collections.abc import Sequence
from typing import Literal, NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxpush import bezier as bz
from jaxpush import config as C
from jaxpush._types import Reference
from jaxpush.config import ConfigError
from jaxpush.tree import to_device

__all__ = [
    "MAX_EXTENT_UM",
    "MAX_HOLD_S",
    "MAX_SPEED_UM_S",
    "Arc",
    "Line",
    "Trajectory",
    "TrajectoryConfig",
    "bezier_trajectory",
    "circle",
    "cut",
    "distance_to_path",
    "from_config",
    "from_points",
    "letter",
    "lookahead_steps",
    "path_geometry",
    "PathGeometry",
    "TrajectorySize",
    "path_length_um",
    "references",
    "sample_path",
    "trajectory_size",
]

LETTERS = ("I", "C", "R", "A")
BEZIER_DENSE = 2000  # dense samples of a Bézier curve before its time parameterization

# Upper bounds of the config sections that describe trajectories. A path stays within a
# centimetre (ten times a microscope's field of view; its dense samples, every ≤ 0.05 µm,
# stay within memory); rolling micro-robots push at µm/s to tens of µm/s; a hold of a day.
MAX_EXTENT_UM = 10_000.0  # µm, sizes, radii, coordinates, lookahead
MAX_SPEED_UM_S = 1000.0  # µm/s
MAX_HOLD_S = 86_400.0  # s


class Line(NamedTuple):
    """Straight segment from p0 to p1 (µm)."""

    p0: tuple[float, float]
    p1: tuple[float, float]


class Arc(NamedTuple):
    """Circular arc about ``center`` (µm) of ``radius`` (µm) from angle a0 to a1 (rad);
    a1 > a0 runs counter-clockwise."""

    center: tuple[float, float]
    radius: float
    a0: float
    a1: float


class Trajectory(NamedTuple):
    """A time-parameterized reference, one sample per control period.

    Attributes:
      t: time, s, shape (T,).
      x: position, µm, (T, 2).
      v: velocity, µm/s, (T, 2).
      curvature: unsigned curvature, rad/µm, (T,).
      corner: True at samples where the path has a sharp corner, (T,).
      length_um: path length.
    """

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    curvature: np.ndarray
    corner: np.ndarray
    length_um: float

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0


def _dense(prims: Sequence[Line | Arc], ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Dense points and per-point curvature (rad/µm) of a sequence of primitives."""
    pts, kap = [], []
    for prim in prims:
        if isinstance(prim, Line):
            p0, p1 = np.asarray(prim.p0, float), np.asarray(prim.p1, float)
            n = max(2, int(math.ceil(np.linalg.norm(p1 - p0) / ds)) + 1)
            w = np.linspace(0.0, 1.0, n)[:, None]
            seg = (1 - w) * p0 + w * p1
            k = np.zeros(n)
        elif isinstance(prim, Arc):
            if prim.radius <= 0:
                raise ConfigError(f"arc radius: expected > 0, got {prim.radius!r}")
            n = max(2, int(math.ceil(abs(prim.a1 - prim.a0) * prim.radius / ds)) + 1)
            a = np.linspace(prim.a0, prim.a1, n)
            c = np.asarray(prim.center, float)
            seg = c + prim.radius * np.stack([np.cos(a), np.sin(a)], axis=1)
            k = np.full(n, 1.0 / prim.radius)
        else:
            raise TypeError(f"unknown path primitive {prim!r}")
        if pts and np.linalg.norm(pts[-1][-1] - seg[0]) > 1e-6:
            raise ConfigError(
                f"path primitives are not continuous: {pts[-1][-1].tolist()} → {seg[0].tolist()}"
            )
        if pts:
            seg, k = seg[1:], k[1:]
        pts.append(seg)
        kap.append(k)
    return np.concatenate(pts), np.concatenate(kap)


def from_points(
    points: np.ndarray,
    speed_um_s: float,
    dt: float,
    curvature: np.ndarray | None = None,
    corner_angle_rad: float = 0.35,
    hold_s: float = 0.0,
) -> Trajectory:
    """Time-parameterize a densely sampled path at constant speed.

    Args:
      points: (n, 2) dense path samples, µm (spacing well below speed·dt).
      speed_um_s: nominal object speed along the path, µm/s.
      dt: control period, s.
      curvature: optional exact per-point curvature (rad/µm); estimated from the points
        (Menger curvature) where omitted.
      corner_angle_rad: a turn larger than this between consecutive dense samples is a
        sharp corner.
      hold_s: time to hold the final point after arrival (the reference then stands).
    """
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ConfigError(f"points: expected shape (n>=2, 2), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ConfigError("points: contain non-finite values")
    if not speed_um_s > 0:
        raise ConfigError(f"speed_um_s: expected > 0, got {speed_um_s!r}")
    if not dt > 0:
        raise ConfigError(f"dt: expected > 0, got {dt!r}")
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    if curvature is not None:
        curvature = np.asarray(curvature, float)[keep]
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    if length <= 0:
        raise ConfigError("points: path has zero length")
    d = np.diff(points, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading))))
    corner_pt = np.concatenate([[False], turn > corner_angle_rad, [False]])
    if curvature is None:
        dd = np.maximum(0.5 * (seg[:-1] + seg[1:]), 1e-12)
        curvature = np.concatenate([[0.0], turn / dd, [0.0]])

    n_move = int(math.floor(length / (speed_um_s * dt))) + 1
    n_hold = int(round(hold_s / dt))
    t = np.arange(n_move + n_hold) * dt
    arc = np.minimum(speed_um_s * t, length)
    x = np.stack([np.interp(arc, cum, points[:, 0]), np.interp(arc, cum, points[:, 1])], axis=1)
    idx = np.clip(np.searchsorted(cum, arc, side="right") - 1, 0, len(d) - 1)
    tangent = d[idx] / seg[idx, None]
    moving = (speed_um_s * t < length)[:, None]
    v = np.where(moving, speed_um_s * tangent, 0.0)
    # A corner is reported at the control sample nearest to it, with κ = turn/(v·dt).
    kappa = np.interp(arc, cum, curvature)
    corner = np.zeros(len(t), bool)
    for j in np.nonzero(corner_pt)[0]:
        i = int(np.argmin(np.abs(arc - cum[j])))
        corner[i] = True
        kappa[i] = max(kappa[i], turn[j - 1] / (speed_um_s * dt))
    return Trajectory(t=t, x=x, v=v, curvature=kappa, corner=corner, length_um=length)


def sample_path(prims: Sequence[Line | Arc], speed_um_s: float, dt: float, **kw) -> Trajectory:
    if not speed_um_s > 0:
        raise ConfigError(f"speed_um_s: expected > 0, got {speed_um_s!r}")
    if not dt > 0:
        raise ConfigError(f"dt: expected > 0, got {dt!r}")
    pts, kap = _dense(prims, ds=min(0.05, 0.1 * speed_um_s * dt))
    if not np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9):
        raise ConfigError(f"path: every primitive has zero length, got {list(prims)!r}")
    return from_points(pts, speed_um_s, dt, curvature=kap, **kw)


def letter_path(name: str, height_um: float = 80.0, origin=(0.0, 0.0)) -> list[Line | Arc]:
    """Single-stroke primitives of a capital letter, written from its start point.

    "I": a vertical stroke, bottom to top. "C": a 270° arc opening to the right, written
    counter-clockwise from the upper tip. "R": stem up, bowl (a half circle) down to mid
    height, back to the stem, diagonal leg; sharp corners at the joints. "A": an inverted
    V with a sharp apex. Width is 0.6 × height.
    """
    h = float(height_um)
    if not h > 0:
        raise ConfigError(f"height_um: expected > 0, got {height_um!r}")
    w = 0.6 * h
    ox, oy = origin
    o = np.array([ox, oy])

    def P(x, y):
        return (float(ox + x), float(oy + y))

    if name == "I":
        return [Line(P(0, 0), P(0, h))]
    if name == "C":
        r = h / 2
        a0, a1 = math.pi / 4, 7 * math.pi / 4
        c = (float(o[0] + r), float(o[1] + r))
        return [Arc(c, r, a0, a1)]
    if name == "R":
        rb = h / 4
        stem_x = 0.0
        bowl_x = w - rb
        return [
            Line(P(stem_x, 0), P(stem_x, h)),
            Line(P(stem_x, h), P(bowl_x, h)),
            Arc(P(bowl_x, h - rb), rb, math.pi / 2, -math.pi / 2),
            Line(P(bowl_x, h / 2), P(stem_x, h / 2)),
            Line(P(stem_x, h / 2), P(w, 0)),
        ]
    if name == "A":
        return [Line(P(0, 0), P(w / 2, h)), Line(P(w / 2, h), P(w, 0))]
    raise ConfigError(f"letter: expected one of {', '.join(LETTERS)}, got {name!r}")


def letter(
    name: str,
    speed_um_s: float,
    dt: float,
    height_um: float = 80.0,
    origin=(0.0, 0.0),
    hold_s: float = 0.0,
) -> Trajectory:
    """The letter ``name`` of the paper's Fig. "ICRA" as a trajectory."""
    return sample_path(letter_path(name, height_um, origin), speed_um_s, dt, hold_s=hold_s)


def circle(
    radius_um: float,
    speed_um_s: float,
    dt: float,
    center=(0.0, 0.0),
    turns: float = 1.0,
    start_angle: float = -math.pi / 2,
    ccw: bool = True,
    hold_s: float = 0.0,
) -> Trajectory:
    """A circle of radius ``radius_um`` (Table II: 25, 50, 75 µm) run ``turns`` times."""
    if not radius_um > 0:
        raise ConfigError(f"radius_um: expected > 0, got {radius_um!r}")
    if not turns > 0:
        raise ConfigError(f"turns: expected > 0, got {turns!r}")
    span = 2 * math.pi * turns * (1 if ccw else -1)
    return sample_path(
        [Arc(tuple(map(float, center)), float(radius_um), start_angle, start_angle + span)],
        speed_um_s,
        dt,
        hold_s=hold_s,
    )


def bezier_trajectory(
    control_points: np.ndarray,
    speed_um_s: float,
    dt: float,
    n_dense: int = BEZIER_DENSE,
    hold_s: float = 0.0,
) -> Trajectory:
    """A single Bézier curve (paper eq. Bezier) through de Casteljau evaluation, sampled at
    ``n_dense`` equally spaced parameters (≥ 2) before the time parameterization."""
    cp = np.asarray(control_points, float)
    if cp.ndim != 2 or cp.shape[1] != 2 or len(cp) < 2:
        raise ConfigError(f"control_points: expected shape (q+1>=2, 2), got {cp.shape}")
    if not np.all(np.isfinite(cp)):
        raise ConfigError(f"control_points: expected finite µm, got {cp.tolist()}")
    if np.all(cp == cp[0]):
        raise ConfigError(f"control_points: all equal {cp[0].tolist()}, the curve has zero length")
    if isinstance(n_dense, bool) or not isinstance(n_dense, numbers.Integral) or n_dense < 2:
        raise ConfigError(f"n_dense: expected an int >= 2, got {n_dense!r}")
    # float64 NumPy evaluation: the Menger curvature of the dense samples needs it.
    pts = np.stack([bz.de_casteljau(cp, s, xp=np) for s in np.linspace(0.0, 1.0, n_dense)])
    return from_points(pts, speed_um_s, dt, hold_s=hold_s)


def distance_to_path(path: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Distance (µm) from each point of ``x`` (T, 2) to the polyline ``path`` (m, 2).

    This is the tracking error the paper's figures show (object path against the drawn
    reference), insensitive to how far ahead along the path the controller aims.
    """
    path = np.asarray(path, float)
    x = np.asarray(x, float)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 1:
        raise ValueError(f"path: expected shape (m>=1, 2), got {path.shape}")
    if len(path) == 1:  # a single point: a zero-length segment
        path = np.concatenate([path, path])
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    out = np.empty(len(x))
    for i0 in range(0, len(x), 512):  # chunks bound the (chunk × m) temporary
        xi = x[i0 : i0 + 512, None, :]
        w = np.clip(np.sum((xi - a) * ab, axis=2) / L2, 0.0, 1.0)
        d = xi - (a + w[..., None] * ab)
        out[i0 : i0 + 512] = np.sqrt(np.min(np.sum(d * d, axis=2), axis=1))
    return out


def cut(traj: Trajectory, n: int) -> Trajectory:
    """The first ``n`` periods of a trajectory, held at its end point if it is shorter."""
    T = len(traj.t)
    if n <= T:
        return Trajectory(*(x[:n] if isinstance(x, np.ndarray) else x for x in traj))
    pad = n - T
    dt = traj.dt
    return Trajectory(
        t=np.concatenate([traj.t, traj.t[-1] + dt * np.arange(1, pad + 1)]),
        x=np.concatenate([traj.x, np.repeat(traj.x[-1:], pad, 0)]),
        v=np.concatenate([traj.v, np.zeros((pad, 2))]),
        curvature=np.concatenate([traj.curvature, np.zeros(pad)]),
        corner=np.concatenate([traj.corner, np.zeros(pad, bool)]),
        length_um=traj.length_um,
    )


def lookahead_steps(lookahead_um: float, speed_um_s: float, dt: float) -> int:
    """Control periods that cover ``lookahead_um`` at the nominal speed (at least 1)."""
    if not lookahead_um >= 0:
        raise ConfigError(f"lookahead_um: expected >= 0, got {lookahead_um!r}")
    return max(1, round(lookahead_um / (speed_um_s * dt)))


def references(traj: Trajectory, lookahead_steps: int = 1, dtype=jnp.float32) -> Reference:
    """The reference sequence of a trajectory, leading axis T = len(traj.t).

    x_des (what the controller aims at) is the trajectory point ``lookahead_steps`` control
    periods ahead (paper §IV-B: "the next point"), held at the end point; x_ref is the point
    of the period's own time, against which tracking errors are measured.

    Why a lookahead of a few µm rather than one period: the desired robot bearing
    x_r^des (paper eq. desire) is the direction of x_u^des − x_u. With a point 0.1 µm ahead
    that direction swings with every 0.1 µm of lateral error or localization noise, and the
    robot's sideways correction drags the object further off (closed-loop divergence on an
    in-class plant, tests/unit/test_control.py). "The next point" of a trajectory sampled every
    few µm is what the paper's rule assumes.
    """
    if lookahead_steps < 0:
        raise ConfigError(f"lookahead_steps: expected >= 0, got {lookahead_steps!r}")
    n = len(traj.t)
    idx = np.minimum(np.arange(n) + lookahead_steps, n - 1)
    return Reference(
        x_des=to_device(traj.x[idx], dtype),  # cast on the host
        v_des=to_device(traj.v[idx], dtype),
        x_ref=to_device(traj.x, dtype),
    )


class PathGeometry(NamedTuple):
    """A reference's path as a polyline of nearly equal segments, for path metrics.

    Attributes:
      points: (M, 2) vertices, µm, in the order the path is run.
      arc: (M,) arc length at each vertex, µm (arc[0] = 0, arc[-1] = the path length).
    """

    points: np.ndarray
    arc: np.ndarray


def path_geometry(traj: Trajectory, spacing_um: float = 0.5) -> PathGeometry:
    """The path of ``traj`` resampled every ``spacing_um`` of arc length (hold removed)."""
    if not spacing_um > 0:
        raise ConfigError(f"spacing_um: expected > 0, got {spacing_um!r}")
    x = np.asarray(traj.x, float)
    seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(arc[-1])
    m = max(2, int(math.ceil(length / spacing_um)) + 1)
    a = np.linspace(0.0, length, m)
    keep = np.concatenate([[True], seg > 0])  # interp needs increasing abscissae
    pts = np.stack([np.interp(a, arc[keep], x[keep, i]) for i in range(2)], axis=1)
    return PathGeometry(points=pts, arc=a)


def path_length_um(prims: Sequence[Line | Arc]) -> float:
    """Length of a sequence of primitives, µm."""
    total = 0.0
    for p in prims:
        if isinstance(p, Line):
            total += math.dist(p.p0, p.p1)
        else:
            total += abs(p.a1 - p.a0) * p.radius
    return total


# Host memory while a trajectory is built (float64 NumPy), bytes: per dense path sample
# (points, curvature, arc length, headings and turns in from_points) and per control period
# (time, position, velocity, curvature, corner flag, interpolation indices and tangents).
DENSE_SAMPLE_BYTES = 112
PERIOD_BYTES = 96


class TrajectorySize(NamedTuple):
    """What building a trajectory takes, estimated without building it.

    Attributes:
      periods: control periods, the hold included (a float: it may be astronomically large).
      nbytes: host memory of the construction, bytes.
    """

    periods: float
    nbytes: float


def trajectory_size(
    length_um: float, speed_um_s: float, dt: float, hold_s: float = 0.0, n_dense: int = 0
) -> TrajectorySize:
    """The size of a path of ``length_um`` run at ``speed_um_s`` with period ``dt`` and a
    final hold, as :func:`sample_path` (``n_dense = 0``: its spacing of at most 0.05 µm) or
    :func:`bezier_trajectory` (``n_dense`` samples) builds it."""
    step = speed_um_s * dt
    if not step > 0:  # a speed so small that the step underflows
        return TrajectorySize(math.inf, math.inf)
    periods = math.floor(length_um / step) + 1.0 + round(hold_s / dt)
    dense = n_dense or length_um / min(0.05, 0.1 * step) + 1.0
    return TrajectorySize(periods, dense * DENSE_SAMPLE_BYTES + periods * PERIOD_BYTES)


@dataclasses.dataclass(frozen=True)
class TrajectoryConfig:
    """[trajectory] section: which reference to track and how fast.

    The upper bounds (``MAX_*``) keep a path and its dense samples within memory; the number
    of control periods, which also depends on the frame rate, is checked by the experiment
    configs (:meth:`size`)."""

    kind: Literal["letter", "circle", "bezier"] = "letter"
    letter: str = "C"
    height_um: float = C.spec(80.0, gt=0, le=MAX_EXTENT_UM, reason="1 cm")  # letter height
    radius_um: float = C.spec(50.0, gt=0, le=MAX_EXTENT_UM, reason="1 cm")  # circle radius
    turns: float = C.spec(1.0, gt=0, le=1000, reason="a 1 cm circle 1000 times is 63 m")
    # µm; de Casteljau costs q² per sample for q + 1 points
    control_points_um: tuple[tuple[float, float], ...] = C.spec(
        ((0.0, 0.0), (40.0, 60.0), (80.0, 0.0)),
        ge=-MAX_EXTENT_UM,
        le=MAX_EXTENT_UM,
        max_items=64,
        reason="1 cm; 64 points",
    )
    speed_um_s: float = C.spec(2.0, gt=0, le=MAX_SPEED_UM_S, reason="1 mm/s")  # nominal speed
    # x_des = the trajectory point this far ahead along the path, µm
    lookahead_um: float = C.spec(5.0, ge=0, le=MAX_EXTENT_UM, reason="1 cm")
    hold_s: float = C.spec(5.0, ge=0, le=MAX_HOLD_S, reason="a day")  # stand at the end, s

    def __post_init__(self):
        C.check(self, "trajectory")
        if self.kind == "letter" and self.letter not in LETTERS:
            raise ConfigError(f"trajectory.letter: expected one of {LETTERS}, got {self.letter!r}")

    def lookahead_steps(self, dt: float) -> int:
        """Control periods of the lookahead distance at the nominal speed (≥ 1)."""
        return lookahead_steps(self.lookahead_um, self.speed_um_s, dt)

    def length_um(self) -> float:
        """The path's length, µm: exact for a letter or a circle; for a Bézier curve, its
        control polygon's length (an upper bound: the curve lies in the polygon's hull)."""
        if self.kind == "letter":
            return path_length_um(letter_path(self.letter, self.height_um))
        if self.kind == "circle":
            return 2 * math.pi * self.radius_um * self.turns
        cp = np.asarray(self.control_points_um, float)
        return float(np.sum(np.linalg.norm(np.diff(cp, axis=0), axis=1)))

    def size(self, dt: float) -> TrajectorySize:
        """What :func:`from_config` builds at control period ``dt``, estimated."""
        n_dense = BEZIER_DENSE if self.kind == "bezier" else 0
        return trajectory_size(self.length_um(), self.speed_um_s, dt, self.hold_s, n_dense)


def from_config(cfg: TrajectoryConfig, dt: float, origin=(0.0, 0.0)) -> Trajectory:
    """The trajectory a config describes, at ``origin`` (µm): letter start or circle centre."""
    if cfg.kind == "letter":
        return letter(cfg.letter, cfg.speed_um_s, dt, cfg.height_um, origin, hold_s=cfg.hold_s)
    if cfg.kind == "circle":
        return circle(
            cfg.radius_um, cfg.speed_um_s, dt, center=origin, turns=cfg.turns, hold_s=cfg.hold_s
        )
    cp = np.asarray(cfg.control_points_um) + np.asarray(origin)
    return bezier_trajectory(cp, cfg.speed_um_s, dt, hold_s=cfg.hold_s)
