"""How a solve is run: one settings object for the integrator, one for batching.

Every function of mlvjax that solves an ODE takes a ``SolverSettings`` (``settings=``)
and, where it solves batches, a ``BatchSettings`` (``batch=``, in ``_engines``). The
integrator's defaults are defined here once; three named levels cover what the package needs:

- ``SolverSettings()``: Tsit5, rtol 1e-8, atol 1e-10 (simulations, scans, objectives);
- ``PRECISE``: rtol 1e-10, atol 1e-12, up to 1e7 steps (U-turn root finding, the search
  for attractors, Proposition 2 checks over long horizons);
- ``REFERENCE``: rtol 1e-12, atol 1e-14 (separatrices and the paper's inertial figures).
"""

import contextlib
import dataclasses
from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import as_count, as_float_array, check_bound


def _as_tolerance(name: str, value: Any) -> jax.Array:
    """A scalar float64 array > 0 (a leaf, so new values do not recompile)."""
    x = as_float_array(name, value)
    if x.ndim != 0:
        raise ValueError(f"{name} must be a scalar, got shape {x.shape}")
    check_bound(name, x, gt=0)
    return x


def usual_error_scale(y0, y1, rtol, atol):
    """diffrax's error scale of each state entry over a step from y0 to y1:
    atol + rtol max(|y0|, |y1|)."""
    return atol + jnp.maximum(jnp.abs(y0), jnp.abs(y1)) * rtol


class _ScaledPIDController(diffrax.PIDController):
    """diffrax's PID controller with each entry's error measured against
    ``error_scale(y0, y1, rtol, atol)`` instead of atol + rtol max(|y0|, |y1|): the error
    is rescaled by the ratio of the two scales and handed to diffrax's own rule."""

    error_scale: Callable | None = eqx.field(static=True, default=None)

    def adapt_step_size(
        self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
    ):
        y1 = jnp.where(jnp.isnan(y1_candidate).any(), y0, y1_candidate)  # as diffrax's _scale
        usual = usual_error_scale(y0, y1, self.rtol, self.atol)
        y_error = y_error * (usual / self.error_scale(y0, y1, self.rtol, self.atol))
        return super().adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
        )


def replace_fields(settings, changes: dict):
    """A settings object of the same class with ``changes`` applied, built by its
    constructor (so checked as a new one is); a ValueError names unknown fields."""
    fields = {f.name: getattr(settings, f.name) for f in dataclasses.fields(settings)}
    unknown = sorted(set(changes) - set(fields))
    name = type(settings).__name__
    if unknown:
        raise ValueError(f"{name} has no field(s) {unknown}; fields: {sorted(fields)}")
    return type(settings)(**{**fields, **changes})


