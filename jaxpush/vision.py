"""Bright-field vision: find the robot, the object and obstacles in a microscope frame.

Abstraction: a frame is a 2-D ``uint8`` grayscale bright-field image from the inverted
microscope. Two kinds of 10 µm silica beads appear in it:

- the **robot** (nickel half-coated bead): a dark disc, often with a darker half where
  the nickel cap faces the objective;
- the **object** and other untreated beads: a bright centre (the bead acts as a lens)
  inside a dark rim.

Other particles (extra beads, debris) are obstacles for the planner. This module is
NumPy/OpenCV only (no jax): it runs in the real-time loop of :mod:`jaxpush.hardware`
and in tests, and never touches files (calibration file I/O lives in ``hardware``).

Notation and units:
  pixel coordinates ``(x, y)``: x = column, y = row, **pixel centres at integers**
    (the top-left pixel covers [-0.5, 0.5]²); lengths in px unless a name says ``_um``.
  contrast ``d = I / bg − 1``: the frame relative to its local background ``bg``
    (a median-filtered, downsampled copy of the frame), dimensionless; a bead's
    ``centre`` and ``rim`` features are contrasts.
  calibration: ``x_um = offset_um + s · R(θ) · F · p_px`` with ``s`` µm/px, ``R(θ)``
    the 2-D rotation by ``rotation_rad`` and ``F = diag(1, −1)`` when ``flip_y`` (the
    image y axis points down; set ``flip_y`` to get a right-handed world frame).

Algorithm of :func:`detect` (all steps fixed-cost per candidate):
  1. background ``bg`` (median of a 1/8-size copy), contrast ``d``, lightly smoothed;
     robust noise σ from the median absolute deviation;
  2. foreground mask ``|d| > max(k σ, min_contrast)``, holes filled (a ring becomes a
     disc); candidate centres are maxima of its distance transform, which separates
     beads that touch or nearly touch;
  3. sub-pixel localization: from each candidate, ``n_rays`` radial profiles; on each,
     the outer half-level crossing of the bead's dark structure (the disc edge of the
     robot, the rim of a silica bead) — a symmetric edge feature, so the darker half of
     the robot and neighbouring beads do not bias it; a robust least-squares circle fit
     through those points, twice;
  4. classification from the centre contrast (robot: dark, object: bright centre with a
     dark rim), the fitted radius and the fraction of rays that agree with the circle.

Also here: :class:`Tracker` (identities across frames, gated by distance and appearance),
:func:`occupancy_grid` (obstacle map for the planner), :class:`Calibration` (pixel ↔ µm,
JSON text; files are read and written by ``jaxpush.hardware``) and :func:`render`
(synthetic frames for tests and the simulated camera, deterministic given a seed).

Failure modes: a bead not found, only partly in the frame, or not classified with a score
of at least ``min_score`` is reported as ``None`` (never a guess); it may then appear among
the obstacles. Malformed frames raise :class:`FrameError` naming the problem.

Measured (tests/test_vision.py): max centre error < 0.3 px at SNR ≥ 7.5 (robot disc
contrast over background noise σ) with the robot 1.3 diameters from the object.
"""

import dataclasses
import functools
import json
import math
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np

from jaxpush.config import ConfigError

__all__ = [
    "Calibration",
    "CalibrationError",
    "Candidate",
    "DetectConfig",
    "Detections",
    "FrameError",
    "OccupancyGrid",
    "RenderConfig",
    "Tracker",
    "TrackerConfig",
    "check_frame",
    "detect",
    "occupancy_grid",
    "render",
]


class FrameError(ValueError):
    """A frame is not a 2-D uint8 grayscale image of a usable size."""


class CalibrationError(ValueError):
    """A calibration record is malformed; the message names the source and the field."""


