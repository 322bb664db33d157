"""Table III and the navigation figure: planning in clutter, then pushing along the plan.

Per map (random discs, :func:`jaxpush.plan.random_circle_map`, ``[navigation]``) the
object's path from ``start`` to ``goal`` is planned three ways (paper Table III):

  CO-RRT      CO-RRT tree (turn-angle metric) → shortcut → G2 Bézier corner blending
              with collision repair (jaxpush.plan, ``[plan]``);
  non-smooth  the same CO-RRT tree path, without shortcut or smoothing (a paired
              ablation: same tree, same key);
  RRT         plain RRT (Euclidean nearest node), tree path, no smoothing.

Each path is time-parameterized at a constant object speed (``speed_um_s``, 0.4 µm/s as
in the "ICRA" run; :func:`jaxpush.trajectories.from_points`) and tracked on the FULL plant
(Brownian RPB hydrodynamics, camera noise, dropout, latency) by the adaptive QP
controller, one replica per seed: each seed collects its own data, fits its own model and
estimates its own standoff x_r^avg (:func:`jaxpush.pipeline.learn`), exactly as the
"ICRA" experiment. Every (method, map, seed) episode runs in one compiled program
(``jaxpush.pipeline.track_many``): each stops at the end of its own reference.

Obstacles in the simulator have no physics: the plant knows nothing about the discs, so
bodies pass through them. An episode therefore *succeeds* only if (i) the object ends
within ``goal_tol_um`` of the goal, (ii) the robot never adhered to the object (the
plant's contact flag), and (iii) neither the object nor the robot ever overlapped a disc:
min over time and discs of ‖x − c‖ − r_disc − r_body ≥ 0, checked on every recorded
period (``record_every``) of the true positions. Workspace walls are a planning device
only and are not checked. An episode is its reference's motion plus ``hold_s`` at the
goal (rounded up to whole records), and every figure, the tracking metrics included, is
over that time.

Reported per method: planning success over maps; maximum curvature of the planned path
(rad/µm, and rad/px with the camera's pixel size ``camera.pixel_um``; analytic |κ| of the
Bézier chain for CO-RRT, discrete Menger curvature at the vertices for the polylines —
a polyline's true curvature is infinite at its corners); maximum tracking error = max
over the reference's motion of the distance from the object to the planned path (µm); navigation
success. Curvature and tracking statistics are taken over the maps that all methods
solved. The paper tracked its paths "under uniform non-obstacle conditions"; since the
obstacles here exert no force, the error of the paths as tracked among the discs *is*
that number.
"""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import compiling, pipeline, plots, trajectories
from jaxpush import config as C
from jaxpush import plan as P
from jaxpush.config import ConfigError
from jaxpush.report import fmt, fmt_pm, markdown_table
from jaxpush.trajectories import MAX_EXTENT_UM, MAX_HOLD_S, MAX_SPEED_UM_S

METHODS = ("co_rrt", "non_smooth", "rrt")
LABEL = {"co_rrt": "CO-RRT", "non_smooth": "Non-smooth", "rrt": "RRT"}
# Table III of the paper: max curvature (rad/px, pixel size not stated), max tracking error
# (µm, "tested under uniform non-obstacle conditions").
PAPER = {
    "co_rrt": {"max_curvature_rad_px": 0.0084, "max_error_um": 2.654},
    "non_smooth": {"max_curvature_rad_px": 0.0532, "max_error_um": 5.320},
    "rrt": {"max_curvature_rad_px": 0.0827, "max_error_um": 14.367},
}


