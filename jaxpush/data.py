"""Training data for the motion model: rows {x_r, v_u, v_r, u}, built from tracks, saved, split.

Notation and units (paper §IV-A, "Each data tuple encompasses relative position, object
velocity, relative velocity, and magnetic field input"):
  x_r   (n, 2)  relative position x_u − x_a at the start of the interval, µm (world frame)
  v_u   (n, 2)  object velocity ẋ_u over the interval, µm/s
  v_r   (n, 2)  relative velocity ẋ_r = ẋ_u − ẋ_a over the interval, µm/s
  u     (n, 2)  rolling command held over the interval, rad/s
optional:
  t     (n,)    time of the start of the interval, s
  x_u   (n, 2)  object position at the start of the interval, µm
  x_a   (n, 2)  robot position at the start of the interval, µm
  track (n,)    integer id of the recording the row came from (used to split by track)

Finite-difference convention (:meth:`Dataset.from_tracks`): frames i → i+1 give one row
with velocity (x[i+1] − x[i]) / (t[i+1] − t[i]), positions taken at frame i (not the
midpoint) and the command u[i] issued after frame i and held until frame i+1. This is the
causal pairing the controller sees: it measures x_r at frame i and chooses u[i].

File formats (same fields, same units; read and written by ``jaxpush.io``):
  NPZ: one array per field name above; optional fields may be absent.
  CSV: a header line, then one row per data row, comma separated. Columns (in this order
       when written; any order and a subset of the optional ones when read):
         t [s], track [int], x_a_x, x_a_y, x_u_x, x_u_y [µm], x_r_x, x_r_y [µm],
         v_u_x, v_u_y, v_r_x, v_r_y [µm/s], u_x, u_y [rad/s]
       Floats are written with 17 significant digits so a round trip is bit-exact.

Bad input to these offline functions raises :class:`DataError` (a ``ValueError``) whose
message names the field, the row and the value.
"""

from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxpush._types import Array, Float, Int
from jaxpush.tree import to_device

__all__ = [
    "CSV_COLUMNS",
    "DataError",
    "Dataset",
    "DropReport",
    "concatenate",
    "from_loaded",
    "nested_subsets",
    "relative_distance_avg",
    "split",
    "take_rows",
    "validate",
]

REQUIRED = ("x_r", "v_u", "v_r", "u")
OPTIONAL = ("t", "x_u", "x_a", "track")
FIELDS = REQUIRED + OPTIONAL
_VECTOR = ("x_r", "v_u", "v_r", "u", "x_u", "x_a")
_UNITS = {
    "x_r": "µm",
    "v_u": "µm/s",
    "v_r": "µm/s",
    "u": "rad/s",
    "t": "s",
    "x_u": "µm",
    "x_a": "µm",
    "track": "",
}
CSV_COLUMNS: tuple[str, ...] = (
    "t",
    "track",
    "x_a_x",
    "x_a_y",
    "x_u_x",
    "x_u_y",
    "x_r_x",
    "x_r_y",
    "v_u_x",
    "v_u_y",
    "v_r_x",
    "v_r_y",
    "u_x",
    "u_y",
)


class DataError(ValueError):
    """Malformed data set; the message names the field and the offending value."""


class DropReport(NamedTuple):
    """Why frame pairs were not turned into rows by :meth:`Dataset.from_tracks`.

    Each of the ``n_frames − 1`` consecutive pairs is either kept or counted under the
    first reason that applies, in this order: ``track_change`` (the two frames belong to
    different tracks), ``invalid`` (either frame flagged invalid, e.g. a lost detection),
    ``nonfinite`` (a position of either frame or the command u[i] is NaN/inf),
    ``nonpositive_dt`` (time did not increase), ``gap`` (Δt > ``max_gap_s``).
    """

    n_frames: int
    kept: int
    track_change: int
    invalid: int
    nonfinite: int
    nonpositive_dt: int
    gap: int
    max_gap_s: float

    @property
    def dropped(self) -> int:
        return self.track_change + self.invalid + self.nonfinite + self.nonpositive_dt + self.gap

    def summary(self) -> str:
        return (
            f"{self.kept} of {max(self.n_frames - 1, 0)} frame pairs kept; dropped: "
            f"{self.track_change} track change, {self.invalid} invalid frame, "
            f"{self.nonfinite} non-finite, {self.nonpositive_dt} non-increasing time, "
            f"{self.gap} gap > {self.max_gap_s:.4g} s"
        )


