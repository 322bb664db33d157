"""Gradient-tuned controller gains: Adam on log(α, λ, τ1, τ2) through T = 0 closed loops.

Per seed the pipeline learns its own model and standoff x_r^avg (jaxpush.pipeline.learn,
on the config's [plant] and [camera]). The gains named in ``[tune] gains`` (default the
adaptive QP's α, λ, τ1, τ2; one value shared by all seeds) are parameterized as θ = log g,
so they stay positive, and tuned by optax Adam on

    L(θ) = mean over (seed, training trajectory) of
           (1/T) Σ_k ‖x_u(t_k) − x_ref(t_k)‖ + w_b (1/T) Σ_k (δ softplus((s_b − s_k)/δ))²

through deterministic closed-loop rollouts of the quasi-static plant (temperature 0,
camera noise 0, dropout 0: the rollout is then a differentiable function of θ; the exact
QP solver differentiates by the implicit function theorem). The first term is the time
error against the reference point of each period (``jaxpush.episode``: the controller
sees a lookahead point); the second is a smooth barrier on s below s_b (µm per unit of
s², w_b = ``barrier_weight_um``, δ = ``barrier_width``). All trajectories are cut (or
held at their end point) to ``periods`` control periods so the (seed × trajectory) batch
is one vmap.

Reported: the tuned gains against the config's hand-set ones (the paper's α = 1, λ = 2,
τ1 = τ2 = 0.1) on held-out trajectories, at T = 0 and with the config's temperature and
camera noise (one noise key per seed): the tracking-metric set of ``jaxpush.episode``
(time error, path error, completion, min s, contacts). Outputs: table.md, metrics.json,
loss_curve.png.

Models: one learned model per seed (not a single shared fit): the tuned gains must work
with every seed's model.
"""

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush import config as C
from jaxpush import control, pipeline, plots, tree
from jaxpush import episode as ep
from jaxpush import tune as T
from jaxpush.config import ConfigError
from jaxpush.progress import progress_bar
from jaxpush.report import fmt, fmt_pm, markdown_table
from jaxpush.sim import plant as pl
from jaxpush.trajectories import MAX_EXTENT_UM, TrajectoryConfig, trajectory_size
from jaxpush.tune import GAINS

__all__ = ["Config", "TuneSection", "run"]


@dataclasses.dataclass(frozen=True)
class TuneSection:
    """[tune] section."""

    gains: tuple[str, ...] = GAINS  # AdaptiveQP fields tuned (log-parameterized)
    # µm, training circles
    train_radii_um: tuple[float, ...] = C.spec(
        (25.0, 50.0), gt=0, le=MAX_EXTENT_UM, max_items=64, reason="1 cm"
    )
    train_bezier_um: tuple[tuple[float, float], ...] = C.spec(
        ((0.0, 0.0), (40.0, 60.0), (80.0, 0.0)),
        ge=-MAX_EXTENT_UM,
        le=MAX_EXTENT_UM,
        max_items=64,
        reason="1 cm; 64 points",
    )
    # µm, held-out circles
    test_radii_um: tuple[float, ...] = C.spec(
        (35.0, 75.0), gt=0, le=MAX_EXTENT_UM, max_items=64, reason="1 cm"
    )
    test_bezier_um: tuple[tuple[float, float], ...] = C.spec(
        ((0.0, 0.0), (30.0, -40.0), (70.0, 40.0), (100.0, 0.0)),
        ge=-MAX_EXTENT_UM,
        le=MAX_EXTENT_UM,
        max_items=64,
        reason="1 cm; 64 points",
    )
    # control periods per trajectory (cut, or held at the end point); the gradient keeps
    # every period of every episode
    periods: int = C.spec(300, ge=2, le=100_000, reason="backpropagation keeps every period")
    steps: int = C.spec(60, ge=1, le=100_000, reason="each step is a full batch gradient")
    lr: float = C.spec(0.05, gt=0)  # Adam step size on log-gains
    barrier_s: float = 2.25  # s_b: the barrier acts below this normalized distance
    barrier_weight_um: float = C.spec(50.0, ge=0)  # w_b, µm per unit s² below s_b
    barrier_width: float = C.spec(0.05, gt=0)  # δ, smoothing width of the barrier, in s
    speed_band: tuple[float, float] = (0.5, 1.5)  # x_r^avg rows: object speed / nominal speed

    def __post_init__(self):
        C.check(self, "tune")
        if not self.gains or any(g not in GAINS for g in self.gains):
            raise ConfigError(f"tune.gains: expected names among {GAINS}, got {self.gains!r}")
        if len(set(self.gains)) != len(self.gains):
            raise ConfigError(f"tune.gains: repeated names in {self.gains!r}")
        for name in ("train_bezier_um", "test_bezier_um"):
            if len(getattr(self, name)) == 1:
                raise ConfigError(f"tune.{name}: expected () or >= 2 control points")
        if not (self.train_radii_um or self.train_bezier_um):
            raise ConfigError("tune.train_radii_um, tune.train_bezier_um: no training trajectory")
        if not (self.test_radii_um or self.test_bezier_um):
            raise ConfigError("tune.test_radii_um, tune.test_bezier_um: no held-out trajectory")
        lo, hi = self.speed_band
        if not 0 <= lo < hi:
            raise ConfigError(f"tune.speed_band: expected 0 <= lo < hi, got {self.speed_band!r}")

    def n_train(self) -> int:
        """Training trajectories: the circles and the Bézier curve, if any."""
        return len(self.train_radii_um) + bool(self.train_bezier_um)