def check_frame(frame, name: str = "frame") -> np.ndarray:
    """Validate a frame (2-D uint8, at least 16×16 px) and return it unchanged."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(
            f"{name}: expected a numpy array (2-D uint8 grayscale), got {type(frame).__name__}"
        )
    if frame.ndim == 3:
        raise FrameError(
            f"{name}: expected a 2-D grayscale frame, got shape {frame.shape} (a colour "
            "frame? convert it with cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))"
        )
    if frame.ndim != 2:
        raise FrameError(f"{name}: expected a 2-D grayscale frame, got shape {frame.shape}")
    if frame.dtype != np.uint8:
        raise FrameError(f"{name}: expected dtype uint8, got {frame.dtype}")
    if frame.size == 0:
        raise FrameError(f"{name}: empty frame, shape {frame.shape}")
    if min(frame.shape) < 16:
        raise FrameError(f"{name}: frame of shape {frame.shape} is too small (need ≥ 16×16 px)")
    return frame


def _positive(obj, *names):
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{type(obj).__name__}.{n}: expected a positive number, got {v!r}")


# --------------------------------------------------------------------------- calibration


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Pixel ↔ µm similarity transform ``x_um = offset_um + s R(θ) F p_px``.

    Attributes:
      um_per_px: scale s, µm/px (> 0).
      rotation_rad: θ, rad; rotation from image axes to world axes.
      offset_um: world position of pixel (0, 0), µm.
      flip_y: apply F = diag(1, −1) before rotating (image y points down).
    """

    um_per_px: float = 0.5
    rotation_rad: float = 0.0
    offset_um: tuple[float, float] = (0.0, 0.0)
    flip_y: bool = False

    def __post_init__(self):
        self._check("<Calibration>")

    def _check(self, source: str):
        s = self.um_per_px
        if (
            isinstance(s, bool)
            or not isinstance(s, int | float)
            or not (math.isfinite(s) and s > 0)
        ):
            raise CalibrationError(
                f"{source}: field 'um_per_px': expected a positive finite number, got {s!r}"
            )
        r = self.rotation_rad
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r):
            raise CalibrationError(
                f"{source}: field 'rotation_rad': expected a finite number, got {r!r}"
            )
        o = self.offset_um
        if (
            not isinstance(o, tuple | list)
            or len(o) != 2
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in o
            )
        ):
            raise CalibrationError(
                f"{source}: field 'offset_um': expected a list of 2 finite numbers, got {o!r}"
            )
        if not isinstance(self.flip_y, bool):
            raise CalibrationError(
                f"{source}: field 'flip_y': expected true or false, got {self.flip_y!r}"
            )

    def _matrix(self) -> np.ndarray:
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        f = -1.0 if self.flip_y else 1.0
        return self.um_per_px * np.array([[c, -s * f], [s, c * f]])

    def px_to_um(self, p) -> np.ndarray:
        """Pixel coordinates (..., 2) → world µm (..., 2)."""
        p = np.asarray(p, dtype=np.float64)
        return p @ self._matrix().T + np.asarray(self.offset_um)

    def um_to_px(self, x) -> np.ndarray:
        """World µm (..., 2) → pixel coordinates (..., 2)."""
        x = np.asarray(x, dtype=np.float64)
        return (x - np.asarray(self.offset_um)) @ np.linalg.inv(self._matrix()).T

    def to_dict(self) -> dict:
        return {
            "version": 1,
            "um_per_px": float(self.um_per_px),
            "rotation_rad": float(self.rotation_rad),
            "offset_um": [float(v) for v in self.offset_um],
            "flip_y": bool(self.flip_y),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, d, source: str = "<dict>") -> "Calibration":
        """Build from a dict, raising :class:`CalibrationError` naming source and field."""
        if not isinstance(d, dict):
            raise CalibrationError(f"{source}: expected a JSON object, got {type(d).__name__}")
        known = {"version", "um_per_px", "rotation_rad", "offset_um", "flip_y"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise CalibrationError(f"{source}: unknown field(s) {unknown}; known: {sorted(known)}")
        if "um_per_px" not in d:
            raise CalibrationError(f"{source}: field 'um_per_px' is missing")
        if d.get("version", 1) != 1:
            raise CalibrationError(f"{source}: field 'version': expected 1, got {d['version']!r}")
        obj = object.__new__(cls)
        off = d.get("offset_um", [0.0, 0.0])
        vals = {
            "um_per_px": d["um_per_px"],
            "rotation_rad": d.get("rotation_rad", 0.0),
            "offset_um": tuple(off) if isinstance(off, list | tuple) else off,
            "flip_y": d.get("flip_y", False),
        }
        for k, v in vals.items():
            object.__setattr__(obj, k, v)
        obj._check(source)
        return obj

    @classmethod
    def from_json(cls, text: str, source: str = "<json>") -> "Calibration":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibrationError(f"{source}: not valid JSON ({e})") from None
        return cls.from_dict(d, source)

    @classmethod
    def fit(cls, px, um, flip_y: bool = False) -> "Calibration":
        """Least-squares similarity (Umeyama) from ≥ 2 point pairs, px (n, 2) → µm (n, 2)."""
        px = np.asarray(px, np.float64)
        um = np.asarray(um, np.float64)
        if px.ndim != 2 or px.shape[1] != 2 or px.shape != um.shape or len(px) < 2:
            raise CalibrationError(
                "Calibration.fit: expected two (n, 2) arrays with n ≥ 2, "
                f"got {px.shape}, {um.shape}"
            )
        q = px * np.array([1.0, -1.0 if flip_y else 1.0])
        mq, mu = q.mean(0), um.mean(0)
        a, b = q - mq, um - mu
        var = (a**2).sum()
        if var <= 0:
            raise CalibrationError("Calibration.fit: pixel points coincide")
        # 2-D Procrustes in closed form: angle of Σ conj(a) b in complex notation.
        za, zb = a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]
        w = np.sum(np.conj(za) * zb)
        theta = float(np.angle(w))
        s = float(abs(w) / var)
        c = cls(um_per_px=s, rotation_rad=theta, offset_um=(0.0, 0.0), flip_y=flip_y)
        off = mu - c.px_to_um(px.mean(0))
        return dataclasses.replace(c, offset_um=(float(off[0]), float(off[1])))


