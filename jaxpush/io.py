"""Files: every format jaxpush writes or reads, and the one way it writes them.

Writes are atomic: the bytes go to a fresh temporary file in the destination folder
(``tempfile.mkstemp``: a unique name, created exclusively, so a symlink planted at a fixed
``*.tmp`` name is never followed), are flushed and fsync'd, then renamed over the
destination, and the folder is fsync'd. A reader therefore sees the old file or the new
one, never half of one, even after a crash or a power loss.

JSON is strict: NaN and ±inf are written as ``null`` (JSON has no such numbers), NumPy and
JAX scalars and arrays become numbers and lists. Reading a malformed, empty or truncated
file raises :class:`FileFormatError` naming the file.

Output folders (:func:`prepare_output_dir`, :func:`staged_output`): a run writes into a
fresh folder or into an empty one; an existing non-empty folder is refused unless ``force``
is given. A staged run writes into a sibling ``<out>.partial`` folder that replaces
``<out>`` only when the run succeeds (a folder rename), so a failed run leaves the old
folder untouched and a rerun never mixes its files with an older run's.

Formats defined here: JSON (:func:`write_json`, :func:`read_json`), text
(:func:`write_text`), ``key: value`` lines such as Linux's ``/proc/cpuinfo``
(:func:`read_key_values`), JSON lines (:func:`json_line`), bytes (:func:`atomic_write`),
data sets as NPZ or CSV (:func:`save_dataset`, :func:`load_dataset`; the schema is in
``jaxpush.data``), measured speed-vs-frequency curves as CSV (:func:`load_speed_curve`),
model files (:func:`save_model`, :func:`load_model`: a one-line JSON header, then the
equinox-serialized leaves, nothing after them), resolved configs as TOML
(:func:`save_config`) and the folder of traced programs that ``jaxpush.program_cache`` keeps
(:class:`ProgramFolder`: the bytes are that module's).
"""

import contextlib
import csv
import dataclasses
import functools
import hashlib
import io as _bytes_io
import json
import math
import os
import shutil
import tempfile
import warnings
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxpush import config as C
from jaxpush import model as M
from jaxpush.data import CSV_COLUMNS, FIELDS, DataError, Dataset, from_loaded

__all__ = [
    "SPEED_CURVE_COLUMNS",
    "FileFormatError",
    "OutputDirError",
    "atomic_write",
    "check_output_dir",
    "check_output_file",
    "git_commit",
    "json_line",
    "jsonable",
    "load_config",
    "load_dataset",
    "load_model",
    "load_speed_curve",
    "prepare_output_dir",
    "read_gray_image",
    "read_json",
    "read_key_values",
    "read_model_header",
    "save_config",
    "save_dataset",
    "save_figure",
    "save_model",
    "staged_output",
    "write_json",
    "write_text",
]


class FileFormatError(ValueError):
    """A file exists but does not hold what it should; the message names the file."""


class OutputDirError(ValueError):
    """An output folder or file cannot be used (a file where a folder should be, an earlier
    run's outputs without ``force``, no permission); the message names ``--out``."""


def jsonable(x: Any) -> Any:
    """Nested Python / NumPy / JAX values → JSON types; non-finite floats become None."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        if hasattr(x, "_asdict"):  # a NamedTuple: its fields by name
            return jsonable(x._asdict())
        return [jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "shape") and getattr(x, "shape", None) != ():
        return [jsonable(v) for v in np.asarray(x).tolist()]
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, bool | int | str) or x is None:
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    raise TypeError(f"cannot write {type(x).__name__} to JSON: {x!r}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some file systems do not open folders
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (module docstring); creates parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)
    return path


@functools.lru_cache(maxsize=4)
def package_source_digest(root: Path | None = None) -> bytes:
    """SHA-256 over the path and bytes of every module of the package folder ``root``
    (default: this jaxpush)."""
    root = Path(__file__).resolve().parent if root is None else Path(root)
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.digest()


class ProgramFolder:
    """``jaxpush.program_cache``'s store on disk: one ``<key>.program`` file per traced
    program in ``folder`` (created on the first write, written atomically), keyed on the
    source of this jaxpush (:func:`package_source_digest`). Delete the folder to clear it."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.code_digest = package_source_digest()

    def get(self, key: str) -> bytes | None:
        try:
            return (self.folder / f"{key}.program").read_bytes()
        except OSError:
            return None

    def put(self, key: str, blob: bytes) -> None:
        atomic_write(self.folder / f"{key}.program", blob)


