"""``compiled``: a model function as one compiled call, for eager callers.

Called outside ``jit``, a function of a few dozen ``jnp`` operations runs each as a program
of its own, and XLA compiles each for every new shape (tens of milliseconds apiece: a
16-harmonic Fourier rotor's kdot took 0.5-0.9 s on a new array of times, and 9 ms on the
next call, for the dispatch of a hundred operations). As one ``equinox.filter_jit`` call
it compiles once per shape and structure (0.2 s; 0.5 ms the next call). Python floats are
made arrays first: ``filter_jit`` would otherwise take each as a static value and compile
again for every time ``t`` a caller passes (integers stay static: they set sizes, such as
the number of points of a grid). Inside ``jit``, ``grad`` or ``vmap`` the call is inlined
into the caller's program, so the program that runs is the same.
"""

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

import equinox as eqx
import jax
import jax.numpy as jnp

P = ParamSpec("P")
R = TypeVar("R")


def _traced_float(x):
    return jnp.asarray(x) if isinstance(x, float) else x


def compiled(fn: Callable[P, R]) -> Callable[P, R]:
    """``fn`` compiled as one call (``equinox.filter_jit``), its Python floats traced."""
    jitted = eqx.filter_jit(fn)

    @functools.wraps(fn)
    def call(*args: P.args, **kwargs: P.kwargs) -> R:
        return jitted(*jax.tree.map(_traced_float, args), **jax.tree.map(_traced_float, kwargs))

    return call
