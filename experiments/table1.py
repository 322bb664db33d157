"""Table I of the paper: RBF activation (multi-quadric, Gaussian) × neurons → e_u^test, e_r^test.

Pipeline per seed (an independent replica): simulate a manual-like training set on the
full plant seen through the camera (``pipeline.collect_datasets``), split it by track
(or time block), fit the decoupled model for every (activation, p) of the grid and
evaluate e_k^test = mean over test rows with ‖ẋ_k‖ > floor of ‖ẋ_k − ĝ_k u‖/‖ẋ_k‖
(fractions; paper §V-A). The whole grid is one ``fit.fit_many`` call: the fits of one
(activation, p) share one compiled program (one data set per seed, padded to a common
size), and on CPU the fits run a thread per core.

A fit *failed to train* when its final training objective L is non-finite or not below
``fail_fraction`` × min(L at initialization, 1); L = 1 is the zero model by construction
of the normalizers, so a failed fit explains less than (1 − fail_fraction) of the
variance the zero model leaves, or barely moved from its initialization. The paper
reports Gaussian p = 64 as failed ("gradient vanishing"); we report what we observe.

As a reference, the same e_k^test is computed for the simulator's own quasi-static gains
g_true(x_r) (``jaxpush.oracle.TruthModel``): what a perfect model of the mean motion scores
on the same noisy rows, i.e. the floor set by Brownian motion, camera noise and the finite
differences. Beside e_test every cell reports the ground-truth error e_true = mean
‖ĝ u − g_true u‖ / ‖g_true u‖ over the test rows' (x_r, u) (``oracle.truth_rows``): how good
the model is, without sensor noise.

Outputs (out_dir): table.md, table1_e_u.png, table1_e_r.png, models/<act>_<p>_seed<s>.eqx.
"""

import dataclasses
import time
from pathlib import Path

import jax
import jax.random as jr
import numpy as np

from jaxpush import config as C
from jaxpush import data, io, oracle, pipeline, plots
from jaxpush import fit as jfit
from jaxpush import model as jmodel
from jaxpush.config import ConfigError
from jaxpush.report import fmt, fmt_pm, markdown_table, stat

__all__ = ["PAPER", "Config", "Table1Section", "run"]

# Table I of the paper (fractions); None: "gradient vanishing during the training process".
PAPER = {
    "e_u": {"multiquadric": (0.192, 0.198, 0.186, 0.228), "gaussian": (0.192, 0.186, 0.188, None)},
    "e_r": {"multiquadric": (0.222, 0.226, 0.213, 0.222), "gaussian": (0.219, 0.215, 0.221, 0.214)},
}
PAPER_NEURONS = (8, 16, 32, 64)


@dataclasses.dataclass(frozen=True)
class Table1Section:
    """[table1] section."""

    activations: tuple[str, ...] = ("multiquadric", "gaussian")  # RBF activations compared
    # p values compared (model.neurons' bound; a fit per value and activation)
    neurons: tuple[int, ...] = C.spec(
        (8, 16, 32, 64), ge=1, le=4096, min_items=1, max_items=64, reason="a fit per value"
    )
    # failed: final L ≥ this × min(initial L, 1), –
    fail_fraction: float = C.spec(0.9, gt=0, le=1)
    save_models: bool = True  # write every fitted model to out_dir/models

    def __post_init__(self):
        C.check(self, "table1")
        if not self.activations:
            raise ConfigError("table1.activations: expected at least one activation, got []")
        for a in self.activations:
            if a not in ("multiquadric", "gaussian", "inverse_multiquadric"):
                raise ConfigError(
                    "table1.activations: expected multiquadric, gaussian or "
                    f"inverse_multiquadric, got {a!r}"
                )


@dataclasses.dataclass(frozen=True)
class Config(pipeline.Learn):
    experiment: pipeline.ExperimentSection = pipeline.ExperimentSection(name="table1")
    table1: Table1Section = Table1Section()

    def __post_init__(self):
        super().__post_init__()
        pipeline.check_fit_memory(self, max(self.table1.neurons), "table1.neurons")


def collect(cfg, seeds):
    """Per-seed data sets and (train, test) splits; returns (datasets, reports, splits, s)."""
    t0 = time.perf_counter()
    out = pipeline.collect(cfg, seeds)
    seconds = time.perf_counter() - t0
    datasets = [d for d, _ in out]
    splits = [
        data.split(
            d, cfg.fit.test_fraction, by=cfg.fit.split, seed=s, n_blocks=cfg.fit.split_blocks
        )
        for d, s in zip(datasets, seeds, strict=True)
    ]
    return datasets, [r for _, r in out], splits, seconds


