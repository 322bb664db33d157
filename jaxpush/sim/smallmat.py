"""Unrolled linear algebra for the tiny symmetric positive definite systems of a sub-step.

The plant's sub-step solves 2×2 … 6×6 systems many times per step, vmapped over a batch.
``jnp.linalg`` would dispatch each one as a batched LAPACK/cuSOLVER call; written out
element by element (the size is static) they become a few dozen fused element-wise ops.
Every function takes one matrix (vmap at the call site) and respects its dtype.

Failure mode: no pivoting and no checks (hot loop). A matrix that is not positive definite
gives NaN from the square root of a negative pivot; the callers only pass mobility and
resistance blocks that are positive definite by construction (tested in ``hydro``).
"""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["cholesky", "cholesky_solve", "inv2", "spd_inverse", "spd_solve"]


def inv2(m: Float[Array, "2 2"]) -> Float[Array, "2 2"]:
    """Inverse of a 2×2 matrix (closed form)."""
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return jnp.stack([jnp.stack([m[1, 1], -m[0, 1]]), jnp.stack([-m[1, 0], m[0, 0]])]) / det


def _cholesky_rows(a) -> list[list]:
    n = len(a)
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[j][j]
        for k in range(j):
            s = s - low[j][k] * low[j][k]
        d = jnp.sqrt(s)
        low[j][j] = d
        inv_d = 1.0 / d
        for i in range(j + 1, n):
            s = a[i][j]
            for k in range(j):
                s = s - low[i][k] * low[j][k]
            low[i][j] = s * inv_d
    return low


def cholesky(a: Float[Array, "n n"]) -> Float[Array, "n n"]:
    """Lower-triangular L with a = L Lᵀ (a symmetric positive definite; its lower
    triangle is read)."""
    n = a.shape[0]
    low = _cholesky_rows(a)
    zero = jnp.zeros((), a.dtype)
    return jnp.stack(
        [jnp.stack([low[i][j] if j <= i else zero for j in range(n)]) for i in range(n)]
    )


def _forward(low, b):
    n = len(low)
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - low[i][k] * y[k]
        y[i] = s / low[i][i]
    return y


def _backward(low, y):
    n = len(low)
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - low[k][i] * x[k]
        x[i] = s / low[i][i]
    return x


def cholesky_solve(a: Float[Array, "n n"], b: Float[Array, " n"]) -> Float[Array, " n"]:
    """x with a x = b for symmetric positive definite a (its lower triangle is read).

    ``a`` and ``b`` may also be nested lists of scalars (rows), for callers that keep a
    small system as scalars; then the result is a list."""
    low = _cholesky_rows(a)
    x = _backward(low, _forward(low, b))
    return x if isinstance(b, list) else jnp.stack(x)


@jax.custom_jvp
def spd_inverse(a: Float[Array, "n n"]) -> Float[Array, "n n"]:
    """a⁻¹ for symmetric positive definite a, exactly symmetric.

    The sweep operator (Goodnight 1979) applied to every pivot in turn: n rank-one updates
    of the whole matrix (a handful of array ops each, not n² scalar ops), which keeps the
    compiled program small. Without pivoting; the pivots of an SPD matrix stay positive.
    Derivatives use d(a⁻¹) = −a⁻¹ da a⁻¹ rather than differentiating the sweeps.
    """
    n = a.shape[0]
    m = a
    for k in range(n):
        row = np.zeros((n, n), bool)
        row[k] = True
        col = row.T
        d = m[k, k]
        b = m[k]
        v = b / d
        swept = m - v[:, None] * b[None, :]
        swept = jnp.where(row, v[None, :], jnp.where(col, v[:, None], swept))
        m = jnp.where(row & col, -1.0 / d, swept)
    return -m


@spd_inverse.defjvp
def _spd_inverse_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    inv = spd_inverse(a)
    return inv, -inv @ da @ inv


def spd_solve(a: Float[Array, "n n"], b: Float[Array, " n"]) -> Float[Array, " n"]:
    """x with a x = b for symmetric positive definite a (via :func:`spd_inverse`)."""
    return spd_inverse(a) @ b
