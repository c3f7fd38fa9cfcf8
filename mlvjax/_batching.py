"""Leading batch axes on parameter Modules (vehicles and rotors).

A batchable Module declares, in the class variable ``_event_ndim``, how many trailing axes
each array field has for a single instance (0 for a scalar such as ``m0``, 1 for a
per-trailer array such as ``c``). Any further leading axes are batch axes. Modules without
``_event_ndim`` (for example a rotor built from a Python function) are never batched.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._checks import is_concrete


def batch_shape(module: Any) -> tuple[int, ...]:
    """The broadcast of the leading (batch) axes of every field of ``module``."""
    event_ndim = getattr(type(module), "_event_ndim", None)
    if event_ndim is None:
        return ()
    shapes = []
    for name, nd in event_ndim.items():
        shape = jnp.shape(getattr(module, name))
        shapes.append(shape[: len(shape) - nd])
    try:
        return tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        listing = ", ".join(f"{n} {jnp.shape(getattr(module, n))}" for n in event_ndim)
        raise ValueError(
            f"{type(module).__name__}: the batch axes of its fields do not broadcast ({listing})"
        ) from None


def broadcast_batch(module: Any, shape: tuple[int, ...]) -> Any:
    """``module`` with every field broadcast to batch shape ``shape`` (plus its event axes)."""
    event_ndim = getattr(type(module), "_event_ndim", None)
    if event_ndim is None:
        raise ValueError(f"{type(module).__name__} cannot be batched")
    names = list(event_ndim)
    leaves = []
    for name in names:
        x = getattr(module, name)
        event = jnp.shape(x)[jnp.ndim(x) - event_ndim[name] :]
        b = broadcast_to(x, tuple(shape) + event)
        leaves.append(jax.device_put(b) if isinstance(b, np.ndarray) else b)
    return eqx.tree_at(lambda m: [getattr(m, n) for n in names], module, leaves)


def broadcast_to(x, shape: tuple[int, ...]):
    """``x`` broadcast to ``shape``: a numpy array where x is concrete (an eager broadcast
    compiles a program once per shape; the host's compiles nothing), else ``jnp``'s."""
    if is_concrete(x):
        return np.broadcast_to(np.asarray(x), shape)
    return jnp.broadcast_to(x, shape)


def take(tree, index):
    """``x[index]`` along the leading axis of every array leaf x of ``tree`` (index: integers
    or a slice); the tree itself for a slice of all of it; on the host where the leaves are
    concrete and the index is numpy's, else in one jitted gather (an eager indexing
    operation compiles its own small programs, several for an integer index, once per
    shape; the host's compiles nothing)."""
    arrays, static = eqx.partition(tree, eqx.is_array)
    leaves = jax.tree.leaves(arrays)
    if not leaves or (
        isinstance(index, slice) and index.indices(len(leaves[0])) == (0, len(leaves[0]), 1)
    ):
        return tree
    if isinstance(index, (np.ndarray, slice)) and is_concrete(arrays):
        return eqx.combine(
            jax.tree.map(lambda x: jax.device_put(np.asarray(x)[index]), arrays), static
        )
    if isinstance(index, slice):
        return eqx.combine(jax.tree.map(lambda x: x[index], arrays), static)
    return eqx.combine(_gather(arrays, index), static)


@jax.jit
def _gather(arrays, index):
    return jax.tree.map(lambda x: x[index], arrays)


def reshape_batch(tree: Any, old_ndim: int, new_shape: tuple[int, ...]) -> Any:
    """Replace the first ``old_ndim`` (batch) axes of every array leaf by ``new_shape``
    (on the host where the leaves are concrete, ``on_host``)."""
    arrays, static = eqx.partition(tree, eqx.is_array)
    arrays = on_host(
        lambda xp, xs: jax.tree.map(lambda x: x.reshape(tuple(new_shape) + x.shape[old_ndim:]), xs),
        arrays,
    )
    return eqx.combine(arrays, static)


def on_host(fn, *args):
    """``fn(xp, *args)``: on the host with numpy (``xp = np``) where every arg is concrete
    (fn closes over no traced value), its arrays then put on the default device, else with
    ``jax.numpy``. Each eager JAX operation compiles a program once per shape; the host's
    compile nothing, and give JAX's eager values bit for bit (the same IEEE operations in
    the same order)."""
    if not is_concrete(args):
        return fn(jnp, *args)
    out = fn(np, *jax.tree.map(np.asarray, args))
    return jax.tree.map(
        lambda x: jax.device_put(np.asarray(x)) if isinstance(x, (np.ndarray, np.generic)) else x,
        out,
    )


def map_batched(fn, args: tuple, in_axes: tuple) -> tuple:
    """``fn`` applied to every array of the parts of ``args`` that ``in_axes`` batches."""
    return tuple(
        part if ax is None else jax.tree.map(lambda x: fn(x) if eqx.is_array(x) else x, part)
        for ax, part in zip(in_axes, args)
    )


def split_batched(args: tuple, in_axes: tuple) -> tuple[tuple, tuple]:
    """(the parts of ``args`` that ``in_axes`` batches, the others), None in the places of
    the other kind."""
    return (
        tuple(None if ax is None else part for ax, part in zip(in_axes, args)),
        tuple(part if ax is None else None for ax, part in zip(in_axes, args)),
    )


def merge_batched(batched: tuple, shared: tuple, in_axes: tuple) -> tuple:
    """The inverse of ``split_batched``."""
    return tuple(s if ax is None else b for ax, b, s in zip(in_axes, batched, shared))


def map_chunks(fn, args: tuple, in_axes: tuple, n_chunks: int, stacked: Any = None) -> Any:
    """``fn(chunk_args, chunk_stacked)`` over ``n_chunks`` equal chunks of ``args``, one
    after the other (``lax.map``), the outputs stacked along a new leading axis: the parts
    of args that ``in_axes`` batches split along their leading axis, the others shared by
    every chunk; ``stacked``: arrays whose leading axis is the chunks', sliced alike. One
    chunk goes without the map (JAX's reverse-mode linearisation of a map partially
    evaluates its body again, a solve's while loop included)."""
    batched, shared = split_batched(args, in_axes)
    n_total = jax.tree.leaves(eqx.filter(batched, eqx.is_array))[0].shape[0]
    xs, static = eqx.partition(
        (reshape_batch(batched, 1, (n_chunks, n_total // n_chunks)), stacked), eqx.is_array
    )

    def one(xs):
        chunk, part = eqx.combine(xs, static)
        return fn(merge_batched(chunk, shared, in_axes), part)

    if n_chunks == 1:
        return jax.tree.map(lambda x: x[None], one(jax.tree.map(lambda x: x[0], xs)))
    return jax.lax.map(one, xs)
