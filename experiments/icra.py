"""Fig. "ICRA": the paper's pipeline end to end, the main job of the README.

Per seed: collect ~800 rows of manual-like exploration on the full plant (observed through
the camera model) → fit the decoupled multi-quadric model (32 neurons) → estimate x_r^avg
from the rows whose object speed is near the nominal tracking speed (paper eq. desire) →
track the letters "I", "C", "R", "A" with the adaptive QP controller and the paper's gains on
the full plant (Brownian motion, camera noise, dropout and latency).

Reported per letter (``jaxpush.episode.TrackingMetrics``, mean ± std and per seed): the time
error against the reference point of each period (the headline), completion, final error,
the distance to the path (the paper's figure's measure), contact, min s and the share of
periods with the s_min constraint imposed. Beside the learned controller the *oracle* runs
on the same seeds: the same controller with the plant's own quasi-static gains
(``jaxpush.oracle.planted_model``, adaptation off); ``learned_over_oracle`` is the ratio of
the mean time errors.
"""

import dataclasses
from pathlib import Path

import numpy as np

from jaxpush import config as C
from jaxpush import oracle, pipeline, plots, trajectories
from jaxpush.config import ConfigError
from jaxpush.progress import progress_bar
from jaxpush.report import TRACKING_COLUMNS, fmt_pm, markdown_table, mean_std, tracking_cells
from jaxpush.trajectories import MAX_EXTENT_UM, MAX_HOLD_S, MAX_SPEED_UM_S

PAPER = {"C": {"mean_error_um": 0.4}, "A": {"max_error_um": 7.3}}


@dataclasses.dataclass(frozen=True)
class IcraSection:
    """[icra] section: the letters and how they are tracked."""

    # tracked together in one compiled program (padded to the longest letter)
    letters: tuple[str, ...] = C.spec(("I", "C", "R", "A"), min_items=1, max_items=64)
    height_um: float = C.spec(60.0, gt=0, le=MAX_EXTENT_UM, reason="1 cm")  # letter height
    speed_um_s: float = C.spec(0.4, gt=0, le=MAX_SPEED_UM_S, reason="1 mm/s")  # nominal speed
    # x_u^des this far ahead along the path, µm
    lookahead_um: float = C.spec(5.0, ge=0, le=MAX_EXTENT_UM, reason="1 cm")
    hold_s: float = C.spec(10.0, ge=0, le=MAX_HOLD_S, reason="a day")  # stand at the end, s
    speed_band: tuple[float, float] = (0.5, 1.5)  # x_r^avg rows: object speed / nominal speed
    # keep every k-th period of the trajectories for plots
    record_every: int = C.spec(5, ge=1, le=1000)
    oracle: bool = True  # also track with the plant's own gains (adaptation off)
    # RBF neurons of the oracle's least-squares fit of the truth (a dense solve of that size);
    # as many as the learned model's: the oracle's episodes are then lanes of the learned
    # controller's program (pipeline.track_sets). 32 multi-quadrics fit each gain of the
    # lubricated default to 3.5 % of its largest value, 64 to 1.1 % (tests/unit/test_oracle.py)
    oracle_neurons: int = C.spec(32, ge=2, le=512, reason="a dense least-squares solve")

    def __post_init__(self):
        C.check(self, "icra")
        for L in self.letters:
            if L not in trajectories.LETTERS:
                raise ConfigError(
                    f"icra.letters: expected letters of {trajectories.LETTERS}, got {L!r}"
                )
        lo, hi = self.speed_band
        if not 0 <= lo < hi:
            raise ConfigError(f"icra.speed_band: expected 0 <= lo < hi, got {self.speed_band!r}")


@dataclasses.dataclass(frozen=True)
class Config(pipeline.LearnAndTrack):
    experiment: pipeline.ExperimentSection = pipeline.ExperimentSection(name="icra")
    icra: IcraSection = IcraSection()

    def __post_init__(self):
        super().__post_init__()
        ic = self.icra
        dt = 1.0 / self.camera.frame_rate_hz
        sizes = [
            trajectories.trajectory_size(
                trajectories.path_length_um(trajectories.letter_path(L, ic.height_um)),
                ic.speed_um_s,
                dt,
                ic.hold_s,
            )
            for L in ic.letters
        ]
        # the letters run together, padded to the longest, the oracle's as more lanes
        pipeline.check_tracking_memory(
            self,
            (
                "experiment.seeds",
                "icra.letters",
                "icra.oracle",
                "icra.height_um / icra.speed_um_s",
                "camera.frame_rate_hz",
            ),
            max(sizes, key=lambda z: z.periods),
            self.experiment.seeds * len(ic.letters) * (2 if ic.oracle else 1),
            ic.record_every,
        )


