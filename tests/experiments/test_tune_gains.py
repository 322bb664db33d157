"""Gain tuning: the gradient through T = 0 closed loops (``jaxpush.tune``) is finite and
matches central differences; config validation through the CLI; a smoke run of the
experiment (planted model) and, slow, through the CLI with real learning."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import cli, control, pipeline
from jaxpush import tune as TG
from jaxpush.commands import run as R
from jaxpush.sim import camera as cam
from jaxpush.sim import plant as P
from tests.support import inclass as _inclass

ROOT = Path(__file__).resolve().parents[2]

TINY = """
[experiment]
name = "tune_gains"
seeds = 2

[plant]
kind = "quasi_static"
table_size = 65
substeps = 2

[camera]
frame_rate_hz = 2.0

[collect]
n_tracks = 2
track_duration_s = 40.0

[model]
neurons = 8

[fit]
speed_floor_um_s = 0.1
contact_tol = 0.02
steps = 100
chunk = 50

[trajectory]
speed_um_s = 0.4

[tune]
train_radii_um = [25.0]
test_radii_um = [35.0]
periods = 16
steps = 3
"""


def _f64(tree):
    def f(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, jnp.float64)
        return x

    return jax.tree_util.tree_map(f, tree)


def _f64_model():
    return _f64(_inclass.true_model(8))


# The gradient test and the smoke run (both float64) use one compiled Adam step: same
# plant, shapes (2 seeds × [circle, Bézier] × 16 periods) and barrier.
PERIODS = 16
BARRIER = TG.Barrier(s=3.2, weight_um=20.0, width=0.05)
TRAIN_BEZIER = ((0.0, 0.0), (40.0, 60.0), (80.0, 0.0))


@pytest.mark.slow
def test_gradient_is_finite_and_matches_finite_differences(x64):
    """Tiny case in float64: 2 controllers × 2 trajectories × 16 periods, the barrier
    switched on (s_b above the operating distance) so both loss terms carry gradient.
    Central differences with ε = 1e-6 on log-gains have truncation ~ε²·L‴ and round-off
    ~1e-16·L/ε ≈ 1e-10·L: agreement to 1e-5 relative, away from active-set switches."""
    dt = jnp.float64
    pcfg = P.PlantConfig(table_size=65, substeps=2, temperature_k=0.0)
    ccfg = cam.CameraConfig(frame_rate_hz=2.0, noise_px=0.0, dropout=0.0)
    rig = pipeline.setup(pcfg, ccfg, "float64")
    tables = jax.jit(rig.plant.prepare)(rig.params)
    ctrl = control.make_controller(
        control.ControlConfig(), _f64_model(), _inclass.x_r_avg(), dtype=dt
    )
    trajs = TG.trajectory_set((25.0,), TRAIN_BEZIER, 0.4, 0.5, PERIODS)
    keys = np.zeros((2 * len(trajs), 2), np.uint32)
    batch = TG.make_batch([ctrl] * 2, [_inclass.x_r_avg()] * 2, trajs, 10, tables, rig.camera, keys)
    opt = TG.optimizer(0.05)
    theta = jnp.log(jnp.array([1.0, 2.0, 0.1, 0.1]))

    def loss_grad(th):
        out = TG.step(th, opt.init(th), TG.GAINS, batch, rig.plant, BARRIER, opt)
        return float(out[2]), out[3], np.asarray(out[4])

    loss, terms, g = loss_grad(theta)
    assert float(jnp.min(terms.barrier)) > 0  # the barrier is active in this case
    assert np.all(np.isfinite(g)) and np.isfinite(loss)
    eps = 1e-6
    for i in range(4):
        e = jnp.zeros(4).at[i].set(eps)
        fd = (loss_grad(theta + e)[0] - loss_grad(theta - e)[0]) / (2 * eps)
        np.testing.assert_allclose(g[i], fd, rtol=1e-5, atol=1e-9 * abs(loss))
    assert abs(g[0]) > 1e-3 and abs(g[1]) > 1e-4  # α and λ matter within 16 periods


def test_set_gains_and_fit_length():
    ctrl = control.make_controller(control.ControlConfig(), _inclass.true_model(8), 30.0)
    c2 = TG.set_gains(ctrl, ("lam", "tau2"), jnp.log(jnp.array([3.0, 0.5])))
    assert float(c2.lam) == pytest.approx(3.0) and float(c2.tau2) == pytest.approx(0.5)
    assert float(c2.alpha) == float(ctrl.alpha) and c2.lam.dtype == ctrl.lam.dtype
    short = TG.trajectory_set((5.0,), (), 0.4, 0.5, 400)[0][1]  # 31 µm: shorter than 400
    assert len(short.t) == 400 and np.all(short.x[-1] == short.x[-100])
    assert np.all(short.v[-1] == 0)


@pytest.mark.parametrize(
    "override,field",
    [
        ('tune.gains=["alpha", "beta"]', "tune.gains"),
        ("tune.periods=1", "tune.periods"),
        ("tune.train_radii_um=[]", "tune.train"),
        ("tune.lr=0.0", "tune.lr"),
        ("tune.test_radii_um=[-1.0]", "tune.test_radii_um"),
    ],
)
def test_tune_section_rejects_bad_values(tmp_path, capsys, override, field):
    (tmp_path / "tiny.toml").write_text(
        TINY.replace("train_radii_um = [25.0]\n", "train_bezier_um = []\ntrain_radii_um = [25.0]\n")
    )
    rc = cli.main(
        ["run", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "o"), "--set", override]
    )
    err = capsys.readouterr().err
    assert rc == 2 and field in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # nothing written


def _fake_learn(cfg, speed, band, progress):
    n = cfg.experiment.seeds
    return pipeline.Learned(
        seeds=cfg.experiment.seed_list,
        models=[_f64_model()] * n,
        etests=[],
        x_r_avg_um=np.full(n, _inclass.x_r_avg()),
        datasets=[],
        reports=[],
        fitted=None,
    )


def _tiny_f64(tmp_path):
    text = TINY.replace("seeds = 2\n", 'seeds = 2\ndtype = "float64"\n', 1)
    text = text.replace("steps = 3\n", "steps = 3\nbarrier_s = 3.2\nbarrier_weight_um = 20.0\n")
    (tmp_path / "tiny.toml").write_text(text)
    return R.load_experiment(tmp_path / "tiny.toml")


@pytest.mark.slow
def test_smoke_run_with_planted_model(x64, tmp_path, monkeypatch):
    """The experiment end to end on the tiny config (float64, the gradient test's shapes),
    learning replaced by the in-class model (the real learning runs in the slow CLI test
    below)."""
    monkeypatch.setattr(pipeline, "learn", _fake_learn)
    module, cfg = _tiny_f64(tmp_path)
    m = R.run_experiment(module, cfg, tmp_path / "out", progress=False)
    for f in ("table.md", "metrics.json", "loss_curve.png", "config.toml"):
        assert (tmp_path / "out" / f).is_file(), f
    assert len(m["loss_curve"]) == 3 and m["loss_best"] <= m["loss_first"]
    assert all(v > 0 for v in m["tuned"].values())
    ev = json.loads((tmp_path / "out" / "metrics.json").read_text())["eval"]
    for label in ("hand-set", "tuned"):
        assert np.isfinite(ev[label]["T=0"]["mean_time_error_um"])
    assert "hand-set (paper)" in (tmp_path / "out" / "table.md").read_text()


@pytest.mark.slow
def test_non_finite_gradient_stops_the_tuning_as_a_result(x64, tmp_path, monkeypatch):
    """A NaN gradient at step 1 (as exploding closed-loop gradients give) ends the tuning:
    the run completes, records the step, keeps the best θ seen and says so in the table."""
    monkeypatch.setattr(pipeline, "learn", _fake_learn)
    real = TG.step
    calls = []

    def step(theta, *args):
        out = real(theta, *args)
        calls.append(1)
        return out if len(calls) == 1 else (*out[:4], out[4] * jnp.nan)

    monkeypatch.setattr(TG, "step", step)
    module, cfg = _tiny_f64(tmp_path)
    m = R.run_experiment(module, cfg, tmp_path / "out", progress=False)
    assert m["stopped"]["step"] == 1 and len(m["loss_curve"]) == 1
    assert np.isfinite(m["loss_best"]) and len(m["grad_max_abs_curve"]) == 1
    assert (
        "Tuning stopped at Adam step 1: non-finite gradient"
        in (tmp_path / "out" / "table.md").read_text()
    )


@pytest.mark.slow  # real collect + fit per seed
def test_cli_smoke_run(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxpush.cli",
            "run",
            str(tmp_path / "tiny.toml"),
            "--out",
            str(tmp_path / "out"),
            "--no-progress",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["seeds"] == 2 and np.isfinite(m["loss_best"])
