"""Several trajectories in one compiled program (``pipeline.track_many``): each episode stops
at its own length, so the results are those of one ``pipeline.track`` per trajectory (to the
last bit of rounding), records included; bad starts are refused by name."""

import jax
import numpy as np
import pytest

from jaxpush import oracle, pipeline, trajectories
from jaxpush.config import ConfigError
from jaxpush.sim import camera as cam
from jaxpush.sim import plant as pl

SEEDS = [0, 1]
SPEED = 0.4  # µm/s
STANDOFF_UM = 28.7


@pytest.fixture(scope="module")
def setup():
    rig = pipeline.setup(
        pl.PlantConfig(kind="quasi_static", hydro="rpb_effective"),
        cam.CameraConfig(frame_rate_hz=10.0),
    )
    model = oracle.planted_model(rig.params)
    ctrl = pipeline.controllers(
        pipeline.ControlConfig(), [model] * len(SEEDS), [STANDOFF_UM] * len(SEEDS), latency_frames=1
    )
    trajs = [
        trajectories.circle(25.0, SPEED, 0.1, turns=0.1),  # 393 periods: the shorter
        trajectories.sample_path([trajectories.Line((0.0, 0.0), (20.0, 0.0))], SPEED, 0.1),
    ]
    la = trajectories.lookahead_steps(5.0, SPEED, rig.dt)
    return rig, ctrl, trajs, la


@pytest.mark.slow  # three closed-loop programs; the mechanism: tests/unit/test_rollout.py
def test_one_program_gives_the_results_of_one_track_each(setup):
    rig, ctrl, trajs, la = setup
    assert len({len(t.t) for t in trajs}) == 2  # different lengths: padding is exercised
    standoffs = [STANDOFF_UM] * len(SEEDS)
    together = pipeline.track_many(rig, ctrl, trajs, la, standoffs, SEEDS, 5)
    for traj, many in zip(trajs, together, strict=True):
        one = pipeline.track(rig, ctrl, traj, la, standoffs, SEEDS, 5)
        # the same arithmetic per lane; a batch of another width may round a division or a
        # square root differently in the last bit (seen: 1 ulp in s), hence rtol 1e-6
        for name, a, b in zip(one.metrics._fields, one.metrics, many.metrics, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6, err_msg=name)
        for name in ("x_u", "x_a", "s", "ref", "path"):
            np.testing.assert_allclose(getattr(one, name), getattr(many, name), rtol=1e-6)
        # the object moved: the comparison is not one of two idle episodes
        assert float(np.abs(one.x_u[:, -1] - one.x_u[:, 0]).max()) > 1.0


def test_bad_starts_are_refused_by_name(setup):
    rig, ctrl, trajs, la = setup
    touching = 2.0 * float(np.asarray(rig.params.radius))
    with pytest.raises(ConfigError, match=r"standoffs_um\[1\] \(seed 1\)"):
        pipeline.track_many(rig, ctrl, trajs, la, [STANDOFF_UM, touching], SEEDS, 0)
    with pytest.raises(ValueError, match="one per seed"):
        pipeline.track_many(rig, ctrl, trajs, la, [STANDOFF_UM], SEEDS, 0)


def test_a_diverged_state_scores_nan_not_zero():
    from jaxpush import episode as ep

    traj = trajectories.circle(25.0, SPEED, 0.1, turns=0.02)
    trk = ep.make_track(traj, 1)
    T = trk.refs.x_ref.shape[0]
    x = np.asarray(trk.refs.x_ref)
    x_u = np.concatenate([x, x[-1:]])
    x_u[T // 2 :] = np.nan  # the object's position blew up half way
    m = ep.metrics_from_positions(trk, x_u - np.array([12.0, 0.0]), x_u, 10.0)
    m = jax.tree_util.tree_map(np.asarray, m)
    assert np.isnan(m.mean_time_error_um) and np.isnan(m.final_error_um)


@pytest.mark.slow  # two closed-loop programs
def test_sets_of_one_shape_share_a_program_and_stay_paired(setup, monkeypatch):
    rig, ctrl, trajs, la = setup
    other = pipeline.controllers(
        pipeline.ControlConfig(),
        [oracle.planted_model(rig.params, 8)] * len(SEEDS),
        [STANDOFF_UM] * len(SEEDS),
        latency_frames=1,
    )
    calls = []
    track_many = pipeline.track_many

    def spy(rig, ctrls, *args):
        calls.append(len(args[3]))  # the seeds of the call: its lanes per trajectory
        return track_many(rig, ctrls, *args)

    monkeypatch.setattr(pipeline, "track_many", spy)
    short = [trajectories.circle(25.0, SPEED, 0.1, turns=0.03)]
    a, b, c = pipeline.track_sets(rig, [ctrl, other, ctrl], short, la, [STANDOFF_UM] * 2, SEEDS, 5)
    assert sorted(calls) == [2, 4]  # ctrl twice in one program, the 8-neuron set alone
    # the same controller and the same noise per seed: the two copies are the same episodes
    for name, x, y in zip(a[0].metrics._fields, a[0].metrics, c[0].metrics, strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)
    np.testing.assert_array_equal(a[0].x_u, c[0].x_u)
    assert a[0].x_u.shape[0] == len(SEEDS) and b[0].x_u.shape == a[0].x_u.shape
    assert not np.array_equal(a[0].x_u, b[0].x_u)  # the other model steered otherwise
