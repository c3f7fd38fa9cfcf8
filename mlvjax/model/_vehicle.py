"""Mass-geometric parameters of an (N+1)-link vehicle (the paper's Table 1) and the
reduced parameters the equations of motion depend on (eq_J_m)."""

from typing import ClassVar

import equinox as eqx
import jax
import numpy as np

from .._batching import batch_shape, on_host
from .._checks import as_float_array, check_bound, check_finite, is_concrete


def _derived(formula, *xs):
    """``formula(xp, *xs)`` by ``on_host``: a new concrete vehicle's derived parameters
    compile nothing."""
    with np.errstate(over="ignore", invalid="ignore"):  # overflow: Vehicle names it
        return on_host(formula, *xs)


class _VehicleParameters(eqx.Module):
    """What every vehicle-parameter Module shares: N from the trailer arrays (the field c)
    and the batch shape from the leading axes of its fields (``_event_ndim``)."""

    c: eqx.AbstractVar[jax.Array]

    @property
    def N(self) -> int:
        """Number of trailer platforms."""
        return self.c.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch axes (``()`` for a single vehicle)."""
        return batch_shape(self)


class ReducedVehicle(_VehicleParameters):
    """The parameters that enter the reduced equations (eq_J_m, eq_TC).

    Parameters
    ----------
    b
        m0 * a0, the sleigh's mass times the distance from its centre of mass to its wheel
        pair.
    mass
        total mass m = m0 + sum(m_i) (the paper's ``m``).
    J
        I0 + m0 a0^2, the sleigh's moment of inertia about its wheel pair.
    mu
        shape (N,), mu_i = (I_i + m_i a_i (a_i - 2 c_i)) / c_i^2.
    c
        shape (N,), the distance from trailer i's front hinge to its wheel pair (the trailer
        is 2 c_i long, assumption C1).
    """

    b: jax.Array
    mass: jax.Array
    J: jax.Array
    mu: jax.Array
    c: jax.Array

    _event_ndim: ClassVar[dict[str, int]] = {"b": 0, "mass": 0, "J": 0, "mu": 1, "c": 1}

    def __init__(self, b, mass, J, mu, c):
        self.b = as_float_array("b", b)
        self.mass = as_float_array("m", mass)
        self.J = as_float_array("J", J)
        self.c = as_float_array("c", c, ndim_min=1)
        self.mu = as_float_array("mu", mu, ndim_min=1)
        if self.mu.shape[-1] != self.c.shape[-1]:
            raise ValueError(
                f"ReducedVehicle: mu and c must have the same length N, got "
                f"len(mu)={self.mu.shape[-1]}, len(c)={self.c.shape[-1]}"
            )
        check_bound("b", self.b, ge=0)
        check_bound("m", self.mass, gt=0)
        check_bound("J", self.J, gt=0)
        check_bound("c", self.c, gt=0)
        check_finite("mu", self.mu)
        if is_concrete(self.mass, self.mu):
            phi0_min = np.asarray(self.mass) - np.sum(
                np.maximum(0.0, -np.asarray(self.mu)), axis=-1
            )
            if not np.all(phi0_min > 0):
                raise ValueError(
                    "ReducedVehicle: m + sum(negative mu_i) must be > 0 so that Phi0 > 0 "
                    f"(eq_TC), got {phi0_min.flat[int(np.argmin(phi0_min))]}"
                )
        batch_shape(self)

    def reduced(self) -> "ReducedVehicle":
        return self


class Vehicle(_VehicleParameters):
    """A Chaplygin sleigh with a rotor towing N trailer platforms (paper, Table 1).

    Any leaf may carry leading batch axes: a Vehicle with ``m0.shape == (B,)`` and
    ``c.shape == (B, N)`` is a batch of B vehicles. N = 0 (empty arrays) is the bare sleigh.
    Derived: ``J``, ``mass`` (the paper's total mass m), ``b``, ``mu`` (eq_J_m).

    Parameters
    ----------
    m0
        mass of the sleigh (the leading platform with the rotor).
    I0
        central moment of inertia of the sleigh, the rotor's included (Remark after eq.T_0).
    a0
        distance from the sleigh's centre of mass to the centre of its wheel pair (point C).
    m, I
        shape (N,), mass and central moment of inertia of trailer i = 1..N.
    a
        shape (N,), distance from trailer i's front hinge to its centre of mass.
    c
        shape (N,), distance from trailer i's front hinge to its wheel pair; the next hinge
        is at 2 c_i (assumption C1).
    """

    m0: jax.Array
    I0: jax.Array
    a0: jax.Array
    m: jax.Array
    I: jax.Array  # noqa: E741 (the paper's notation)
    a: jax.Array
    c: jax.Array

    _event_ndim: ClassVar[dict[str, int]] = {
        "m0": 0,
        "I0": 0,
        "a0": 0,
        "m": 1,
        "I": 1,
        "a": 1,
        "c": 1,
    }

    def __init__(self, m0, I0, a0, m=(), I=(), a=(), c=()):  # noqa: E741
        self.m0 = as_float_array("m0", m0)
        self.I0 = as_float_array("I0", I0)
        self.a0 = as_float_array("a0", a0)
        self.m = as_float_array("m", m, ndim_min=1)
        self.I = as_float_array("I", I, ndim_min=1)
        self.a = as_float_array("a", a, ndim_min=1)
        self.c = as_float_array("c", c, ndim_min=1)
        lengths = {k: getattr(self, k).shape[-1] for k in ("m", "I", "a", "c")}
        if len(set(lengths.values())) != 1:
            raise ValueError(
                "Vehicle: the trailer arrays must all have length N, got "
                + ", ".join(f"len({k})={v}" for k, v in lengths.items())
            )
        check_bound("m0", self.m0, gt=0)
        check_bound("I0", self.I0, gt=0)
        check_bound("a0", self.a0, ge=0)
        check_bound("m", self.m, gt=0)
        check_bound("I", self.I, gt=0)
        check_finite("a", self.a)
        check_bound("c", self.c, gt=0)
        batch_shape(self)  # raises if the batch axes of the fields do not broadcast
        if is_concrete(self.m0, self.I0, self.a0, self.m, self.I, self.a, self.c):
            for name in ("J", "mass", "b", "mu"):  # e.g. I0 = 1e308 and a0 = 1e200: J = inf
                value = np.asarray(getattr(self, name))
                if not np.all(np.isfinite(value)):
                    raise ValueError(
                        f"Vehicle: the derived parameter {name} (eq_J_m) overflows "
                        f"to {value.flat[int(np.argmax(~np.isfinite(value)))]}: "
                        "scale the parameters down"
                    )

    @property
    def J(self) -> jax.Array:
        """I0 + m0 a0^2 (eq_J_m)."""
        return _derived(lambda xp, I0, m0, a0: I0 + m0 * a0**2, self.I0, self.m0, self.a0)

    @property
    def mass(self) -> jax.Array:
        """Total mass m = sum_{i=0}^N m_i (eq_J_m)."""
        return _derived(lambda xp, m0, m: m0 + xp.sum(m, axis=-1), self.m0, self.m)

    @property
    def b(self) -> jax.Array:
        """m0 a0 (eq_J_m)."""
        return _derived(lambda xp, m0, a0: m0 * a0, self.m0, self.a0)

    @property
    def mu(self) -> jax.Array:
        """mu_i = (I_i + m_i a_i (a_i - 2 c_i)) / c_i^2 (eq_J_m)."""
        return _derived(
            lambda xp, I, m, a, c: (I + m * a * (a - 2 * c)) / c**2,  # noqa: E741
            self.I,
            self.m,
            self.a,
            self.c,
        )

    def reduced(self) -> ReducedVehicle:
        """The reduced parameters (b, m, J, mu, c) that the equations of motion use."""
        return ReducedVehicle(b=self.b, mass=self.mass, J=self.J, mu=self.mu, c=self.c)

    @classmethod
    def from_reduced(cls, *, b, m, J, c, mu=None) -> "Vehicle":
        """A physical vehicle with the given reduced parameters (eq_J_m).

        The reduced equations depend on b, m (total mass), J, mu and c only; the paper's
        Fig. 4 is given this way (b = 0.5, m = 3, J = 1). The realisation is one canonical
        choice: each trailer's centre of mass at its wheel pair (a_i = c_i, so
        I_i = c_i^2 (mu_i + m_i)), trailer masses m_i = max(0, -mu_i) plus an equal share of
        the remaining mass, and the sleigh mass m0 halfway between b^2 / J and that remaining
        mass (a0 = b / m0, I0 = J - b a0). Only positions of the centres of mass (not
        the motion) depend on this choice.

        Raises ValueError when b < 0, m <= 0, J <= 0, c_i <= 0, when Phi0 can vanish
        (m + sum of the negative mu_i <= 0) or when no physical vehicle has these values
        (b^2 / J >= m - sum max(0, -mu_i), which forces m0 a0^2 >= J).
        """
        c = as_float_array("c", c, ndim_min=1)
        mu = np.zeros(c.shape) if mu is None else mu
        red = ReducedVehicle(b=b, mass=m, J=J, mu=mu, c=c)  # checks every bound
        N = red.N

        def realise(xp, b, m, J, mu, c):
            deficit = xp.sum(xp.maximum(0.0, -mu), axis=-1)
            free = m - deficit  # mass not needed to keep every I_i > 0
            bound = b**2 / J  # m0 must exceed this so that I0 = J - m0 a0^2 > 0
            m0 = free if N == 0 else 0.5 * (free + bound)
            share = (free - m0) / max(N, 1)
            m_i = xp.maximum(0.0, -mu) + share[..., None]
            a0 = b / m0
            fields = dict(m0=m0, I0=J - b * a0, a0=a0, m=m_i, I=c**2 * (mu + m_i), a=c, c=c)
            return free, bound, fields

        free, bound, fields = _derived(realise, red.b, red.mass, red.J, red.mu, red.c)
        if is_concrete(free, bound) and not np.all(np.asarray(bound) < np.asarray(free)):
            raise ValueError(
                "Vehicle.from_reduced: no physical vehicle has these parameters: b**2/J must "
                f"be < m - sum(max(0, -mu_i)), got b**2/J = {np.max(np.asarray(bound))} and "
                f"m - sum(max(0, -mu_i)) = {np.min(np.asarray(free))}"
            )
        return cls(**fields)
