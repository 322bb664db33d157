"""Tiny-config smoke runs of the tracking experiments through the CLI."""

import json
import math

import numpy as np
import pytest

from jaxpush import cli, io
from tests.support.cli import TINY_LEARN as TINY
from tests.support.cli import finite_numbers


def run(tmp_path, config, *extra):
    out = tmp_path / "out"
    rc = cli.main(["run", config, "--out", str(out), "--no-progress", *TINY, *extra])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert (out / "config.toml").is_file() and (out / "table.md").is_file()
    assert all(math.isfinite(v) for v in finite_numbers(metrics))
    return out, metrics


def test_icra_tiny(tmp_path):
    out, m = run(
        tmp_path,
        "configs/icra.toml",
        "--set",
        'icra.letters=["I", "A"]',
        "--set",
        "icra.height_um=12",
        "--set",
        "icra.hold_s=2",
    )
    assert m["seeds"] == [0, 1] and set(m["trajectories"]) == {"I", "A"}
    for entry in m["trajectories"].values():
        for k in (
            "mean_time_error_um",
            "max_time_error_um",
            "completion",
            "final_error_um",
            "mean_path_error_um",
            "contact_rate",
            "min_s",
        ):
            assert k in entry and k + "_std" in entry and len(entry[k + "_per_seed"]) == 2
        assert 0 <= entry["contact_rate"] <= 1
        assert entry["mean_time_error_um"] <= entry["max_time_error_um"]
        assert 0 <= entry["completion"] <= 1
        assert entry["learned_over_oracle"] > 0
    assert len(m["commit"]) >= 7 and m["config"]["experiment"]["name"] == "icra"
    assert m["host"]["cpu_model"] and isinstance(m["host"]["vector_flags"], list)
    assert {"e_u_test", "e_r_test", "e_u_test_std"} <= set(m["model"])
    assert (out / "icra.png").stat().st_size > 1000


@pytest.mark.slow
def test_track_compare_tiny(tmp_path):
    out, m = run(
        tmp_path,
        "configs/traj.toml",
        "--set",
        "trajectory.height_um=12",
        "--set",
        "trajectory.hold_s=2",
    )
    assert set(m["controllers"]) == {"adaptive_qp", "p", "p_pushpoint"}
    for kind in ("p", "p_pushpoint"):
        grid = m["baseline_tuning"][kind]["grid"]
        best = m["baseline_tuning"][kind]["best"]
        assert best == min(grid, key=lambda g: g["train_time_error_um"])
    assert (out / "tracking.png").is_file()


def test_table2_tiny(tmp_path):
    out, m = run(
        tmp_path,
        "configs/table2.toml",
        "--set",
        "table2.radii_um=[25.0]",
        "--set",
        "table2.lams=[1.0, 5.0]",
        "--set",
        "table2.turns=0.1",
    )
    assert len(m["mean_rel_error_pct"]) == 1 and len(m["mean_rel_error_pct"][0]) == 2
    assert (out / "table2.png").is_file()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--set", "control.alpha=fast"], "control.alpha: expected float"),
        (["--set", "control.bogus=1"], "control.bogus: unknown key"),
        (["--set", "control.alpha=-1"], "control.alpha: expected > 0"),
        (["--set", "experiment.name=nope"], "experiment.name: expected one of"),
        (["--set", 'icra.letters=["Q"]'], "icra.letters"),
    ],
)
def test_config_errors_are_one_line(tmp_path, capsys, args, needle):
    rc = cli.main(["run", "configs/icra.toml", "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_missing_config_file(tmp_path, capsys):
    assert cli.main(["run", str(tmp_path / "none.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_collect_command(tmp_path):
    out = tmp_path / "data.csv"
    rc = cli.main(
        [
            "collect",
            "--out",
            str(out),
            "--set",
            "plant.kind=quasi_static",
            "--set",
            "collect.n_tracks=2",
            "--set",
            "collect.track_duration_s=20",
        ]
    )
    assert rc == 0
    ds = io.load_dataset(out)
    # 2 tracks × 20 s in rows of collect.row_interval_s (0.5 s); rows after contact drop out
    assert 40 <= len(ds) <= 80 and set(np.unique(np.asarray(ds.track))) <= {0, 1}