class SolverSettings(eqx.Module):
    """The integrator of a solve (frozen; ``replace`` makes a modified copy).

    Parameters
    ----------
    solver
        a diffrax solver instance (default ``diffrax.Tsit5()``).
    rtol, atol
        the tolerances of diffrax's PID step-size controller (> 0; stored as arrays, so
        changing them does not recompile).
    dt0
        the first step (> 0), or None for diffrax's heuristic.
    max_steps
        steps per trajectory, rejected ones included (an integer >= 1).
    adjoint
        how ``jax.grad`` differentiates the solve (a ``diffrax.AbstractAdjoint``, default
        ``RecursiveCheckpointAdjoint``; ``diffrax.ForwardMode()`` for forward mode).
    """

    solver: diffrax.AbstractSolver
    rtol: jax.Array
    atol: jax.Array
    dt0: jax.Array | None
    max_steps: int = eqx.field(static=True)
    adjoint: diffrax.AbstractAdjoint

    def __init__(
        self, solver=None, rtol=1e-8, atol=1e-10, dt0=None, max_steps: int = 1_000_000, adjoint=None
    ):
        solver = diffrax.Tsit5() if solver is None else solver
        if not isinstance(solver, diffrax.AbstractSolver):
            raise ValueError(
                f"solver must be a diffrax solver instance such as diffrax.Tsit5(), got {solver!r}"
            )
        adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
        if not isinstance(adjoint, diffrax.AbstractAdjoint):
            raise ValueError(
                f"adjoint must be a diffrax adjoint such as diffrax.ForwardMode(), got {adjoint!r}"
            )
        self.solver = solver
        self.rtol = _as_tolerance("rtol", rtol)
        self.atol = _as_tolerance("atol", atol)
        self.dt0 = None if dt0 is None else _as_tolerance("dt0", dt0)
        self.max_steps = as_count("max_steps", max_steps)
        self.adjoint = adjoint

    def replace(self, **changes) -> "SolverSettings":
        """A copy with some fields changed (checked like the constructor's)."""
        return replace_fields(self, changes)

    def __repr__(self) -> str:
        """The settings with their tolerances as numbers (``rtol=1e-08``, not an array's
        shape), as signatures and ``help()`` show the defaults."""

        def value(x):
            try:
                return repr(float(x))
            except Exception:  # noqa: BLE001  (traced or batched: the array's own repr)
                return repr(x)

        fields = [
            f"solver={self.solver!r}",
            f"rtol={value(self.rtol)}",
            f"atol={value(self.atol)}",
            f"dt0={None if self.dt0 is None else value(self.dt0)}",
            f"max_steps={self.max_steps}",
            f"adjoint={self.adjoint!r}",
        ]
        return f"SolverSettings({', '.join(fields)})"

    def controller(self, error_scale=None) -> diffrax.PIDController:
        """diffrax's PID controller with these tolerances. error_scale(y0, y1, rtol, atol):
        the scale each entry's error is measured against (the state on axis 0; None:
        diffrax's atol + rtol max(|y0|, |y1|))."""
        if error_scale is None:
            return diffrax.PIDController(rtol=self.rtol, atol=self.atol)
        return _ScaledPIDController(rtol=self.rtol, atol=self.atol, error_scale=error_scale)

    def diffeqsolve(
        self, term, t0, t1, y0, *, args=None, saveat, event=None, error_scale=None
    ) -> diffrax.Solution:
        """diffrax.diffeqsolve with these settings, never raising for a failed solve
        (``throw=False``: the result code of each trajectory is returned instead)."""
        return diffrax.diffeqsolve(
            term,
            self.solver,
            t0,
            t1,
            self.dt0,
            y0,
            args=args,
            saveat=saveat,
            stepsize_controller=self.controller(error_scale),
            max_steps=self.max_steps,
            adjoint=self.adjoint,
            event=event,
            throw=False,
        )

    @property
    def is_implicit(self) -> bool:
        return isinstance(self.solver, diffrax.AbstractImplicitSolver)

    def describe(self) -> dict:
        """A JSON description (for stores and checkpoints)."""
        return {
            "solver": type(self.solver).__name__,
            "rtol": float(self.rtol),
            "atol": float(self.atol),
            "dt0": None if self.dt0 is None else float(self.dt0),
            "max_steps": self.max_steps,
            "adjoint": type(self.adjoint).__name__,
        }


PRECISE = SolverSettings(rtol=1e-10, atol=1e-12, max_steps=10_000_000)
REFERENCE = SolverSettings(rtol=1e-12, atol=1e-14)


_JVP_OF_VJP = "forward-mode autodiff (jvp) to a custom_vjp"


@contextlib.contextmanager
def reverse_mode_only(settings: SolverSettings):
    """JAX's error for ``jax.jvp`` through a reverse-mode solve, as a ValueError that names
    the setting to change."""
    try:
        yield
    except TypeError as e:
        if _JVP_OF_VJP not in str(e):
            raise
        raise ValueError(
            f"jax.jvp (forward mode) through a solve differentiated in reverse mode (adjoint "
            f"{type(settings.adjoint).__name__}): use SolverSettings(adjoint=diffrax.ForwardMode())"
        ) from None
