"""`jaxpush fit DATA --config CONFIG --out DIR`: fit a motion model offline and report e^test.

Reads a data set (NPZ or CSV, schema in jaxpush.data), splits it by track or time block
(FitConfig.split), builds the model of the [model] section, fits it with the [fit]
section and writes into DIR:

  model.eqx      the fitted model (jaxpush.model.save_model: JSON header + leaves)
  history.json   train/test loss history (jaxpush.fit.History.to_dict)
  metrics.json   e_u^test, e_r^test on the test and training rows, the speed floor, sizes
  metrics.md     the same as a Markdown table
  config.toml    the resolved config (defaults and overrides applied)
  gains.png      N_u(s), N_r(s) of the model (normal and tangential) over the data's s
                 range with the data's binned least-squares estimates overlaid

The config file has [model] (jaxpush.model.ModelConfig) and [fit] (jaxpush.fit.FitConfig).
"""

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import config as jconfig
from jaxpush import data as jdata
from jaxpush import fit as jfit
from jaxpush import model as jmodel
from jaxpush.geometry import rot

__all__ = ["FitRunConfig", "cli_fit", "local_frame_gains", "run"]


@dataclasses.dataclass(frozen=True)
class FitRunConfig:
    """Top level of a `jaxpush fit` config file."""

    model: jmodel.ModelConfig = dataclasses.field(default_factory=jmodel.ModelConfig)
    fit: jfit.FitConfig = dataclasses.field(default_factory=jfit.FitConfig)


def local_frame_gains(model: jmodel.AbstractModel, s, n_angles: int = 16):
    """(N_u(s), N_r(s)) as (len(s), 2, 2) arrays: R ĝ_k Rᵀ averaged over directions of x_r.

    For the local-frame models this is exactly N_k(s); for the global model it is the
    direction-averaged local-frame view of ĝ_k.
    """
    s = jnp.asarray(s)
    th = jnp.linspace(0.0, 2 * jnp.pi, n_angles, endpoint=False)
    d = model.r_a + model.r_u

    def at(si, t):
        x = si * d * jnp.stack([jnp.cos(t), jnp.sin(t)])
        R = rot(x)
        g_u, g_r = model.gains(x)
        return R @ g_u @ R.T, R @ g_r @ R.T

    Nu, Nr = jax.vmap(lambda si: jax.vmap(lambda t: at(si, t))(th))(s)
    return np.asarray(Nu.mean(1)), np.asarray(Nr.mean(1))


def _plot(path: Path, model, ds: jdata.Dataset, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = model.r_a + model.r_u
    s_data = np.linalg.norm(np.asarray(ds.x_r, np.float64), axis=1) / d
    s = np.linspace(s_data.min(), s_data.max(), 200)
    Nu, Nr = local_frame_gains(model, s)
    binned = jfit.binned_gains(ds, model.r_a, model.r_u, bins=12)
    fig = Figure(figsize=(9, 3.6))
    FigureCanvasAgg(fig)
    for ax_i, (name, N, key) in enumerate((("N_u", Nu, "N_u"), ("N_r", Nr, "N_r"))):
        ax = fig.add_subplot(1, 2, ax_i + 1)
        for j, (label, color) in enumerate((("normal", "C0"), ("tangential", "C1"))):
            ax.plot(s, N[:, j, j], color=color, label=f"model {label}")
            ax.plot(
                binned["s_mid"],
                binned[key][:, j],
                "o",
                color=color,
                ms=4,
                label=f"data (binned LS) {label}",
            )
        ax.set_xlabel("s = ‖x_r‖/(r_a + r_u)")
        ax.set_ylabel(f"{name}(s) diagonal [µm/rad]")
        ax.axhline(0.0, color="0.7", lw=0.8)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _markdown(metrics: dict) -> str:
    floor = metrics["speed_floor_um_s"]

    def pct(x):
        return "n/a" if x is None else f"{100 * x:.1f} %"

    lines = [
        f"# e^test ({metrics['model']['kind']}, {metrics['model']['activation']}, "
        f"p = {metrics['model']['neurons']})",
        "",
        f"Relative error ‖ẋ_k − ĝ_k u‖/‖ẋ_k‖ averaged over rows with ‖ẋ_k‖ > {floor:g} µm/s.",
        "",
        "| rows | n | e_u | rows used (u) | e_r | rows used (r) |",
        "|---|---|---|---|---|---|",
    ]
    for name in ("test", "train"):
        e = metrics[name]
        lines.append(
            f"| {name} | {e['n']} | {pct(e['e_u'])} | {e['n_u']} | {pct(e['e_r'])} | {e['n_r']} |"
        )
    return "\n".join(lines) + "\n"


def run(cfg: FitRunConfig, ds: jdata.Dataset, out_dir: str | Path, progress: bool = True) -> dict:
    """Split, build, fit and write all outputs; returns the metrics dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mc, fc = cfg.model, cfg.fit
    jdata.validate(ds, mc.radius_a_um, mc.radius_u_um, fc.contact_tol)
    train, test = jdata.split(
        ds, fc.test_fraction, by=fc.split, seed=fc.seed, n_blocks=fc.split_blocks
    )
    model0 = jmodel.build_model(mc, train, jr.key(fc.seed))
    model, hist = jfit.fit(model0, train, test, fc, progress=progress)
    e_te = jfit.e_test(model, test, fc.speed_floor_um_s)
    e_tr = jfit.e_test(model, train, fc.speed_floor_um_s)
    metrics = {
        "model": dataclasses.asdict(jmodel.model_config(model)),
        "speed_floor_um_s": fc.speed_floor_um_s,
        "test": e_te.to_dict(),
        "train": e_tr.to_dict(),
        "n_train": len(train),
        "n_test": len(test),
        "steps_run": hist.steps_run,
        "best_step": hist.best_step,
        "stopped_early": hist.stopped_early,
        "fit_seconds": hist.seconds,
    }
    jmodel.save_model(out / "model.eqx", model, meta={"e_test": e_te.to_dict()})
    (out / "history.json").write_text(json.dumps(hist.to_dict()))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (out / "metrics.md").write_text(_markdown(metrics))
    jconfig.save(cfg, out / "config.toml")
    title = (
        f"{mc.kind}, {mc.activation}, p={mc.neurons}: e_u^test={e_te.e_u:.3f}, "
        f"e_r^test={e_te.e_r:.3f} (‖ẋ‖ > {fc.speed_floor_um_s:g} µm/s)"
    )
    _plot(out / "gains.png", model, ds, title)
    return metrics


def cli_fit(args: argparse.Namespace) -> int:
    """Entry point of `jaxpush fit`; ``args`` has data, config, out, no_progress, overrides."""
    overrides = list(getattr(args, "overrides", None) or [])
    if args.config is not None:
        cfg = jconfig.load(args.config, FitRunConfig, overrides)
    else:
        cfg = jconfig.from_dict(FitRunConfig, jconfig.apply_overrides({}, overrides))
    ds = jdata.load(args.data)
    metrics = run(cfg, ds, args.out, progress=not args.no_progress)
    e = metrics["test"]
    print(
        f"e_u^test = {e['e_u']}, e_r^test = {e['e_r']} (rows with speed > "
        f"{metrics['speed_floor_um_s']} µm/s); outputs in {args.out}"
    )
    return 0
