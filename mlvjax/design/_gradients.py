"""Gradients of objectives through diffrax: reverse or forward mode (chosen by a diffrax
adjoint), and batch gradients spread over devices."""

import functools
from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ._objectives import AbstractAggregate, Mean


def parallel_value_and_grad(objective: Callable, params, y0, *, devices=None,
                            aggregate: AbstractAggregate = Mean()):
    """Value and gradient of ``aggregate`` over a batch of initial states, the batch split
    over devices.

    objective(params, y0_piece) -> (value, aux) as ``speed_objective`` returns it (its
    ``aux.per_trajectory`` is used). Each device gets a piece of y0 and
    its own compiled reverse-mode gradient, dispatched asynchronously, so the pieces run at
    once (reverse-mode AD does not pass through ``simulate``'s ``shard_map``). The mean
    needs one pass; the soft minimum a forward pass for its weights first. Returns
    (value, per_trajectory), gradient; a failed trajectory makes the value NaN.
    """
    devices = list(jax.devices() if devices is None else devices)
    y0 = jnp.asarray(y0)
    n = y0.shape[0]
    k = max(1, min(len(devices), n))
    bounds = np.linspace(0, n, k + 1).astype(int)
    pieces = [(devices[i], y0[bounds[i]:bounds[i + 1]]) for i in range(k)]
    per_fn = _parallel_per(objective)
    if isinstance(aggregate, Mean):
        weights = [jnp.full(b - a, 1.0 / n) for a, b in zip(bounds[:-1], bounds[1:])]
    else:
        per = jnp.concatenate([jax.device_get(per_fn(jax.device_put(params, d), jax.device_put(y, d)))
                               for d, y in pieces])
        w = jax.grad(aggregate)(per)
        weights = [w[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
    grad_fn = _parallel_weighted(objective)
    outs = [grad_fn(jax.device_put(params, d), jax.device_put(y, d), jax.device_put(w, d))
            for (d, y), w in zip(pieces, weights)]  # dispatched asynchronously: runs in parallel
    per = jnp.concatenate([jax.device_get(o[0][1]) for o in outs])
    grad = jax.tree_util.tree_map(lambda *g: sum(jax.device_get(x) for x in g), *[o[1] for o in outs])
    return (aggregate(per), per), grad


# jax.jit, not eqx.filter_jit: the latter waited for each call here, which serialised the
# devices (params must then be a pytree of arrays); cached, so an optimiser's steps reuse
# the compiled functions
@functools.lru_cache(maxsize=16)
def _parallel_per(objective):
    return jax.jit(lambda p, y: objective(p, y)[1].per_trajectory)


@functools.lru_cache(maxsize=16)
def _parallel_weighted(objective):
    def weighted(p, y, w):
        per = objective(p, y)[1].per_trajectory
        return jnp.sum(w * per), per

    return jax.jit(jax.value_and_grad(weighted, has_aux=True))


def value_and_grad(objective: Callable, params,
                   adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint()):
    """(value, aux), gradient of ``objective(params, adjoint) -> (value, aux)``.

    adjoint: a diffrax adjoint, which ``objective`` passes on to its solves
    (``SolverSettings(adjoint=...)``). ``RecursiveCheckpointAdjoint`` (the default): reverse
    mode, cost a few forward solves, memory O(log steps); ``diffrax.ForwardMode()``:
    ``jax.jacfwd``, one tangent per parameter (for few parameters).
    """
    if isinstance(adjoint, diffrax.ForwardMode):
        flat, unravel = ravel_pytree(params)

        def fn(x):
            value, aux = objective(unravel(x), adjoint)
            return value, (value, aux)

        jac, out = jax.jacfwd(fn, has_aux=True)(flat)
        return out, unravel(jac)
    if not isinstance(adjoint, diffrax.AbstractAdjoint):
        raise ValueError(f"adjoint must be a diffrax adjoint, got {adjoint!r}")
    return eqx.filter_value_and_grad(lambda p: objective(p, adjoint), has_aux=True)(params)