def run(cfg: Config, out_dir: Path, progress: bool = True) -> dict:
    seeds = cfg.experiment.seed_list
    ic = cfg.icra
    learned = pipeline.learn(cfg, ic.speed_um_s, ic.speed_band, progress)
    rig = pipeline.setup(cfg.plant, cfg.camera, cfg.experiment.dtype)
    dtype = rig.params.radius.dtype
    latency = cfg.camera.latency_frames
    ctrl = pipeline.controllers(cfg.control, learned.models, learned.x_r_avg_um, dtype, latency)
    if ic.oracle:
        truth = oracle.planted_model(rig.params, ic.oracle_neurons)
        frozen = dataclasses.replace(cfg.control, adapt=False)
        oracle_ctrl = pipeline.controllers(
            frozen, [truth] * len(seeds), learned.x_r_avg_um, dtype, latency
        )
    la = trajectories.lookahead_steps(ic.lookahead_um, ic.speed_um_s, rig.dt)
    trajs = [
        trajectories.letter(L, ic.speed_um_s, rig.dt, ic.height_um, hold_s=ic.hold_s)
        for L in ic.letters
    ]
    letters, panels = {}, {}
    # every letter, learned and oracle, in one program (one compile) where the shapes agree
    sets = [ctrl] + ([oracle_ctrl] if ic.oracle else [])
    with progress_bar(1, "track letters", disable=not progress) as bar:
        results, *rest = pipeline.track_sets(
            rig, sets, trajs, la, learned.x_r_avg_um, seeds, ic.record_every
        )
        bar.update(1)
    oracles = rest[0] if ic.oracle else None
    for i, (L, res) in enumerate(zip(ic.letters, results, strict=True)):
        entry = pipeline.summarize(res.metrics)
        if ic.oracle:
            entry["oracle"] = pipeline.summarize(oracles[i].metrics)
            entry["learned_over_oracle"] = float(
                entry["mean_time_error_um"] / entry["oracle"]["mean_time_error_um"]
            )
        letters[L] = entry
        e0 = res.metrics.mean_time_error_um[0]
        panels[f'"{L}"  time error {e0:.2f} µm (seed {seeds[0]})'] = (
            res.path,
            res.x_u[0],
            res.x_a[0],
        )

    e_u, e_u_sd = mean_std([e.e_u for e in learned.etests])
    e_r, e_r_sd = mean_std([e.e_r for e in learned.etests])
    metrics = {
        "trajectories": letters,
        "model": {
            "e_u_test": float(e_u),
            "e_u_test_std": float(e_u_sd),
            "e_r_test": float(e_r),
            "e_r_test_std": float(e_r_sd),
            "e_u_test_per_seed": [e.e_u for e in learned.etests],
            "speed_floor_um_s": cfg.fit.speed_floor_um_s,
            "rows_per_seed": [len(d) for d in learned.datasets],
            "x_r_avg_um_per_seed": learned.x_r_avg_um.tolist(),
        },
        "seeds": seeds,
    }
    r = cfg.plant.radius_um
    fig = plots.tracking_grid(panels, r, r, suptitle='Tracking "ICRA"')
    plots.save(fig, out_dir / "icra.png")
    return metrics


def table(cfg: Config, metrics: dict) -> str:
    """The Markdown report of ``metrics`` (a function of the metrics and config alone)."""
    ic = cfg.icra
    n = len(metrics["seeds"])
    rows = []
    for L, e in metrics["trajectories"].items():
        paper = PAPER.get(L, {})
        ratio = f"{e['learned_over_oracle']:.2f}" if "learned_over_oracle" in e else "–"
        rows.append(
            [f'"{L}"']
            + tracking_cells(e)
            + [ratio, str(paper.get("mean_error_um", "–")), str(paper.get("max_error_um", "–"))]
        )
    header = (
        ["letter"]
        + [c for _, c in TRACKING_COLUMNS]
        + [
            "learned / oracle",
            "paper mean (µm)",
            "paper max (µm)",
        ]
    )
    m = metrics["model"]
    return (
        f'# Fig. "ICRA": tracking the letters ({n} seeds, mean ± std)\n\n'
        + markdown_table(header, rows)
        + f"\nTime error = distance from the object to the reference point of the same time; "
        "path error = distance to the drawn letter (the paper's figure). "
        f"Model (decoupled multi-quadric, {cfg.model.neurons} neurons, "
        f"{np.mean(m['rows_per_seed']):.0f} rows/seed): e_u^test = "
        f"{fmt_pm(m['e_u_test'], m['e_u_test_std'])}, e_r^test = "
        f"{fmt_pm(m['e_r_test'], m['e_r_test_std'])} (rows with speed ≥ "
        f"{cfg.fit.speed_floor_um_s} µm/s; paper ≈ 0.19 / 0.21).\n\n"
        "Paper: all four letters tracked without contact; smallest mean error ≈ 0.4 µm on "
        '"C", largest error 7.3 µm at the corner of "A". Ours: the simulated '
        f"{cfg.plant.kind} plant at {ic.speed_um_s} µm/s, {cfg.plant.temperature_k} K, "
        f"{cfg.camera.noise_px} px localization noise, {ic.height_um:g} µm letters; the paper's "
        "speeds, letter size and camera are not stated, so absolute errors are not comparable "
        "one to one.\n"
    )
