"""Parameter sweeps: closed-loop episodes batched into one jitted, device-sharded program.

A sweep is a base configuration, a grid (axes ``KEY = [v1, v2, …]``, cartesian product
of the axes, first axis slowest) and S seeds. Every (grid point, seed) pair is one
closed-loop *episode* (:class:`Episode`: controller, plant parameters, camera parameters,
references, initial positions, PRNG key) of ``jaxpush.sim.rollout``.

Groups. Episodes whose pytrees share structure, static fields and leaf shapes form a
*group* and run as ONE compiled program ``jit(shard_map(vmap(episode)))`` over a flat
batch axis. Axes that only change array values — seeds; controller gains ``alpha``,
``lam``, ``tau1``, ``tau2``; plant parameters ``temperature_k``, ``field_mt``, heights;
camera ``noise_px``, ``dropout`` — stay inside one group. Axes that change shapes or
static structure — neuron count, trajectory length (circle radius, speed), plant kind or
sub-steps, camera latency — split groups, which run one after another (a compile each).
The split is read off the episodes' pytrees (:func:`signature`), not off a list of keys.

Leaves that are equal across a whole group (the references when only gains vary, the
plant parameters when no plant axis is swept) are passed once, unbatched; unbatched plant
parameters are prepared (quasi-static tables) once, outside the program.

Metrics per episode: the :class:`jaxpush.episode.TrackingMetrics` (time error mean/max,
completion, final error, path error, contact, min s, constraint shares), folded over the
periods inside the program: memory ∝ episodes, independent of T.

Devices. The batch axis is laid over a 1-D :class:`jax.sharding.Mesh` (axis ``"batch"``)
of all ``jax.devices()``, padded to a multiple of the device count; ``shard_map`` runs
each device's slice with no communication. On a CPU host,
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` in the environment *before* jax
is first imported gives N devices (nothing here sets it).

Several machines (not tested here: one host only). Start the same command on every
host with::

    JAX_COORDINATOR_ADDRESS=host0:8476 JAX_NUM_PROCESSES=4 JAX_PROCESS_ID=<0..3> \\
        jaxpush sweep configs/sweep.toml --grid control.lam=1,2,5 --seeds 256

:func:`initialize_distributed` (called first by the CLI) then runs
``jax.distributed.initialize(coordinator, num_processes, process_id)``; on SLURM or Open
MPI clusters setting only ``JAX_DISTRIBUTED=1`` lets JAX detect them. ``jax.devices()``
then lists every host's devices and the mesh spans them all. Every process builds the same
inputs (everything is deterministic in the seeds), places its shards with
``jax.make_array_from_callback``, and gathers the results with
``multihost_utils.process_allgather``; only process 0 writes files. The output directory
must be on a file system all hosts see: every process must find the same finished points,
or the processes would launch different programs and wait on each other forever.

Resume. A :class:`Store` in the output directory keeps one JSON record per finished grid
point, named by the SHA-256 of the point's resolved configuration (and seeds), and
``manifest.json`` listing them. Chunks are whole grid points; each chunk's records are
written as soon as it completes, and a rerun skips the points on record (a corrupt record
is recomputed, and named on stderr).

Units: µm, s (metrics in µm; min s is the normalized distance).
"""

import dataclasses
import hashlib
import itertools
import json
import os
import sys
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxpush import compiling, io, tree
from jaxpush import config as C
from jaxpush.config import ConfigError
from jaxpush.episode import TrackingEpisode as Episode
from jaxpush.episode import prepare as prepare_plant
from jaxpush.episode import run as run_episode
from jaxpush.progress import progress_bar
from jaxpush.sim.plant import AbstractPlant, PlantParams

__all__ = [
    "Axis",
    "Episode",
    "Layout",
    "Runner",
    "Store",
    "Task",
    "grid_points",
    "initialize_distributed",
    "parse_axis",
    "point_key",
    "resolve",
    "run_tasks",
    "signature",
]

