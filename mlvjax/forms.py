"""Formulations of the equations of motion that ``simulate`` can integrate.

A ``Form`` names a state layout, its vector field, the vehicle type it takes and the map from
its state to the canonical phi-form state [v1, omega, phi_1..phi_N]:

- ``"phi"``: [v1, omega, phi] (eq_dvdw, eq_dphi), the default;
- ``"theta"``: [v1, omega, theta] (eq_dvdwk);
- ``"general"``: [v1, omega, phi] for a ``GeneralVehicle`` (beyond B1 and C1), the vector
  field from the Lagrange-d'Alembert model on the constraint manifold;
- ``"full"``: [q, qdot] with q = (x, y, psi, phi), the Lagrange-d'Alembert equations solved as
  an index-1 DAE (``full_form(alpha)`` for Baumgarte stabilisation alpha);
- ``"energy"``: [vartheta, phi, t, h] on an energy level in the time tau (eq_vartheta,
  eq_vartheta2), k = 0 only (``mlvjax.energy_level``).

Further formulations (the (p, q, theta) system in the time tau) plug in here.
"""

import functools
from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp

from . import energy_level, lagrange
from .dynamics import phi_from_theta, reduced_vector_field, theta_vector_field
from .general import GeneralVehicle
from .vehicle import ReducedVehicle, Vehicle


@dataclass(frozen=True)
class Form:
    """A formulation of the equations of motion.

    name: how ``simulate(form=...)`` refers to it.
    vector_field: (t, y, params, rotor) -> dy/dt for the core state (no kinematics), where
        params is ``vehicle.reduced()``.
    n_core: N -> length of the core state.
    to_phi: (y, params) -> [v1, omega, phi] for core states with a leading time axis, params
        one (unbatched) ``vehicle.reduced()``.
    vehicle_types: the vehicle classes it accepts.
    pose: (y, params) -> (x, y, psi) when the core state holds the pose, else None (then
        ``kinematics=True`` appends it, eq_kin).
    inertial: the form holds only for k = 0 (a ZeroRotor).
    physical_time: (y, params) -> t when the independent variable is a rescaled time (tau)
        and the state carries t; None when it is t itself.
    """

    name: str
    vector_field: Callable
    n_core: Callable[[int], int]
    to_phi: Callable
    vehicle_types: tuple[type, ...]
    pose: Callable | None = None
    inertial: bool = False
    physical_time: Callable | None = None


def _reduced_size(N: int) -> int:
    return N + 2


def _identity(y, params):
    return y


def _theta_to_phi(y, params):
    return jnp.concatenate([y[..., :2], phi_from_theta(y[..., 2:])], axis=-1)  # eq_theta_i


def _full_pose(y, params):
    return y[..., 0], y[..., 1], y[..., 2]


def _full_to_phi(y, params):
    return lagrange.reduced_from_full(y, params.N)


PHI = Form("phi", reduced_vector_field, _reduced_size, _identity, (Vehicle, ReducedVehicle))
THETA = Form("theta", theta_vector_field, _reduced_size, _theta_to_phi, (Vehicle, ReducedVehicle))
GENERAL = Form("general", lagrange.general_vector_field, _reduced_size, _identity, (GeneralVehicle,))


@functools.cache
def full_form(alpha: float = 0.0) -> Form:
    """The full-coordinate form with Baumgarte stabilisation alpha >= 0 of the skate
    constraints (alpha = 0: the plain index-reduced DAE)."""
    if not alpha >= 0:
        raise ValueError(f"alpha must be >= 0, got {alpha}")
    return Form(
        "full",
        functools.partial(lagrange.full_vector_field, alpha=float(alpha)),
        lambda N: 2 * (N + 3),
        _full_to_phi,
        (GeneralVehicle,),
        pose=_full_pose,
    )


ENERGY = Form(
    "energy",
    energy_level.energy_level_vector_field,
    lambda N: N + 3,
    energy_level.from_energy_level,
    (Vehicle, ReducedVehicle),
    inertial=True,
    physical_time=lambda y, params: y[..., params.N + 1],
)

FORMS: dict[str, Form] = {f.name: f for f in (PHI, THETA, GENERAL, full_form(), ENERGY)}


def get_form(form: "str | Form") -> Form:
    if isinstance(form, Form):
        return form
    try:
        return FORMS[form]
    except KeyError:
        raise ValueError(f"form must be one of {sorted(FORMS)}, got {form!r}") from None