@dataclasses.dataclass(frozen=True)
class NavigationSection:
    """[navigation] section: the random maps, the methods and how paths are tracked."""

    methods: tuple[str, ...] = METHODS
    # random maps, each planned by every method and tracked by every seed
    n_maps: int = C.spec(7, ge=1, le=1024, reason="every map is planned and tracked")
    # PRNG seed of the maps and of the planners' samplers
    map_seed: int = C.spec(0, ge=0, lt=2**31, reason="a 32-bit PRNG key")
    # µm, workspace [0, width] × [0, height]
    width_um: float = C.spec(180.0, gt=0, le=MAX_EXTENT_UM, reason="1 cm")
    height_um: float = C.spec(135.0, gt=0, le=MAX_EXTENT_UM, reason="1 cm")
    # discs per map, the clutter density; every collision check visits every disc
    n_obstacles: int = C.spec(8, ge=0, le=1024, reason="every collision check visits each")
    # µm, disc radii (uniform)
    radius_range_um: tuple[float, float] = C.spec((4.0, 10.0), gt=0, le=MAX_EXTENT_UM)
    start_um: tuple[float, float] = (22.0, 22.0)  # µm, object start
    goal_um: tuple[float, float] = (158.0, 113.0)  # µm, object goal
    # µm, gap kept between the discs and start / goal
    keep_out_um: float = C.spec(16.0, ge=0, le=MAX_EXTENT_UM, reason="1 cm")
    # µm/s, nominal object speed along the path
    speed_um_s: float = C.spec(0.4, gt=0, le=MAX_SPEED_UM_S, reason="1 mm/s")
    # µm, x_u^des this far ahead along the path
    lookahead_um: float = C.spec(5.0, ge=0, le=MAX_EXTENT_UM, reason="1 cm")
    # s, at least this long holding the goal after arrival
    hold_s: float = C.spec(10.0, ge=0, le=MAX_HOLD_S, reason="a day")
    # µm, final object–goal distance counted as arrival
    goal_tol_um: float = C.spec(5.0, gt=0, le=MAX_EXTENT_UM, reason="1 cm")
    speed_band: tuple[float, float] = (0.5, 1.5)  # x_r^avg rows: object speed / nominal
    record_every: int = C.spec(2, ge=1, le=1000)  # periods between recorded (checked) states

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f"navigation.{name}: {why}, got {getattr(self, name)!r}")

        C.check(self, "navigation")
        if not self.methods or any(m not in METHODS for m in self.methods):
            bad("methods", f"expected a non-empty subset of {METHODS}")
        if len(set(self.methods)) != len(self.methods):
            bad("methods", "expected no repeats")
        lo, hi = self.radius_range_um
        if not lo <= hi:
            bad("radius_range_um", "expected 0 < lo <= hi")
        for name in ("start_um", "goal_um"):
            x, y = getattr(self, name)
            if not (0 < x < self.width_um and 0 < y < self.height_um):
                bad(
                    name,
                    f"expected inside the workspace (0, {self.width_um}) × (0, {self.height_um})",
                )
        lo, hi = self.speed_band
        if not 0 <= lo < hi:
            bad("speed_band", "expected 0 <= lo < hi")


@dataclasses.dataclass(frozen=True)
class Config(pipeline.LearnAndTrack):
    experiment: pipeline.ExperimentSection = pipeline.ExperimentSection(name="navigation", seeds=4)
    plan: P.PlannerConfig = P.PlannerConfig(clearance_um=10.0)
    navigation: NavigationSection = NavigationSection()

    def __post_init__(self):
        super().__post_init__()
        nav, pc = self.navigation, self.plan
        # a planned path has at most plan.capacity nodes plan.step_um apart, then the goal
        longest = pc.capacity * pc.step_um + pc.goal_tol_um
        size = trajectories.trajectory_size(
            longest, nav.speed_um_s, 1.0 / self.camera.frame_rate_hz, nav.hold_s, pc.n_samples
        )
        pipeline.check_tracking_memory(
            self,
            (
                "experiment.seeds",
                "navigation.methods × navigation.n_maps",
                "plan.capacity × plan.step_um / navigation.speed_um_s",
                "camera.frame_rate_hz",
            ),
            size,
            # every (method, map) path at once, every seed
            self.experiment.seeds * len(nav.methods) * nav.n_maps,
            nav.record_every,
        )


def make_maps(nav: NavigationSection, dtype=jnp.float32) -> P.ObstacleMap:
    """The n_maps random disc maps, batched (leading axis n_maps)."""
    keep = jnp.asarray([nav.start_um, nav.goal_um], dtype)
    lo, hi = (0.0, 0.0), (nav.width_um, nav.height_um)

    def one(k):
        return P.random_circle_map(
            k, nav.n_obstacles, lo, hi, nav.radius_range_um, keep, nav.keep_out_um, dtype=dtype
        )

    keys = jr.split(jr.key(nav.map_seed), nav.n_maps)
    return compiling.jit(jax.vmap(one))(keys)