_VERSION = 2  # bump when the meaning of a stored record changes


# ----------------------------------------------------------------------------------------
# Grid.


class Axis(NamedTuple):
    """One grid axis: a dotted config key and its values (TOML scalars)."""

    key: str
    values: tuple


def _scalar(text: str, key: str):
    text = text.strip()
    if not text:
        raise ConfigError(f"--grid {key}: empty value")
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string value (e.g. plant.kind=full,quasi_static)


def parse_axis(text: str) -> Axis:
    """``"control.lam=1,2,5"`` → ``Axis("control.lam", (1, 2, 5))``."""
    if "=" not in text:
        raise ConfigError(f"--grid {text!r}: expected KEY=V1,V2,…, e.g. control.lam=1,2,5")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")) or "." not in key:
        raise ConfigError(f"--grid {text!r}: expected a dotted key such as control.lam")
    values = tuple(_scalar(v, key) for v in raw.split(","))
    if len(set(map(repr, values))) != len(values):
        raise ConfigError(f"--grid {key}: repeated values in {raw!r}")
    return Axis(key, values)


def grid_points(axes: Sequence[Axis]) -> list[dict[str, Any]]:
    """Cartesian product of the axes, first axis slowest: one {key: value} per point."""
    keys = [a.key for a in axes]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--grid: an axis is given twice in {keys}")
    return [
        dict(zip(keys, vals, strict=True)) for vals in itertools.product(*(a.values for a in axes))
    ]