def take_rows(x: Array, idx: np.ndarray) -> Array:
    """``x[idx]`` along axis 0; on the host for concrete arrays (a device gather would be
    compiled anew for every index count), traced arrays gather in their program."""
    if isinstance(x, jax.core.Tracer):
        return x[idx]
    return to_device(np.asarray(x)[idx])


def _float(x) -> Array:
    return to_device(x, jnp.result_type(float))  # cast on the host


class Dataset(eqx.Module):
    """Rows of (x_r, v_u, v_r, u) plus optional provenance; see the module docstring.

    A plain pytree: it can be passed to jitted functions and indexed with :meth:`subset`.
    Construction does not check anything (so it works under tracing); call
    :func:`validate` on data from outside.
    """

    x_r: Float[Array, "n 2"]
    v_u: Float[Array, "n 2"]
    v_r: Float[Array, "n 2"]
    u: Float[Array, "n 2"]
    t: Float[Array, " n"] | None = None
    x_u: Float[Array, "n 2"] | None = None
    x_a: Float[Array, "n 2"] | None = None
    track: Int[Array, " n"] | None = None

    def __len__(self) -> int:
        return int(self.x_r.shape[0])

    def fields(self) -> dict[str, Array]:
        """The fields that are present, by name."""
        return {k: getattr(self, k) for k in FIELDS if getattr(self, k) is not None}

    def subset(self, idx) -> "Dataset":
        """Rows ``idx`` (integer indices or a boolean mask of length n), in that order."""
        idx = np.asarray(idx)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise DataError(f"subset: mask has shape {idx.shape}, expected ({len(self)},)")
            idx = np.flatnonzero(idx)
        elif idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise DataError(f"subset: expected integer indices or a boolean mask, got {idx.dtype}")
        idx = idx.astype(np.int64).reshape(-1)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise DataError(f"subset: index out of range for {len(self)} rows")
        return Dataset(**{k: take_rows(v, idx) for k, v in self.fields().items()})

    @staticmethod
    def from_arrays(**fields) -> "Dataset":
        """Dataset from array-likes (floats cast to the default float dtype), validated."""
        unknown = sorted(set(fields) - set(FIELDS))
        if unknown:
            raise DataError(f"{unknown[0]}: unknown field (known: {', '.join(FIELDS)})")
        out = {}
        for k, v in fields.items():
            if v is None:
                continue
            if k == "track":
                a = np.asarray(v)
                if a.size and not np.issubdtype(a.dtype, np.integer):
                    if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
                        raise DataError(f"track: expected integer ids, got dtype {a.dtype}")
                out[k] = jnp.asarray(a.astype(np.int32))
            else:
                out[k] = _float(np.asarray(v, dtype=np.float64))
        missing = [k for k in REQUIRED if k not in out]
        if missing:
            raise DataError(f"{missing[0]}: required field is missing")
        return validate(Dataset(**out))

    @staticmethod
    def from_tracks(
        t,
        x_a,
        x_u,
        u,
        valid=None,
        track=None,
        max_gap_s: float | None = None,
    ) -> tuple["Dataset", DropReport]:
        """Rows from position tracks by forward finite differences.

        Frames i → i+1 give one row: x_r = x_u[i] − x_a[i] (at frame i), v = Δx/Δt, command
        u[i] held over the interval, t = t[i]. Pairs are dropped (and counted, see
        :class:`DropReport`) across track changes, invalid or non-finite frames, non-increasing
        time, and gaps Δt > ``max_gap_s`` (default 1.5 × the median Δt of the otherwise usable
        pairs).

        Args:
          t: (F,) frame times, s.
          x_a, x_u: (F, 2) robot and object centres, µm (world frame).
          u: (F, 2) command issued after each frame, rad/s.
          valid: (F,) bool, False where a detection was lost. Default all True.
          track: (F,) int track id. Default one track.
          max_gap_s: longest accepted Δt, s.

        Returns:
          (dataset, report). Raises DataError on malformed input or when no pair survives.
        """
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise DataError(f"t: expected shape (F,), got {t.shape}")
        F = t.shape[0]
        if F < 2:
            raise DataError(f"t: need at least 2 frames to difference, got {F}")
        if not np.all(np.isfinite(t)):
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            raise DataError(f"t: non-finite value {t[i]} at frame {i}")
        arrs = {}
        for name, a in (("x_a", x_a), ("x_u", x_u), ("u", u)):
            a = np.asarray(a, dtype=np.float64)
            if a.shape != (F, 2):
                raise DataError(f"{name}: expected shape ({F}, 2) (F from t), got {a.shape}")
            arrs[name] = a
        if valid is None:
            valid = np.ones(F, bool)
        valid = np.asarray(valid)
        if valid.shape != (F,):
            raise DataError(f"valid: expected shape ({F},), got {valid.shape}")
        valid = valid.astype(bool)
        if track is None:
            track = np.zeros(F, np.int64)
        track = np.asarray(track)
        if track.shape != (F,):
            raise DataError(f"track: expected shape ({F},), got {track.shape}")
        if not np.issubdtype(track.dtype, np.integer):
            if not np.all(np.isfinite(track)) or np.any(track != np.round(track)):
                raise DataError(f"track: expected integer ids, got dtype {track.dtype}")
        track = track.astype(np.int64)

        xa, xu, uu = arrs["x_a"], arrs["x_u"], arrs["u"]
        pos_ok = np.all(np.isfinite(xa), 1) & np.all(np.isfinite(xu), 1)
        u_ok = np.all(np.isfinite(uu), 1)
        dt = t[1:] - t[:-1]
        r_track = track[1:] != track[:-1]
        r_invalid = ~r_track & ~(valid[1:] & valid[:-1])
        rest = ~r_track & ~r_invalid
        r_nonfinite = rest & ~(pos_ok[1:] & pos_ok[:-1] & u_ok[:-1])
        rest &= ~r_nonfinite
        r_dt = rest & ~(dt > 0)
        rest &= ~r_dt
        if max_gap_s is None:
            max_gap_s = 1.5 * float(np.median(dt[rest])) if np.any(rest) else float("inf")
        elif not (max_gap_s > 0):
            raise DataError(f"max_gap_s: expected > 0, got {max_gap_s}")
        r_gap = rest & (dt > max_gap_s)
        keep = rest & ~r_gap
        report = DropReport(
            n_frames=F,
            kept=int(keep.sum()),
            track_change=int(r_track.sum()),
            invalid=int(r_invalid.sum()),
            nonfinite=int(r_nonfinite.sum()),
            nonpositive_dt=int(r_dt.sum()),
            gap=int(r_gap.sum()),
            max_gap_s=float(max_gap_s),
        )
        if report.kept == 0:
            raise DataError(f"from_tracks: no usable frame pairs ({report.summary()})")
        i = np.flatnonzero(keep)
        d = dt[i][:, None]
        x_r = xu - xa
        ds = Dataset(
            x_r=_float(x_r[i]),
            v_u=_float((xu[i + 1] - xu[i]) / d),
            v_r=_float((x_r[i + 1] - x_r[i]) / d),
            u=_float(uu[i]),
            t=_float(t[i]),
            x_u=_float(xu[i]),
            x_a=_float(xa[i]),
            track=to_device(track[i], np.int32),
        )
        return ds, report


