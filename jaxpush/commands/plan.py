"""``jaxpush plan CONFIG --out DIR``: plan one object path on a given map.

The config has a ``[plan]`` section (:class:`jaxpush.plan.PlannerConfig`) and a ``[map]``
section (:class:`MapSection`): the workspace, start and goal (µm), and the obstacles as
discs (``circles = [[x, y, r], …]``, µm) and/or a grayscale image (a thresholded
microscope frame: pixels darker than ``threshold`` are obstacles, or lighter with
``obstacles_dark = false``; pixel (col, row) has its centre at
origin + ((col + ½), (row + ½))·um_per_px, rows along +y as in jaxpush.vision's default
calibration; ``flip_y`` puts row 0 at the top instead).

Writes into DIR: ``path.csv`` (x_um, y_um at equal arc length along the planned curve),
``path.json`` (the same points, the raw tree path and the smoothed polyline's knots),
``metrics.json`` (flags, length, max/mean curvature in rad/µm and rad/px, clearance,
iterations), ``plan.png`` (map, tree, raw and smoothed path) and the resolved
``config.toml``. The exit status is 0 when a path was found, 1 when not (the files are
written either way, with the best-effort path towards the goal; ``metrics.json``'s
``reason`` says whether the map has no free path at all or the search gave up), and 2
with one line and no files for bad input: a start or goal outside the workspace or closer
than the inflation radius to an obstacle, a disc beyond the planner's range.
"""

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import compiling, io, plots
from jaxpush import config as C
from jaxpush import plan as P
from jaxpush.config import ConfigError

__all__ = ["MapSection", "PlanFile", "build_map", "cli_plan", "plan_file"]


@dataclasses.dataclass(frozen=True)
class MapSection:
    """[map] section: workspace, end points and obstacles (µm)."""

    start_um: tuple[float, float] = (20.0, 20.0)  # µm, object start
    goal_um: tuple[float, float] = (180.0, 130.0)  # µm, object goal
    lo_um: tuple[float, float] = (0.0, 0.0)  # µm, workspace corner
    hi_um: tuple[float, float] | None = None  # µm; None: (200, 150), or the image extent
    # (x, y, radius) discs, µm; every collision check of the search visits every disc
    circles: tuple[tuple[float, float, float], ...] = C.spec(
        (), max_items=4096, reason="every collision check visits every disc"
    )
    image: str = ""  # grayscale image file (relative to the config file), "" for none
    um_per_px: float = C.spec(0.1725, gt=0)  # µm/px of the image; also the rad/px conversion
    threshold: float = 128.0  # gray level separating obstacles from free space
    obstacles_dark: bool = True  # obstacles are pixels darker than the threshold
    flip_y: bool = False  # image row 0 at the top of the workspace (y down in the file)
    seed: int = C.spec(0, ge=0, lt=2**31, reason="a 32-bit PRNG key")  # planner's sampler

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f"map.{name}: {why}, got {getattr(self, name)!r}")

        C.check(self, "map")
        limit = P.coordinate_limit_um(jnp.float32)  # build_map's dtype
        for k, (x, y, r) in enumerate(self.circles):
            if not r >= 0:
                raise ConfigError(f"map.circles[{k}]: radius expected >= 0, got {r!r}")
            if not all(np.isfinite(v) and abs(v) <= limit for v in (x, y, r)):
                raise ConfigError(
                    f"map.circles[{k}]: expected finite x, y, radius within ±{limit:.3g} µm "
                    f"(the planner's float32 range at 0.01 µm), got {[x, y, r]!r}"
                )
        if self.hi_um is not None and not all(
            h > lo for h, lo in zip(self.hi_um, self.lo_um, strict=True)
        ):
            bad("hi_um", f"expected > lo_um = {self.lo_um}")


@dataclasses.dataclass(frozen=True)
class PlanFile:
    """The ``jaxpush plan`` config: [plan] and [map]."""

    plan: P.PlannerConfig = P.PlannerConfig()
    map: MapSection = MapSection()


def build_map(ms: MapSection, base_dir: Path = Path("."), dtype=jnp.float32) -> P.ObstacleMap:
    """The :class:`jaxpush.plan.ObstacleMap` of a [map] section (offline)."""
    occ = None
    lo = np.asarray(ms.lo_um, float)
    hi = None if ms.hi_um is None else np.asarray(ms.hi_um, float)
    if ms.image:
        img = io.read_gray_image(
            (base_dir / ms.image) if not Path(ms.image).is_absolute() else Path(ms.image)
        )
        occ = img < ms.threshold if ms.obstacles_dark else img > ms.threshold
        if ms.flip_y:
            occ = occ[::-1]
        if hi is None:
            hi = lo + np.array([occ.shape[1], occ.shape[0]], float) * ms.um_per_px
    if hi is None:
        hi = lo + np.array([200.0, 150.0])
    circ = np.asarray(ms.circles, float).reshape(-1, 3)
    kw = {}
    if len(circ):
        kw.update(centers=circ[:, :2], radii=circ[:, 2])
    if occ is not None:
        kw.update(occupancy=np.ascontiguousarray(occ), um_per_px=ms.um_per_px, origin_um=lo)
    try:
        return P.make_map(lo, hi, dtype=dtype, **kw)
    except ValueError as e:
        raise ConfigError(f"map: {e}") from e


