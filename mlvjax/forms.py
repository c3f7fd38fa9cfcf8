"""Formulations of the equations of motion that ``simulate`` can integrate.

A ``Form`` names a state layout, its vector field, the vehicle type it takes and the map from
its state to the canonical phi-form state [v1, omega, phi_1..phi_N]:

- ``"phi"``: [v1, omega, phi] (eq_dvdw, eq_dphi), the default;
- ``"theta"``: [v1, omega, theta] (eq_dvdwk);
- ``"general"``: [v1, omega, phi] for a ``GeneralVehicle`` (beyond B1 and C1), the vector
  field from the Lagrange-d'Alembert model on the constraint manifold;
- ``"full"``: [q, qdot] with q = (x, y, psi, phi), the Lagrange-d'Alembert equations solved as
  an index-1 DAE (``full_form(alpha)`` for Baumgarte stabilisation alpha).

Further formulations (the energy-level system in (vartheta, phi), the (p, q, theta) system in
the time tau) plug in here.
"""

import functools
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from . import lagrange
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
    to_phi: (y, N) -> [v1, omega, phi] for core states with any leading axes.
    vehicle_types: the vehicle classes it accepts.
    pose: (y, N) -> (x, y, psi) when the core state holds the pose, else None (then
        ``kinematics=True`` appends it, eq_kin).
    """

    name: str
    vector_field: Callable
    n_core: Callable[[int], int]
    to_phi: Callable[[jax.Array, int], jax.Array]
    vehicle_types: tuple[type, ...]
    pose: Callable[[jax.Array, int], tuple[jax.Array, jax.Array, jax.Array]] | None = None


def _reduced_size(N: int) -> int:
    return N + 2


def _identity(y, N):
    return y


def _theta_to_phi(y, N):
    return jnp.concatenate([y[..., :2], phi_from_theta(y[..., 2:])], axis=-1)  # eq_theta_i


def _full_pose(y, N):
    return y[..., 0], y[..., 1], y[..., 2]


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
        lambda y, N: lagrange.reduced_from_full(y, N),
        (GeneralVehicle,),
        pose=_full_pose,
    )


FORMS: dict[str, Form] = {f.name: f for f in (PHI, THETA, GENERAL, full_form())}


def get_form(form: "str | Form") -> Form:
    if isinstance(form, Form):
        return form
    try:
        return FORMS[form]
    except KeyError:
        raise ValueError(f"form must be one of {sorted(FORMS)}, got {form!r}") from None
