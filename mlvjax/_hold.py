"""``hold``: a value XLA's CPU runtime computes once and keeps.

XLA fuses elementwise work into the kernels that consume it, and when a value feeds several
kernels (the rows of a stacked output, the contractions of a transpose) it recomputes the
value inside each of them, unless the value ends in an operation it counts as expensive. A
division is one; dividing by a 1 that XLA cannot fold away (it comes out of an
``optimization_barrier``) changes no bit of a normal value (subnormals XLA's CPU runtime
flushes to zero in all its arithmetic) and makes XLA materialise it once. Measured uses:
the Fourier rotor's harmonic bases (``model._rotor``), sin and cos in the derivative rule of
``sincos`` (``model._trig``), the stages of a Runge-Kutta step in the ensemble engine's
discrete adjoint and the tape entries it reads for that step (``solve._ensemble``).
"""

import jax
import jax.numpy as jnp


def hold(*xs):
    """The arrays xs unchanged (x / 1, exact), each materialised once by XLA; one array for
    one argument, a tuple otherwise."""
    one = jax.lax.optimization_barrier(jnp.ones((), jnp.result_type(*xs)))
    out = tuple(x / one for x in xs)
    return out[0] if len(out) == 1 else out
