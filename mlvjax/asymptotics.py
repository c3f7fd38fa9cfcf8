"""Asymptotics of the rotor-driven speedup (Proposition 2, eq.appr, ap_phi).

With a periodic rotor, near the straight-line motion at large v1,
v1 ~ (Delta t)^(1/3), omega ~ -kdot / (b Delta^(1/3)) t^(-1/3),
theta_i ~ (-1)^(i+1) c_i kdot / b Delta^(-2/3) t^(-2/3),
phi_i ~ kdot / b (c_i + 2 sum_{j<i} c_j) Delta^(-2/3) t^(-2/3),
with Delta = 3 <kdot^2> / (b m). ``vehicle`` is a Vehicle or ReducedVehicle.
"""

import jax
import jax.numpy as jnp

from .dynamics import _alternating_sign, _exclusive_cumsum
from .rotor import AbstractRotor, kdot_max


def Delta(vehicle, rotor: AbstractRotor) -> jax.Array:
    """Delta = 3 <kdot^2> / (b m) (eq.appr)."""
    return 3 * rotor.mean_kdot_sq() / (vehicle.b * vehicle.mass)


def v1_law(t, vehicle, rotor) -> jax.Array:
    """(Delta t)^(1/3), the leading term of v1(t) (eq.appr)."""
    return jnp.cbrt(Delta(vehicle, rotor) * t)


def omega_law(t, vehicle, rotor) -> jax.Array:
    """-kdot(t) / (b Delta^(1/3)) t^(-1/3) (eq.appr)."""
    return -rotor.kdot(t) / (vehicle.b * jnp.cbrt(Delta(vehicle, rotor) * t))


def theta_law(t, vehicle, rotor) -> jax.Array:
    """(-1)^(i+1) c_i kdot(t) / b Delta^(-2/3) t^(-2/3), shape (..., N) (eq.appr)."""
    t = jnp.asarray(t)
    sign = _alternating_sign(vehicle.c.shape[-1])
    scale = rotor.kdot(t) / (vehicle.b * jnp.cbrt(Delta(vehicle, rotor) * t) ** 2)
    return sign * vehicle.c * scale[..., None]


def phi_law(t, vehicle, rotor) -> jax.Array:
    """kdot(t) / b (c_i + 2 sum_{j<i} c_j) Delta^(-2/3) t^(-2/3), shape (..., N) (ap_phi)."""
    t = jnp.asarray(t)
    scale = rotor.kdot(t) / (vehicle.b * jnp.cbrt(Delta(vehicle, rotor) * t) ** 2)
    return _lever_arms(vehicle) * scale[..., None]


def _lever_arms(vehicle) -> jax.Array:
    """c_i + 2 sum_{j<i} c_j: the distance from point C to trailer i's wheel pair when the
    vehicle is straight (ap_phi)."""
    return vehicle.c + 2 * _exclusive_cumsum(vehicle.c)


def envelopes(t, vehicle, rotor) -> dict[str, jax.Array]:
    """Amplitudes of the laws above over a rotor period, with max|kdot| for kdot(t):
    keys "v1_scaled" (t^(-1/3) v1 -> Delta^(1/3)), "omega", "phi" (shape (..., N))."""
    t = jnp.asarray(t)
    D = Delta(vehicle, rotor)
    kmax = kdot_max(rotor)
    omega = kmax / (vehicle.b * jnp.cbrt(D * t))
    phi = _lever_arms(vehicle) * (kmax / (vehicle.b * jnp.cbrt(D * t) ** 2))[..., None]
    return {"v1_scaled": jnp.cbrt(D) * jnp.ones_like(t), "omega": omega, "phi": phi}