# --------------------------------------------------------------------------- rendering


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Appearance and noise of synthetic bright-field frames (contrasts are relative)."""

    shape: tuple[int, int] = (480, 640)  # (height, width), px
    background: float = 160.0  # mean illumination, grey levels
    gradient: float = 0.15  # relative illumination change across the frame width, –
    gradient_angle_rad: float = 0.6  # direction of the gradient, rad
    vignetting: float = 0.08  # relative darkening at the corners, –
    robot_radius_px: float = 10.0  # px
    object_radius_px: float = 10.0  # px
    edge_px: float = 0.6  # softness of the robot disc edge, px
    robot_contrast: float = -0.45  # robot disc, relative to background
    robot_half_contrast: float = -0.25  # extra darkening of the nickel half
    object_centre: float = 0.35  # bright lens spot at the centre of a silica bead
    object_rim: float = -0.45  # dark rim of a silica bead
    rim_width_px: float = 1.2  # Gaussian σ of the rim, px
    blur_px: float = 1.0  # defocus blur (Gaussian σ), px
    photons_per_level: float = 20.0  # shot noise: photo-electrons per grey level; 0 = none
    read_noise: float = 1.5  # read noise σ, grey levels
    debris_radius_px: tuple[float, float] = (1.0, 2.5)  # range of debris radii, px
    debris_contrast: float = -0.35  # debris darkness

    def __post_init__(self):
        if len(self.shape) != 2 or min(self.shape) < 16:
            raise ConfigError(
                f"RenderConfig.shape: expected (height, width) ≥ 16, got {self.shape}"
            )
        _positive(self, "background", "robot_radius_px", "object_radius_px", "edge_px")
        _positive(self, "rim_width_px")
        for n in ("blur_px", "photons_per_level", "read_noise", "gradient", "vignetting"):
            v = getattr(self, n)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"RenderConfig.{n}: expected a number ≥ 0, got {v!r}")


def _robot_profile(dx, dy, r, cfg: RenderConfig, angle: float):
    rho = np.hypot(dx, dy)
    disc = 1.0 / (1.0 + np.exp((rho - r) / cfg.edge_px))
    half = 1.0 / (1.0 + np.exp(-(dx * math.cos(angle) + dy * math.sin(angle)) / cfg.edge_px))
    return disc * (cfg.robot_contrast + cfg.robot_half_contrast * half)


def _object_profile(dx, dy, r, cfg: RenderConfig):
    rho = np.hypot(dx, dy)
    w = cfg.rim_width_px
    centre = cfg.object_centre * np.exp(-(rho**2) / (2 * (0.3 * r) ** 2))
    rim = cfg.object_rim * np.exp(-((rho - (r - 1.2 * w)) ** 2) / (2 * w**2))
    return centre + rim


def _debris_profile(dx, dy, r, cfg: RenderConfig):
    return cfg.debris_contrast / (1.0 + np.exp((np.hypot(dx, dy) - r) / 0.5))


def _add(img, x, y, extent, fn):
    h, w = img.shape
    x0, x1 = max(0, int(math.floor(x - extent))), min(w, int(math.ceil(x + extent)) + 1)
    y0, y1 = max(0, int(math.floor(y - extent))), min(h, int(math.ceil(y + extent)) + 1)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] += fn(xx - x, yy - y)


@functools.lru_cache(maxsize=8)
def _illumination(cfg: "RenderConfig") -> np.ndarray:
    h, w = cfg.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    a = cfg.gradient_angle_rad
    illum = cfg.background * (
        1.0
        + cfg.gradient * ((xx - cx) * math.cos(a) + (yy - cy) * math.sin(a)) / w
        - cfg.vignetting * ((xx - cx) ** 2 + (yy - cy) ** 2) / (cx**2 + cy**2)
    )
    illum = illum.astype(np.float32)
    illum.setflags(write=False)
    return illum


def render(
    robot=None,
    obj=None,
    *,
    robot_angle: float = 0.0,
    beads: Sequence = (),
    debris: int | Sequence = 0,
    rng: np.random.Generator | int | None = 0,
    cfg: RenderConfig = RenderConfig(),
) -> np.ndarray:
    """A synthetic bright-field frame (uint8, ``cfg.shape``) of beads at given pixel centres.

    Args:
      robot: robot centre (x, y) px, or None for no robot.
      obj: object centre (x, y) px, or None.
      robot_angle: direction (rad, image axes) the darker nickel half faces.
      beads: extra untreated beads, each (x, y) or (x, y, radius) px.
      debris: number of random debris specks, or a sequence of (x, y, radius) px.
      rng: numpy Generator or seed; the frame is a deterministic function of it.
      cfg: appearance and noise.

    Noise model: shot noise of variance ``I / photons_per_level`` (grey levels², the Gaussian
    limit of Poisson photon counts) plus Gaussian read noise, then quantized and clipped to
    [0, 255]; the defocus blur acts before the noise.
    """
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    h, w = cfg.shape
    contrast = np.zeros((h, w), np.float32)
    for b in beads:
        bx, by = float(b[0]), float(b[1])
        br = float(b[2]) if len(b) > 2 else cfg.object_radius_px
        _add(contrast, bx, by, 1.6 * br, lambda dx, dy, br=br: _object_profile(dx, dy, br, cfg))
    if isinstance(debris, int):
        lo, hi = cfg.debris_radius_px
        debris = [
            (rng.uniform(0, w), rng.uniform(0, h), rng.uniform(lo, hi)) for _ in range(debris)
        ]
    for dx_, dy_, dr in debris:
        _add(contrast, dx_, dy_, dr + 4, lambda dx, dy, dr=dr: _debris_profile(dx, dy, dr, cfg))
    if obj is not None:
        r = cfg.object_radius_px
        _add(contrast, obj[0], obj[1], 1.6 * r, lambda dx, dy: _object_profile(dx, dy, r, cfg))
    if robot is not None:
        r = cfg.robot_radius_px
        _add(
            contrast,
            robot[0],
            robot[1],
            r + 8 * cfg.edge_px,
            lambda dx, dy: _robot_profile(dx, dy, r, cfg, robot_angle),
        )
    img = _illumination(cfg) * (1.0 + contrast)
    np.maximum(img, 0.0, out=img)
    if cfg.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.blur_px)
    # Shot noise as a Gaussian of variance I / photons_per_level (counts per pixel ≫ 1, where
    # Poisson and Gaussian agree) plus read noise: one draw per pixel.
    var = img * (1.0 / cfg.photons_per_level) if cfg.photons_per_level > 0 else 0.0
    var = var + np.float32(cfg.read_noise**2)
    if np.any(var > 0):
        img += np.sqrt(var) * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- detection


@dataclasses.dataclass(frozen=True)
class DetectConfig:
    """Parameters of :func:`detect`."""

    radius_px: float = 10.0  # expected bead radius, px
    radius_tol: float = 0.35  # accepted relative deviation of the fitted radius, –
    smooth_px: float = 1.0  # Gaussian σ applied to the contrast image, px
    threshold_sigma: float = 4.0  # foreground threshold in robust noise σ
    min_contrast: float = 0.06  # foreground threshold floor (relative contrast)
    n_rays: int = 48  # radial profiles per candidate
    robot_contrast: float = 0.25  # |centre contrast| that gives a full robot score
    object_contrast: float = 0.08  # centre brightness that gives a full object score
    object_rim_contrast: float = 0.1  # rim darkness that gives a full object score
    min_score: float = 0.5  # below this a body is reported as None
    min_ray_fraction: float = 0.6  # fraction of rays that must agree with the circle
    obstacle_min_radius_px: float = 2.0  # smaller specks are ignored, px
    bg_downsample: int = 8  # background is estimated on a 1/bg_downsample copy
    hint_gate_px: float = 15.0  # a hint selects the nearest candidate within this, px

    def __post_init__(self):
        _positive(self, "radius_px", "radius_tol", "threshold_sigma", "robot_contrast")
        _positive(self, "object_contrast", "object_rim_contrast", "hint_gate_px")
        if not (isinstance(self.n_rays, int) and self.n_rays >= 8):
            raise ConfigError(f"DetectConfig.n_rays: expected an int ≥ 8, got {self.n_rays!r}")
        if not (0 < self.min_score <= 1):
            raise ConfigError(f"DetectConfig.min_score: expected in (0, 1], got {self.min_score!r}")
        if not (0 < self.min_ray_fraction <= 1):
            raise ConfigError(
                f"DetectConfig.min_ray_fraction: expected in (0, 1], got {self.min_ray_fraction!r}"
            )
        if not (isinstance(self.bg_downsample, int) and self.bg_downsample >= 1):
            raise ConfigError(
                f"DetectConfig.bg_downsample: expected an int ≥ 1, got {self.bg_downsample!r}"
            )


class Candidate(NamedTuple):
    """One bead-sized blob after sub-pixel fitting (px; contrasts relative)."""

    x: float
    y: float
    radius: float
    centre: float  # mean contrast near the centre
    rim: float  # median of the per-ray minima (dark structure)
    ray_fraction: float  # fraction of rays that agree with the fitted circle
    robot_score: float
    object_score: float


class Detections(NamedTuple):
    """Result of :func:`detect` (or of :meth:`Tracker.update`) for one frame, in px.

    Attributes:
      robot, object: centre (x, y) px, or None when not found.
      obstacles: (k, 3) array of [x, y, radius] px of every other particle.
      robot_score, object_score: classification scores in [0, 1] (0 when None).
      candidates: every fitted bead-sized blob (the tracker re-assigns among these).
      particles: (m, 3) [x, y, radius] px of small or unfittable blobs.
      noise: robust noise σ of the contrast image.
      shape: frame shape (height, width).
    """

    robot: tuple[float, float] | None
    object: tuple[float, float] | None
    obstacles: np.ndarray
    robot_score: float
    object_score: float
    candidates: tuple[Candidate, ...]
    particles: np.ndarray
    noise: float
    shape: tuple[int, int]


def _background(frame: np.ndarray, cfg: DetectConfig) -> np.ndarray:
    """Median-filtered 1/bg_downsample copy of the frame (uint8)."""
    h, w = frame.shape
    f = cfg.bg_downsample
    sw, sh = max(1, w // f), max(1, h // f)
    small = cv2.resize(frame, (sw, sh), interpolation=cv2.INTER_AREA)
    # Median over ≥ 2.5 bead diameters, so beads do not bias the background.
    k = 2 * int(math.ceil(2.5 * 2 * cfg.radius_px / f / 2)) + 1
    k = min(max(3, k), 2 * ((min(sw, sh) - 1) // 2) + 1)
    if k >= 3:
        small = cv2.medianBlur(small, k)
    return small


def _contrast_of(img: np.ndarray, bg_small: np.ndarray, smooth_px: float) -> np.ndarray:
    """d = img / bg − 1 with bg the background resized to img, lightly smoothed."""
    h, w = img.shape
    bg = cv2.resize(bg_small, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    d = img.astype(np.float32) / np.maximum(bg, 1.0) - 1.0
    if smooth_px > 0:
        d = cv2.GaussianBlur(d, (0, 0), smooth_px)
    return d


def _contrast(frame: np.ndarray, cfg: DetectConfig) -> np.ndarray:
    return _contrast_of(frame, _background(frame, cfg), cfg.smooth_px)


def _noise(d: np.ndarray) -> float:
    sub = d[::4, ::4]
    return float(1.4826 * np.median(np.abs(sub - np.median(sub))))


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of img at (x, y) px; NaN outside the frame."""
    h, w = img.shape
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx, fy = x - x0, y - y0
    inside = (x0 >= 0) & (y0 >= 0) & (x0 <= w - 2) & (y0 <= h - 2)
    xi = np.clip(x0, 0, w - 2).astype(np.intp)
    yi = np.clip(y0, 0, h - 2).astype(np.intp)
    v = (
        img[yi, xi] * (1 - fx) * (1 - fy)
        + img[yi, xi + 1] * fx * (1 - fy)
        + img[yi + 1, xi] * (1 - fx) * fy
        + img[yi + 1, xi + 1] * fx * fy
    )
    return np.where(inside, v, np.nan)