@dataclasses.dataclass(frozen=True)
class Config(pipeline.LearnAndTrack):
    experiment: pipeline.ExperimentSection = pipeline.ExperimentSection(name="tune_gains", seeds=4)
    plant: pl.PlantConfig = pl.PlantConfig(kind="quasi_static")
    trajectory: TrajectoryConfig = TrajectoryConfig(speed_um_s=0.4, hold_s=0.0)
    tune: TuneSection = TuneSection()

    def __post_init__(self):
        super().__post_init__()
        tu, e = self.tune, self.experiment
        episodes = e.seeds * tu.n_train()
        C.check_memory(
            ("experiment.seeds", "tune.train_*", "tune.periods"),
            episodes * tu.periods * T.GRAD_SCALARS_PER_PERIOD * e.itemsize,
            f"the gradient through {episodes} episodes of {tu.periods} periods",
        )
        # every circle is built whole, then cut to tune.periods
        dt = 1.0 / self.camera.frame_rate_hz
        for r in tu.train_radii_um + tu.test_radii_um:
            C.check_memory(
                ("tune.*_radii_um / trajectory.speed_um_s", "camera.frame_rate_hz"),
                trajectory_size(2 * math.pi * r, self.trajectory.speed_um_s, dt).nbytes,
                f"building the circle of radius {r:g} µm",
            )


# ----------------------------------------------------------------------------------------
# The differentiable objective.


def _eval_metrics(theta, names, batch, plant) -> dict:
    return pipeline.summarize(
        jax.tree_util.tree_map(np.asarray, T.evaluate(theta, names, batch, plant))
    )


# ----------------------------------------------------------------------------------------
# The experiment.