def _first_bad(a: np.ndarray) -> int:
    bad = ~np.isfinite(a)
    if bad.ndim > 1:
        bad = bad.any(axis=tuple(range(1, bad.ndim)))
    return int(np.flatnonzero(bad)[0])


def validate(
    ds: Dataset,
    r_a: float | None = None,
    r_u: float | None = None,
    contact_tol: float = 0.0,
) -> Dataset:
    """Check shapes, lengths, finiteness and (given the radii) that no row overlaps.

    Args:
      ds: the data set.
      r_a, r_u: robot and object radii, µm. When both are given, every row must have
        s = ‖x_r‖/(r_a + r_u) ≥ 1 − contact_tol (bodies cannot interpenetrate; such rows
        are detection errors).
      contact_tol: accepted relative overlap, dimensionless.

    Returns:
      ``ds`` unchanged. Raises DataError naming the field, row and value.
    """
    if not isinstance(ds, Dataset):
        raise DataError(f"expected a Dataset, got {type(ds).__name__}")
    for k in REQUIRED:
        if getattr(ds, k) is None:
            raise DataError(f"{k}: required field is missing")
    x_r = np.asarray(ds.x_r)
    if x_r.ndim != 2 or x_r.shape[1] != 2:
        raise DataError(f"x_r: expected shape (n, 2), got {x_r.shape}")
    n = x_r.shape[0]
    if n == 0:
        raise DataError("dataset is empty (0 rows)")
    for k, v in ds.fields().items():
        a = np.asarray(v)
        want = (n, 2) if k in _VECTOR else (n,)
        if a.ndim >= 1 and a.shape[0] != n and a.shape[1:] == want[1:]:
            raise DataError(f"{k}: has {a.shape[0]} rows, expected {n} (the length of x_r)")
        if a.shape != want:
            raise DataError(f"{k}: expected shape {want} (n = {n} from x_r), got {a.shape}")
        if k == "track":
            if not np.issubdtype(a.dtype, np.integer):
                raise DataError(f"track: expected an integer array, got dtype {a.dtype}")
            continue
        if not np.issubdtype(a.dtype, np.floating):
            raise DataError(f"{k}: expected a float array, got dtype {a.dtype}")
        if not np.all(np.isfinite(a)):
            i = _first_bad(a)
            raise DataError(
                f"{k}: non-finite value {a[i].tolist()} at row {i} (of {n}); unit {_UNITS[k]}"
            )
    if (r_a is None) != (r_u is None):
        raise DataError("validate: give both r_a and r_u, or neither")
    if r_a is not None:
        if not (r_a > 0) or not (r_u > 0):
            raise DataError(f"radii: expected r_a, r_u > 0 µm, got r_a={r_a}, r_u={r_u}")
        dist = np.sqrt(np.sum(x_r.astype(np.float64) ** 2, axis=1))
        s = dist / (r_a + r_u)
        bad = s < 1.0 - contact_tol
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise DataError(
                f"x_r: row {i} has ‖x_r‖ = {dist[i]:.4g} µm < r_a + r_u = {r_a + r_u:.4g} µm "
                f"(s = {s[i]:.4g}; {int(bad.sum())} such rows): the bodies would overlap, "
                "check the detections or the radii"
            )
    return ds