def resolve(cfg, point: Mapping[str, Any]):
    """The config dataclass ``cfg`` with the point's dotted keys set, type-checked and
    validated (``ConfigError`` names the key and the value)."""
    data = C.apply_overrides(C.to_dict(cfg), [])
    for key, value in point.items():
        node = data
        parts = key.split(".")
        for k in parts[:-1]:
            nxt = node.setdefault(k, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{key}: {k} is a value, not a table")
            node = nxt
        node[parts[-1]] = value
    try:
        return C.from_dict(type(cfg), data)
    except ConfigError as e:
        raise ConfigError(f"grid point {dict(point)}: {e}") from e


def point_key(cfg, extra: Mapping[str, Any] | None = None) -> str:
    """SHA-256 (hex) of a resolved config's TOML plus ``extra`` (seeds, record mode…)."""
    blob = json.dumps(
        {"v": _VERSION, "config": C.dumps(cfg), "extra": dict(extra or {})},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


# ----------------------------------------------------------------------------------------
# Episodes (jaxpush.episode.TrackingEpisode; raw uint32 keys so they stack and shard).


def _raw_key(key) -> np.ndarray:
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jr.key_data(key)
    return np.asarray(key, np.uint32)


def _normalize(e: Episode) -> Episode:
    return e._replace(key=_raw_key(e.key))


def signature(plant: AbstractPlant, e: Episode):
    """What fixes the compiled program: the plant, the episode's tree structure with its
    static fields, and every array leaf's shape and dtype."""
    e = _normalize(e)
    leaves, treedef = jax.tree_util.tree_flatten(e)
    arr = tuple(
        (tuple(np.shape(x)), str(np.asarray(x).dtype)) if eqx.is_array(x) else ("static", x)
        for x in leaves
    )
    return plant, treedef, arr


# ----------------------------------------------------------------------------------------
# Distributed set-up.


def initialize_distributed() -> bool:
    """Join a multi-host run described by the environment (module docstring); returns
    whether ``jax.distributed.initialize`` was called. Call before any JAX computation."""
    n = os.environ.get("JAX_NUM_PROCESSES")
    if n is not None and int(n) > 1:
        addr = os.environ.get("JAX_COORDINATOR_ADDRESS")
        pid = os.environ.get("JAX_PROCESS_ID")
        if not addr or pid is None:
            raise ConfigError(
                "JAX_NUM_PROCESSES > 1 needs JAX_COORDINATOR_ADDRESS (host:port) and "
                f"JAX_PROCESS_ID; got {addr!r}, {pid!r}"
            )
        jax.distributed.initialize(addr, int(n), int(pid))
        return True
    if os.environ.get("JAX_DISTRIBUTED") == "1":
        jax.distributed.initialize()  # cluster auto-detection (SLURM, Open MPI, …)
        return True
    return False


# ----------------------------------------------------------------------------------------
# The runner.


class Layout(NamedTuple):
    """How a group's episodes enter its program: ``prepare`` the shared plant parameters
    outside; the episode ``treedef``; per leaf, whether it is ``batched`` (else shared)."""

    prepare: bool
    treedef: Any
    batched: tuple[bool, ...]


class Runner:
    """Handle: a device mesh and the compiled programs of a sweep (one per group).

    Attributes:
      mesh: 1-D mesh over ``devices`` (default ``jax.devices()``), axis "batch".
      n_compiles: programs built so far. n_calls: chunk computations run so far.
    """

    def __init__(self, devices: Sequence | None = None):
        devices = list(jax.devices() if devices is None else devices)
        if not devices:
            raise ValueError("devices: expected at least one device")
        self.mesh = Mesh(np.array(devices), ("batch",))
        self.n_devices = len(devices)
        self.n_compiles = 0
        self.n_calls = 0
        self._programs: dict = {}

    # -- group layout ------------------------------------------------------------------

    def layout(self, plant: AbstractPlant, episodes: Sequence[Episode]) -> "Layout":
        """Which leaves differ across ``episodes`` (one group: all must share
        :func:`signature`), and whether the plant parameters are shared (then they are
        prepared once, outside the program)."""
        eps = [_normalize(e) for e in episodes]
        if not eps:
            raise ValueError("episodes: expected at least one")
        sig = signature(plant, eps[0])
        for i, e in enumerate(eps[1:], 1):
            if signature(plant, e) != sig:
                raise ValueError(f"episodes[{i}]: structure or shapes differ from episodes[0]")
        p0 = eps[0].params
        prepare = isinstance(p0, PlantParams) and all(_tree_equal(e.params, p0) for e in eps[1:])
        eps = self._apply(plant, eps, prepare)
        flat = [jax.tree_util.tree_flatten(e)[0] for e in eps]
        batched = tuple(
            not all(_leaf_equal(f[j], flat[0][j]) for f in flat[1:]) for j in range(len(flat[0]))
        )
        # The key (last leaf) is always batched: the batch size is never implicit.
        return Layout(prepare, jax.tree_util.tree_structure(eps[0]), batched[:-1] + (True,))

    def _apply(self, plant, eps: list[Episode], prepare: bool) -> list[Episode]:
        if not prepare:
            return eps
        prep = jax.tree_util.tree_map(np.asarray, prepare_plant(plant, eps[0].params))
        return [e._replace(params=prep) for e in eps]

    def _program(self, plant, treedef, batched, shapes, size) -> Callable:
        key = (plant, treedef, batched, shapes, size)
        if key in self._programs:
            return self._programs[key]
        n_leaves = len(batched)

        def local(b_leaves, s_leaves):
            def one(bl):
                it_b, it_s = iter(bl), iter(s_leaves)
                leaves = [next(it_b) if batched[j] else next(it_s) for j in range(n_leaves)]
                return run_episode(plant, jax.tree_util.tree_unflatten(treedef, leaves)).metrics

            return jax.vmap(one)(b_leaves)

        fn = compiling.jit(
            jax.shard_map(
                local,
                mesh=self.mesh,
                in_specs=(P("batch"), P()),
                out_specs=P("batch"),
                check_vma=False,
            )
        )
        self.n_compiles += 1
        self._programs[key] = fn
        return fn

    # -- running -------------------------------------------------------------------------

    def run(
        self,
        plant: AbstractPlant,
        episodes: Sequence[Episode],
        size: int | None = None,
        layout: "Layout | None" = None,
    ) -> dict[str, np.ndarray]:
        """Run episodes (one group) as one batched program; returns per-episode arrays.

        Args:
          plant: the plant (static).
          episodes: same-signature episodes.
          size: batch to compile for (≥ len(episodes)); padding repeats the last episode.
            Chunks of one group pass the group's largest chunk so they share a program.
          layout: the whole group's :meth:`layout` (so that every chunk of a group runs
            the same program); default: computed from these episodes.

        Returns:
          dict of NumPy arrays over episodes, one per field of
          :class:`jaxpush.episode.TrackingMetrics` (memory ∝ episodes, independent of T).
        """
        layout = self.layout(plant, episodes) if layout is None else layout
        eps = self._apply(plant, [_normalize(e) for e in episodes], layout.prepare)
        treedef, batched = layout.treedef, layout.batched
        if jax.tree_util.tree_structure(eps[0]) != treedef or not batched[-1]:
            raise ValueError("layout: does not match the episodes' structure")
        n = len(eps)
        size = n if size is None else size
        if size < n:
            raise ValueError(f"size: expected >= {n} episodes, got {size}")
        size = -(-size // self.n_devices) * self.n_devices
        flat = [jax.tree_util.tree_flatten(e)[0] for e in eps]
        for j, b in enumerate(batched):
            if not b and not all(_leaf_equal(f[j], flat[0][j]) for f in flat[1:]):
                raise ValueError("layout: a leaf marked shared differs between episodes")
        _, shapes = tree.signature(eps[0])
        prog = self._program(plant, treedef, batched, shapes, size)
        flat += [flat[-1]] * (size - n)
        b_leaves = [
            np.stack([np.asarray(f[j]) for f in flat]) for j in range(len(batched)) if batched[j]
        ]
        s_leaves = [np.asarray(flat[0][j]) for j in range(len(batched)) if not batched[j]]
        out = prog(self._put(b_leaves, P("batch")), self._put(s_leaves, P()))
        out = _gather(out)
        self.n_calls += 1
        return {k: np.asarray(v)[:n] for k, v in out._asdict().items()}

    def _put(self, leaves: list[np.ndarray], spec):
        sh = NamedSharding(self.mesh, spec)
        return [jax.make_array_from_callback(x.shape, sh, lambda idx, x=x: x[idx]) for x in leaves]


def _gather(tree):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree_util.tree_map(np.asarray, tree)


def _leaf_equal(a, b) -> bool:
    if a is b:
        return True
    if not (eqx.is_array(a) and eqx.is_array(b)):
        return a == b
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b))


def _tree_equal(x, y) -> bool:
    lx, tx = jax.tree_util.tree_flatten(x)
    ly, ty = jax.tree_util.tree_flatten(y)
    return tx == ty and all(_leaf_equal(a, b) for a, b in zip(lx, ly, strict=True))


# ----------------------------------------------------------------------------------------
# Store and the resumable driver.


class Store:
    """Finished grid points of a sweep on disk: ``points/<key>.json`` + ``manifest.json``.

    Writes are atomic (``jaxpush.io``) and only process 0 writes. A record that cannot be
    read back (empty, truncated, not JSON, or without its fields) counts as not finished:
    the point is recomputed and the file named in :attr:`corrupt` (and on stderr).
    """

    def __init__(self, out_dir: str | Path):
        self.dir = Path(out_dir)
        self.points = self.dir / "points"
        self._write = jax.process_index() == 0
        if self._write:
            self.points.mkdir(parents=True, exist_ok=True)
        self.manifest_path = self.dir / "manifest.json"
        self.manifest: dict[str, Any] = {}
        self.corrupt: list[Path] = []
        if self.manifest_path.is_file():
            try:
                self.manifest = dict(io.read_json(self.manifest_path))
            except (io.FileFormatError, TypeError, ValueError) as e:
                self._report(self.manifest_path, e)

    def _report(self, path: Path, why) -> None:
        self.corrupt.append(path)
        print(f"sweep: {path}: unreadable record ({why}); recomputing", file=sys.stderr)

    def _path(self, key: str) -> Path:
        return self.points / f"{key}.json"

    def load(self, key: str) -> dict | None:
        """The record of ``key``, or None when there is none or it is unreadable."""
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            rec = io.read_json(path)
        except io.FileFormatError as e:
            self._report(path, e)
            return None
        if not (isinstance(rec, dict) and isinstance(rec.get("metrics"), dict)):
            self._report(path, "no metrics")
            return None
        return rec

    def has(self, key: str) -> bool:
        return self.load(key) is not None

    def save(self, key: str, record: dict) -> None:
        if not self._write:
            return
        io.write_json(self._path(key), record, indent=1)
        self.manifest[key] = {"point": record.get("point", {}), "time": time.time()}
        io.write_json(self.manifest_path, dict(sorted(self.manifest.items())), indent=1)


@dataclasses.dataclass
class Task:
    """One grid point: its store key, its values, and how to build its episodes.

    ``build()`` returns ``(plant, episodes)`` — one episode per seed, in seed order.
    """

    key: str
    point: dict
    build: Callable[[], tuple[AbstractPlant, list[Episode]]]


def run_tasks(
    runner: Runner,
    tasks: Sequence[Task],
    store: Store,
    *,
    chunk_episodes: int = 0,
    progress: bool = True,
    on_group: Callable[[int, int, int], None] | None = None,
) -> dict[str, dict]:
    """Run every task not yet in ``store`` and return {task key: record} for all tasks.

    Pending tasks are grouped by :func:`signature`; each group runs in chunks of whole
    tasks holding at most ``chunk_episodes`` episodes (0: the whole group; at least one
    task), all chunks of a group compiled once. A chunk's records (``{"point", "metrics":
    {name: per-seed list}}``) are saved the moment it completes.
    """
    out: dict[str, dict] = {}
    pending = []
    for t in tasks:
        rec = store.load(t.key)
        if rec is not None:
            out[t.key] = rec
        else:
            pending.append(t)
    built = [(t, *t.build()) for t in pending]
    groups: list[tuple[Any, list]] = []
    for item in built:
        _, plant, eps = item
        sig = signature(plant, eps[0])
        for g_sig, members in groups:
            if g_sig == sig:
                members.append(item)
                break
        else:
            groups.append((sig, [item]))
    total = sum(len(e) for _, _, e in built)
    bar = progress_bar(total, "sweep", disable=not (progress and built), unit="episode")
    for gi, (_, members) in enumerate(groups):
        plant = members[0][1]
        all_eps = [e for _, _, eps in members for e in eps]
        layout = runner.layout(plant, all_eps)
        per = len(members[0][2])
        tasks_per_chunk = len(members) if chunk_episodes <= 0 else max(1, chunk_episodes // per)
        size = min(tasks_per_chunk, len(members)) * per
        if on_group is not None:
            on_group(gi, len(members), size)
        for c0 in range(0, len(members), tasks_per_chunk):
            part = members[c0 : c0 + tasks_per_chunk]
            eps = [e for _, _, es in part for e in es]
            res = runner.run(plant, eps, size=size, layout=layout)
            i = 0
            for task, _, es in part:
                rec = {
                    "point": task.point,
                    "metrics": {k: v[i : i + len(es)].tolist() for k, v in res.items()},
                }
                store.save(task.key, rec)
                out[task.key] = rec
                i += len(es)
            bar.set_postfix_str(f"group {gi + 1}/{len(groups)}")
            bar.update(len(eps))
    bar.close()
    return out