def run(cfg: Config, out_dir: Path, progress: bool = True) -> dict:
    tc, tune = cfg.trajectory, cfg.tune
    if cfg.control.kind != "adaptive_qp":
        raise ConfigError(
            f"control.kind: tune_gains tunes the adaptive QP, got {cfg.control.kind!r}"
        )
    names = tuple(tune.gains)
    hand = np.array([getattr(cfg.control, n) for n in names], float)
    if np.any(hand <= 0):
        bad = [n for n, v in zip(names, hand, strict=True) if v <= 0]
        raise ConfigError(f"control.{bad[0]}: a log-parameterized gain must start > 0")
    seeds = cfg.experiment.seed_list
    n = len(seeds)
    t0 = time.perf_counter()
    learned = pipeline.learn(cfg, tc.speed_um_s, tune.speed_band, progress)
    models, etests, xr = learned.models, learned.etests, learned.x_r_avg_um
    learn_s = time.perf_counter() - t0
    plant, tables, camera = T.deterministic(
        cfg.plant, cfg.camera, pipeline.dtype_of(cfg.experiment.dtype)
    )
    dtype = tables.table.dtype if hasattr(tables, "table") else tables.radius.dtype
    dt = float(camera.period)
    la = tc.lookahead_steps(dt)
    ctrls = [
        control.make_controller(cfg.control, m, float(x), dtype=dtype)
        for m, x in zip(models, xr, strict=True)
    ]
    train = T.trajectory_set(
        tune.train_radii_um, tune.train_bezier_um, tc.speed_um_s, dt, tune.periods
    )
    test = T.trajectory_set(
        tune.test_radii_um, tune.test_bezier_um, tc.speed_um_s, dt, tune.periods
    )
    zero_keys = np.zeros((n * len(train), 2), np.uint32)
    b_train = T.make_batch(ctrls, xr, train, la, tables, camera, zero_keys)
    b_test = T.make_batch(
        ctrls, xr, test, la, tables, camera, np.zeros((n * len(test), 2), np.uint32)
    )

    theta = jnp.asarray(np.log(hand), dtype)
    opt = T.optimizer(tune.lr)
    barrier = T.Barrier(tune.barrier_s, tune.barrier_weight_um, tune.barrier_width)
    opt_state = opt.init(theta)
    losses, errors, barriers, grads = [], [], [], []
    best = (math.inf, theta)
    stopped = None  # a non-finite loss or gradient ends the tuning as a reported result
    bar = progress_bar(tune.steps, "tune", disable=not progress)
    t1 = time.perf_counter()
    for k in range(tune.steps):
        new, opt_state, loss, terms, g = T.step(
            theta, opt_state, names, b_train, plant, barrier, opt
        )
        loss = float(loss)
        if not math.isfinite(loss) or not np.all(np.isfinite(np.asarray(g))):
            stopped = {"step": k, "loss": loss if math.isfinite(loss) else None}
            if math.isfinite(loss) and loss < best[0]:
                best = (loss, theta)
            break
        if loss < best[0]:
            best = (loss, theta)  # the loss was evaluated at θ before the update
        losses.append(loss)
        errors.append(float(jnp.mean(terms.error)))
        barriers.append(float(jnp.mean(terms.barrier)))
        grads.append(np.asarray(g).tolist())
        theta = new
        bar.set_postfix_str(f"loss {loss:.3f}")
        bar.update()
    bar.close()
    tune_s = time.perf_counter() - t1
    theta_star = best[1]
    tuned = np.exp(np.asarray(theta_star, float))

    # held-out evaluation: T = 0, and with the config's temperature and camera noise
    rig = pipeline.setup(cfg.plant, cfg.camera, cfg.experiment.dtype)
    noise_keys = np.repeat(pipeline.noise_keys(seeds), len(test), axis=0)
    b_noisy = b_test._replace(
        params=tree.stack([ep.prepare(plant, rig.params)] * len(noise_keys)),
        camera=tree.stack([rig.camera] * len(noise_keys)),
        key=tree.to_device(noise_keys),
    )
    th0 = jnp.asarray(np.log(hand), dtype)
    evals = {}
    for label, th in (("hand-set", th0), ("tuned", theta_star)):
        evals[label] = {
            "T=0": _eval_metrics(th, names, b_test, plant),
            "noisy": _eval_metrics(th, names, b_noisy, plant),
            "train T=0": _eval_metrics(th, names, b_train, plant),
        }

    _figure(losses, errors, barriers, tune, out_dir / "loss_curve.png")
    metrics = {
        "gains": names,
        "hand_set": dict(zip(names, hand.tolist(), strict=True)),
        "tuned": dict(zip(names, tuned.tolist(), strict=True)),
        "loss_first": losses[0] if losses else (stopped or {}).get("loss"),
        "loss_best": best[0] if math.isfinite(best[0]) else None,
        "loss_curve": losses,
        "error_curve": errors,
        "grad_first": grads[0] if grads else None,
        "grad_max_abs_curve": [float(np.max(np.abs(gk))) for gk in grads],
        "stopped": stopped,
        "eval": evals,
        "train_trajectories": [lbl for lbl, _ in train],
        "test_trajectories": [lbl for lbl, _ in test],
        "periods": tune.periods,
        "dt_s": dt,
        "seeds": n,
        "model": pipeline.summarize({"e_u_test": [e.e_u for e in etests]}) if etests else {},
        "learn_time_s": learn_s,
        "tune_time_s": tune_s,
    }
    return metrics