def concatenate(datasets: Sequence[Dataset], offset_tracks: bool = True) -> Dataset:
    """Rows of all data sets in order.

    All must carry the same optional fields. With ``offset_tracks`` the track ids of each
    data set are shifted past those of the previous ones, so recordings stay distinct.
    """
    datasets = list(datasets)
    if not datasets:
        raise DataError("concatenate: no data sets given")
    present = set(datasets[0].fields())
    for j, d in enumerate(datasets[1:], 1):
        other = set(d.fields())
        if other != present:
            k = sorted(other ^ present)[0]
            raise DataError(
                f"{k}: present in {'data set ' + str(j) if k in other else 'data set 0'} "
                "but not in all data sets being concatenated"
            )
    out = {}
    for k in FIELDS:
        if k not in present:
            continue
        parts = [getattr(d, k) for d in datasets]
        if k == "track" and offset_tracks:
            shifted, base = [], 0
            for p in parts:
                p = jnp.asarray(p)
                shifted.append(p - (p.min() if p.size else 0) + base)
                base = int(shifted[-1].max()) + 1 if p.size else base
            parts = shifted
        out[k] = jnp.concatenate(parts, axis=0)
    return Dataset(**out)


def _check_fraction(test_fraction: float) -> None:
    if not (0.0 < test_fraction < 1.0):
        raise DataError(f"test_fraction: expected 0 < value < 1, got {test_fraction}")


