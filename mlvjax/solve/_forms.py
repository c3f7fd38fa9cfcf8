"""Formulations of the equations of motion that ``simulate`` can integrate.

Each form is one final class of ``AbstractForm`` (equinox's abstract/final pattern) that says
what its state is, which vehicles it takes, its vector field, and how its state maps to the
canonical phi-form state [v1, omega, phi_1..phi_N]:

- ``PhiForm()``: [v1, omega, phi] (eq_dvdw, eq_dphi), the default;
- ``ThetaForm()``: [v1, omega, theta] (eq_dvdwk);
- ``GeneralForm()``: [v1, omega, phi] for a ``GeneralVehicle`` (beyond B1 and C1), the vector
  field from the Lagrange-d'Alembert model on the constraint manifold;
- ``FullForm(alpha)``: [q, qdot] with q = (x, y, psi, phi), the Lagrange-d'Alembert equations
  solved as an index-1 DAE, with Baumgarte stabilisation alpha >= 0 of the skate constraints;
- ``EnergyForm()``: [vartheta, phi, t, h] on an energy level in the time tau (eq_vartheta,
  eq_vartheta2), k = 0 only (``mlvjax.model.energy_level``).

A new formulation (the (p, q, theta) system in the time tau) is one more final class.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from ..model import (
    GeneralVehicle,
    ReducedVehicle,
    Vehicle,
    energy_level,
    lagrange,
    phi_from_theta,
    reduced_vector_field,
    theta_vector_field,
)


class AbstractForm(eqx.Module):
    """A formulation of the equations of motion.

    ``vector_field(t, y, params, rotor)`` is dy/dt of the core state (no kinematics), with
    params = ``vehicle.reduced()``; ``state_size(N)`` its length; ``to_phi(ys, params)``
    maps core states (leading time axis, one unbatched params) to [v1, omega, phi].
    ``pose(ys)`` gives (x, y, psi) for a form whose state holds them (``holds_pose``; for
    the others ``kinematics=True`` appends them, eq_kin); ``physical_time(ts, ys, params)``
    the time t of each save (ts itself unless the form runs in a rescaled time).
    """

    vehicle_types: ClassVar[tuple[type, ...]]
    layout: ClassVar[str]
    inertial: ClassVar[bool] = False  # holds for k = 0 only
    rescaled_time: ClassVar[bool] = False  # the independent variable is not t
    holds_pose: ClassVar[bool] = False  # the state holds (x, y, psi)

    @abc.abstractmethod
    def vector_field(self, t, y, params, rotor) -> jax.Array:
        ...

    def state_size(self, N: int) -> int:
        return N + 2

    def to_phi(self, ys, params) -> jax.Array:
        return ys

    def pose(self, ys) -> tuple[jax.Array, jax.Array, jax.Array]:
        raise ValueError(f"form {self.name} does not hold x, y, psi in its state")

    def physical_time(self, ts, ys, params) -> jax.Array:
        return ts

    @property
    def name(self) -> str:
        return type(self).__name__


class PhiForm(AbstractForm):
    """[v1, omega, phi_1..phi_N] (eq_dvdw, eq_dphi)."""

    vehicle_types: ClassVar[tuple[type, ...]] = (Vehicle, ReducedVehicle)
    layout: ClassVar[str] = "v1, omega, phi_1..phi_N"

    def vector_field(self, t, y, params, rotor):
        return reduced_vector_field(t, y, params, rotor)


class ThetaForm(AbstractForm):
    """[v1, omega, theta_1..theta_N] (eq_dvdwk)."""

    vehicle_types: ClassVar[tuple[type, ...]] = (Vehicle, ReducedVehicle)
    layout: ClassVar[str] = "v1, omega, theta_1..theta_N"

    def vector_field(self, t, y, params, rotor):
        return theta_vector_field(t, y, params, rotor)

    def to_phi(self, ys, params):
        return jnp.concatenate([ys[..., :2], phi_from_theta(ys[..., 2:])], axis=-1)  # eq_theta_i


class GeneralForm(AbstractForm):
    """[v1, omega, phi_1..phi_N] of a ``GeneralVehicle``, by the Lagrange-d'Alembert model."""

    vehicle_types: ClassVar[tuple[type, ...]] = (GeneralVehicle,)
    layout: ClassVar[str] = "v1, omega, phi_1..phi_N"

    def vector_field(self, t, y, params, rotor):
        return lagrange.general_vector_field(t, y, params, rotor)


class FullForm(AbstractForm):
    """[q, qdot], q = (x, y, psi, phi_1..phi_N): the full-coordinate DAE.

    alpha: Baumgarte stabilisation of the skate constraints (>= 0; 0 is the plain
    index-reduced DAE).
    """

    alpha: float = eqx.field(static=True, default=0.0)
    vehicle_types: ClassVar[tuple[type, ...]] = (GeneralVehicle,)
    layout: ClassVar[str] = "x, y, psi, phi_1..phi_N and their rates"
    holds_pose: ClassVar[bool] = True

    def __check_init__(self):
        if not (isinstance(self.alpha, (int, float)) and self.alpha >= 0):
            raise ValueError(f"FullForm: alpha must be a number >= 0, got {self.alpha!r}")

    def vector_field(self, t, y, params, rotor):
        return lagrange.full_vector_field(t, y, params, rotor, alpha=float(self.alpha))

    def state_size(self, N):
        return 2 * (N + 3)

    def to_phi(self, ys, params):
        return lagrange.reduced_from_full(ys, params.N)

    def pose(self, ys):
        return ys[..., 0], ys[..., 1], ys[..., 2]


class EnergyForm(AbstractForm):
    """[vartheta, phi_1..phi_N, t, h] on an energy level, in the time tau (k = 0)."""

    vehicle_types: ClassVar[tuple[type, ...]] = (Vehicle, ReducedVehicle)
    layout: ClassVar[str] = "vartheta, phi_1..phi_N, t, h"
    inertial: ClassVar[bool] = True
    rescaled_time: ClassVar[bool] = True

    def vector_field(self, t, y, params, rotor):
        return energy_level.energy_level_vector_field(t, y, params, rotor)

    def state_size(self, N):
        return N + 3

    def to_phi(self, ys, params):
        return energy_level.from_energy_level(ys, params)

    def physical_time(self, ts, ys, params):
        return ys[..., params.N + 1]