def _paper_cell(key, act, p):
    if act not in PAPER[key] or p not in PAPER_NEURONS:
        return "–"
    v = PAPER[key][act][PAPER_NEURONS.index(p)]
    return "fail¹" if v is None else f"{v:.3f}"


def _figure(path: Path, key: str, tc: Table1Section, rows: list[dict]):
    errors = {}
    for act in tc.activations:
        sel = [r for r in rows if r["activation"] == act]
        errors[f"{act} (ours)"] = ([r[key]["mean"] for r in sel], [r[key]["std"] for r in sel])
    for act in tc.activations:
        if act in PAPER[key]:
            errors[f"{act} (paper)"] = (
                [np.nan if v is None else v for v in PAPER[key][act]],
                [0.0] * 4,
            )
    fig = plots.model_error(
        list(tc.neurons),
        {k: v for k, v in errors.items() if "ours" in k},
        ylabel=f"{key}^test (fraction)",
    )
    ax = fig.axes[0]
    for c, act in enumerate(tc.activations):
        if f"{act} (paper)" in errors:
            ax.plot(
                PAPER_NEURONS,
                errors[f"{act} (paper)"][0],
                "x--",
                lw=0.8,
                color=f"C{c}",
                label=f"{act} (paper)",
            )
    ax.set_xlabel("RBF neurons p")
    ticks = sorted(set(tc.neurons) | set(PAPER_NEURONS))
    ax.minorticks_off()
    ax.set_xticks(ticks, [str(p) for p in ticks])
    ax.legend(fontsize=7)
    plots.save(fig, path)


def run(cfg: Config, out_dir: Path, progress: bool = True) -> dict:
    out_dir = Path(out_dir)
    seeds = cfg.experiment.seed_list
    tc, fc = cfg.table1, cfg.fit
    _, reports, splits, t_collect = collect(cfg, seeds)
    trains, tests = [tr for tr, _ in splits], [te for _, te in splits]
    grid = [(a, p) for a in tc.activations for p in tc.neurons]
    models0, where = [], []
    for a, p in grid:
        mc = dataclasses.replace(pipeline.model_config(cfg), activation=a, neurons=p)
        for i, s in enumerate(seeds):
            models0.append(jmodel.build_model(mc, trains[i], jr.key(s)))
            where.append((a, p, i))
    t0 = time.perf_counter()
    fitted, hists = jfit.fit_many(
        models0, trains * len(grid), tests * len(grid), fc, progress=progress
    )
    t_fit = time.perf_counter() - t0
    rig = pipeline.setup(cfg.plant, cfg.camera, cfg.experiment.dtype)
    truth = oracle.truth_model(rig.params)
    e_truth = jfit.e_test_many([truth] * len(tests), tests, fc.speed_floor_um_s)
    true_tests = [oracle.truth_rows(truth, te) for te in tests]
    rows = []
    for a, p in grid:
        idx = [j for j, w in enumerate(where) if w[:2] == (a, p)]
        es = jfit.e_test_many([fitted[j] for j in idx], tests, fc.speed_floor_um_s)
        es_train = jfit.e_test_many([fitted[j] for j in idx], trains, fc.speed_floor_um_s)
        es_true = jfit.e_test_many([fitted[j] for j in idx], true_tests, fc.speed_floor_um_s)
        fails = [jfit.failed(hists[j], tc.fail_fraction) for j in idx]
        rows.append(
            {
                "activation": a,
                "neurons": p,
                "e_u": stat([e.e_u for e in es]),
                "e_r": stat([e.e_r for e in es]),
                "e_u_true": stat([e.e_u for e in es_true]),
                "e_r_true": stat([e.e_r for e in es_true]),
                "e_u_train": stat([e.e_u for e in es_train]),
                "e_r_train": stat([e.e_r for e in es_train]),
                "failed": fails,
                "n_failed": int(sum(fails)),
                "train_loss_initial": [float(hists[j].train_loss[0]) for j in idx],
                "train_loss_final": [float(hists[j].train_loss[-1]) for j in idx],
                "test_loss_final": [float(hists[j].test_loss[-1]) for j in idx],
                "n_test_rows_u": [e.n_u for e in es],
                "n_test_rows_r": [e.n_r for e in es],
            }
        )
        if tc.save_models:
            for j in idx:
                name = f"{a}_{p}_seed{seeds[where[j][2]]}.eqx"
                io.save_model(out_dir / "models" / name, fitted[j])
    for key in ("e_u", "e_r"):
        _figure(out_dir / f"table1_{key}.png", key, tc, rows)
    metrics = {
        "seeds": seeds,
        "speed_floor_um_s": fc.speed_floor_um_s,
        "fail_fraction": tc.fail_fraction,
        "n_rows": [r.n_rows for r in reports],
        "n_train": [len(t) for t in trains],
        "n_test": [len(t) for t in tests],
        "collect_seconds": t_collect,
        "fit_seconds": t_fit,
        "backend": jax.default_backend(),
        "rows": rows,
        "simulator_gains": {
            "e_u": stat([e.e_u for e in e_truth]),
            "e_r": stat([e.e_r for e in e_truth]),
        },
        "paper": {"neurons": list(PAPER_NEURONS), **PAPER},
    }
    return metrics


