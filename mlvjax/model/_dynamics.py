"""The reduced equations of motion as pure functions (paper Sec. 2).

States are flat float64 arrays:

- phi form: y = [v1, omega, phi_1, ..., phi_N] (eq_dvdw, eq_dphi);
- theta form: y = [v1, omega, theta_1, ..., theta_N] (eq_dvdwk);

v1 is the speed of the sleigh's wheel pair (point C) along the sleigh's axis, omega = psi' the
sleigh's angular velocity, phi_i the angle of trailer i relative to the sleigh and theta_i the
combination of angles of eq_theta_i. With ``kinematics`` the state carries (x, y, psi) at
its end (eq_kin). Every sum over trailers is a cumulative sum: O(N) work per evaluation.

``vehicle`` is a ``Vehicle`` or its ``ReducedVehicle`` (the latter avoids recomputing b, m,
J, mu at each evaluation); ``rotor`` is any ``AbstractRotor``.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ._trig import sin, sincos


def alternating_sign(N: int) -> np.ndarray:
    """(-1)^(i+1) for i = 1..N: [1, -1, 1, ...]."""
    return np.where(np.arange(N) % 2 == 0, 1.0, -1.0)


# Up to this many trailers the running sums are unrolled into N - 1 additions, which XLA fuses
# with the surrounding elementwise work (about 2x faster per evaluation on the CPU than
# jnp.cumsum, whose reduce-window breaks the fusion); beyond it, jnp.cumsum. Both are O(N).
_UNROLL_MAX_N = 32


def exclusive_cumsum(x: jax.Array) -> jax.Array:
    """sum_{j<i} x_j along the last axis, in O(N) work."""
    N = x.shape[-1]
    if N == 0 or N > _UNROLL_MAX_N:
        return jnp.cumsum(x, axis=-1) - x
    sums = [jnp.zeros_like(x[..., 0])]
    for i in range(N - 1):
        sums.append(sums[-1] + x[..., i])
    return jnp.stack(sums, axis=-1)


def theta_from_phi(phi: jax.Array) -> jax.Array:
    """theta_i = (-1)^(i+1) phi_i + 2 sum_{j<i} (-1)^(j+1) phi_j (eq_theta_i), theta = B phi."""
    s = alternating_sign(phi.shape[-1]) * phi
    return s + 2 * exclusive_cumsum(s)


def phi_from_theta(theta: jax.Array) -> jax.Array:
    """The exact inverse of ``theta_from_phi``: phi = B^(-1) theta = B theta.

    B is an involution (B @ B = I): with s_i = (-1)^(i+1) phi_i and S_i = sum_{j<=i} s_j,
    theta_i = S_i + S_(i-1), so S_i = sum_{j<=i} (-1)^(i-j) theta_j and
    phi_i = (-1)^(i+1) theta_i + 2 sum_{j<i} (-1)^(j+1) theta_j, the same map.
    """
    return theta_from_phi(theta)


def B_matrix(N: int) -> np.ndarray:
    """The unimodular integer matrix B of theta = B phi (eq_theta_i, Sec. 4)."""
    sign = alternating_sign(N)
    B = np.tril(2 * np.broadcast_to(sign, (N, N)), k=-1) + np.diag(sign)
    return B.astype(np.int64)


def B_inverse(N: int) -> np.ndarray:
    """The exact inverse of B, which is B itself (see ``phi_from_theta``)."""
    return B_matrix(N)


def Phi_functions(theta: jax.Array, vehicle) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(Phi0, Phi1, Phi2) of eq_TC and eq_dvdw as functions of theta.

    Phi0 = m + sum mu_i sin^2 theta_i,
    Phi1 = sum mu_i sin 2theta_i [sin theta_i / (2 c_i) + sum_{j<i} sin theta_j / c_j],
    Phi2 = (1/2) sum mu_i sin 2theta_i.
    """
    s, c = sincos(theta)
    mu_s2 = vehicle.mu * (2 * s * c)  # sin 2theta
    r = s / vehicle.c
    Phi0 = vehicle.mass + jnp.sum(vehicle.mu * s**2, axis=-1)
    Phi1 = jnp.sum(mu_s2 * (0.5 * r + exclusive_cumsum(r)), axis=-1)
    Phi2 = 0.5 * jnp.sum(mu_s2, axis=-1)
    return Phi0, Phi1, Phi2


def _velocity_rates(t, v1, omega, theta, vehicle, rotor):
    """(v1', omega') of eq_dvdw (identical in eq_dvdwk)."""
    Phi0, Phi1, Phi2 = Phi_functions(theta, vehicle)
    v1_dot = (vehicle.b * omega**2 + Phi1 * v1**2 + Phi2 * omega * v1) / Phi0  # eq_dvdw
    omega_dot = (-vehicle.b * omega * v1 - rotor.kdot(t)) / vehicle.J  # eq_dvdw
    return v1_dot, omega_dot


def reduced_vector_field(t, y, vehicle, rotor) -> jax.Array:
    """dy/dt for y = [v1, omega, phi_1..phi_N] (eq_dvdw, eq_dphi)."""
    v1, omega, phi = y[0], y[1], y[2:]
    theta = theta_from_phi(phi)
    v1_dot, omega_dot = _velocity_rates(t, v1, omega, theta, vehicle, rotor)
    sign = alternating_sign(phi.shape[-1])
    phi_dot = -sign * v1 * sin(theta) / vehicle.c - omega  # eq_dphi: (-1)^i = -(-1)^(i+1)
    return jnp.concatenate([jnp.stack([v1_dot, omega_dot]), phi_dot])


def theta_vector_field(t, y, vehicle, rotor) -> jax.Array:
    """dy/dt for y = [v1, omega, theta_1..theta_N] (eq_dvdwk)."""
    v1, omega, theta = y[0], y[1], y[2:]
    v1_dot, omega_dot = _velocity_rates(t, v1, omega, theta, vehicle, rotor)
    r = v1 * sin(theta) / vehicle.c
    theta_dot = -r - 2 * exclusive_cumsum(r) - omega  # eq_dvdwk
    return jnp.concatenate([jnp.stack([v1_dot, omega_dot]), theta_dot])


def kinematics_rates(v1, omega, psi) -> jax.Array:
    """(x', y', psi') of point C in the fixed frame (eq_kin)."""
    s, c = sincos(psi)
    return jnp.stack([v1 * c, v1 * s, omega])


def with_kinematics(vector_field):
    """The vector field of the state extended by (x, y, psi): [core..., x, y, psi] (eq_kin).

    Works for both forms, whose first two entries are v1 and omega.
    """

    def extended(t, y, vehicle, rotor):
        core = vector_field(t, y[:-3], vehicle, rotor)
        return jnp.concatenate([core, kinematics_rates(y[0], y[1], y[-1])])

    return extended


def energy(y, vehicle) -> jax.Array:
    """E = Phi0(phi) v1^2 / 2 + J omega^2 / 2 (eqE), for y = [v1, omega, phi...] with any
    leading axes; conserved when k = 0. Extra trailing (x, y, psi) entries are ignored."""
    y = jnp.asarray(y)
    N = vehicle.c.shape[-1]
    v1, omega, phi = y[..., 0], y[..., 1], y[..., 2 : 2 + N]
    Phi0, _, _ = Phi_functions(theta_from_phi(phi), vehicle)
    return 0.5 * Phi0 * v1**2 + 0.5 * vehicle.J * omega**2
