"""Asymptotics of the rotor-driven speedup (Proposition 2, eq.appr, ap_phi).

With a periodic rotor, near the straight-line motion at large v1,
v1 ~ (Delta t)^(1/3), omega ~ -kdot / (b Delta^(1/3)) t^(-1/3),
theta_i ~ (-1)^(i+1) c_i kdot / b Delta^(-2/3) t^(-2/3),
phi_i ~ kdot / b (c_i + 2 sum_{j<i} c_j) Delta^(-2/3) t^(-2/3),
with Delta = 3 <kdot^2> / (b m). ``vehicle`` is a Vehicle or ReducedVehicle.

The averaged equation behind these laws, p' = -(Delta/3) p^4 for p = 1/v1 (eq_p), integrates
exactly to v1^3 = v1(0)^3 + Delta t. Every law therefore takes an optional ``v1_0``: with it,
t is replaced by the effective time t + v1(0)^3 / Delta, which is what a trajectory started
at finite speed follows (without it, the leading terms of eq.appr as printed).
"""

import jax
import jax.numpy as jnp

from .dynamics import _alternating_sign, _exclusive_cumsum
from .rotor import AbstractRotor, kdot_max


def Delta(vehicle, rotor: AbstractRotor) -> jax.Array:
    """Delta = 3 <kdot^2> / (b m) (eq.appr)."""
    return 3 * rotor.mean_kdot_sq() / (vehicle.b * vehicle.mass)


def v1_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """(Delta t)^(1/3), the leading term of v1(t) (eq.appr); with v1_0,
    (v1_0^3 + Delta t)^(1/3), the exact solution of the averaged eq_p."""
    t = jnp.asarray(t)
    D = Delta(vehicle, rotor)
    return jnp.cbrt(D * t if v1_0 is None else v1_0**3 + D * t)


def omega_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """-kdot(t) / (b Delta^(1/3)) t^(-1/3) (eq.appr), i.e. -kdot / (b v1)."""
    return -rotor.kdot(t) / (vehicle.b * v1_law(t, vehicle, rotor, v1_0))


def theta_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """(-1)^(i+1) c_i kdot(t) / b Delta^(-2/3) t^(-2/3), shape (..., N) (eq.appr)."""
    sign = _alternating_sign(vehicle.c.shape[-1])
    scale = rotor.kdot(t) / (vehicle.b * v1_law(t, vehicle, rotor, v1_0) ** 2)
    return sign * vehicle.c * scale[..., None]


def phi_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """kdot(t) / b (c_i + 2 sum_{j<i} c_j) Delta^(-2/3) t^(-2/3), shape (..., N) (ap_phi)."""
    scale = rotor.kdot(t) / (vehicle.b * v1_law(t, vehicle, rotor, v1_0) ** 2)
    return _lever_arms(vehicle) * scale[..., None]


def _lever_arms(vehicle) -> jax.Array:
    """c_i + 2 sum_{j<i} c_j: the distance from point C to trailer i's wheel pair when the
    vehicle is straight (ap_phi)."""
    return vehicle.c + 2 * _exclusive_cumsum(vehicle.c)


def envelopes(t, vehicle, rotor, v1_0=None) -> dict[str, jax.Array]:
    """Amplitudes of the laws above, max|kdot| in place of kdot(t): keys "v1_scaled"
    (t^(-1/3) v1_law), "v1_limit" (Delta^(1/3), its limit), "omega", "phi" (shape (..., N))."""
    t = jnp.asarray(t)
    v1 = v1_law(t, vehicle, rotor, v1_0)
    kmax = kdot_max(rotor)
    return {
        "v1_scaled": v1 / jnp.cbrt(t),
        "v1_limit": jnp.cbrt(Delta(vehicle, rotor)) * jnp.ones_like(t),
        "omega": kmax / (vehicle.b * v1),
        "phi": _lever_arms(vehicle) * (kmax / (vehicle.b * v1**2))[..., None],
    }


def cube_growth_rate(ts, v1, t_from) -> jax.Array:
    """Least-squares slope of v1^3 against t over ts >= t_from, along the last axis (any
    leading batch axes): Delta for a trajectory in the regime of Proposition 2, where
    v1^3 ~ v1(0)^3 + Delta t."""
    ts = jnp.asarray(ts)
    w = (ts >= t_from).astype(jnp.float64)
    y = jnp.asarray(v1) ** 3
    n = jnp.sum(w, axis=-1, keepdims=True)
    t_mean = jnp.sum(w * ts, axis=-1, keepdims=True) / n
    y_mean = jnp.sum(w * y, axis=-1, keepdims=True) / n
    cov = jnp.sum(w * (ts - t_mean) * (y - y_mean), axis=-1)
    var = jnp.sum(w * (ts - t_mean) ** 2, axis=-1)
    return cov / var
