"""Data sets: finite differences from tracks, drop accounting, I/O, validation, split."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxpush import data as D
from jaxpush import io
from jaxpush.data import DataError, Dataset


def _tracks(F=21, dt=0.1):
    """Robot moving at constant velocity, object on a uniform circle: exact differences known."""
    t = np.arange(F) * dt
    x_a = np.stack([3.0 * t, -2.0 * t], 1)
    x_u = x_a + np.stack([20 + 4.0 * t, 10 - 1.0 * t], 1)
    u = np.stack([np.cos(t), np.sin(t)], 1) * 15.0
    return t, x_a, x_u, u


def _rows(n=40, seed=0, tracks=False):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(11.0, 40.0, n)
    fields = dict(
        x_r=np.stack([r * np.cos(th), r * np.sin(th)], 1),
        v_u=rng.normal(size=(n, 2)),
        v_r=rng.normal(size=(n, 2)),
        u=rng.normal(size=(n, 2)),
        t=np.arange(n) * 0.1,
    )
    if tracks:
        fields["track"] = np.arange(n) // 4
    return Dataset.from_arrays(**fields)


def test_from_tracks_forward_differences_exact(x64):
    t, x_a, x_u, u = _tracks()
    ds, rep = Dataset.from_tracks(t, x_a, x_u, u)
    assert len(ds) == 20 and rep.kept == 20 and rep.dropped == 0
    np.testing.assert_allclose(ds.v_u, np.tile([7.0, -3.0], (20, 1)), rtol=1e-10)
    np.testing.assert_allclose(ds.v_r, np.tile([4.0, -1.0], (20, 1)), rtol=1e-10)
    # x_r and u at frame i (start of the interval), t = t[i]
    np.testing.assert_allclose(ds.x_r, (x_u - x_a)[:-1], rtol=1e-12)
    np.testing.assert_allclose(ds.u, u[:-1], rtol=1e-12)
    np.testing.assert_allclose(ds.t, t[:-1], rtol=1e-12)
    assert ds.x_r.dtype == jnp.float64


def test_from_tracks_drops_and_counts_each_reason():
    t, x_a, x_u, u = _tracks(F=30)
    valid = np.ones(30, bool)
    valid[5] = False  # drops pairs (4,5) and (5,6)
    track = np.zeros(30, int)
    track[15:] = 1  # drops pair (14,15)
    x_u = x_u.copy()
    x_u[20] = np.nan  # drops (19,20), (20,21)
    u = u.copy()
    u[24] = np.nan  # drops (24,25) only: u[i+1] is not used
    t = t.copy()
    t[27:] += 0.5  # gap on (26,27)
    t[10] = t[9]  # Δt = 0 on (9,10); (10,11) then has Δt = 0.2 > 1.5 × 0.1: a gap
    ds, rep = Dataset.from_tracks(t, x_a, x_u, u, valid=valid, track=track)
    assert rep.n_frames == 30
    assert (rep.invalid, rep.track_change, rep.nonfinite, rep.nonpositive_dt, rep.gap) == (
        2,
        1,
        3,
        1,
        2,
    )
    assert rep.kept == 29 - 9 == len(ds)
    assert rep.max_gap_s == pytest.approx(0.15)
    assert "kept" in rep.summary()
    np.testing.assert_allclose(np.asarray(ds.v_u), np.tile([7.0, -3.0], (len(ds), 1)), rtol=1e-4)
    assert set(np.asarray(ds.track).tolist()) == {0, 1}


def test_from_tracks_explicit_gap_and_errors():
    t, x_a, x_u, u = _tracks()
    with pytest.raises(DataError, match="no usable frame pairs"):
        Dataset.from_tracks(t, x_a, x_u, u, max_gap_s=0.05)
    with pytest.raises(DataError, match=r"x_u: expected shape \(21, 2\)"):
        Dataset.from_tracks(t, x_a, x_u[:-1], u)
    with pytest.raises(DataError, match="t: non-finite value nan at frame 3"):
        Dataset.from_tracks(np.where(np.arange(21) == 3, np.nan, t), x_a, x_u, u)
    with pytest.raises(DataError, match="at least 2 frames"):
        Dataset.from_tracks(t[:1], x_a[:1], x_u[:1], u[:1])
    with pytest.raises(DataError, match="max_gap_s"):
        Dataset.from_tracks(t, x_a, x_u, u, max_gap_s=-1.0)


def test_len_subset_concatenate():
    a, b = _rows(10, tracks=True), _rows(6, seed=1, tracks=True)
    assert len(a) == 10
    sub = a.subset([3, 1])
    np.testing.assert_array_equal(sub.x_r, np.asarray(a.x_r)[[3, 1]])
    mask = np.zeros(10, bool)
    mask[[2, 7]] = True
    assert len(a.subset(mask)) == 2
    with pytest.raises(DataError, match="mask has shape"):
        a.subset(np.ones(3, bool))
    with pytest.raises(DataError, match="out of range"):
        a.subset([10])
    c = D.concatenate([a, b])
    assert len(c) == 16
    np.testing.assert_array_equal(c.v_r[10:], b.v_r)
    # track ids of the second set are shifted past those of the first
    assert set(np.asarray(c.track[:10])).isdisjoint(set(np.asarray(c.track[10:])))
    with pytest.raises(DataError, match="track: present"):
        D.concatenate([a, _rows(5)])


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_file_round_trip_bit_exact(tmp_path, suffix):
    t, x_a, x_u, u = _tracks()
    ds, _ = Dataset.from_tracks(t, x_a, x_u, u, track=np.repeat([4, 9, 2], 7))
    path = io.save_dataset(ds, tmp_path / f"d{suffix}")
    back = io.load_dataset(path)
    assert set(back.fields()) == set(ds.fields())
    for k, v in ds.fields().items():
        assert getattr(back, k).dtype == v.dtype, k
        np.testing.assert_array_equal(getattr(back, k), v, err_msg=k)


def test_csv_round_trip_float64(tmp_path, x64):
    ds = _rows(12)
    assert ds.x_r.dtype == jnp.float64
    back = io.load_dataset(io.save_dataset(ds, tmp_path / "d.csv"))
    for k, v in ds.fields().items():
        np.testing.assert_array_equal(getattr(back, k), v, err_msg=k)


def test_csv_schema_header_and_errors(tmp_path):
    path = io.save_dataset(_rows(5), tmp_path / "d.csv")
    assert path.read_text().splitlines()[0] == "t,x_r_x,x_r_y,v_u_x,v_u_y,v_r_x,v_r_y,u_x,u_y"
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x_r_x,x_r_y,speed\n0,1,2,3\n")
    with pytest.raises(DataError, match="unknown column 'speed'"):
        io.load_dataset(bad)
    bad.write_text("x_r_x,x_r_y,v_u_x,v_u_y,v_r_x,v_r_y,u_x\n" + "11,0,1,1,1,1,1\n")
    with pytest.raises(DataError, match="u: need both columns u_x and u_y"):
        io.load_dataset(bad)
    bad.write_text("x_r_x,x_r_y,v_u_x,v_u_y,v_r_x,v_r_y\n11,0,1,1,1,1\n")
    with pytest.raises(DataError, match="u: required field is missing"):
        io.load_dataset(bad)
    bad.write_text("x_r_x,x_r_y,v_u_x,v_u_y,v_r_x,v_r_y,u_x,u_y\n")
    with pytest.raises(DataError, match="empty"):
        io.load_dataset(bad)
    bad.write_text("x_r_x,x_r_y,v_u_x,v_u_y,v_r_x,v_r_y,u_x,u_y\n11,0,1,nan,1,1,1,1\n")
    with pytest.raises(DataError, match=r"v_u: non-finite value \[1.0, nan\] at row 0"):
        io.load_dataset(bad)
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        io.load_dataset(tmp_path / "nope.csv")
    with pytest.raises(DataError, match="suffix"):
        io.load_dataset(tmp_path / "x.txt")


def test_npz_errors(tmp_path):
    p = tmp_path / "d.npz"
    np.savez(
        p,
        x_r=np.ones((3, 2)) * 20,
        v_u=np.ones((3, 2)),
        v_r=np.ones((3, 2)),
        u=np.ones((3, 2)),
        foo=np.ones(3),
    )
    with pytest.raises(DataError, match="foo: unknown array"):
        io.load_dataset(p)
    np.savez(
        p, x_r=np.ones((3, 2)) * 20, v_u=np.ones((3, 2)), v_r=np.ones((2, 2)), u=np.ones((3, 2))
    )
    with pytest.raises(DataError, match=r"v_r: has 2 rows, expected 3"):
        io.load_dataset(p)


def _valid_fields(n=4):
    return dict(
        x_r=np.full((n, 2), 20.0), v_u=np.ones((n, 2)), v_r=np.ones((n, 2)), u=np.ones((n, 2))
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (
            dict(v_u=np.ones((4, 3))),
            r"v_u: expected shape \(4, 2\) \(n = 4 from x_r\), got \(4, 3\)",
        ),
        (dict(u=np.ones((5, 2))), r"u: has 5 rows, expected 4"),
        (dict(t=np.ones(3)), r"t: has 3 rows, expected 4"),
        (dict(x_r=np.ones(4)), r"x_r: expected shape \(n, 2\), got \(4,\)"),
        (
            dict(v_r=np.array([[1, 1], [1, np.inf], [1, 1], [1, 1]], float)),
            r"v_r: non-finite value \[1.0, inf\] at row 1",
        ),
        (dict(t=np.array([0, 1, np.nan, 3.0])), r"t: non-finite value nan at row 2"),
        (
            dict(
                x_r=np.zeros((0, 2)), v_u=np.zeros((0, 2)), v_r=np.zeros((0, 2)), u=np.zeros((0, 2))
            ),
            "empty",
        ),
    ],
)
def test_validation_errors_name_field_and_value(change, message):
    with pytest.raises(DataError, match=message):
        Dataset.from_arrays(**{**_valid_fields(), **change})


def test_validation_missing_unknown_and_track_dtype():
    f = _valid_fields()
    del f["v_r"]
    with pytest.raises(DataError, match="v_r: required field is missing"):
        Dataset.from_arrays(**f)
    with pytest.raises(DataError, match="speed: unknown field"):
        Dataset.from_arrays(**_valid_fields(), speed=np.ones(4))
    with pytest.raises(DataError, match="track: expected integer ids"):
        Dataset.from_arrays(**_valid_fields(), track=np.array([0, 0.5, 1, 1]))
    ds = Dataset(**{k: jnp.asarray(v) for k, v in _valid_fields().items()}, track=jnp.zeros(4))
    with pytest.raises(DataError, match="track: expected an integer array"):
        D.validate(ds)


def test_validation_contact_needs_radii():
    f = _valid_fields()
    f["x_r"] = np.array([[20.0, 0.0], [0.0, 9.0], [0.0, 0.0], [12.0, 0.0]])
    ds = Dataset.from_arrays(**f)  # no radii: no contact check
    with pytest.raises(
        DataError,
        match=r"x_r: row 1 has ‖x_r‖ = 9 µm < r_a \+ r_u = 10 µm \(s = 0.9; 2 such rows\)",
    ):
        D.validate(ds, 5.0, 5.0)
    with pytest.raises(DataError, match="row 2"):
        D.validate(ds, 5.0, 5.0, contact_tol=0.2)  # zero-length x_r is never accepted
    D.validate(ds.subset([0, 1, 3]), 5.0, 5.0, contact_tol=0.2)
    with pytest.raises(DataError, match="give both"):
        D.validate(ds, 5.0)
    with pytest.raises(DataError, match="radii"):
        D.validate(ds, -1.0, 5.0)


def test_split_by_track_keeps_tracks_whole():
    ds = _rows(80, tracks=True)  # 20 tracks of 4 rows
    train, test = D.split(ds, 0.25, by="track", seed=3)
    tr, te = set(np.asarray(train.track).tolist()), set(np.asarray(test.track).tolist())
    assert tr.isdisjoint(te) and len(train) + len(test) == 80
    assert len(test) == 20  # whole tracks of 4 until ≥ 25 % of 80
    assert D.split(ds, 0.25, by="auto", seed=3)[1].track.tolist() == test.track.tolist()
    with pytest.raises(DataError, match="needs the track field"):
        D.split(_rows(10), 0.2, by="track")
    one = Dataset.from_arrays(**{**_valid_fields(), "track": np.zeros(4, int)})
    with pytest.raises(DataError, match="at least 2 tracks"):
        D.split(one, 0.5, by="track")


def test_split_by_time_blocks_contiguous():
    ds = _rows(100)  # t increasing
    train, test = D.split(ds, 0.2, by="time", seed=1, n_blocks=10)
    assert len(test) == 20 and len(train) == 80
    te = np.round(np.asarray(test.t) / 0.1).astype(int)
    # two blocks of 10 consecutive rows
    blocks = np.split(te, np.flatnonzero(np.diff(te) > 1) + 1)
    assert all(len(b) % 10 == 0 for b in blocks) and sum(map(len, blocks)) == 20
    with pytest.raises(DataError, match="test_fraction"):
        D.split(ds, 1.0)
    with pytest.raises(DataError, match="by expected"):
        D.split(ds, 0.2, by="rows")


def test_relative_distance_avg_planted():
    n = 6
    x_r = np.stack([[10.0, 0], [0, 20.0], [30.0, 0], [0, 40.0], [50.0, 0], [0, 60.0]])
    speed = np.array([1.0, 5.0, 6.0, 7.0, 20.0, 5.5])
    v_u = np.stack([speed, np.zeros(n)], 1)
    ds = Dataset.from_arrays(x_r=x_r, v_u=v_u, v_r=v_u, u=np.ones((n, 2)))
    # paper eq. (desire): mean ‖x_r‖ over rows with speed in [5, 7]
    assert D.relative_distance_avg(ds, (5.0, 7.0)) == pytest.approx((20 + 30 + 40 + 60) / 4)
    with pytest.raises(DataError, match=r"no row has object speed in \[100.0, 200.0\]"):
        D.relative_distance_avg(ds, (100.0, 200.0))
    with pytest.raises(DataError, match="speed_band"):
        D.relative_distance_avg(ds, (7.0, 5.0))


def test_take_rows_on_the_host_equals_the_traced_gather():
    import jax

    x = jnp.arange(12.0).reshape(6, 2)
    idx = np.array([4, 0, 0, 5])
    host = D.take_rows(x, idx)
    traced = jax.jit(lambda a: D.take_rows(a, idx))(x)
    np.testing.assert_array_equal(host, traced)
    np.testing.assert_array_equal(host, np.asarray(x)[idx])
