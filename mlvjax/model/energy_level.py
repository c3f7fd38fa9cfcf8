"""The inertial motion (k = 0) on an energy level E = h (paper Sec. 3).

On E = h (eqE) put v1 = sqrt(2h / Phi0(phi)) cos vartheta, omega = sqrt(2h / J) sin vartheta
and rescale time, dt = sqrt(Phi0(phi)) / sqrt(2h) dtau. Then vartheta decouples (eq_vartheta)
and the angles follow eq_vartheta2; neither depends on h. The state used here is

    y = [vartheta, phi_1, ..., phi_N, t, h]

in the time tau: t(tau) is carried along (t' = sqrt(Phi0) / sqrt(2h)) so that solutions map
back to the physical time, and h (constant) so that they map back to (v1, omega, phi).

The invariant manifolds M_+ = {vartheta = 0} and M_- = {vartheta = pi} (eqInvariant2) carry
the flow eqInvariant, the same up to time reversal.
"""

import jax
import jax.numpy as jnp

from ._dynamics import Phi_functions, alternating_sign, energy, theta_from_phi
from ._trig import sin, sincos


def _Phi0(phi, vehicle):
    return Phi_functions(theta_from_phi(phi), vehicle)[0]


def energy_level_vector_field(tau, y, vehicle, rotor=None) -> jax.Array:
    """d/dtau of [vartheta, phi, t, h] (eq_vartheta, eq_vartheta2); k = 0 (the rotor
    argument, if any, must be a ZeroRotor: ``simulate`` checks it)."""
    N = vehicle.c.shape[-1]
    vt, phi, h = y[0], y[1 : 1 + N], y[-1]
    Phi0 = _Phi0(phi, vehicle)
    s_vt, c_vt = sincos(vt)
    vt_dot = -vehicle.b / vehicle.J * s_vt  # eq_vartheta
    sign = -alternating_sign(N)  # (-1)^i
    theta = theta_from_phi(phi)
    phi_dot = (
        sign / vehicle.c * c_vt * sin(theta) - jnp.sqrt(Phi0 / vehicle.J) * s_vt
    )  # eq_vartheta2
    t_dot = jnp.sqrt(Phi0 / (2 * h))  # dt = sqrt(Phi0) / sqrt(2h) dtau
    return jnp.concatenate([vt_dot[None], phi_dot, t_dot[None], jnp.zeros(1)])


def to_energy_level(y, vehicle, t=0.0) -> jax.Array:
    """[vartheta, phi, t, h] from a phi-form state [v1, omega, phi] at time t."""
    N = vehicle.c.shape[-1]
    y = jnp.asarray(y)
    v1, omega, phi = y[..., 0], y[..., 1], y[..., 2 : 2 + N]
    h = energy(y, vehicle)
    vt = jnp.arctan2(omega * jnp.sqrt(vehicle.J), v1 * jnp.sqrt(_Phi0(phi, vehicle)))
    t = jnp.broadcast_to(jnp.asarray(t, dtype=jnp.float64), h.shape)
    return jnp.concatenate([vt[..., None], phi, t[..., None], h[..., None]], axis=-1)


def from_energy_level(y, vehicle) -> jax.Array:
    """[v1, omega, phi] from [vartheta, phi, t, h] (any leading axes)."""
    N = vehicle.c.shape[-1]
    vt, phi, h = y[..., 0], y[..., 1 : 1 + N], y[..., -1]
    v1 = jnp.sqrt(2 * h / _Phi0(phi, vehicle)) * jnp.cos(vt)
    omega = jnp.sqrt(2 * h / vehicle.J) * jnp.sin(vt)
    return jnp.concatenate([v1[..., None], omega[..., None], phi], axis=-1)


def manifold_vector_field(tau, phi, vehicle, sign=1) -> jax.Array:
    """phi' = +-(-1)^i sin(theta_i) / c_i on M_+ (sign = +1) or M_- (sign = -1)
    (eqInvariant): the flow on M_- is the flow on M_+ with tau -> -tau."""
    N = phi.shape[-1]
    return sign * (-alternating_sign(N)) / vehicle.c * sin(theta_from_phi(phi))