def split(
    ds: Dataset,
    test_fraction: float = 0.2,
    by: str = "auto",
    seed: int = 0,
    n_blocks: int = 10,
) -> tuple[Dataset, Dataset]:
    """Train/test split by whole tracks or by contiguous time blocks, never by single rows.

    Neighbouring frames share noise and state, so a random row split leaks the test set
    into the training set.

    Args:
      ds: data set.
      test_fraction: target share of rows in the test set.
      by: "track" (whole tracks drawn at random until the fraction is reached), "time"
        (the rows, ordered by t when present, cut into ``n_blocks`` contiguous blocks and
        round(test_fraction · n_blocks) blocks drawn at random), or "auto" (track when the
        data has at least 5 tracks, else time).
      seed: seed of the draw.
      n_blocks: number of time blocks.

    Returns:
      (train, test), each keeping the original row order.
    """
    _check_fraction(test_fraction)
    n = len(ds)
    if n < 2:
        raise DataError(f"split: need at least 2 rows, got {n}")
    rng = np.random.default_rng(seed)
    if by == "auto":
        ntr = 0 if ds.track is None else len(np.unique(np.asarray(ds.track)))
        by = "track" if ntr >= 5 else "time"
    if by == "track":
        if ds.track is None:
            raise DataError("split: by='track' needs the track field; use by='time'")
        track = np.asarray(ds.track)
        ids = np.unique(track)
        if len(ids) < 2:
            raise DataError(f"split: by='track' needs at least 2 tracks, got {len(ids)}")
        counts = {int(i): int(np.sum(track == i)) for i in ids}
        order = rng.permutation(ids)
        test_ids, m = [], 0
        for i in order[:-1]:
            if m >= test_fraction * n:
                break
            test_ids.append(int(i))
            m += counts[int(i)]
        mask = np.isin(track, test_ids)
    elif by == "time":
        if n_blocks < 2:
            raise DataError(f"n_blocks: expected >= 2, got {n_blocks}")
        nb = min(n_blocks, n)
        order = np.argsort(np.asarray(ds.t), kind="stable") if ds.t is not None else np.arange(n)
        blocks = np.array_split(order, nb)
        k = int(np.clip(round(test_fraction * nb), 1, nb - 1))
        chosen = rng.choice(nb, size=k, replace=False)
        mask = np.zeros(n, bool)
        for b in chosen:
            mask[blocks[b]] = True
    else:
        raise DataError(f"split: by expected 'auto', 'track' or 'time', got {by!r}")
    return ds.subset(~mask), ds.subset(mask)


def nested_subsets(train: Dataset, sizes, block_rows: int, seed: int) -> list[np.ndarray]:
    """Row indices of nested training subsets, one per size (clipped to the pool).

    Blocks are ``block_rows`` consecutive rows of one track (rows in time order), drawn in
    a random order fixed by ``seed``; subset n is the first n rows of that order.
    """
    n = len(train)
    track = np.zeros(n, int) if train.track is None else np.asarray(train.track)
    t = np.arange(n, dtype=float) if train.t is None else np.asarray(train.t, float)
    order = np.lexsort((t, track))
    blocks = []
    for tr in np.unique(track[order]):
        rows = order[track[order] == tr]
        blocks += [rows[i : i + block_rows] for i in range(0, len(rows), block_rows)]
    perm = np.random.default_rng(seed).permutation(len(blocks))
    flat = np.concatenate([blocks[b] for b in perm])
    return [np.sort(flat[: min(s, n)]) for s in sizes]


def relative_distance_avg(ds: Dataset, speed_band: tuple[float, float]) -> float:
    """x_r^avg of paper eq. (desire): mean ‖x_r‖ (µm) over rows with lo ≤ ‖v_u‖ ≤ hi (µm/s)."""
    lo, hi = (float(b) for b in speed_band)
    if not (0.0 <= lo <= hi):
        raise DataError(f"speed_band: expected 0 <= lo <= hi µm/s, got ({lo}, {hi})")
    speed = np.linalg.norm(np.asarray(ds.v_u, dtype=np.float64), axis=1)
    sel = (speed >= lo) & (speed <= hi)
    if not np.any(sel):
        raise DataError(
            f"speed_band: no row has object speed in [{lo}, {hi}] µm/s "
            f"(data speeds span [{speed.min():.4g}, {speed.max():.4g}] µm/s)"
        )
    dist = np.linalg.norm(np.asarray(ds.x_r, dtype=np.float64)[sel], axis=1)
    return float(dist.mean())


# ---------------------------------------------------------------------------- file I/O


def from_loaded(arrays: dict[str, np.ndarray], source: str) -> Dataset:
    """A validated Dataset from named NumPy arrays read from ``source`` (a file name, for
    the messages)."""
    out = {}
    for k, a in arrays.items():
        if k == "track":
            if a.size and not np.issubdtype(a.dtype, np.integer):
                if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
                    raise DataError(f"{source}: track: expected integer ids")
            out[k] = jnp.asarray(a.astype(np.int32))
        else:
            if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                raise DataError(f"{source}: {k}: expected numbers, got dtype {a.dtype}")
            out[k] = _float(a)
    for k in REQUIRED:
        if k not in out:
            raise DataError(f"{source}: {k}: required field is missing")
    try:
        return validate(Dataset(**out))
    except DataError as e:
        raise DataError(f"{source}: {e}") from None
