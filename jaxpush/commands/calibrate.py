"""`jaxpush calibrate-rolling DATA.csv --radius-um R [--set plant.KEY=V ...] --out FILE.json`:
fit the lone robot's rolling to a measured speed-vs-frequency curve.

DATA.csv has a header and the columns ``freq_hz,speed_um_s`` (one row per robot and
frequency; ``jaxpush.io.load_speed_curve``). The fit (``jaxpush.sim.calibrate.fit_rolling``)
adjusts the contact friction ζ (``plant.friction``), its Coulomb cap μ_c
(``plant.friction_cap``), the gap δ (``plant.gap_um``) and the magnetic moment
(``plant.moment_a_m2``) of the lubricated plant to the median speed at each frequency. A
calibrated key given with ``--set plant.KEY=V`` is held fixed at V; any other ``--set
plant.KEY=V`` (viscosity, field amplitude, densities, …) configures the plant the fit runs
on, so give the rig's field amplitude ``plant.field_mt`` (the moment enters as m B).

Writes, next to each other (an existing file is refused unless ``--force``, checked before
any work):

  FILE.json   radius_um, fitted and fixed values (config units), per-frequency points
              (freq_hz, measured_median_um_s, n, model_um_s), rms_rel_error,
              slip_ratio_1hz, step_out_hz, converged, rel_std (1-σ relative uncertainty of
              each fitted value), at_bound, notes, the data file, the overrides, the commit
  FILE.toml   the calibrated [plant] section: every key the lone robot's speed depends on
              and every key that differs from the default; paste it into a config
  FILE.png    the measured speeds (every robot, and the medians) and the fitted model on
              a fine frequency grid, with the relative residuals
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from jaxpush import config as jconfig
from jaxpush import io, plots
from jaxpush.fit import FitDivergedError
from jaxpush.sim import calibrate as K
from jaxpush.sim.params import PlantConfig

__all__ = ["CalibrateConfig", "cli_calibrate_rolling", "outputs", "run", "toml_snippet"]

# rpb_effective-only heights (1.5 a there) must lie above the wall for the config to load.
_RPB_HEIGHTS = ("h_a_um", "h_u_um")


@dataclasses.dataclass(frozen=True)
class CalibrateConfig:
    """The config calibrate-rolling reads and writes: a [plant] section."""

    plant: PlantConfig = PlantConfig()


def outputs(out: str | Path) -> tuple[Path, Path, Path]:
    """(FILE.json, FILE.toml, FILE.png) of ``--out FILE.json``."""
    out = Path(out)
    return out, out.with_suffix(".toml"), out.with_suffix(".png")


def plant_config(radius_um: float, overrides: list[str]) -> tuple[PlantConfig, list[str]]:
    """The [plant] section of the fit and the CALIBRATED keys held fixed by ``overrides``
    (``plant.KEY=VALUE`` only; the radius comes from ``--radius-um``)."""
    fixed = []
    for text in overrides:
        keys, _ = jconfig.parse_override(text)
        if keys[0] != "plant" or len(keys) != 2:
            raise jconfig.ConfigError(
                f"--set {text!r}: calibrate-rolling takes plant.KEY=VALUE overrides only"
            )
        if keys[1] == "radius_um":
            raise jconfig.ConfigError("plant.radius_um: give the radius with --radius-um")
        if keys[1] in K.CALIBRATED and keys[1] not in fixed:
            fixed.append(keys[1])
    data = jconfig.apply_overrides({"plant": {"radius_um": radius_um}}, overrides)
    plant = data["plant"]
    default = PlantConfig()
    if isinstance(radius_um, float) and radius_um >= default.h_a_um:
        for k in _RPB_HEIGHTS:  # keep the (unused) rpb_effective heights above the wall
            plant.setdefault(k, 1.5 * radius_um)
    cfg = jconfig.from_dict(CalibrateConfig, data).plant
    if cfg.hydro != "lubricated":
        raise jconfig.ConfigError(
            f"plant.hydro: calibrate-rolling fits the lubricated plant (friction, gap), got "
            f"{cfg.hydro!r}"
        )
    if not cfg.field_mt > 0:
        raise jconfig.ConfigError(
            f"plant.field_mt: expected the rig's field amplitude > 0 mT (the moment enters as "
            f"m B), got {cfg.field_mt!r}"
        )
    return cfg, [k for k in K.CALIBRATED if k in fixed]


def check_curve(path: str | Path, curve: K.SpeedCurve, free: list[str]) -> None:
    """FileFormatError naming ``path`` unless the curve can determine the ``free`` keys
    (:func:`jaxpush.sim.calibrate.curve_problem`)."""
    problem = K.curve_problem(curve, free)
    if problem:
        raise io.FileFormatError(f"{path}: {problem}")


def toml_snippet(fit: K.RollingFit, header: list[str]) -> str:
    """The calibrated [plant] section: ``hydro``, every key the lone robot's speed depends
    on (``LONE_ROBOT_KEYS``) and every key that differs from the default, with ``header``
    as comment lines."""
    cfg, default = fit.config, PlantConfig()
    lines = [f"# {h}" for h in header] + ["[plant]"]
    for f in dataclasses.fields(cfg):
        k = f.name
        v = getattr(cfg, k)
        if k == "hydro" or k in K.LONE_ROBOT_KEYS or v != getattr(default, k):
            note = ""
            if k in fit.fitted:
                note = "  # fitted"
            elif k in fit.fixed:
                note = "  # held fixed"
            lines.append(f"{k} = {jconfig.toml_value(v)}{note}")
    return "\n".join(lines) + "\n"


def figure(curve: K.SpeedCurve, fit: K.RollingFit):
    """Measured speeds (every robot, the medians) and the fitted model over frequency, with
    the relative residuals of the medians."""
    f_lo, f_hi = float(fit.freq_hz[0]) / 1.5, float(fit.freq_hz[-1]) * 1.5
    grid = np.geomspace(f_lo, f_hi, 240)
    if f_lo < fit.step_out_hz < f_hi:  # draw the kink at step-out
        grid = np.sort(np.append(grid, fit.step_out_hz))
    model, _ = K.lone_speeds(fit.config, grid)
    fig, (ax, ax_r) = plots.figure(
        2, 1, figsize=(6, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax.plot(curve.freq_hz, curve.speed_um_s, ".", color="0.6", ms=4, label="measured (robots)")
    ax.plot(fit.freq_hz, fit.median_um_s, "o", color="C0", ms=6, label="median")
    ax.plot(grid, model, "-", color="C3", lw=1.5, label="fitted plant")
    so_label = f"step-out {fit.step_out_hz:.3g} Hz"
    ax.axvline(fit.step_out_hz, color="C3", ls=":", lw=1, label=so_label)
    ax.set_xscale("log")
    ax.set_ylabel("speed (µm/s)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    values = ", ".join(f"{k} = {v:.3g}" for k, v in fit.fitted.items())
    ax.set_title(f"{values}\nrms relative error {100 * fit.rms_rel_error:.2g} %", fontsize=8)
    ax_r.axhline(0, color="k", lw=0.5)
    ax_r.plot(fit.freq_hz, 100 * (fit.model_um_s / fit.median_um_s - 1), "o", color="C0", ms=4)
    ax_r.set_xlabel("field frequency (Hz)")
    ax_r.set_ylabel("model/median − 1 (%)")
    fig.tight_layout()
    return fig


def metrics(fit: K.RollingFit, data: str, overrides: list[str], commit: str) -> dict:
    """The FILE.json record of a fit."""
    return {
        "radius_um": fit.config.radius_um,
        "fitted": fit.fitted,
        "fixed": fit.fixed,
        "points": [
            {"freq_hz": f, "measured_median_um_s": m, "n": int(n), "model_um_s": u}
            for f, m, n, u in zip(
                fit.freq_hz, fit.median_um_s, fit.count, fit.model_um_s, strict=True
            )
        ],
        "rms_rel_error": fit.rms_rel_error,
        "slip_ratio_1hz": fit.slip_ratio_1hz,
        "step_out_hz": fit.step_out_hz,
        "converged": fit.converged,
        "rel_std": fit.rel_std,
        "at_bound": list(fit.at_bound),
        "notes": list(fit.notes),
        "data": data,
        "overrides": list(overrides),
        "fit_seconds": fit.seconds,
        "commit": commit,
    }


def run(data: str | Path, radius_um: float, overrides: list[str], out: str | Path) -> K.RollingFit:
    """Read, fit and write FILE.json, FILE.toml and FILE.png (the outputs are not checked
    here: :func:`cli_calibrate_rolling` does that before any work)."""
    cfg, fixed = plant_config(radius_um, overrides)
    free = [k for k in K.CALIBRATED if k not in fixed]
    if not free:
        raise jconfig.ConfigError(
            f"--set: every calibrated parameter ({', '.join(K.CALIBRATED)}) is held fixed; "
            "nothing to fit"
        )
    curve = K.SpeedCurve(*io.load_speed_curve(data))
    check_curve(data, curve, free)
    try:
        fit = K.fit_rolling(curve, cfg, free)
    except K.CalibrationFailed as e:
        raise FitDivergedError(str(e)) from e
    fig = figure(curve, fit)
    commit = io.git_commit()
    header = [
        f"jaxpush calibrate-rolling {data} --radius-um {radius_um:g}"
        + "".join(f" --set {o}" for o in overrides),
        f"fitted {', '.join(fit.fitted)} to {len(fit.freq_hz)} frequencies "
        f"({fit.freq_hz[0]:g}–{fit.freq_hz[-1]:g} Hz): rms relative error "
        f"{100 * fit.rms_rel_error:.2g} %, step-out {fit.step_out_hz:.4g} Hz, "
        f"κ(1 Hz) = {fit.slip_ratio_1hz:.3g}" + ("" if fit.converged else " (NOT CONVERGED)"),
        f"commit {commit}",
    ]
    json_path, toml_path, png_path = outputs(out)
    plots.save(fig, png_path)
    io.write_text(toml_path, toml_snippet(fit, header))
    io.write_json(json_path, metrics(fit, str(data), overrides, commit))
    return fit


def cli_calibrate_rolling(args: argparse.Namespace) -> int:
    """Entry point of `jaxpush calibrate-rolling`; ``args`` has data, radius_um, overrides,
    out, force."""
    force = getattr(args, "force", False)
    json_path, toml_path, png_path = outputs(args.out)
    io.check_output_file(json_path, force, suffixes=(".json",))  # before any work
    io.check_output_file(toml_path, force)
    io.check_output_file(png_path, force)
    overrides = list(getattr(args, "overrides", None) or [])
    fit = run(args.data, args.radius_um, overrides, args.out)
    values = ", ".join(f"{k} = {v:.4g}" for k, v in fit.fitted.items())
    status = "converged" if fit.converged else "NOT converged"
    print(
        f"{values}; rms relative error {100 * fit.rms_rel_error:.2g} %, step-out "
        f"{fit.step_out_hz:.4g} Hz, κ(1 Hz) = {fit.slip_ratio_1hz:.3g} ({status}); "
        f"outputs {', '.join(str(p) for p in outputs(args.out))}"
    )
    for note in fit.notes:
        print(f"jaxpush calibrate-rolling: note: {note}", file=sys.stderr)
    return 0