def _ray_edges(d: np.ndarray, cx: float, cy: float, cfg: DetectConfig, thr: float):
    """Outer half-level crossings of the dark structure along n_rays radial profiles."""
    r = cfg.radius_px
    n = cfg.n_rays
    ang = 2 * np.pi * np.arange(n) / n
    ca, sa = np.cos(ang), np.sin(ang)
    step = 0.25
    rho = np.arange(0.3 * r, 1.7 * r, step)
    x = cx + ca[:, None] * rho[None, :]
    y = cy + sa[:, None] * rho[None, :]
    v = _bilinear(d, x, y)
    win = (rho >= 0.5 * r) & (rho <= 1.2 * r)
    vw = np.where(win[None, :] & np.isfinite(v), v, np.inf)
    im = np.argmin(vw, axis=1)
    m = vw[np.arange(n), im]
    half = 0.5 * m
    idx = np.arange(len(rho))[None, :]
    above = (v > half[:, None]) & (idx > im[:, None])
    j = np.argmax(above, axis=1)
    ok = above.any(axis=1) & (m < -thr) & np.isfinite(m)
    j = np.maximum(j, 1)
    v1 = v[np.arange(n), j - 1]
    v2 = v[np.arange(n), j]
    den = v2 - v1
    den = np.where(np.isfinite(den) & (den != 0), den, 1.0)
    frac = np.clip((half - v1) / den, 0.0, 1.0)
    re = rho[j - 1] + frac * step
    ok &= np.isfinite(re) & np.isfinite(v1)
    return cx + ca * re, cy + sa * re, ok, m


