"""Sweeps: grid parsing, grouping, vmapped = loop, sharded = unsharded, resume, the CLI and
the sweeps notebook.

Episodes use the quasi-static plant and the in-class model of tests/support/inclass.py (no
learning); the CLI runs with ``pipeline.learn`` replaced by that planted model (the real
learning is tested with the pipeline). Sharding runs in a subprocess started with
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (this process imported jax already).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import jax.random as jr
import nbformat
import numpy as np
import pytest

from jaxpush import config as C
from jaxpush import control, pipeline, trajectories
from jaxpush import episode as ep
from jaxpush import sweep as S
from jaxpush.commands import run as R
from jaxpush.commands import sweep as sweep_cli
from jaxpush.config import ConfigError
from jaxpush.sim import camera as cam
from jaxpush.sim import plant as P
from tests.support import inclass as _inclass

ROOT = Path(__file__).resolve().parents[2]
NB = ROOT / "notebooks" / "sweeps.ipynb"
PLANT = P.QuasiStaticPlant(substeps=2, table_size=65)

TINY = """
[experiment]
name = "track"
seeds = 2

[plant]
kind = "quasi_static"
table_size = 65
substeps = 2

[camera]
frame_rate_hz = 5.0

[model]
neurons = 8

[trajectory]
kind = "circle"
radius_um = 20.0
turns = 0.25
speed_um_s = 2.0
hold_s = 0.0
"""


# ---------------------------------------------------------------------------- episodes


def episodes(lams=(1.0, 3.0), temps=(298.0,), seeds=(0, 1), radius=20.0, noise=0.5):
    """One Episode per (λ, temperature, seed), first axis slowest."""
    model = _inclass.true_model(8)
    traj = trajectories.circle(radius, 2.0, 0.2, turns=0.25)
    track = ep.make_track(traj, 3)
    camera = cam.params_from_config(cam.CameraConfig(frame_rate_hz=5.0, noise_px=noise))
    x_a0, x_u0 = (np.asarray(x, np.float32) for x in ep.initial_positions(traj, _inclass.x_r_avg()))
    out = []
    for lam in lams:
        for temp in temps:
            # rpb_effective: the QP tracks without contact there; on the lubricated default the
            # loop ends in contact events whose float32 rounding (batch 8 vs 1) grows chaotically
            params = P.params_from_config(
                P.PlantConfig(temperature_k=temp, hydro="rpb_effective"), jnp.float32
            )
            for s in seeds:
                ctrl = control.make_controller(
                    control.ControlConfig(lam=lam), model, _inclass.x_r_avg()
                )
                key = jr.key_data(jr.key(1000 + s))
                out.append(S.Episode(ctrl, params, camera, track, x_a0, x_u0, key))
    return out


def _close(a: dict, b: dict, keys=None):
    for k in keys or a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if x.dtype == bool or np.issubdtype(x.dtype, np.integer):
            np.testing.assert_array_equal(x, y, err_msg=k)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5, err_msg=k)


# ---------------------------------------------------------------------------- grid


def test_parse_axis_and_grid():
    a = S.parse_axis("control.lam=1,2.5,5")
    assert a == S.Axis("control.lam", (1, 2.5, 5))
    assert S.parse_axis("plant.kind=full,quasi_static").values == ("full", "quasi_static")
    pts = S.grid_points([a, S.parse_axis("trajectory.radius_um=25,50")])
    assert len(pts) == 6 and pts[0] == {"control.lam": 1, "trajectory.radius_um": 25}
    assert pts[1] == {"control.lam": 1, "trajectory.radius_um": 50}  # first axis slowest
    for bad in ("control.lam", "lam=1,2", "control.lam=1,,2", "control.lam=1,1"):
        with pytest.raises(ConfigError, match="--grid"):
            S.parse_axis(bad)
    with pytest.raises(ConfigError, match="twice"):
        S.grid_points([a, a])


def test_resolve_validates_and_hash_tracks_values(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    _, cfg = R.load_experiment(path)
    c2 = S.resolve(cfg, {"control.lam": 5, "plant.temperature_k": 0})
    assert (
        c2.control.lam == 5.0 and c2.plant.temperature_k == 0.0 and c2.trajectory == cfg.trajectory
    )
    with pytest.raises(ConfigError, match="lam"):
        S.resolve(cfg, {"control.lam": -1.0})
    with pytest.raises(ConfigError, match="lamda"):
        S.resolve(cfg, {"control.lamda": 1.0})
    k = S.point_key(c2, {"seeds": [0, 1]})
    assert k == S.point_key(
        S.resolve(cfg, {"plant.temperature_k": 0, "control.lam": 5.0}), {"seeds": [0, 1]}
    )
    assert k != S.point_key(c2, {"seeds": [0, 1, 2]})
    assert k != S.point_key(S.resolve(cfg, {"control.lam": 5.0001}), {"seeds": [0, 1]})


def test_grouping_follows_shapes_not_keys():
    """Gains, plant parameters and seeds keep the signature; a longer trajectory or a
    different neuron count changes it. Shared leaves are detected."""
    base = episodes(lams=(1.0, 3.0), temps=(0.0, 298.0))
    sigs = {S.signature(PLANT, e) for e in base}
    assert len(sigs) == 1
    assert S.signature(PLANT, episodes(radius=30.0)[0]) not in sigs
    e = base[0]
    other = e._replace(
        controller=control.make_controller(control.ControlConfig(), _inclass.true_model(6), 30.0)
    )
    assert S.signature(PLANT, other) not in sigs
    runner = S.Runner(jax.devices()[:1])
    lay = runner.layout(PLANT, base)
    assert not lay.prepare  # temperatures differ: tables are built inside the program
    lay_one_temp = runner.layout(PLANT, episodes(temps=(298.0,)))
    assert lay_one_temp.prepare
    flat = jax.tree_util.tree_flatten(S._normalize(e))[0]
    n_refs = len(jax.tree_util.tree_leaves(e.track.refs))
    T = e.track.refs.x_des.shape[0]
    i_refs = [i for i, x in enumerate(flat) if np.shape(x) and np.shape(x)[0] == T]
    assert len(i_refs) == n_refs and not any(lay.batched[i] for i in i_refs)  # refs shared
    assert lay.batched[-1]  # keys


# ---------------------------------------------------------------------------- runner


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """8 episodes (λ × temperature × seed) as 4 tasks of 2 seeds, run in 2 chunks of 4
    episodes; the runner and the store directory."""
    eps = episodes(lams=(1.0, 3.0), temps=(0.0, 298.0))
    tasks = [
        S.Task(f"p{i}", {"i": i}, lambda i=i: (PLANT, eps[2 * i : 2 * i + 2])) for i in range(4)
    ]
    runner = S.Runner(jax.devices()[:1])
    out = tmp_path_factory.mktemp("store")
    recs = S.run_tasks(runner, tasks, S.Store(out), chunk_episodes=4, progress=False)
    res = {
        k: np.concatenate([recs[f"p{i}"]["metrics"][k] for i in range(4)])
        for k in recs["p0"]["metrics"]
    }
    return eps, tasks, runner, res, out, recs


def test_chunks_share_one_program(batch):
    _, _, runner, res, out, _ = batch
    assert runner.n_calls == 2 and runner.n_compiles == 1
    e = res["mean_time_error_um"]
    assert e.shape == (8,) and np.all(np.isfinite(e))
    assert set(res) == set(ep.TrackingMetrics._fields)
    assert sorted(json.loads((out / "manifest.json").read_text())) == ["p0", "p1", "p2", "p3"]


@pytest.mark.slow
def test_vmapped_equals_loop_over_grid_points(batch):
    eps, _, runner, res, _, _ = batch
    lay = runner.layout(PLANT, eps)
    n0 = runner.n_compiles
    for i, e in enumerate(eps):
        one = runner.run(PLANT, [e], size=1, layout=lay)
        _close({k: v[i : i + 1] for k, v in res.items()}, one)
    assert runner.n_compiles == n0 + 1  # one size-1 program served all eight
    # the axes really act: λ, temperature and seed each change the outcome
    e = res["mean_time_error_um"]
    assert abs(e[0] - e[4]) > 1e-4 and abs(e[0] - e[2]) > 1e-4 and abs(e[2] - e[3]) > 1e-4


@pytest.mark.slow
def test_runner_equals_episode_run(batch):
    """The sweep runs jaxpush.episode.run, nothing else: one episode by hand agrees."""
    eps, _, _, res, _, _ = batch
    one = eqx_run(eps[5])
    _close(
        {k: v[5:6] for k, v in res.items()},
        {k: np.asarray(v)[None] for k, v in one._asdict().items()},
    )


def eqx_run(e):
    import equinox as eqx

    return eqx.filter_jit(ep.run)(PLANT, e._replace(key=jnp.asarray(e.key))).metrics


@pytest.mark.slow
def test_corrupt_record_is_recomputed_and_named(batch, capsys):
    _, tasks, runner, _, out, recs = batch
    bad = out / "points" / "p1.json"
    good = bad.read_text()
    bad.write_text(good[: len(good) // 2])  # truncated
    n0 = runner.n_calls
    again = S.run_tasks(runner, tasks, S.Store(out), chunk_episodes=4, progress=False)
    assert "p1.json" in capsys.readouterr().err
    assert runner.n_calls == n0 + 1
    _close(again["p1"]["metrics"], recs["p1"]["metrics"])
    bad.write_text("")  # empty
    S.run_tasks(runner, tasks, S.Store(out), chunk_episodes=4, progress=False)
    assert json.loads(bad.read_text())["metrics"] == json.loads(good)["metrics"]


def test_resume_skips_finished_points(batch):
    _, tasks, runner, _, out, recs = batch
    n0 = runner.n_calls
    again = S.run_tasks(runner, tasks, S.Store(out), chunk_episodes=4, progress=False)
    assert runner.n_calls == n0 and again == recs  # nothing computed
    (out / "points" / "p2.json").unlink()
    mtime = (out / "points" / "p0.json").stat().st_mtime_ns
    third = S.run_tasks(runner, tasks, S.Store(out), chunk_episodes=4, progress=False)
    assert runner.n_calls == n0 + 1  # only the missing point's chunk
    assert (out / "points" / "p2.json").is_file()
    assert (out / "points" / "p0.json").stat().st_mtime_ns == mtime
    _close(third["p2"]["metrics"], recs["p2"]["metrics"])


_SHARD_SCRIPT = """
import json, sys
import jax, numpy as np
from jaxpush import sweep as S
from tests.unit.test_sweep import PLANT, episodes
eps = episodes(lams=(1.0, 2.0, 3.0))  # 6 episodes: padded to 8 on 4 devices
four, one = S.Runner(jax.devices()), S.Runner(jax.devices()[:1])
a = four.run(PLANT, eps)
b = one.run(PLANT, eps)
json.dump({"devices": len(jax.devices()), "mesh": four.n_devices,
           "a": {k: v.tolist() for k, v in a.items()},
           "b": {k: v.tolist() for k, v in b.items()}}, sys.stdout)