def plan_all(maps: P.ObstacleMap, nav: NavigationSection, plan_cfg: P.PlannerConfig):
    """Plan every map with CO-RRT (+ smoothing; its raw tree path is "non-smooth") and with
    plain RRT. Returns {method: dict of NumPy arrays per map}."""
    dtype = maps.lo.dtype
    start = jnp.asarray(nav.start_um, dtype)
    goal = jnp.asarray(nav.goal_um, dtype)
    keys = jr.split(jr.key(nav.map_seed + 1), nav.n_maps)
    co_cfg = dataclasses.replace(plan_cfg, method="co_rrt")
    rrt_cfg = dataclasses.replace(plan_cfg, method="rrt", smooth=False, shortcut=False)

    def run(cfg):
        f = compiling.jit(lambda m, k: P.plan_batch(m, start, goal, k, cfg, batched_map=True))
        return jax.tree.map(np.asarray, f(maps, keys))

    out = {}
    if {"co_rrt", "non_smooth"} & set(nav.methods):
        co = run(co_cfg)
        out["co_rrt"] = _method_paths(co, smooth=True)
        out["non_smooth"] = _method_paths(co, smooth=False)
    if "rrt" in nav.methods:
        out["rrt"] = _method_paths(run(rrt_cfg), smooth=False)
    return {m: out[m] for m in nav.methods}


def _method_paths(res: P.PlanResult, smooth: bool) -> dict:
    """Per map: success, the path to track (µm), its max/mean curvature and length."""
    n = res.success.shape[0]
    if smooth:
        paths = [res.path[i] for i in range(n)]
        met = res.metrics
    else:
        paths = [res.waypoints[i, : int(res.n_waypoints[i])] for i in range(n)]
        met = res.raw_metrics
    return {
        "success": res.success.astype(bool),
        "paths": paths,
        "max_curvature": np.asarray(met.max_curvature, float),
        "mean_curvature": np.asarray(met.mean_curvature, float),
        "length": np.asarray(met.length, float),
        "min_clearance": np.asarray(met.min_clearance, float),
        "smooth_ok": res.smooth_ok.astype(bool),
        "tree": (res.nodes, res.parents, res.n_nodes),
        "raw": [res.waypoints[i, : int(res.n_waypoints[i])] for i in range(n)],
    }


def _disc_gap(x: np.ndarray, centers: np.ndarray, radii: np.ndarray, body_r: float) -> np.ndarray:
    """min over time and discs of the surface gap ‖x − c‖ − r − body_r, per episode (µm);
    +inf without discs. x: (S, T, 2)."""
    if len(radii) == 0:
        return np.full(x.shape[0], np.inf)
    d = np.linalg.norm(x[:, :, None, :] - centers[None, None], axis=-1) - radii - body_r
    return d.min(axis=(1, 2))


def _trajectory(points: np.ndarray, nav: NavigationSection, dt: float, n_total: int):
    """Constant-speed trajectory of ``points`` with a goal hold to n_total periods."""
    n_move = _n_move(points, nav.speed_um_s, dt)
    return trajectories.from_points(points, nav.speed_um_s, dt, hold_s=(n_total - n_move) * dt)


def _n_move(points: np.ndarray, speed: float, dt: float) -> int:
    seg = np.linalg.norm(np.diff(np.asarray(points, float), axis=0), axis=1)
    return int(np.floor(seg.sum() / (speed * dt))) + 1  # as trajectories.from_points