def _fit_circle(x: np.ndarray, y: np.ndarray):
    """Algebraic (Kåsa) circle fit, closed-form 3×3 normal equations; returns (cx, cy, r)."""
    mx, my = float(x.mean()), float(y.mean())
    u, v = x - mx, y - my
    suu, svv, suv = float(u @ u), float(v @ v), float(u @ v)
    w = u * u + v * v
    n = float(len(u))
    # Centred data: Σu = Σv = 0, so the system [2Σuu 2Σuv; 2Σuv 2Σvv](a, b) = (Σuw, Σvw).
    bu, bv = float(u @ w), float(v @ w)
    det = 4.0 * (suu * svv - suv * suv)
    if det <= 1e-12:
        return mx, my, 0.0
    a = 2.0 * (svv * bu - suv * bv) / det
    b = 2.0 * (suu * bv - suv * bu) / det
    c = float(w.sum()) / n
    return mx + a, my + b, math.sqrt(max(c + a * a + b * b, 0.0))


def _localize(d, cx, cy, cfg: DetectConfig, thr: float):
    """Two passes of ray edges + robust circle fit; None when too few rays agree."""
    n = cfg.n_rays
    out = None
    for _ in range(2):
        ex, ey, ok, m = _ray_edges(d, cx, cy, cfg, thr)
        if ok.sum() < max(6, cfg.min_ray_fraction * n):
            return out
        keep = ok.copy()
        for _ in range(2):
            fx, fy, fr = _fit_circle(ex[keep], ey[keep])
            res = np.abs(np.hypot(ex - fx, ey - fy) - fr)
            mad = np.median(res[keep])
            keep = ok & (res <= max(0.75, 3.0 * 1.4826 * mad))
            if keep.sum() < 6:
                return out
        fx, fy, fr = _fit_circle(ex[keep], ey[keep])
        cx, cy = fx, fy
        out = (fx, fy, fr, keep.sum() / n, float(np.median(m[ok])))
    return out


