"""Formulations of the reduced system that ``simulate`` can integrate.

A ``Form`` names a state layout, its vector field and the maps to and from the canonical
phi-form state [v1, omega, phi_1..phi_N]. Further formulations (the energy-level system in
(vartheta, phi), the (p, q, theta) system in the time tau) plug in here.
"""

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .dynamics import phi_from_theta, reduced_vector_field, theta_from_phi, theta_vector_field


@dataclass(frozen=True)
class Form:
    """A formulation of the reduced equations.

    name: how ``simulate(form=...)`` refers to it.
    vector_field: (t, y, vehicle, rotor) -> dy/dt for the core state (no kinematics).
    to_phi, from_phi: maps between this form's core state and [v1, omega, phi].
    """

    name: str
    vector_field: Callable
    to_phi: Callable[[jax.Array], jax.Array]
    from_phi: Callable[[jax.Array], jax.Array]


def _map_angles(fn):
    def mapped(y):
        return jnp.concatenate([y[..., :2], fn(y[..., 2:])], axis=-1)

    return mapped


PHI = Form("phi", reduced_vector_field, to_phi=lambda y: y, from_phi=lambda y: y)
THETA = Form(
    "theta",
    theta_vector_field,
    to_phi=_map_angles(phi_from_theta),  # eq_theta_i inverted
    from_phi=_map_angles(theta_from_phi),  # eq_theta_i
)

FORMS: dict[str, Form] = {f.name: f for f in (PHI, THETA)}


def get_form(form: "str | Form") -> Form:
    if isinstance(form, Form):
        return form
    try:
        return FORMS[form]
    except KeyError:
        raise ValueError(f"form must be one of {sorted(FORMS)}, got {form!r}") from None
