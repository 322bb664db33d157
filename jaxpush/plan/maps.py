"""Obstacle maps of the planner: one fixed-shape pytree, signed distance, collision checks.

Abstraction: the workspace is a rectangle [lo, hi] (µm, world frame) whose walls are
obstacles; inside it, obstacles of three kinds share one fixed-shape pytree,
:class:`ObstacleMap`: padded circles with a mask, padded polygons (vertex arrays padded by
repeating the last vertex) with a mask, and a distance field of an occupancy grid; unused
kinds have capacity 0 (grid 1×1, masked). Maps with the same capacities vmap together.
Maps are built offline (:func:`make_map` and its short forms, which raise ValueError naming
the bad field) or inside jit (:func:`random_circle_map`).

Notation and units: positions and distances in µm; ``sdf(m, p)`` is the signed distance
from p to the nearest obstacle or wall (< 0 inside); ``inflate`` (r_infl) the radius a
point must keep.

Collision checks are conservative: a segment sampled at spacing h is accepted only if
sdf ≥ r_infl + h/2 at every sample, which proves the whole segment free for a 1-Lipschitz
signed distance (exact for circles, polygons and walls; the grid's interpolated distance
is accurate to about one pixel).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from jaxpush import compiling
from jaxpush._types import Array, ArrayLike, Bool, Float, Key, Scalar, Vec2
from jaxpush.geometry import safe_norm
from jaxpush.tree import to_device

__all__ = [
    "ObstacleMap",
    "circle_map",
    "coordinate_limit_um",
    "free_path_possible",
    "grid_map",
    "make_map",
    "point_free",
    "polygon_map",
    "random_circle_map",
    "sdf",
    "segment_free",
]

_TINY = 1e-12
_FAR = 1e6  # µm, "no obstacle" distance in an empty grid
# µm: coordinates must stay where the map's dtype still resolves this, small against the
# 0.25 µm half-spacing of the default collision checks (float32: |x| ≤ 8.4e4 µm).
_RESOLUTION_UM = 0.01
_MAX_CELLS = 1024  # per axis, of the grid in free_path_possible


class ObstacleMap(NamedTuple):
    """Workspace and obstacles in one fixed-shape pytree (µm, world frame).

    Attributes:
      lo, hi: workspace corners; its walls are obstacles too.
      centers, radii, circle_mask: discs (other cells, beads); masked entries are padding.
      polygons, polygon_mask: closed polygons, vertices in order, each padded to V
        vertices by repeating its last vertex (padding adds zero-length edges only).
      grid_dist: distance (µm) from each grid cell centre to the nearest occupied cell
        centre, 0 in occupied cells; row i / column j is the cell whose centre is
        grid_origin + ((j + ½)·grid_scale, (i + ½)·grid_scale) (rows along +y).
      grid_origin: world position of the outer corner of cell (0, 0), µm.
      grid_scale: cell size, µm/px.
      grid_mask: False when the map has no grid (grid_dist is then 1×1 and ignored).
    """

    lo: Vec2
    hi: Vec2
    centers: Float[Array, "M 2"]
    radii: Float[Array, " M"]
    circle_mask: Bool[Array, " M"]
    polygons: Float[Array, "P V 2"]
    polygon_mask: Bool[Array, " P"]
    grid_dist: Float[Array, "H W"]
    grid_origin: Vec2
    grid_scale: Scalar
    grid_mask: Bool[Array, ""]


def _check_array(name: str, x, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != len(shape_tail) + 1 or tuple(a.shape[1:]) != shape_tail:
        raise ValueError(
            f"{name}: expected shape (n, {', '.join(map(str, shape_tail))}), got {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: non-finite values in {a.tolist()!r}")
    return a


def _distance_to_occupied_px(occ: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (px) from every cell centre to the nearest occupied one."""
    H, W = occ.shape
    g = np.full((H, W), np.inf)
    last = np.full(W, -np.inf)
    for i in range(H):
        last = np.where(occ[i], i, last)
        g[i] = i - last
    last = np.full(W, np.inf)
    for i in range(H - 1, -1, -1):
        last = np.where(occ[i], i, last)
        g[i] = np.minimum(g[i], last - i)
    g2 = g * g
    j = np.arange(W)
    diff2 = (j[:, None] - j[None, :]) ** 2.0
    out = np.empty((H, W))
    chunk = max(1, (1 << 22) // (W * W))
    for i0 in range(0, H, chunk):
        out[i0 : i0 + chunk] = np.min(g2[i0 : i0 + chunk, None, :] + diff2[None], axis=2)
    return np.sqrt(out)


def coordinate_limit_um(dtype=jnp.float32) -> float:
    """Largest |coordinate| or radius (µm) a map of ``dtype`` holds to 0.01 µm."""
    return _RESOLUTION_UM / float(jnp.finfo(dtype).eps)


def _check_magnitude(name: str, a: np.ndarray, dtype) -> None:
    dtype = jax.dtypes.canonicalize_dtype(dtype)  # float64 is float32 unless x64 is on
    limit = coordinate_limit_um(dtype)
    big = np.abs(a) > limit
    if np.any(big):
        v = float(a[big].flat[0])
        raise ValueError(
            f"{name}: {v:.6g} µm is too large for a {dtype.name} map: coordinates "
            f"and radii must stay within ±{limit:.3g} µm, where it still resolves "
            f"{_RESOLUTION_UM} µm (a typo? larger maps need dtype=float64 with jax_enable_x64)"
        )


def make_map(
    lo: ArrayLike,
    hi: ArrayLike,
    *,
    centers: ArrayLike | None = None,
    radii: ArrayLike | None = None,
    circle_capacity: int | None = None,
    polygons: list | None = None,
    polygon_capacity: int | None = None,
    max_vertices: int | None = None,
    occupancy: ArrayLike | None = None,
    um_per_px: float | None = None,
    origin_um: ArrayLike | None = None,
    dtype=jnp.float32,
) -> ObstacleMap:
    """Build an :class:`ObstacleMap` (offline; raises ValueError naming the bad field).

    Args:
      lo, hi: workspace corners, µm, lo < hi.
      centers, radii: discs, (M, 2) and (M,) µm, radii ≥ 0.
      circle_capacity: pad the discs to this many (default M), so maps vmap together.
      polygons: list of (V_k, 2) vertex arrays, µm, V_k ≥ 3.
      polygon_capacity, max_vertices: padding of the polygon arrays.
      occupancy: boolean grid (H, W), True = obstacle, e.g. a thresholded microscope
        frame (row i along +y, see :class:`ObstacleMap`).
      um_per_px: grid scale, µm/px (required with ``occupancy``).
      origin_um: world position of the outer corner of pixel (0, 0), µm (default lo).
      dtype: floating dtype of the map; every coordinate and radius must stay within
        :func:`coordinate_limit_um` (float32: ±8.4e4 µm).
    """
    lo_a = np.asarray(lo, np.float64).reshape(-1)
    hi_a = np.asarray(hi, np.float64).reshape(-1)
    if lo_a.shape != (2,) or not np.all(np.isfinite(lo_a)):
        raise ValueError(f"lo: expected 2 finite numbers, got {lo!r}")
    if hi_a.shape != (2,) or not np.all(np.isfinite(hi_a)) or not np.all(hi_a > lo_a):
        raise ValueError(f"hi: expected 2 finite numbers > lo = {lo_a.tolist()}, got {hi!r}")
    _check_magnitude("lo", lo_a, dtype)
    _check_magnitude("hi", hi_a, dtype)

    if (centers is None) != (radii is None):
        raise ValueError("centers, radii: give both or neither")
    c = np.zeros((0, 2)) if centers is None else _check_array("centers", centers, (2,))
    r = np.zeros((0,)) if radii is None else np.asarray(radii, np.float64).reshape(-1)
    if r.shape != (c.shape[0],) or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"radii: expected {c.shape[0]} finite values >= 0, got {radii!r}")
    for k in range(c.shape[0]):
        _check_magnitude(f"centers[{k}]", c[k], dtype)
        _check_magnitude(f"radii[{k}]", r[k : k + 1], dtype)
    cap = c.shape[0] if circle_capacity is None else circle_capacity
    if cap < c.shape[0]:
        raise ValueError(f"circle_capacity: {cap} < number of circles {c.shape[0]}")
    cmask = np.arange(cap) < c.shape[0]
    c = np.concatenate([c, np.zeros((cap - c.shape[0], 2))])
    r = np.concatenate([r, np.zeros(cap - r.shape[0])])

    polys = (
        []
        if polygons is None
        else [_check_array(f"polygons[{k}]", p, (2,)) for k, p in enumerate(polygons)]
    )
    for k, p in enumerate(polys):
        if p.shape[0] < 3:
            raise ValueError(f"polygons[{k}]: expected >= 3 vertices, got {p.shape[0]}")
        _check_magnitude(f"polygons[{k}]", p, dtype)
    pcap = len(polys) if polygon_capacity is None else polygon_capacity
    if pcap < len(polys):
        raise ValueError(f"polygon_capacity: {pcap} < number of polygons {len(polys)}")
    vmax = max([p.shape[0] for p in polys], default=3) if max_vertices is None else max_vertices
    if any(p.shape[0] > vmax for p in polys):
        raise ValueError(f"max_vertices: {vmax} < largest polygon {max(p.shape[0] for p in polys)}")
    parr = np.zeros((pcap, vmax, 2))
    for k, p in enumerate(polys):
        parr[k, : p.shape[0]] = p
        parr[k, p.shape[0] :] = p[-1]
    pmask = np.arange(pcap) < len(polys)

    if occupancy is None:
        dist = np.full((1, 1), _FAR)
        scale, origin, gmask = 1.0, lo_a, False
    else:
        occ = np.asarray(occupancy)
        if occ.ndim != 2 or occ.dtype != np.bool_ or occ.size == 0:
            raise ValueError(
                f"occupancy: expected a non-empty 2-D bool array, got {occ.dtype} {occ.shape}"
            )
        if um_per_px is None or not (np.isfinite(um_per_px) and um_per_px > 0):
            raise ValueError(
                f"um_per_px: expected a finite scale > 0 with occupancy, got {um_per_px!r}"
            )
        origin = lo_a if origin_um is None else np.asarray(origin_um, np.float64).reshape(-1)
        if origin.shape != (2,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin_um: expected 2 finite numbers, got {origin_um!r}")
        _check_magnitude("origin_um", origin, dtype)
        extent = origin + um_per_px * np.array([occ.shape[1], occ.shape[0]], np.float64)
        _check_magnitude("occupancy extent (origin_um + um_per_px · shape)", extent, dtype)
        dpx = _distance_to_occupied_px(occ)
        dist = np.where(np.isfinite(dpx), dpx * um_per_px, _FAR)
        scale, gmask = float(um_per_px), True

    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return ObstacleMap(
        lo=f(lo_a), hi=f(hi_a), centers=f(c), radii=f(r), circle_mask=jnp.asarray(cmask),
        polygons=f(parr), polygon_mask=jnp.asarray(pmask), grid_dist=f(dist),
        grid_origin=f(origin), grid_scale=f(scale), grid_mask=jnp.asarray(gmask),
    )  # fmt: skip


def circle_map(
    centers, radii, lo, hi, capacity: int | None = None, dtype=jnp.float32
) -> ObstacleMap:
    """Map of discs (µm), padded to ``capacity``."""
    return make_map(lo, hi, centers=centers, radii=radii, circle_capacity=capacity, dtype=dtype)


def polygon_map(polygons, lo, hi, capacity: int | None = None, max_vertices: int | None = None,
                dtype=jnp.float32) -> ObstacleMap:  # fmt: skip
    """Map of closed polygons (list of (V_k, 2) vertex arrays, µm)."""
    return make_map(lo, hi, polygons=polygons, polygon_capacity=capacity,
                    max_vertices=max_vertices, dtype=dtype)  # fmt: skip


def grid_map(occupancy, um_per_px: float, lo, hi, origin_um=None, dtype=jnp.float32) -> ObstacleMap:
    """Map of an occupancy grid (True = obstacle) with its scale (µm/px) and origin (µm)."""
    return make_map(lo, hi, occupancy=occupancy, um_per_px=um_per_px, origin_um=origin_um,
                    dtype=dtype)  # fmt: skip


def random_circle_map(
    key: Key,
    n_obstacles: int,
    lo: ArrayLike,
    hi: ArrayLike,
    radius_range: tuple[float, float],
    keep_out: Float[ArrayLike, "k 2"],
    keep_out_radius_um: float,
    tries: int = 16,
    dtype=jnp.float32,
) -> ObstacleMap:
    """A cluttered map of ``n_obstacles`` random discs (jit/vmap-able over ``key``).

    Centres are uniform in [lo, hi], radii uniform in ``radius_range`` (µm). A disc may not
    reach within ``keep_out_radius_um`` of any keep-out point (start, goal): each disc takes
    the first of ``tries`` candidates that respects this, or is masked out if none does.
    """
    lo = jnp.asarray(lo, dtype)
    hi = jnp.asarray(hi, dtype)
    keep = jnp.asarray(keep_out, dtype).reshape(-1, 2)
    kc, kr = jr.split(key)
    cand = (
        lo[None, None, :]
        + jr.uniform(kc, (n_obstacles, tries, 2), dtype) * (hi - lo)[None, None, :]
    )
    rad = jr.uniform(kr, (n_obstacles, tries), dtype, radius_range[0], radius_range[1])
    gap = safe_norm(cand[:, :, None, :] - keep[None, None, :, :])  # (n, tries, k)
    ok = jnp.all(gap >= rad[..., None] + keep_out_radius_um, axis=-1)
    first = jnp.argmax(ok, axis=1)
    pick = lambda a: jnp.take_along_axis(a, first[:, None], axis=1)[:, 0]  # noqa: E731
    centers = jax.vmap(lambda c, i: c[i])(cand, first)
    return ObstacleMap(
        lo=lo, hi=hi, centers=centers, radii=pick(rad), circle_mask=jnp.any(ok, axis=1),
        polygons=jnp.zeros((0, 3, 2), dtype), polygon_mask=jnp.zeros((0,), bool),
        grid_dist=jnp.full((1, 1), _FAR, dtype), grid_origin=lo, grid_scale=jnp.ones((), dtype),
        grid_mask=jnp.zeros((), bool),
    )  # fmt: skip


def _min(x: Float[Array, "..."]) -> Scalar:
    return jnp.min(x, initial=jnp.inf)


def _polygon_sdf(m: ObstacleMap, p: Vec2) -> Scalar:
    if m.polygons.shape[-3] == 0:  # static: no polygon capacity, keep the program small
        return jnp.full((), jnp.inf, p.dtype)
    a = m.polygons
    b = jnp.roll(a, -1, axis=1)
    ab = b - a
    ap = p[None, None, :] - a
    ab2 = jnp.sum(ab * ab, axis=-1)
    t = jnp.clip(jnp.sum(ap * ab, axis=-1) / jnp.maximum(ab2, _TINY), 0, 1)
    dist = jnp.min(safe_norm(ap - t[..., None] * ab), axis=1, initial=jnp.inf)
    # crossing number of a ray towards +x
    crosses_y = (a[..., 1] > p[1]) != (b[..., 1] > p[1])
    dy = jnp.where(crosses_y, ab[..., 1], 1.0)
    x_int = a[..., 0] + (p[1] - a[..., 1]) * ab[..., 0] / dy
    inside = jnp.sum(crosses_y & (p[0] < x_int), axis=1) % 2 == 1
    return _min(jnp.where(m.polygon_mask, jnp.where(inside, -dist, dist), jnp.inf))


def _grid_sdf(m: ObstacleMap, p: Vec2) -> Scalar:
    H, W = m.grid_dist.shape
    if H == W == 1:  # static: no grid (or a 1-px one); interpolation is the constant
        return jnp.where(m.grid_mask, jnp.asarray(m.grid_dist)[0, 0] - m.grid_scale, jnp.inf)
    f = (p - m.grid_origin) / m.grid_scale - 0.5  # fractional (col, row) of cell centres
    col = jnp.clip(f[0], 0, W - 1)
    row = jnp.clip(f[1], 0, H - 1)
    c0 = jnp.clip(jnp.floor(col).astype(jnp.int32), 0, max(W - 2, 0))
    r0 = jnp.clip(jnp.floor(row).astype(jnp.int32), 0, max(H - 2, 0))
    c1 = jnp.minimum(c0 + 1, W - 1)
    r1 = jnp.minimum(r0 + 1, H - 1)
    wc = col - c0
    wr = row - r0
    g = jnp.asarray(m.grid_dist)  # a NumPy leaf cannot be indexed by tracers
    v = (1 - wr) * ((1 - wc) * g[r0, c0] + wc * g[r0, c1]) + wr * (
        (1 - wc) * g[r1, c0] + wc * g[r1, c1]
    )
    # distance to occupied cell centres − one cell: covers the cell extent (≤ ½√2 px) and
    # most of the bilinear interpolation error.
    return jnp.where(m.grid_mask, v - m.grid_scale, jnp.inf)


def sdf(m: ObstacleMap, p: Vec2) -> Scalar:
    """Signed distance (µm) from p to the nearest obstacle or workspace wall; < 0 inside."""
    walls = jnp.min(jnp.minimum(p - m.lo, m.hi - p))
    circles = _min(jnp.where(m.circle_mask, safe_norm(m.centers - p[None, :]) - m.radii, jnp.inf))
    return jnp.minimum(
        jnp.minimum(walls, circles), jnp.minimum(_polygon_sdf(m, p), _grid_sdf(m, p))
    )


def point_free(m: ObstacleMap, p: Vec2, inflate: float) -> Bool[Array, ""]:
    """sdf(p) ≥ inflate (µm)."""
    return sdf(m, p) >= inflate


def segment_free(m: ObstacleMap, a: Vec2, b: Vec2, inflate: float, n: int) -> Bool[Array, ""]:
    """Conservative test that the segment a→b keeps ``inflate`` (µm) from every obstacle.

    n equally spaced samples (spacing h = ‖b − a‖/(n − 1)) must each satisfy
    sdf ≥ inflate + h/2; for a 1-Lipschitz signed distance this proves every point of the
    segment free.
    """
    lam = jnp.linspace(0.0, 1.0, n, dtype=a.dtype)
    pts = a[None, :] + lam[:, None] * (b - a)[None, :]
    h = safe_norm(b - a) / (n - 1)
    d = jax.vmap(lambda p: sdf(m, p))(pts)
    return jnp.all(d >= inflate + 0.5 * h)


def free_path_possible(
    m: ObstacleMap, start: ArrayLike, goal: ArrayLike, inflate: float, cell_um: float
) -> bool:
    """Offline: False only when no path from ``start`` to ``goal`` keeps ``inflate`` (µm)
    from every obstacle and wall (a proof); True when one may exist.

    The workspace is cut into square cells of ``cell_um`` (coarsened so that no axis has
    more than 1024 cells). A cell is possibly free when sdf at its centre is at least
    inflate − cell_um: a free point p of the cell is within cell_um/√2 of the centre, and
    sdf has a Lipschitz constant of at most √2 (1 for discs, polygons and walls; the
    grid's bilinear field at most √2), so no free point is missed. A continuous path
    crosses 8-connected cells, so if the possibly-free cells do not connect the cells of
    the end points, no free path exists. Finer cells prove more maps closed.
    """
    if not (np.isfinite(cell_um) and cell_um > 0):
        raise ValueError(f"cell_um: expected a finite size > 0 µm, got {cell_um!r}")
    lo, hi = np.asarray(m.lo, np.float64), np.asarray(m.hi, np.float64)
    cell = max(float(cell_um), float(np.max(hi - lo)) / _MAX_CELLS)
    nx, ny = (int(k) for k in np.ceil((hi - lo) / cell))
    gx, gy = np.meshgrid(lo[0] + (np.arange(nx) + 0.5) * cell, lo[1] + (np.arange(ny) + 0.5) * cell)
    pts = to_device(np.stack([gx.ravel(), gy.ravel()], axis=1), m.lo.dtype)
    d = np.asarray(_sdf_many(m, pts))
    free = d >= inflate - cell - _RESOLUTION_UM

    def cell_of(p) -> int:
        i = np.clip(((np.asarray(p, np.float64) - lo) // cell).astype(int), 0, [nx - 1, ny - 1])
        return int(i[1] * nx + i[0])

    s, g = cell_of(start), cell_of(goal)
    if not (free[s] and free[g]):
        return False
    seen = np.zeros(nx * ny, bool)
    seen[s] = True
    front = np.array([s])
    dy, dx = (a.ravel() for a in np.mgrid[-1:2, -1:2])
    while front.size and not seen[g]:
        iy, ix = np.divmod(front, nx)
        ny_, nx_ = (iy[:, None] + dy).ravel(), (ix[:, None] + dx).ravel()
        inside = (ny_ >= 0) & (ny_ < ny) & (nx_ >= 0) & (nx_ < nx)
        nb = ny_[inside] * nx + nx_[inside]
        front = np.unique(nb[free[nb] & ~seen[nb]])
        seen[front] = True
    return bool(seen[g])


@compiling.jit
def _sdf_many(m: ObstacleMap, pts: Float[Array, "n 2"]) -> Float[Array, " n"]:
    return jax.vmap(lambda p: sdf(m, p))(pts)