def run(cfg: Config, out_dir: Path, progress: bool = True) -> dict:
    nav = cfg.navigation
    seeds = cfg.experiment.seed_list
    n_seeds = len(seeds)
    r_infl = cfg.plan.inflate_um
    for name in ("start_um", "goal_um"):
        x, y = getattr(nav, name)
        wall = min(x, y, nav.width_um - x, nav.height_um - y)
        if wall < r_infl:
            raise ConfigError(
                f"navigation.{name}: {wall:g} µm from the workspace wall, less than the "
                f"planner's inflation {r_infl:g} µm (plan.object_radius_um + plan.clearance_um)"
            )
    if nav.keep_out_um < r_infl:
        raise ConfigError(
            f"navigation.keep_out_um: expected >= the planner's inflation {r_infl:g} µm "
            f"(else discs may block the start or goal), got {nav.keep_out_um!r}"
        )
    dtype = jnp.float64 if cfg.experiment.dtype == "float64" else jnp.float32

    maps = make_maps(nav, dtype)
    planned = plan_all(maps, nav, cfg.plan)
    mask = np.asarray(maps.circle_mask)
    discs = [
        (np.asarray(maps.centers[i])[mask[i]], np.asarray(maps.radii[i])[mask[i]])
        for i in range(nav.n_maps)
    ]
    common = np.logical_and.reduce([planned[m]["success"] for m in nav.methods])
    i_fig = int(np.argmax(common)) if common.any() else 0  # the map drawn in the figures

    learned = pipeline.learn(cfg, nav.speed_um_s, nav.speed_band, progress)
    xr = learned.x_r_avg_um
    rig = pipeline.setup(cfg.plant, cfg.camera, cfg.experiment.dtype)
    ctrl = pipeline.controllers(
        cfg.control, learned.models, xr, rig.params.radius.dtype, cfg.camera.latency_frames
    )
    dt = rig.dt
    la = trajectories.lookahead_steps(nav.lookahead_um, nav.speed_um_s, dt)
    jobs = [(m, i) for m in nav.methods for i in range(nav.n_maps) if planned[m]["success"][i]]
    n_hold = int(round(nav.hold_s / dt))
    k = nav.record_every
    moves = {(m, i): _n_move(planned[m]["paths"][i], nav.speed_um_s, dt) for m, i in jobs}
    # each path's reference: its motion plus hold_s at the goal, rounded up to whole records
    n_eval = {j: -(-(n + n_hold) // k) * k for j, n in moves.items()}
    # every path in one program (padded to the longest; each episode stops at its own end)
    trajs = [_trajectory(planned[m]["paths"][i], nav, dt, n_eval[m, i]) for m, i in jobs]
    tracked_all = pipeline.track_many(rig, ctrl, trajs, la, xr, seeds, k) if jobs else []

    r_body = cfg.plant.radius_um
    goal = np.asarray(nav.goal_um, float)
    episodes = {m: {} for m in nav.methods}  # map index → per-seed arrays
    tracked = {}
    for (m, i), res in zip(jobs, tracked_all, strict=True):
        path = planned[m]["paths"][i]
        w_move = max(1, moves[m, i] // k)  # record j is period j·k + k − 1
        x_u, x_a = res.x_u, res.x_a
        c, rad = discs[i]
        gap_u = _disc_gap(x_u, c, rad, r_body)
        gap_a = _disc_gap(x_a, c, rad, r_body)
        final = np.linalg.norm(x_u[:, -1] - goal, axis=1)
        # tracking error: distance to the planned path while the reference moves
        err = np.stack([trajectories.distance_to_path(path, x[:w_move]) for x in x_u])
        contact = res.metrics.contact.astype(bool)  # the episode ends with its reference
        ep = {
            "max_error_um": err.max(axis=1),
            "mean_error_um": err.mean(axis=1),
            "final_goal_distance_um": final,
            "goal_reached": final <= nav.goal_tol_um,
            "contact": contact,
            "object_gap_um": gap_u,
            "robot_gap_um": gap_a,
            "object_hit": gap_u < 0,
            "robot_hit": gap_a < 0,
            "mean_time_error_um": res.metrics.mean_time_error_um,
            "completion": res.metrics.completion,
            "min_s": res.metrics.min_s,
        }
        ep["success"] = ep["goal_reached"] & ~ep["contact"] & ~ep["object_hit"] & ~ep["robot_hit"]
        episodes[m][i] = ep
        if i == i_fig:
            tracked[m] = (x_u[0], x_a[0])

    px = cfg.camera.pixel_um
    results = {}
    for m in nav.methods:
        pm = planned[m]
        res = {
            "plan_success_rate": float(pm["success"].mean()),
            "maps_planned": int(pm["success"].sum()),
        }
        on = common
        for name, v in (("max_curvature_rad_um", pm["max_curvature"]),
                        ("mean_curvature_rad_um", pm["mean_curvature"]),
                        ("length_um", pm["length"])):  # fmt: skip
            res.update(_stats(name, v[on]))
        res.update(_stats("max_curvature_rad_px", pm["max_curvature"][on] * px))
        cat = _concat([episodes[m][i] for i in np.nonzero(on)[0]])
        names = ("max_error_um", "mean_error_um", "final_goal_distance_um")
        for name in names + ("mean_time_error_um", "completion", "min_s"):
            res.update(_stats(name, cat[name]))
        for name in ("success", "goal_reached", "contact", "object_hit", "robot_hit"):
            res[name + "_rate"] = _rate(cat[name])
        res["min_object_gap_um"] = _min(cat["object_gap_um"])
        res["min_robot_gap_um"] = _min(cat["robot_gap_um"])
        # navigation over all maps: an unplanned map is a failed episode for every seed
        all_ep = [episodes[m].get(i) for i in range(nav.n_maps)]
        ok = [e["success"] if e is not None else np.zeros(n_seeds, bool) for e in all_ep]
        res["navigation_success_rate_all_maps"] = float(np.concatenate(ok).mean())
        res["episodes"] = int(len(cat["success"]))
        results[m] = res

    e_u, e_r = [e.e_u for e in learned.etests], [e.e_r for e in learned.etests]
    metrics = {
        "methods": results,
        "maps": nav.n_maps,
        "common_maps": int(common.sum()),
        "seeds": n_seeds,
        "episodes_per_method": int(common.sum()) * n_seeds,
        "pixel_um": px,
        "periods_longest_episode": max(n_eval.values(), default=0),
        "model": pipeline.summarize({"e_u_test": e_u, "e_r_test": e_r}),
        "x_r_avg_um": float(np.mean(xr)),
        "paper": PAPER,
    }

    _figures(out_dir, maps, i_fig, planned, tracked, nav)
    return metrics


def _stats(name, v) -> dict:
    v = np.asarray(v, float)
    if v.size == 0:
        return {name: None, name + "_std": None}
    return {name: float(v.mean()), name + "_std": float(v.std())}


def _rate(v) -> float | None:
    return float(np.mean(v)) if len(v) else None


def _min(v) -> float | None:
    v = np.asarray(v, float)
    return float(v.min()) if v.size and np.isfinite(v.min()) else None


def _concat(eps: list[dict]) -> dict:
    keys = (
        "max_error_um",
        "mean_error_um",
        "final_goal_distance_um",
        "goal_reached",
        "contact",
        "object_hit",
        "robot_hit",
        "object_gap_um",
        "robot_gap_um",
        "success",
        "mean_time_error_um",
        "completion",
        "min_s",
    )
    if not eps:
        return {k: np.zeros(0) for k in keys}
    return {k: np.concatenate([e[k] for e in eps]) for k in keys}


def _figures(out_dir: Path, maps, i: int, planned: dict, tracked: dict, nav) -> None:
    mask = np.asarray(maps.circle_mask[i])
    circles = np.concatenate(
        [np.asarray(maps.centers[i])[mask], np.asarray(maps.radii[i])[mask][:, None]], axis=1
    )
    extent = (0.0, nav.width_um, 0.0, nav.height_um)
    for m, pm in planned.items():
        nodes, parents, n_nodes = pm["tree"]
        nn = int(n_nodes[i])
        ok = bool(pm["success"][i])
        trk = tracked.get(m, (None, None))[0]
        fig = plots.navigation(
            circles=circles,
            tree=(nodes[i, :nn], parents[i, :nn]),
            raw=pm["raw"][i],
            smooth=pm["paths"][i] if m == "co_rrt" else None,
            tracked=trk,
            start=nav.start_um,
            goal=nav.goal_um,
            extent=extent,
            title=f"{LABEL[m]}, map {i}" + ("" if ok else " (no path)"),
        )
        x_a = tracked.get(m, (None, None))[1]
        if x_a is not None:  # the robot's path: it swings wide of the object's on curves
            fig.axes[0].plot(
                x_a[:, 0], x_a[:, 1], color=plots.ROBOT, lw=0.6, alpha=0.6, label="robot"
            )
            fig.axes[0].legend(fontsize=7)
        name = "navigation.png" if m == "co_rrt" else f"navigation_{m}.png"
        plots.save(fig, out_dir / name)


def table(cfg: Config, mt: dict) -> str:
    """The Markdown report of ``mt`` (a function of the metrics and config alone)."""
    nav = cfg.navigation
    rows = []
    for m, r in mt["methods"].items():
        p = PAPER[m]
        rows.append([
            LABEL[m],
            fmt_pm(r["max_curvature_rad_px"], r["max_curvature_rad_px_std"]),
            fmt_pm(r["max_curvature_rad_um"], r["max_curvature_rad_um_std"]),
            fmt_pm(r["max_error_um"], r["max_error_um_std"]),
            fmt(r["success_rate"], 2),
            f"{r['maps_planned']}/{mt['maps']}",
            str(p["max_curvature_rad_px"]),
            str(p["max_error_um"]),
        ])  # fmt: skip
    rows2 = []
    for m, r in mt["methods"].items():
        rows2.append([
            LABEL[m],
            fmt(r["goal_reached_rate"], 2),
            fmt(r["contact_rate"], 2),
            fmt(r["object_hit_rate"], 2),
            fmt(r["robot_hit_rate"], 2),
            fmt(r["min_object_gap_um"]),
            fmt(r["min_robot_gap_um"]),
            fmt_pm(r["mean_error_um"], r["mean_error_um_std"]),
            fmt_pm(r["length_um"], r["length_um_std"]),
            fmt(r["navigation_success_rate_all_maps"], 2),
        ])  # fmt: skip
    pc = cfg.plan
    return (
        f"# Table III: planners in clutter ({mt['common_maps']} of {mt['maps']} maps solved by "
        f"every method × {mt['seeds']} seeds = {mt['episodes_per_method']} episodes per "
        "method; mean ± std)\n\n"
        + markdown_table(
            [
                "method",
                "max curvature (rad/px)",
                "max curvature (rad/µm)",
                "max tracking error (µm)",
                "success",
                "maps planned",
                "paper (rad/px)",
                "paper error (µm)",
            ],
            rows,
        )  # fmt: skip
        + "\nEpisode outcomes on the common maps (rates over episodes; gaps are the smallest "
        "surface gap between a body and a disc over all episodes, < 0 = overlap):\n\n"
        + markdown_table(
            [
                "method",
                "goal reached",
                "contact",
                "object hit disc",
                "robot hit disc",
                "min object gap (µm)",
                "min robot gap (µm)",
                "mean error (µm)",
                "path length (µm)",
                "success, all maps",
            ],
            rows2,
        )  # fmt: skip
        + f"""
Setup: {mt["maps"]} random maps of {nav.n_obstacles} discs (radius {nav.radius_range_um[0]:g}–\
{nav.radius_range_um[1]:g} µm) in a {nav.width_um:g} × {nav.height_um:g} µm workspace, start \
{tuple(nav.start_um)} → goal {tuple(nav.goal_um)} µm; planner step {pc.step_um:g} µm, \
inflation {pc.inflate_um:g} µm (object radius {pc.object_radius_um:g} + clearance \
{pc.clearance_um:g}), CO-RRT angle weight {pc.angle_weight:g} µm/rad. Paths tracked at \
{nav.speed_um_s} µm/s by the {cfg.control.kind} controller on the {cfg.plant.kind} plant \
({cfg.plant.temperature_k:g} K, \
{cfg.camera.noise_px} px noise, {cfg.camera.frame_rate_hz:g} Hz); one fitted model and x_r^avg per \
seed (mean x_r^avg {mt["x_r_avg_um"]:.1f} µm). Success = object within {nav.goal_tol_um:g} µm of \
the goal at the end, no robot–object contact, no disc overlapped by object or robot.

Differences from the paper, stated plainly:
- The simulator has no obstacle physics: discs do not push back, so a touch is detected \
geometrically and counted as a failure rather than deflecting the bodies.
- The paper measured tracking error "under uniform non-obstacle conditions". Because the discs \
exert no force here, tracking the same paths on an empty map is identical to what is reported: \
the error of each path as tracked (distance from the object to the planned path, max while \
the reference moves).
- rad/px: our rad/µm × {mt["pixel_um"]} µm/px (this repository's camera model: 3.45 µm pixels, \
20×). The paper's pixel size is not stated, so its rad/px column compares only in ratio \
between methods, not in absolute value.
- Curvature of the polylines (non-smooth, RRT) is the discrete Menger curvature at the tree \
vertices ({pc.step_um:g} µm apart), which depends on the step; their true curvature is infinite \
at the corners. CO-RRT's is the analytic |κ| of the smoothed curve.
- The paper smooths with one global Bézier curve of degree n − 1 through the waypoints; ours \
shortcuts the tree path and blends each corner with a G2 quintic (collision-checked and \
repaired), see jaxpush/bezier.py for why.
- The paper reports one scene per method; ours are means over random maps and seeds.
"""
    )