def write_text(path: str | Path, text: str) -> Path:
    """UTF-8 text, atomically."""
    return atomic_write(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Strict JSON (non-finite numbers as null), atomically, with a final newline."""
    text = json.dumps(jsonable(obj), indent=indent, allow_nan=False)
    return write_text(path, text + "\n")


def json_line(record: Mapping[str, Any]) -> str:
    """One strict JSON-lines record (compact, non-finite numbers as null, newline)."""
    return json.dumps(jsonable(record), separators=(",", ":"), allow_nan=False) + "\n"


def read_json(path: str | Path) -> Any:
    """Parse a JSON file; a missing, empty, truncated or malformed file is a
    :class:`FileFormatError` naming it (``FileNotFoundError`` for a missing one)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        raise FileFormatError(f"{path}: empty file (expected JSON)")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise FileFormatError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from e


def read_key_values(path: str | Path, sep: str = ":") -> dict[str, str]:
    """The ``key<sep> value`` lines of a text file (``/proc/cpuinfo``, ``/proc/meminfo``) as
    {key: value}, both stripped; the first occurrence of a key wins, other lines are skipped.
    An unreadable file raises ``OSError``."""
    out: dict[str, str] = {}
    for line in Path(path).read_text(encoding="utf-8", errors="replace").splitlines():
        key, found, value = line.partition(sep)
        if found and key.strip():
            out.setdefault(key.strip(), value.strip())
    return out


def _check_creatable(folder: Path, label: str) -> None:
    """OutputDirError unless ``folder`` is, or can be created as, a folder we may write in:
    its nearest existing ancestor must be a writable folder."""
    a = folder
    while not a.exists() and a != a.parent:
        a = a.parent
    if not a.is_dir():
        raise OutputDirError(f"--out {label!r}: {str(a)!r} is a file, expected a folder")
    if not os.access(a, os.W_OK | os.X_OK):
        raise OutputDirError(f"--out {label!r}: no permission to write in {str(a)!r}")


def check_output_dir(path: str | Path, force: bool = False) -> Path:
    """Check, before any work and without creating anything, that the folder ``path`` can
    take a run's outputs: not a file, empty or absent (or ``force``), and creatable in a
    folder we may write in. Raises :class:`OutputDirError` naming ``--out``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputDirError(f"--out {str(path)!r}: is a file, expected a folder")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise OutputDirError(
            f"--out {str(path)!r}: folder is not empty (it holds an earlier run); "
            "choose a new folder or pass --force"
        )
    _check_creatable(path, str(path))
    return path


def check_output_file(path: str | Path, force: bool = False, suffixes: tuple = ()) -> Path:
    """Check, before any work, that the file ``path`` can be written: one of ``suffixes``
    (when given), not a folder, absent (or ``force``), in a folder we may write in."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputDirError(f"--out {str(path)!r}: expected a {' or '.join(suffixes)} file name")
    if path.is_dir():
        raise OutputDirError(f"--out {str(path)!r}: is a folder, expected a file")
    if path.exists() and not force:
        raise OutputDirError(f"--out {str(path)!r}: file exists; pass --force to replace it")
    _check_creatable(path.parent, str(path))
    return path


def prepare_output_dir(path: str | Path, force: bool = False) -> Path:
    """Check (before any work) that ``path`` can take a run's outputs, and create it.

    Refuses a path that is a file, and a non-empty folder unless ``force`` (then the files
    of the new run replace those of the same name; nothing else is deleted).
    """
    path = check_output_dir(path, force)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputDirError(f"--out {str(path)!r}: cannot create the folder ({e})") from e
    return path


@contextlib.contextmanager
def staged_output(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield a fresh staging folder for a run's outputs; on success it becomes ``path``.

    ``path`` is checked first (:func:`check_output_dir`: a file or a non-empty folder
    without ``force`` is refused before any work). On an exception the staging folder is
    removed and ``path`` is left as it was.
    """
    path = check_output_dir(path, force)
    _check_creatable(path.parent, str(path))  # the staging folder and the rename live there
    stage = path.with_name(path.name + ".partial")
    try:
        if stage.exists():
            shutil.rmtree(stage)  # the remains of an interrupted run
        stage.mkdir(parents=True)
    except OSError as e:
        raise OutputDirError(f"--out {str(path)!r}: cannot create {stage} ({e})") from e
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    old = path.with_name(path.name + ".replaced")
    if path.exists():
        if old.exists():
            shutil.rmtree(old)
        os.replace(path, old)
    os.replace(stage, path)
    _fsync_dir(path.parent)
    if old.exists():
        shutil.rmtree(old, ignore_errors=True)


def load_config(path: str | Path, cls, overrides=()):
    """A TOML config file into the dataclass ``cls``, dotted overrides applied first."""
    path = Path(path)
    if not path.is_file():
        raise C.ConfigError(f"config file {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise C.ConfigError(f"{path}: not a text file ({e.reason})") from None
    return C.loads(text, cls, overrides, source=str(path))


def read_gray_image(path: str | Path, field: str = "map.image"):
    """An image file as a 2-D uint8 grayscale array (OpenCV's formats); ``field`` names the
    config key in the error messages."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{field}: file {str(path)!r} does not exist")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileFormatError(f"{field}: {str(path)!r} is not an image OpenCV can read")
    return img


def git_commit() -> str:
    """The commit of the source tree jaxpush runs from ("unknown" outside a git checkout),
    with "+dirty" when tracked files differ from it: the provenance every result records."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        if rev.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """A matplotlib figure as an image (format from the suffix), atomically."""
    path = Path(path)
    buf = _bytes_io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=dpi, bbox_inches="tight")
    return atomic_write(path, buf.getvalue())


def save_config(obj: Any, path: str | Path) -> Path:
    """A config dataclass as TOML (``config.dumps``), atomically."""
    return write_text(path, C.dumps(obj))


# ---------------------------------------------------------------------------- data sets


def _npz_bytes(ds: Dataset) -> bytes:
    buf = _bytes_io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in ds.fields().items()})
    return buf.getvalue()


def _csv_bytes(ds: Dataset) -> bytes:
    fields = ds.fields()
    cols, fmts, data = [], [], []
    for c in CSV_COLUMNS:
        if c in ("t", "track"):
            name, j = c, None
        else:
            name, j = c[:-2], "xy".index(c[-1])
        if name not in fields:
            continue
        a = np.asarray(fields[name])
        cols.append(c)
        if c == "track":
            data.append(a.astype(np.float64))
            fmts.append("%d")
        else:
            data.append((a if j is None else a[:, j]).astype(np.float64))
            fmts.append("%.17g")
    buf = _bytes_io.StringIO()
    np.savetxt(
        buf, np.stack(data, axis=1), fmt=fmts, delimiter=",", header=",".join(cols), comments=""
    )
    return buf.getvalue().encode()


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv"):
        raise DataError(f"data file {str(path)!r}: expected suffix .npz or .csv")
    return suffix


def save_dataset(ds: Dataset, path: str | Path) -> Path:
    """Write a data set as NPZ or CSV (by the suffix), atomically; CSV floats carry 17
    significant digits so a round trip is bit-exact."""
    path = Path(path)
    return atomic_write(path, _npz_bytes(ds) if _suffix(path) == ".npz" else _csv_bytes(ds))


def _load_npz(path: Path) -> Dataset:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise DataError(f"{path}: not a readable NPZ file ({type(e).__name__}: {e})") from None
    unknown = sorted(set(arrays) - set(FIELDS))
    if unknown:
        raise DataError(f"{path}: {unknown[0]}: unknown array (known: {', '.join(FIELDS)})")
    return from_loaded(arrays, str(path))


def _load_csv(path: Path) -> Dataset:
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline().strip()
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not a text CSV file ({e.reason})") from None
    cols = [c.strip() for c in header.split(",")] if header else []
    unknown = [c for c in cols if c not in CSV_COLUMNS]
    if unknown:
        raise DataError(f"{path}: unknown column {unknown[0]!r} (known: {', '.join(CSV_COLUMNS)})")
    if len(set(cols)) != len(cols):
        raise DataError(f"{path}: duplicate column in header {header!r}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": checked below
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    except ValueError as e:
        raise DataError(f"{path}: cannot parse numbers: {e}") from None
    if table.size == 0:
        raise DataError(f"{path}: dataset is empty (0 rows)")
    if table.shape[1] != len(cols):
        raise DataError(f"{path}: rows have {table.shape[1]} columns, header has {len(cols)}")
    col = {c: table[:, i] for i, c in enumerate(cols)}
    arrays = {}
    for name in FIELDS:
        if name in ("t", "track"):
            if name in col:
                arrays[name] = col[name]
            continue
        xs, ys = f"{name}_x", f"{name}_y"
        if (xs in col) != (ys in col):
            raise DataError(f"{path}: {name}: need both columns {xs} and {ys}")
        if xs in col:
            arrays[name] = np.stack([col[xs], col[ys]], axis=1)
    return from_loaded(arrays, str(path))


def load_dataset(path: str | Path) -> Dataset:
    """Read an NPZ or CSV data set (by the suffix), validated (``data.validate``). A missing
    file is a FileNotFoundError; a corrupt, truncated or malformed one a DataError naming it."""
    path = Path(path)
    suffix = _suffix(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file {str(path)!r} does not exist")
    return _load_npz(path) if suffix == ".npz" else _load_csv(path)


# ---------------------------------------------------------------------------- speed curves

SPEED_CURVE_COLUMNS = ("freq_hz", "speed_um_s")


def load_speed_curve(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A measured speed-vs-frequency curve of the lone robot (``jaxpush calibrate-rolling``):
    a CSV file with a header naming the columns ``freq_hz`` (field rotation frequency, Hz,
    > 0) and ``speed_um_s`` (the robot's speed, µm/s, >= 0), in any order; other columns
    are ignored, blank lines skipped. One row per robot and frequency (a repeated frequency:
    several robots). Returns ``(freq_hz, speed_um_s)`` as float64 arrays.

    A missing file is a FileNotFoundError; anything else wrong is a FileFormatError naming
    the file, the line and column, and the value.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise FileFormatError(f"{path}: not a text CSV file ({e.reason})") from None
    rows = csv.reader(_bytes_io.StringIO(text))
    header = None
    for line in rows:
        if any(c.strip() for c in line):
            header = [c.strip() for c in line]
            break
    want = ", ".join(SPEED_CURVE_COLUMNS)
    if header is None:
        raise FileFormatError(f"{path}: empty file (expected a header line {want})")
    where = f"{path}: line {rows.line_num}"
    for c in SPEED_CURVE_COLUMNS:
        if c not in header:
            raise FileFormatError(
                f"{where}: missing column {c!r} in the header {','.join(header)!r} "
                f"(expected the columns {want})"
            )
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise FileFormatError(f"{where}: duplicate column {dup[0]!r} in the header")
    idx = {c: header.index(c) for c in SPEED_CURVE_COLUMNS}
    values: dict[str, list[float]] = {c: [] for c in SPEED_CURVE_COLUMNS}
    for line in rows:
        if not any(c.strip() for c in line):
            continue
        where = f"{path}: line {rows.line_num}"
        if len(line) != len(header):
            raise FileFormatError(
                f"{where}: {len(line)} fields, the header has {len(header)} ({','.join(header)})"
            )
        for c, i in idx.items():
            raw = line[i].strip()
            try:
                v = float(raw)
            except ValueError:
                raise FileFormatError(f"{where}, column {c}: not a number: {raw!r}") from None
            if not math.isfinite(v):
                raise FileFormatError(f"{where}, column {c}: not a finite number: {raw!r}")
            values[c].append(v)
        f, u = values["freq_hz"][-1], values["speed_um_s"][-1]
        if not f > 0:
            raise FileFormatError(
                f"{where}, column freq_hz: expected a frequency > 0 Hz, got {f!r}"
            )
        if not u >= 0:
            raise FileFormatError(
                f"{where}, column speed_um_s: expected a speed >= 0 µm/s, got {u!r}"
            )
    if not values["freq_hz"]:
        raise FileFormatError(f"{path}: no data rows after the header (expected {want})")
    return (
        np.asarray(values["freq_hz"], np.float64),
        np.asarray(values["speed_um_s"], np.float64),
    )


# ---------------------------------------------------------------------------- model files


def save_model(path: str | Path, model: M.AbstractModel, meta: dict | None = None) -> Path:
    """Write ``model`` as a JSON header line plus equinox-serialized leaves, atomically."""
    header = M.model_header(model)
    if meta is not None:
        header["meta"] = jsonable(meta)
    buf = _bytes_io.BytesIO()
    buf.write(json.dumps(header, allow_nan=False).encode() + b"\n")
    eqx.tree_serialise_leaves(buf, model)
    return atomic_write(path, buf.getvalue())


def read_model_header(path: str | Path) -> dict[str, Any]:
    """The JSON header of a model file (FileFormatError when it is not one)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    with open(path, "rb") as f:
        line = f.readline(1 << 20)
    try:
        header = json.loads(line)
    except ValueError:
        header = None
    if not isinstance(header, dict) or header.get("format") != M.FORMAT:
        raise FileFormatError(f"{path}: not a jaxpush model file (bad header)")
    return header


def load_model(path: str | Path) -> M.AbstractModel:
    """Read a model written by :func:`save_model`; the leaves come back bit-exactly. A file
    that is truncated, has trailing bytes, or whose header does not match its leaves is a
    FileFormatError naming it."""
    path = Path(path)
    header = read_model_header(path)
    if header.get("version") != M.VERSION:
        raise FileFormatError(f"{path}: unsupported model file version {header.get('version')!r}")
    fields = {f.name for f in dataclasses.fields(M.ModelConfig)}
    try:
        cfg = M.ModelConfig(**{k: v for k, v in header.items() if k in fields})
        like = M.skeleton(cfg, jnp.dtype(header["dtype"]))
    except (C.ConfigError, KeyError, TypeError, ValueError) as e:
        raise FileFormatError(f"{path}: bad model header ({e})") from None
    with open(path, "rb") as f:
        f.readline(1 << 20)
        try:
            model = eqx.tree_deserialise_leaves(f, like)
        except Exception as e:  # numpy/equinox raise several types on truncated data
            raise FileFormatError(f"{path}: truncated or corrupt model leaves ({e})") from None
        if f.read(1):
            raise FileFormatError(f"{path}: trailing bytes after the model's leaves")
    return model