def table(cfg: Config, m: dict) -> str:
    """The Markdown report of ``m`` (a function of the metrics and config alone)."""
    tc, tune = cfg.trajectory, cfg.tune
    names = m["gains"]
    rows = []
    for label in ("hand-set", "tuned"):
        g = m["hand_set"] if label == "hand-set" else m["tuned"]
        e = m["eval"][label]
        rows.append(
            [
                label + (" (paper)" if label == "hand-set" else ""),
                ", ".join(f"{k}={fmt(g[k])}" for k in names),
                fmt_pm(
                    e["train T=0"]["mean_time_error_um"], e["train T=0"]["mean_time_error_um_std"]
                ),
                fmt_pm(e["T=0"]["mean_path_error_um"], e["T=0"]["mean_path_error_um_std"]),
                fmt_pm(e["T=0"]["mean_time_error_um"], e["T=0"]["mean_time_error_um_std"]),
                fmt_pm(e["noisy"]["mean_path_error_um"], e["noisy"]["mean_path_error_um_std"]),
                fmt_pm(e["noisy"]["mean_time_error_um"], e["noisy"]["mean_time_error_um_std"]),
                fmt(e["noisy"]["min_s"]),
                fmt(e["noisy"]["contact_rate"]),
            ]
        )
    head = [
        "gains",
        "values",
        "train time err (µm)",
        "held-out path err T=0",
        "held-out time err T=0",
        "held-out path err noisy",
        "held-out time err noisy",
        "min s (noisy)",
        "contact rate (noisy)",
    ]
    return (
        f"# Tuned vs hand-set controller gains ({m['seeds']} seeds, {tune.periods} periods "
        f"of {m['dt_s']:g} s at {tc.speed_um_s} µm/s)\n\n"
        + markdown_table(head, rows)
        + f"\nTraining: {', '.join(m['train_trajectories'])}; held out: "
        f"{', '.join(m['test_trajectories'])}. Errors are means over seeds × trajectories "
        f"(± std). {_loss_line(m)} One learned model per seed.\n"
    )


def _loss_line(m: dict) -> str:
    steps = f"{len(m['loss_curve'])} Adam steps ({m['tune_time_s']:.1f} s)"
    stop = m.get("stopped")
    if not stop:
        return f"Loss {m['loss_first']:.4g} → {m['loss_best']:.4g} in {steps}."
    g = m.get("grad_max_abs_curve") or []
    seen = f"; the largest gradient component before it {max(g):.3g}" if g else ""
    loss = f"loss {stop['loss']:.4g}" if stop.get("loss") is not None else "non-finite loss"
    return (
        f"Tuning stopped at Adam step {stop['step']}: non-finite gradient ({loss}){seen}; "
        f"the closed-loop gradient over {m['periods']} periods is not usable here, and "
        f"'tuned' is the best θ evaluated before the stop ({steps})."
    )


def _figure(losses, errors, barriers, tune, path: Path) -> None:
    fig, ax = plots.figure(figsize=(5.5, 3.6))
    k = np.arange(len(losses))
    ax.plot(k, losses, label="loss")
    ax.plot(k, errors, "--", label="time error (µm)")
    ax.plot(k, tune.barrier_weight_um * np.asarray(barriers), ":", label="barrier term")
    ax.set_xlabel("Adam step")
    ax.set_ylabel("µm")
    ax.legend()
    ax.set_title("gain tuning (T = 0 rollouts)")
    fig.tight_layout()
    plots.save(fig, path)
