"""The simulated plant itself: rolling speed, step-out and the local-frame gains.

For each hydrodynamic model named in ``[plant_report] hydros`` (the rest of ``[plant]`` is
shared): the lone robot's rolling speed and slip ratio κ = U/(aω) over field frequencies,
its step-out frequency, the quasi-static gains N_u(s), N_r(s) (µm/rad, normal and
tangential) over s ∈ [s_lo, s_hi], the speed-matched standoff s* (none where N_r,nn keeps
one sign) and the tabulation error of the quasi-static tables. These are the numbers that
decide whether the paper's standoff band [2.25, 4] is a property of the plant or a job of
the controller.
"""

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxpush import compiling, pipeline, plots
from jaxpush import config as C
from jaxpush.config import ConfigError
from jaxpush.report import fmt, markdown_table
from jaxpush.sim import plant as pl
from jaxpush.sim.params import HYDRO_MODELS

__all__ = ["Config", "PlantReportSection", "run", "table"]

PAPER_BAND = (2.25, 4.0)  # the paper's standoff band [s_min, s_max]


@dataclasses.dataclass(frozen=True)
class PlantReportSection:
    """[plant_report] section."""

    hydros: tuple[str, ...] = ("lubricated", "rpb_effective")
    s_lo: float = C.spec(1.02, gt=1.0, le=100.0)  # lowest normalized distance sampled
    s_hi: float = C.spec(8.0, gt=1.0, le=100.0)
    points: int = C.spec(141, ge=3, le=100_000)
    # Hz, field frequencies of the rolling-speed curve
    frequencies_hz: tuple[float, ...] = C.spec(
        (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0), gt=0, le=1000.0, min_items=1, max_items=1000
    )

    def __post_init__(self):
        C.check(self, "plant_report")
        for h in self.hydros:
            if h not in HYDRO_MODELS:
                raise ConfigError(
                    f"plant_report.hydros: expected names from {', '.join(HYDRO_MODELS)}, got {h!r}"
                )
        if not self.hydros:
            raise ConfigError("plant_report.hydros: expected at least one model, got []")
        if self.s_hi <= self.s_lo:
            raise ConfigError(f"plant_report.s_hi: expected > s_lo = {self.s_lo}, got {self.s_hi}")


@dataclasses.dataclass(frozen=True)
class Config:
    experiment: pipeline.ExperimentSection = pipeline.ExperimentSection(name="plant", seeds=1)
    plant: pl.PlantConfig = pl.PlantConfig(kind="quasi_static")
    plant_report: PlantReportSection = PlantReportSection()


def _report(params: pl.PlantParams, s: np.ndarray, freqs_hz: np.ndarray, table_size: int):
    gains = compiling.jit(jax.vmap(lambda s: jnp.stack(pl.local_gains(params, s))))(jnp.asarray(s))
    tb = compiling.jit(pl.prepare_tables, static_argnames=("n",))(params, n=table_size)
    gt = compiling.jit(jax.vmap(lambda s: jnp.stack(pl.local_gains(tb, s))))(jnp.asarray(s))
    g, e = np.asarray(gains), np.abs(np.asarray(gains) - np.asarray(gt))
    omega = 2 * math.pi * freqs_hz  # rad/s
    speed = np.asarray(jax.vmap(lambda w: pl.lone_robot_speed(params, w))(jnp.asarray(omega)))
    a = float(params.radius)
    s_star = float(compiling.jit(pl.standoff)(params, float(s[0]), float(s[-1])))
    n_r_nn = g[:, 1, 0, 0]

    def at(s0):
        return float(np.interp(s0, s, n_r_nn))

    return {
        "N_u_nn": g[:, 0, 0, 0].tolist(),
        "N_u_tt": g[:, 0, 1, 1].tolist(),
        "N_r_nn": n_r_nn.tolist(),
        "N_r_tt": g[:, 1, 1, 1].tolist(),
        "N_r_nn_at_band": [at(PAPER_BAND[0]), at(PAPER_BAND[1])],
        "N_r_nn_sign": "changes" if np.ptp(np.sign(n_r_nn)) > 0 else float(np.sign(n_r_nn[0])),
        "max_offdiag": float(np.abs(g[..., [0, 1], [1, 0]]).max()),
        "s_star": s_star if math.isfinite(s_star) else None,
        "speed_um_s": speed.tolist(),
        "slip_ratio": (speed / (a * omega)).tolist(),
        "step_out_hz": float(pl.step_out_frequency(params)) / (2 * math.pi),
        "table_rel_err_max": float((e.max(axis=(2, 3)) / np.abs(g).max(axis=(2, 3))).max()),
        "table_abs_err_max": float(e.max()),
    }


def run(cfg: Config, out_dir: Path, progress: bool = True) -> dict:
    rep = cfg.plant_report
    s = np.linspace(rep.s_lo, rep.s_hi, rep.points)
    freqs = np.asarray(rep.frequencies_hz, float)
    models = {}
    for hydro in rep.hydros:
        p = pl.params_from_config(
            dataclasses.replace(cfg.plant, hydro=hydro), pipeline.dtype_of(cfg.experiment.dtype)
        )
        models[hydro] = _report(p, s, freqs, cfg.plant.table_size)
    fig = plots.gains(
        s,
        {
            h: (np.c_[m["N_u_nn"], m["N_u_tt"]], np.c_[m["N_r_nn"], m["N_r_tt"]])
            for h, m in models.items()
        },
        title=f"quasi-static local gains, a = {cfg.plant.radius_um:g} µm",
    )
    for ax in fig.axes:
        ax.axvspan(*PAPER_BAND, color="gray", alpha=0.1)
    plots.save(fig, out_dir / "gains.png")
    return {
        "s": s.tolist(),
        "frequencies_hz": freqs.tolist(),
        "radius_um": cfg.plant.radius_um,
        "models": models,
    }


def table(cfg: Config, metrics: dict) -> str:
    """The Markdown report of ``metrics`` (a function of the metrics and config alone)."""
    freqs = metrics["frequencies_hz"]
    i1 = int(np.argmin(np.abs(np.asarray(freqs) - 1.0)))
    head = [
        "hydrodynamics",
        f"U at {freqs[i1]:g} Hz (µm/s)",
        f"κ = U/(aω) at {freqs[i1]:g} Hz",
        "step-out (Hz)",
        "s*",
        f"N_r,nn at s = {PAPER_BAND[0]:g} / {PAPER_BAND[1]:g} (µm/rad)",
        "table error (rel)",
    ]
    rows = []
    for h, m in metrics["models"].items():
        lo, hi = m["N_r_nn_at_band"]
        rows.append(
            [
                h,
                fmt(m["speed_um_s"][i1]),
                fmt(m["slip_ratio"][i1]),
                fmt(m["step_out_hz"]),
                fmt(m["s_star"]) if m["s_star"] is not None else "none",
                f"{fmt(lo)} / {fmt(hi)}",
                fmt(m["table_rel_err_max"], 2),
            ]
        )
    return (
        f"# The simulated plant (a = {metrics['radius_um']:g} µm, quasi-static gains)\n\n"
        + markdown_table(head, rows)
        + "\nκ: slip ratio of the lone robot (1 = rolling without slip). s*: the distance where "
        "the relative normal gain N_r,nn changes sign, the speed-matched standoff at which a "
        "pushed object keeps pace with the robot; 'none' means N_r,nn keeps one sign over "
        f"s ∈ [{metrics['s'][0]:g}, {metrics['s'][-1]:g}] (negative: the robot closes on the "
        "object wherever it is, and only the controller's distance constraints keep the two "
        "apart).\n"
    )
