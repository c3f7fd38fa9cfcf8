"""Figures of merit of the speedup, to maximise.

A ``speed_objective`` solves the vehicle with its rotor from initial states (a batch for
robust design), applies a *measure* to each trajectory and an *aggregate* over the batch:

- measures: ``FinalSpeed()`` (v1(T)) and ``CubeRate(window)`` ((v1(t_b)^3 - v1(t_a)^3) /
  (t_b - t_a), the growth rate of v1^3 whose limit is Delta = 3 <kdot^2> / (b m), eq.appr,
  Proposition 2);
- aggregates: ``Mean()`` and ``SoftMin(temperature)`` (-T log mean exp(-x / T), the worst
  case as T -> 0).

Each is a small ``equinox.Module``: a new figure of merit is one more class.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import as_float_array, check_bound
from ..solve import BatchSettings, SolverSettings, check_settings, simulate


class ObjectiveAux(eqx.Module):
    """What an objective reports beside its value, per trajectory.

    Attributes
    ----------
    per_trajectory
        the measure of each trajectory (NaN where its solve failed).
    result
        the diffrax result codes.
    num_steps
        the solver steps.
    """

    per_trajectory: jax.Array
    result: jax.Array
    num_steps: jax.Array


class AbstractMeasure(eqx.Module):
    """What one trajectory contributes: ``measure(vehicle, rotor, y0, T, settings, batch)``
    returns (values, result codes, step counts) over the batch of y0."""

    @abc.abstractmethod
    def __call__(
        self, vehicle, rotor, y0, T: float, settings: SolverSettings, batch: BatchSettings
    ): ...

    def check(self, T: float) -> None:
        """A ValueError, before any solve, for a measure that does not fit the horizon T."""


class FinalSpeed(AbstractMeasure):
    """v1(T)."""

    def __call__(self, vehicle, rotor, y0, T, settings, batch):
        sol = simulate(vehicle, rotor, y0, T, settings=settings, batch=batch)
        return sol.v1[..., -1], sol.result, sol.num_steps


class CubeRate(AbstractMeasure):
    """The growth rate of v1^3 over a window: its limit is Delta = 3 <kdot^2> / (b m)
    (eq.appr).

    Parameters
    ----------
    window
        (t_a, t_b), 0 <= t_a < t_b <= T (default (0, T)).
    """

    window: tuple[float, float] | None = None

    def _window(self, T):
        return (0.0, T) if self.window is None else (float(self.window[0]), float(self.window[1]))

    def check(self, T):
        t_a, t_b = self._window(T)
        if not 0.0 <= t_a < t_b <= T:
            raise ValueError(f"window must satisfy 0 <= t_a < t_b <= T = {T}, got ({t_a}, {t_b})")

    def __call__(self, vehicle, rotor, y0, T, settings, batch):
        # final states only (SaveAt(t1=True)): diffrax checks SaveAt(ts=...) with a host
        # callback, which makes every call wait for the device (no parallel dispatch)
        t_a, t_b = self._window(T)
        y0 = jnp.asarray(y0)
        first = (
            simulate(vehicle, rotor, y0, t_a, settings=settings, batch=batch) if t_a > 0 else None
        )
        # a trajectory that failed before t_a restarts from y0 (its value is NaN'd below)
        start = (
            y0 if first is None else jnp.where(first.success[..., None], first.ys[..., -1, :], y0)
        )
        sol = simulate(vehicle, rotor, start, t_b, t0=t_a, settings=settings, batch=batch)
        per = (sol.v1[..., -1] ** 3 - start[..., 0] ** 3) / (t_b - t_a)
        if first is None:
            return per, sol.result, sol.num_steps
        result = jnp.where(first.result != 0, first.result, sol.result)
        return per, result, sol.num_steps + first.num_steps


class AbstractAggregate(eqx.Module):
    """The batch's figure of merit from per-trajectory values."""

    @abc.abstractmethod
    def __call__(self, per: jax.Array) -> jax.Array: ...


class Mean(AbstractAggregate):
    """The mean over the batch."""

    def __call__(self, per):
        return jnp.mean(per)


class SoftMin(AbstractAggregate):
    """The soft minimum -T log mean exp(-x / T) (the minimum as T -> 0).

    Parameters
    ----------
    temperature
        T > 0, in the units of the measure.
    """

    temperature: jax.Array

    def __init__(self, temperature):
        self.temperature = as_float_array("temperature", temperature)
        check_bound("temperature", self.temperature, gt=0)

    def __call__(self, per):
        T = self.temperature
        return -T * (jax.nn.logsumexp(-per / T) - jnp.log(per.size))


def speed_objective(
    vehicle,
    rotor,
    y0,
    T,
    *,
    measure: AbstractMeasure = FinalSpeed(),
    aggregate: AbstractAggregate = Mean(),
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
) -> tuple[jax.Array, ObjectiveAux]:
    """The figure of merit of a rotor and vehicle, to maximise. A failed solve makes
    the value non-finite (never a silent number).

    Parameters
    ----------
    vehicle
        a ``Vehicle``, leaves optionally batched.
    rotor
        any rotor, leaves optionally batched.
    y0
        shape (*batch, N+2) initial states (and/or a batch of vehicles or rotors).
    T
        the final time.
    measure
        ``FinalSpeed()``, ``CubeRate(window)`` or a goal on the pose (``Reach``,
        ``PassNear``, ``Heading``, ``Waypoints``: steering).
    aggregate
        ``Mean()`` or ``SoftMin(temperature)``.
    settings
        the integrator (its adjoint sets how gradients are taken).
    batch
        how the batch is solved (by default gradients by the ensemble engine's discrete
        adjoint, sharded over the devices).

    Returns
    -------
    tuple
        (value, ``ObjectiveAux``).
    """
    if not isinstance(measure, AbstractMeasure):
        raise ValueError(f"measure must be a mlvjax measure such as FinalSpeed(), got {measure!r}")
    if not isinstance(aggregate, AbstractAggregate):
        raise ValueError(f"aggregate must be Mean() or SoftMin(temperature), got {aggregate!r}")
    check_settings(settings, batch)
    T = float(T)
    measure.check(T)
    per, result, steps = measure(vehicle, rotor, y0, T, settings, batch)
    # a failed trajectory never reached its save times: make that loud, not a number (its
    # value and its gradient are NaN)
    per = per * jnp.where(result == 0, 1.0, jnp.nan)
    return aggregate(per), ObjectiveAux(per_trajectory=per, result=result, num_steps=steps)