def plan_file(cfg: PlanFile, base_dir: Path = Path(".")):
    """(map, PlanResult as NumPy, metrics dict) for a config."""
    ms = cfg.map
    m = build_map(ms, base_dir)
    try:
        P.check_endpoints(m, ms.start_um, ms.goal_um, cfg.plan, ("map.start_um", "map.goal_um"))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    start = jnp.asarray(ms.start_um, jnp.float32)
    goal = jnp.asarray(ms.goal_um, jnp.float32)
    f = compiling.jit(P.plan, static_argnames="cfg")
    res = jax.tree.map(np.asarray, f(m, start, goal, jr.key(ms.seed), cfg=cfg.plan))
    px = ms.um_per_px

    def met(pm: P.PathMetrics) -> dict:
        return {
            "length_um": float(pm.length),
            "max_curvature_rad_um": float(pm.max_curvature),
            "max_curvature_rad_px": float(pm.max_curvature) * px,
            "mean_curvature_rad_um": float(pm.mean_curvature),
            "min_clearance_um": float(pm.min_clearance),
        }

    metrics = {
        "success": bool(res.success),
        "reason": _outcome(m, res, cfg.plan, start, goal),
        "overflow": bool(res.overflow),
        "smooth_ok": bool(res.smooth_ok),
        "start_free": bool(res.start_free),
        "goal_free": bool(res.goal_free),
        "iterations": int(res.iterations),
        "nodes": int(res.n_nodes),
        "waypoints": int(res.n_waypoints),
        "knots": int(res.n_knots),
        "method": cfg.plan.method,
        "smoothed": cfg.plan.smooth,
        "um_per_px": px,
        "path": met(res.metrics),
        "raw_path": met(res.raw_metrics),
    }
    return m, res, metrics


def _outcome(m, res, pc: P.PlannerConfig, start, goal) -> str:
    """One line on why the search ended (the end points are free: checked before)."""
    if bool(res.success):
        return "path found"
    if not P.free_path_possible(m, start, goal, pc.inflate_um, pc.check_step_um):
        return (
            "no free path: the space that keeps r_infl = "
            f"{pc.inflate_um:g} µm from every obstacle and wall does not connect start to goal"
        )
    if bool(res.overflow):
        return f"search gave up: the tree filled plan.capacity = {pc.capacity} nodes"
    return f"search gave up after plan.max_iters = {pc.max_iters} iterations"


def cli_plan(args) -> int:
    """Entry point of ``jaxpush plan``: args.config, args.out, args.overrides."""
    cfg_path = Path(args.config)
    cfg = io.load_config(cfg_path, PlanFile, args.overrides)
    out, force = Path(args.out), getattr(args, "force", False)
    io.check_output_dir(out, force)  # before planning
    m, res, metrics = plan_file(cfg, cfg_path.parent)  # bad input fails before any file
    with io.staged_output(out, force=force) as stage:
        _write(cfg, m, res, metrics, stage)
    p = metrics["path"]
    if metrics["success"]:
        print(
            f"path found: length {p['length_um']:.1f} µm, max curvature "
            f"{p['max_curvature_rad_um']:.4f} rad/µm; wrote {out}/path.csv",
            file=sys.stderr,
        )
    else:
        print(
            f"NO PATH, {metrics['reason']}; wrote the best-effort path to {out}/path.csv",
            file=sys.stderr,
        )
    return 0 if metrics["success"] else 1


def _write(cfg: PlanFile, m, res, metrics: dict, out: Path) -> None:
    """Every output of one planned map into ``out``."""
    io.save_config(cfg, out / "config.toml")

    path = res.path
    raw = res.waypoints[: int(res.n_waypoints)]
    knots = res.knots[: int(res.n_knots)]
    io.write_text(out / "path.csv", "x_um,y_um\n" + "".join(f"{x:.6g},{y:.6g}\n" for x, y in path))
    io.write_json(
        out / "path.json",
        {
            "units": "um",
            "success": metrics["success"],
            "points": path,
            "raw_path": raw,
            "knots": knots,
        },
    )
    io.write_json(out / "metrics.json", metrics)

    ms = cfg.map
    mask = np.asarray(m.circle_mask)
    circles = np.concatenate([np.asarray(m.centers)[mask], np.asarray(m.radii)[mask][:, None]], 1)
    grid = None
    if bool(m.grid_mask):
        occ = np.asarray(m.grid_dist) <= 0
        grid = (occ, (float(m.grid_origin[0]), float(m.grid_origin[1]), float(m.grid_scale)))
    n = int(res.n_nodes)
    lo, hi = np.asarray(m.lo), np.asarray(m.hi)
    fig = plots.navigation(
        circles=circles,
        tree=(res.nodes[:n], res.parents[:n]),
        raw=raw,
        smooth=path if cfg.plan.smooth else None,
        start=ms.start_um,
        goal=ms.goal_um,
        extent=(lo[0], hi[0], lo[1], hi[1]),
        grid=grid,
        title=f"{cfg.plan.method}: " + ("path found" if metrics["success"] else "no path"),
    )
    plots.save(fig, out / "plan.png")