"""


@pytest.mark.slow
def test_sharded_equals_unsharded_on_four_cpu_devices():
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
        PYTHONPATH=str(ROOT),
    )
    proc = subprocess.run(
        [sys.executable, "-c", _SHARD_SCRIPT],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    assert out["devices"] == 4 and out["mesh"] == 4
    assert len(out["a"]["mean_time_error_um"]) == 6
    _close(out["a"], out["b"])


# ---------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """run_sweep twice on λ × radius with the planted model; the second run resumes."""
    tmp = tmp_path_factory.mktemp("sweep")
    (tmp / "tiny.toml").write_text(TINY)
    calls = []

    def fake_learn(cfg, speed, band, progress):
        calls.append(C.dumps(cfg))
        n = cfg.experiment.seeds
        return pipeline.Learned(
            seeds=cfg.experiment.seed_list,
            models=[_inclass.true_model(cfg.model.neurons)] * n,
            etests=[],
            x_r_avg_um=np.full(n, _inclass.x_r_avg()),
            datasets=[],
            reports=[],
            fitted=None,
        )

    _, cfg = R.load_experiment(tmp / "tiny.toml")
    axes = [S.parse_axis("control.lam=1,3"), S.parse_axis("trajectory.radius_um=15,20")]
    runner = S.Runner()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "learn", fake_learn)
        first = sweep_cli.run_sweep(cfg, axes, tmp / "out", chunk=2, progress=False, runner=runner)
        second = sweep_cli.run_sweep(cfg, axes, tmp / "out", chunk=2, progress=False, runner=runner)
        relearn = sweep_cli.run_sweep(
            cfg, [S.parse_axis("fit.steps=50,100")], tmp / "out2", progress=False, runner=runner
        )
        learned_before = list(calls)
        mp.setattr(sweep_cli.io, "git_commit", lambda: "0" * 40)  # the code moved on
        other = sweep_cli.run_sweep(cfg, axes, tmp / "out", chunk=2, progress=False, runner=runner)
    return tmp / "out", first, second, relearn, learned_before, other


@pytest.mark.slow
def test_cli_writes_records_table_and_figure(cli_run):
    out, first, *_ = cli_run
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["points"]) == 4 and data["seeds"] == [0, 1]
    assert [p["point"] for p in data["points"]][:2] == [
        {"control.lam": 1, "trajectory.radius_um": 15},
        {"control.lam": 1, "trajectory.radius_um": 20},
    ]
    for p in data["points"]:
        v = np.asarray(p["per_seed"]["mean_time_error_um"])
        assert v.shape == (2,)
        np.testing.assert_allclose(p["metrics"]["mean_time_error_um"], v.mean(), rtol=1e-9)
        np.testing.assert_allclose(p["metrics"]["mean_time_error_um_std"], v.std(), rtol=1e-9)
    assert first["compiles"] == 2  # two radii: two trajectory lengths, two programs
    assert first["chunks_run"] == 4  # --chunk 2 = one point (2 seeds) per chunk
    table = (out / "table.md").read_text()
    assert table.count("\n| 3 | 20 |") == 1 and "mean_time_error_um" in table
    assert (out / "sweep.png").stat().st_size > 1000 and (out / "config.toml").is_file()
    # 4 points, stored once per commit (the fixture's last run is at another commit)
    assert len(json.loads((out / "manifest.json").read_text())) == 8


@pytest.mark.slow
def test_cli_resume_skips_learning_and_chunks(cli_run):
    _, first, second, _, calls, other = cli_run
    assert second["points_resumed"] == 4 and second["chunks_run"] == first["chunks_run"]
    # points stored by another commit of the code are recomputed, not resumed
    assert other["points_resumed"] == 0 and other["commit"] == "0" * 40
    assert other["host"]["cpu_model"] and "vector_flags" in other["host"]
    assert second["compiles"] == first["compiles"]  # the shared runner compiled nothing new
    assert [p["per_seed"] for p in second["points"]] == [p["per_seed"] for p in first["points"]]
    assert len(calls) - 2 == 1  # the first run learned once; the resumed run not at all


@pytest.mark.slow
def test_cli_relearns_on_model_axes(cli_run, tmp_path):
    _, _, _, relearn, calls, _ = cli_run
    assert relearn["relearned_on"] == ["fit.steps"]
    assert len(calls) == 3  # one learning for the λ × radius sweep, one per fit.steps value
    assert relearn["groups_run"] == [{"points": 2, "chunk_episodes": 4}]  # shapes kept
    assert sweep_cli.relearns("fit.steps") and not sweep_cli.relearns("plant.temperature_k")
    with pytest.raises(ConfigError, match="--seeds"):
        sweep_cli.run_sweep(
            R.load_experiment(ROOT / "configs" / "sweep.toml")[1],
            [S.parse_axis("experiment.seeds=1,2")],
            tmp_path,
        )


# ---------------------------------------------------------------------------- notebook


def test_notebook_is_stored_without_outputs():
    nb = nbformat.read(NB, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None


def _execute(nb, cwd):
    from nbclient import NotebookClient

    NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    return outputs


@pytest.mark.slow
def test_sweeps_notebook_reads_a_sweep_dir(cli_run, tmp_path):
    out = cli_run[0]
    nb = nbformat.read(NB, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "code")
    assert "SWEEP_DIR = None" in first.source
    first.source = first.source.replace("SWEEP_DIR = None", f"SWEEP_DIR = {str(out)!r}")
    outputs = _execute(nb, tmp_path)
    assert len([o for o in outputs if "image/png" in o.get("data", {})]) >= 2
    text = "".join(o.get("text", "") for o in outputs)
    assert "1/radius" in text


@pytest.mark.slow  # learns a tiny model per seed itself
def test_sweeps_notebook_runs_its_own_tiny_sweep(tmp_path):
    nb = nbformat.read(NB, as_version=4)
    outputs = _execute(nb, tmp_path)
    assert len([o for o in outputs if "image/png" in o.get("data", {})]) >= 2
