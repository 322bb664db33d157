"""The lubricated pair mobility M_lin(d) tabulated once for the full plant's sub-steps.

With both heights held (``PlantParams.heights``), the local-frame mobility of the pair
(:func:`jaxpush.sim.mobility.local_mobility`: even 4×4 and odd 6×6 blocks, the linear
friction included) depends on the in-plane centre distance d alone. Assembling it costs
the two-body RPB matrix, a Schur complement, the wall and lubrication terms and two SPD
inversions, and the Itô drift needs its derivative in d too. The full plant's sub-step
instead reads it from a table built by :func:`prepare_mobility_table` (outside the time
loop) with cubic Hermite interpolation of values and exact slopes.

Coordinate: x = ln(1 − 2a/d) = ln(1 − 1/s). Near contact x ≈ ln(s − 1), uniform steps in
the logarithm of the surface gap, where lubrication varies like 1/gap; far away
x ≈ −1/s, uniform steps in 1/s, where the pair terms are smooth in 1/s. The table spans
from the lubrication floor (surface gap ``hydro.LUBRICATION_FLOOR`` · a, below which the
lubrication terms are held constant) to s = 10⁴ (pair terms there ≲ 1e-8 of the self
terms); outside it the end values are used and the d-derivative is zero. Interpolation
error with the default 769 nodes (Δx ≈ 0.01): ≲ 1e-9 relative in float64 (tested against
the direct assembly), below float32 rounding.

Units: d in µm; mobilities in µm/(pN·s), 1/(pN·µm·s) and their mixed forms.
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxpush._types import Array, Float, Scalar
from jaxpush.sim import hydro
from jaxpush.sim.mobility import S_FAR, local_mobility
from jaxpush.sim.params import PlantParams

__all__ = ["TABLE_SIZE", "MobilityTable", "prepare_mobility_table", "table_mobility"]

TABLE_SIZE = 769
_EVEN, _ODD = 16, 36  # flattened block sizes


class MobilityTable(eqx.Module):
    """M_lin on nodes x_k = x_min + k Δx (module docstring).

    Attributes:
      params: the PlantParams the table was built from.
      values: (n, 52) the even (4×4) and odd (6×6) blocks, row-major, at the nodes.
      slopes: (n, 52) their derivatives in x.
      x_min, x_max: the node range.  d_min, d_max: µm, the centre distances there.
    """

    params: PlantParams
    values: Float[Array, "n 52"]
    slopes: Float[Array, "n 52"]
    x_min: Scalar
    x_max: Scalar
    d_min: Scalar
    d_max: Scalar


def _flat(p: PlantParams, d: Scalar) -> Float[Array, "52"]:
    m_e, m_o = local_mobility(p, d)
    return jnp.concatenate([m_e.reshape(-1), m_o.reshape(-1)])


def _two_a(p: PlantParams, dtype) -> Scalar:
    return 2.0 * jnp.asarray(p.radius, dtype)


def prepare_mobility_table(params: PlantParams, n: int = TABLE_SIZE, dtype=None) -> MobilityTable:
    """Tabulate M_lin(d) of the lubricated pair (call once, outside the time loop)."""
    if not isinstance(n, int) or n < 4:
        raise ValueError(f"n: expected an int ≥ 4, got {n!r}")
    if not params.lubricated:
        raise ValueError(
            f"params.hydro: the mobility table is for 'lubricated', got {params.hydro!r}"
        )
    dtype = dtype or jnp.result_type(params.radius, float)
    a = jnp.asarray(params.radius, dtype)
    two_a = _two_a(params, dtype)
    h_a, h_u = params.heights()
    dz2 = (jnp.asarray(h_u, dtype) - jnp.asarray(h_a, dtype)) ** 2
    # Just above the floor, where the slopes are one-sided-free (the floor is a kink).
    d_min = jnp.sqrt((a * (2.0 + 1.001 * hydro.LUBRICATION_FLOOR)) ** 2 - dz2)
    x_min = jnp.log((d_min - two_a) / d_min)
    d_max = two_a * S_FAR
    x_max = jnp.log1p(-1.0 / jnp.asarray(S_FAR, dtype))
    x = jnp.linspace(x_min, x_max, n, dtype=dtype)

    def at(xk):
        return _flat(params, two_a / -jnp.expm1(xk))

    values, slopes = jax.vmap(lambda xk: jax.jvp(at, (xk,), (jnp.ones_like(xk),)))(x)
    return MobilityTable(params, values, slopes, x_min, x_max, d_min, d_max)


def table_mobility(tb: MobilityTable, d: Scalar):
    """(M_even 4×4, M_odd 6×6, ∂M_even/∂d) at centre distance d (µm), interpolated."""
    dtype = tb.values.dtype
    n = tb.values.shape[0]
    two_a = _two_a(tb.params, dtype)
    d = jnp.asarray(d, dtype)
    inside = (d > tb.d_min) & (d < tb.d_max)
    dc = jnp.maximum(d, tb.d_min)
    x = jnp.clip(jnp.log((dc - two_a) / dc), tb.x_min, tb.x_max)
    h = (tb.x_max - tb.x_min) / (n - 1)
    pos = (x - tb.x_min) / h
    i = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, n - 2)
    t = pos - i
    v0, v1 = tb.values[i], tb.values[i + 1]
    m0, m1 = tb.slopes[i] * h, tb.slopes[i + 1] * h
    t2, t3 = t * t, t * t * t
    val = (2 * t3 - 3 * t2 + 1) * v0 + (t3 - 2 * t2 + t) * m0
    val = val + (3 * t2 - 2 * t3) * v1 + (t3 - t2) * m1
    dval_dx = ((6 * t2 - 6 * t) * (v0 - v1) + (3 * t2 - 4 * t + 1) * m0 + (3 * t2 - 2 * t) * m1) / h
    # dx/dd = 2a / (d (d − 2a)); zero outside the table, where the end values are held.
    dx_dd = jnp.where(inside, two_a / (dc * jnp.where(inside, dc - two_a, 1.0)), 0.0)
    m_e = val[:_EVEN].reshape(4, 4)
    m_o = val[_EVEN:].reshape(6, 6)
    dm_e = (dval_dx[:_EVEN] * dx_dd).reshape(4, 4)
    return m_e, m_o, dm_e
