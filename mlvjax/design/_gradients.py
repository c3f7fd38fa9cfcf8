"""Gradients of objectives: reverse or forward mode, chosen by a diffrax adjoint (a
batch's reverse-mode gradient is by default the ensemble engine's discrete adjoint, which
``simulate`` spreads over the devices)."""

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
from jax.flatten_util import ravel_pytree


def value_and_grad(
    objective: Callable,
    params,
    adjoint: diffrax.AbstractAdjoint = diffrax.RecursiveCheckpointAdjoint(),
):
    """(value, aux) and the gradient of ``objective(params, adjoint) -> (value, aux)``.

    Parameters
    ----------
    objective
        ``(params, adjoint) -> (value, aux)``, value a scalar.
    params
        a pytree of arrays, the point of the gradient.
    adjoint
        a diffrax adjoint, which ``objective`` passes on to its solves
        (``SolverSettings(adjoint=...)``). ``RecursiveCheckpointAdjoint`` (the default):
        reverse mode, cost a few forward solves, memory O(log steps);
        ``diffrax.ForwardMode()``: ``jax.jacfwd``, one tangent per parameter (for few
        parameters).

    Returns
    -------
    tuple
        ((value, aux), gradient), the gradient shaped as ``params``.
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