def _centre_contrast(d, cx, cy, r):
    k = np.arange(-1, 2) * 0.15 * r
    gx, gy = np.meshgrid(cx + k, cy + k)
    return float(np.nanmean(_bilinear(d, gx.ravel(), gy.ravel())))


def _find(frame: np.ndarray, cfg: DetectConfig):
    h, w = frame.shape
    bg_small = _background(frame, cfg)
    # Blobs are found at half resolution (4× fewer pixels); localization then works on
    # full-resolution patches around each blob only.
    wh, hh = max(8, w // 2), max(8, h // 2)
    sx, sy = w / wh, h / hh
    half = cv2.resize(frame, (wh, hh), interpolation=cv2.INTER_AREA)
    dh = _contrast_of(half, bg_small, 0.5 * cfg.smooth_px)
    noise = _noise(dh)
    thr = max(cfg.threshold_sigma * noise, cfg.min_contrast)
    mask = (np.abs(dh) > thr).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    r = cfg.radius_px
    rh = r / sx
    rh_min = rh * (1 - cfg.radius_tol)
    ks = 2 * int(round(0.5 * rh)) + 1
    seeds: list[tuple[float, float, float]] = []
    small: list[tuple[float, float, float]] = []
    # Work per blob (external contour, holes filled so a ring becomes a disc): the cost
    # scales with the foreground, not with the frame.
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    for cnt in contours:
        x0, y0, bw, bh = cv2.boundingRect(cnt)
        if min(bw, bh) < 1.2 * rh_min:
            rad = 0.5 * max(bw, bh) * sx
            if rad >= cfg.obstacle_min_radius_px:
                small.append(((x0 + 0.5 * bw) * sx - 0.5, (y0 + 0.5 * bh) * sy - 0.5, rad))
            continue
        pad = 2
        crop = np.zeros((bh + 2 * pad, bw + 2 * pad), np.uint8)
        cv2.drawContours(crop, [cnt], -1, 1, -1, offset=(pad - x0, pad - y0))
        dt = cv2.distanceTransform(crop, cv2.DIST_L2, 5)
        dil = cv2.dilate(dt, np.ones((ks, ks), np.uint8))
        py, px = np.nonzero((dt >= dil) & (dt >= 0.6 * rh_min))
        for i in np.argsort(-dt[py, px], kind="stable"):
            seeds.append(
                (
                    float(dt[py[i], px[i]]) * sx,
                    (px[i] + x0 - pad + 0.5) * sx - 0.5,
                    (py[i] + y0 - pad + 0.5) * sy - 0.5,
                )
            )
    seeds.sort(key=lambda s: -s[0])
    kept: list[tuple[float, float, float]] = []
    for val, cx, cy in seeds:
        if all((cx - a) ** 2 + (cy - b) ** 2 > (0.8 * r) ** 2 for _, a, b in kept):
            kept.append((val, cx, cy))

    bg_full = cv2.resize(bg_small, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    ext = int(math.ceil(1.7 * r + 3 * cfg.smooth_px + 5))
    cands: list[Candidate] = []
    unfit: list[tuple[float, float, float]] = []
    for val, cx, cy in kept:
        x0, x1 = max(0, int(cx) - ext), min(w, int(cx) + ext + 1)
        y0, y1 = max(0, int(cy) - ext), min(h, int(cy) + ext + 1)
        d = frame[y0:y1, x0:x1].astype(np.float32) / np.maximum(bg_full[y0:y1, x0:x1], 1.0) - 1.0
        if cfg.smooth_px > 0:
            d = cv2.GaussianBlur(d, (0, 0), cfg.smooth_px)
        fit = _localize(d, cx - x0, cy - y0, cfg, thr)
        if fit is None:
            unfit.append((cx, cy, val))
            continue
        fx, fy, fr, frac, rim = fit
        centre = _centre_contrast(d, fx, fy, r)
        fx, fy = fx + x0, fy + y0
        q = frac if abs(fr - r) <= cfg.radius_tol * r else 0.0
        rs = q * float(np.clip(-centre / cfg.robot_contrast, 0, 1))
        os_ = (
            q
            * float(np.clip(centre / cfg.object_contrast, 0, 1))
            * float(np.clip(-rim / cfg.object_rim_contrast, 0, 1))
        )
        cands.append(Candidate(fx, fy, fr, centre, rim, frac, rs, os_))

    particles = np.array(small + unfit, np.float64).reshape(-1, 3)
    return tuple(cands), particles, noise


def _nearest(cands, idx, p, gate):
    best, bd = None, gate
    for i in idx:
        dd = math.hypot(cands[i].x - p[0], cands[i].y - p[1])
        if dd <= bd:
            best, bd = i, dd
    return best


def _assemble(cands, particles, noise, shape, ri, oi) -> Detections:
    obst = [(c.x, c.y, c.radius) for i, c in enumerate(cands) if i not in (ri, oi)]
    obstacles = np.concatenate([np.array(obst, np.float64).reshape(-1, 3), particles], axis=0)
    return Detections(
        robot=None if ri is None else (cands[ri].x, cands[ri].y),
        object=None if oi is None else (cands[oi].x, cands[oi].y),
        obstacles=obstacles,
        robot_score=0.0 if ri is None else cands[ri].robot_score,
        object_score=0.0 if oi is None else cands[oi].object_score,
        candidates=cands,
        particles=particles,
        noise=noise,
        shape=shape,
    )


def detect(
    frame: np.ndarray,
    cfg: DetectConfig = DetectConfig(),
    *,
    robot_hint=None,
    object_hint=None,
) -> Detections:
    """Find, classify and localize the robot, the object and obstacles in one frame.

    Args:
      frame: 2-D uint8 grayscale bright-field frame.
      cfg: detection parameters (expected bead radius in px, thresholds).
      robot_hint, object_hint: optional expected centres (px), e.g. the last ones; the
        nearest candidate of the right class within ``cfg.hint_gate_px`` is chosen.

    Returns:
      :class:`Detections`. The robot is the best robot-class candidate (or the one nearest
      its hint). The object is the object-class candidate nearest to its hint, else nearest
      to the robot, else the best-scoring one; every other blob is an obstacle. A body
      whose best candidate scores below ``cfg.min_score`` is None.

    Raises:
      FrameError: the frame is not a 2-D uint8 array of at least 16×16 px.
    """
    check_frame(frame)
    cands, particles, noise = _find(frame, cfg)
    ms = cfg.min_score
    robots = [
        i for i, c in enumerate(cands) if c.robot_score >= ms and c.robot_score > c.object_score
    ]
    objects = [
        i for i, c in enumerate(cands) if c.object_score >= ms and c.object_score > c.robot_score
    ]
    ri = None
    if robot_hint is not None:
        ri = _nearest(cands, robots, robot_hint, cfg.hint_gate_px)
    if ri is None and robots:
        ri = max(robots, key=lambda i: cands[i].robot_score)
    oi = None
    if object_hint is not None:
        oi = _nearest(cands, objects, object_hint, cfg.hint_gate_px)
    if oi is None and objects:
        if ri is not None:
            oi = _nearest(cands, objects, (cands[ri].x, cands[ri].y), math.inf)
        else:
            oi = max(objects, key=lambda i: cands[i].object_score)
    return _assemble(cands, particles, noise, frame.shape, ri, oi)


# --------------------------------------------------------------------------- tracking


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Gating of :class:`Tracker`."""

    gate_px: float = 8.0  # largest plausible displacement per frame, px
    gate_growth: float = 0.5  # gate grows by this fraction per missed frame
    appearance_scale: float = 0.15  # centre-contrast difference that costs as much as a gate
    appearance_weight: float = 1.0  # weight of the appearance term, –
    missing_cost: float = 2.5  # cost of declaring a track missing in a frame
    min_class_score: float = 0.25  # candidate's score for the track's class must reach this
    max_missed: int = 15  # after this many missed frames the track re-initializes
    velocity_smoothing: float = 0.5  # weight of the newest displacement in the velocity, –

    def __post_init__(self):
        _positive(self, "gate_px", "appearance_scale", "missing_cost")
        if self.appearance_weight < 0 or self.gate_growth < 0:
            raise ConfigError("TrackerConfig: appearance_weight and gate_growth must be ≥ 0")
        if not (isinstance(self.max_missed, int) and self.max_missed >= 0):
            raise ConfigError(
                f"TrackerConfig.max_missed: expected an int ≥ 0, got {self.max_missed!r}"
            )
        if not (0 <= self.velocity_smoothing <= 1):
            raise ConfigError(
                "TrackerConfig.velocity_smoothing: expected in [0, 1], "
                f"got {self.velocity_smoothing!r}"
            )


class _Track:
    def __init__(self):
        self.pos = None  # (2,) px
        self.vel = np.zeros(2)
        self.feature = 0.0
        self.missed = 0


class Tracker:
    """Keeps the robot and object identities across frames.

    Each frame, both tracks are assigned jointly to distinct candidates (or to "missing")
    minimizing ``Σ (‖p − p̂‖/gate)² + w ((c − c_track)/scale)²`` over candidates within the
    gate around the constant-velocity prediction p̂, where c is the centre contrast (the
    robot is dark, a silica bead bright). A robot passing close to the object therefore
    keeps its label: swapping would cost an appearance mismatch on both tracks. A track
    that is uninitialized, or missed for more than ``max_missed`` frames, is (re)started
    from :func:`detect`'s classification.
    """

    def __init__(self, cfg: TrackerConfig = TrackerConfig()):
        self.cfg = cfg
        self.reset()

    def reset(self):
        self._robot = _Track()
        self._object = _Track()

    def _options(self, tr: _Track, cands, score_of):
        cfg = self.cfg
        out = [(None, cfg.missing_cost)]
        if tr.pos is None:
            return out
        pred = tr.pos + tr.vel
        gate = cfg.gate_px * (1 + cfg.gate_growth * tr.missed)
        for i, c in enumerate(cands):
            if score_of(c) < cfg.min_class_score:
                continue
            dist = math.hypot(c.x - pred[0], c.y - pred[1])
            if dist > gate:
                continue
            app = (c.centre - tr.feature) / cfg.appearance_scale
            out.append((i, (dist / gate) ** 2 + cfg.appearance_weight * app**2))
        return out

    def _advance(self, tr: _Track, c: Candidate | None):
        a = self.cfg.velocity_smoothing
        if c is None:
            tr.missed += 1
            tr.vel = tr.vel * (1 - a)
            if tr.missed > self.cfg.max_missed:
                tr.pos = None
                tr.vel = np.zeros(2)
            return
        p = np.array([c.x, c.y])
        if tr.pos is not None and tr.missed == 0:
            tr.vel = (1 - a) * tr.vel + a * (p - tr.pos)
        elif tr.pos is None:
            tr.vel = np.zeros(2)
        tr.pos = p
        tr.feature = (
            c.centre if tr.missed or tr.feature == 0.0 else 0.8 * tr.feature + 0.2 * c.centre
        )
        tr.missed = 0

    def update(self, det: Detections) -> Detections:
        """Re-assign ``det``'s robot and object among its candidates by tracking."""
        cands = det.candidates
        ro = self._options(self._robot, cands, lambda c: c.robot_score)
        oo = self._options(self._object, cands, lambda c: c.object_score)
        best = (None, None, math.inf)
        for ri, rc in ro:
            for oi, oc in oo:
                if ri is not None and ri == oi:
                    continue
                if rc + oc < best[2]:
                    best = (ri, oi, rc + oc)
        ri, oi, _ = best

        def index_of(p):
            if p is None:
                return None
            for i, c in enumerate(cands):
                if c.x == p[0] and c.y == p[1]:
                    return i
            return None

        # Uninitialized tracks start from detect()'s choice (if not already taken).
        if self._robot.pos is None and ri is None:
            ri = index_of(det.robot)
            if ri is not None and ri == oi:
                ri = None
        if self._object.pos is None and oi is None:
            oi = index_of(det.object)
            if oi is not None and oi == ri:
                oi = None
        self._advance(self._robot, None if ri is None else cands[ri])
        self._advance(self._object, None if oi is None else cands[oi])
        return _assemble(cands, det.particles, det.noise, det.shape, ri, oi)


# --------------------------------------------------------------------------- occupancy


class OccupancyGrid(NamedTuple):
    """Boolean obstacle map in image-aligned µm.

    Cell ``occupied[i, j]`` covers x ∈ [j, j+1)·cell_um, y ∈ [i, i+1)·cell_um, where
    x_um = (x_px + 0.5)·um_per_px and y_um = (y_px + 0.5)·um_per_px (the frame's top-left
    corner is the origin; axes are the image axes, y pointing down the image).
    """

    occupied: np.ndarray
    cell_um: float
    um_per_px: float


def occupancy_grid(
    frame_or_detections,
    um_per_px: float,
    cell_um: float,
    inflate_um: float = 0.0,
    *,
    cfg: DetectConfig = DetectConfig(),
    exclude_bodies: bool = True,
) -> OccupancyGrid:
    """Occupancy grid for the planner from a frame or from :class:`Detections`.

    From a frame: the thresholded contrast image (every dark or bright particle), with the
    robot and object discs (1.3 radii) removed when ``exclude_bodies``. From detections:
    the obstacle discs. A cell is occupied when any pixel in it is; occupied cells are then
    inflated by ``inflate_um`` (e.g. the object radius plus a margin).
    """
    for n, v in (("um_per_px", um_per_px), ("cell_um", cell_um)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"occupancy_grid: {n} must be a positive number, got {v!r}")
    if not (isinstance(inflate_um, int | float) and math.isfinite(inflate_um) and inflate_um >= 0):
        raise ValueError(f"occupancy_grid: inflate_um must be ≥ 0, got {inflate_um!r}")
    if isinstance(frame_or_detections, Detections):
        det = frame_or_detections
        h, w = det.shape
        mask = np.zeros((h, w), np.uint8)
        for x, y, r in det.obstacles:
            cv2.circle(
                mask, (int(round(x * 16)), int(round(y * 16))), int(round(r * 16)), 1, -1, shift=4
            )
    else:
        frame = check_frame(frame_or_detections)
        h, w = frame.shape
        d = _contrast(frame, cfg)
        noise = _noise(d)
        thr = max(cfg.threshold_sigma * noise, cfg.min_contrast)
        mask = (np.abs(d) > thr).astype(np.uint8)
        if exclude_bodies:
            det = detect(frame, cfg)
            for p in (det.robot, det.object):
                if p is not None:
                    r = 1.3 * cfg.radius_px
                    cv2.circle(
                        mask,
                        (int(round(p[0] * 16)), int(round(p[1] * 16))),
                        int(round(r * 16)),
                        0,
                        -1,
                        shift=4,
                    )
    ny = int(math.ceil(h * um_per_px / cell_um))
    nx = int(math.ceil(w * um_per_px / cell_um))
    ys, xs = np.nonzero(mask)
    occ = np.zeros((ny, nx), bool)
    occ[
        np.minimum(((ys + 0.5) * um_per_px / cell_um).astype(int), ny - 1),
        np.minimum(((xs + 0.5) * um_per_px / cell_um).astype(int), nx - 1),
    ] = True
    k = int(math.ceil(inflate_um / cell_um))
    if k > 0:
        se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        occ = cv2.dilate(occ.astype(np.uint8), se).astype(bool)
    return OccupancyGrid(occ, float(cell_um), float(um_per_px))
