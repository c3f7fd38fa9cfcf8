"""Input checks that run in Python on concrete values, before anything is compiled.

Under a JAX transformation (jit, grad, vmap) the values are tracers and cannot be checked;
the checks are then skipped, which is why every public constructor and ``simulate`` run them
on the user's concrete input first.
"""

import operator
from typing import Any

import jax
import numpy as np


def is_concrete(*xs: Any) -> bool:
    """True when no argument is a JAX tracer, i.e. the values can be inspected."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))


def as_float_array(name: str, x: Any, ndim_min: int = 0) -> jax.Array:
    """``x`` as a float64 JAX array; a ValueError naming ``name`` if it is not numeric."""
    import jax.numpy as jnp

    if is_concrete(x):
        try:
            arr = np.asarray(x)
        except ValueError:  # a ragged nesting of lists
            raise ValueError(f"{name} must be numeric with a regular shape, got {x!r}") from None
        if arr.dtype == object or not (
            np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
        ):
            raise ValueError(f"{name} must be numeric, got {x!r}")
        if np.iscomplexobj(arr):
            raise ValueError(f"{name} must be real, got a complex value")
        if arr.ndim < ndim_min:
            raise ValueError(
                f"{name} must have at least {ndim_min} dimension(s), got shape {arr.shape}"
            )
        if not (isinstance(x, jax.Array) and x.dtype == np.float64):
            # converted on the host and put on the device: jnp.asarray would compile a
            # conversion once per shape
            x = jax.device_put(np.asarray(arr, dtype=np.float64))
    out = jnp.asarray(x, dtype=jnp.float64)
    if out.ndim < ndim_min:
        raise ValueError(
            f"{name} must have at least {ndim_min} dimension(s), got shape {out.shape}"
        )
    return out


def check_finite(name: str, x: Any) -> None:
    if is_concrete(x):
        arr = np.asarray(x)
        if not np.all(np.isfinite(arr)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
            at = f" at index {bad[0] if len(bad) == 1 else bad}" if bad else ""
            raise ValueError(f"{name} must be finite, got {arr[bad]}{at}")


def check_bound(name: str, x: Any, *, gt: float | None = None, ge: float | None = None) -> None:
    """ValueError naming ``name`` unless every entry is > gt (or >= ge)."""
    if not is_concrete(x):
        return
    check_finite(name, x)
    arr = np.asarray(x)
    if gt is not None and not np.all(arr > gt):
        bad = arr[~(arr > gt)].flat[0]
        raise ValueError(f"{name} must be > {gt}, got {bad}")
    if ge is not None and not np.all(arr >= ge):
        bad = arr[~(arr >= ge)].flat[0]
        raise ValueError(f"{name} must be >= {ge}, got {bad}")


def broadcast_batch_shapes(what: dict[str, tuple[int, ...]]) -> tuple[int, ...]:
    """The common batch shape of several inputs, or a ValueError naming the ones that clash."""
    try:
        return tuple(np.broadcast_shapes(*what.values()))
    except ValueError:
        listing = ", ".join(f"{k} {v}" for k, v in what.items())
        raise ValueError(f"batch shapes do not broadcast: {listing}") from None


def as_count(name: str, value: Any, minimum: int = 1) -> int:
    """An integer >= minimum (numpy integers too); a ValueError naming ``name`` otherwise."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}") from None
    if n < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {n}")
    return n
