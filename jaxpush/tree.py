"""Pytree helpers: host arrays onto the device without a compiled program (:func:`to_device`),
stack same-structure pytrees along a new leading axis, join stacked ones, and back.

Static fields (equinox ``field(static=True)``, Python scalars of a module) must be equal
across the stacked trees. Concrete array leaves are joined and split on the host (a device
``jnp.stack`` is a program compiled for every new shape and count); traced ones and PRNG
keys with ``jax.numpy``.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["concatenate", "signature", "stack", "to_device", "unstack"]


def to_device(x, dtype=None) -> jax.Array:
    """``x`` (a NumPy array, or anything ``np.asarray`` takes) as a jax array, cast to
    ``dtype`` on the host: ``jnp.asarray(x, dtype)`` without compiling anything. jax 0.10's
    ``jnp.asarray`` of a NumPy array binds the primitive ``stage`` (with a dtype, casts and
    reshapes), a program compiled for every new shape and dtype: 87 of the main job's 204
    programs. ``jax.device_put`` copies the buffer, with the same dtype canonicalization
    (float64 → float32 without x64) and the same bits. Jax arrays and tracers pass through
    ``jnp.asarray``."""
    if isinstance(x, jax.Array):
        return jnp.asarray(x, dtype)
    return jax.device_put(np.asarray(x, dtype))


def signature(tree):
    """(tree structure, ((shape, dtype), …) per leaf): what fixes a program compiled for
    ``tree``, static fields included (they are part of the structure). The dtypes are the
    ones jax would give the leaves (``jnp.result_type``), read without moving or converting
    any leaf."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple((tuple(np.shape(x)), str(jnp.result_type(x))) for x in leaves)


def stack(trees):
    """Stack same-structure pytrees along a new leading axis (for vmap)."""
    return _join_trees(trees, np.stack, jnp.stack, "stack")


def concatenate(trees):
    """Join stacked pytrees (of :func:`stack`) along their leading axis."""
    return _join_trees(trees, np.concatenate, jnp.concatenate, "concatenate")


def _join_trees(trees, host, device, name: str):
    trees = list(trees)
    if not trees:
        raise ValueError(f"{name}: expected at least one tree")
    arrays = [eqx.filter(t, eqx.is_array) for t in trees]
    static = eqx.filter(trees[0], eqx.is_array, inverse=True)
    joined = jax.tree_util.tree_map(lambda *xs: _join(host, device, xs), *arrays)
    return eqx.combine(joined, static)


def unstack(tree, n: int | None = None):
    """The inverse of :func:`stack`: a list of the trees along the leading axis."""
    arrays, static = eqx.partition(tree, eqx.is_array)
    leaves = jax.tree_util.tree_leaves(arrays)
    if n is None:
        n = leaves[0].shape[0] if leaves else 0
    host = jax.tree_util.tree_map(lambda x: x if _on_device(x) else np.asarray(x), arrays)
    return [
        eqx.combine(jax.tree_util.tree_map(lambda x, i=i: to_device(x[i]), host), static)
        for i in range(n)
    ]


def _on_device(x) -> bool:
    """Whether ``x`` must stay a jax array: traced, or a PRNG key array."""
    return isinstance(x, jax.core.Tracer) or jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _join(host, device, xs):
    if any(_on_device(x) for x in xs):
        return device(xs)
    return to_device(host([np.asarray(x) for x in xs]))