def table(cfg: Config, m: dict) -> str:
    """The Markdown report of ``m`` (a function of the metrics and config alone)."""
    tc = cfg.table1
    header = ["", "activation"] + [f"p = {p}" for p in tc.neurons]
    body = []
    for key, label in (
        ("e_u", "e_u^test"),
        ("e_r", "e_r^test"),
        ("e_u_true", "e_u^true"),
        ("e_r_true", "e_r^true"),
    ):
        for a in tc.activations:
            cells = []
            for p in tc.neurons:
                r = next(r for r in m["rows"] if r["activation"] == a and r["neurons"] == p)
                fail = f", {r['n_failed']}/{len(r['failed'])} failed" if r["n_failed"] else ""
                paper = f" (paper {_paper_cell(key, a, p)})" if key in PAPER else ""
                cells.append(f"{fmt_pm(r[key]['mean'], r[key]['std'])}{fail}{paper}")
            body.append([label, a] + cells)
    sg = m["simulator_gains"]
    n_fail = sum(r["n_failed"] for r in m["rows"])
    n_fits = sum(len(r["failed"]) for r in m["rows"])
    ntr, nte = np.mean(m["n_train"]), np.mean(m["n_test"])
    return (
        "# Table I: activation functions and neuron numbers\n\n"
        f"Ours: mean ± std over {len(m['seeds'])} seeds (each its own simulated data set, "
        "split and fit); paper value in parentheses. e_k^test is the mean over test rows "
        f"with ‖ẋ_k‖ > {m['speed_floor_um_s']:g} µm/s of ‖ẋ_k − ĝ_k u‖/‖ẋ_k‖ (a fraction).\n\n"
        + markdown_table(header, body)
        + "\n¹ paper: gradient vanishing during training. e_k^true: the same ratio with "
        "ẋ_k replaced by the simulator's noise-free g_true u on the test rows' (x_r, u) "
        "(the paper could not measure it).\n\n"
        f"Reference — the simulator's own quasi-static gains g_true on the same test rows: "
        f"e_u^test = {fmt_pm(sg['e_u']['mean'], sg['e_u']['std'])}, "
        f"e_r^test = {fmt_pm(sg['e_r']['mean'], sg['e_r']['std'])}.\n\n"
        f"Failed fits (final training loss ≥ {tc.fail_fraction:g} × min(initial loss, 1), "
        f"1 = zero model): {n_fail} of {n_fits}.\n\n"
        f"Data: full plant ({cfg.plant.kind}), camera at {cfg.camera.frame_rate_hz:g} Hz, "
        f"{cfg.collect.n_tracks} tracks × {cfg.collect.track_duration_s:g} s per seed, rows of "
        f"{cfg.collect.row_interval_s:g} s; {fmt(ntr)} training / {fmt(nte)} test rows per seed "
        f"on average (split by {cfg.fit.split}); {cfg.fit.steps} full-batch Adam steps, "
        f"lr {cfg.fit.lr:g}; collection {m['collect_seconds']:.0f} s, fits "
        f"{m['fit_seconds']:.0f} s on {m['backend']}.\n\n"
        "## What differs from the paper\n\n"
        "- The data are simulated, not recorded: e_k^test includes the Brownian and camera "
        "noise of the simulated rows (compare with the exact-gain reference above); e_k^true "
        "is the model's own error.\n"
        f"- The speed floor ({m['speed_floor_um_s']:g} µm/s) is ours; the paper does not "
        "state how rows with small ‖ẋ_k‖ are treated, and the ratio grows without bound "
        "as ‖ẋ_k‖ → 0.\n"
        "- The paper's velocity estimation and exploration protocol are not described in "
        f"detail; ours are forward differences over {cfg.collect.row_interval_s:g} s rows of "
        "operator-like random "
        "exploration (jaxpush.sim.collect).\n"
        "- Failure is judged by the stated loss criterion, not by inspecting gradients.\n"
    )
