"""The reduced equations of motion as pure functions (paper Sec. 2).

States are flat float64 arrays:

- phi form: y = [v1, omega, phi_1, ..., phi_N] (eq_dvdw, eq_dphi);
- theta form: y = [v1, omega, theta_1, ..., theta_N] (eq_dvdwk);

v1 is the speed of the sleigh's wheel pair (point C) along the sleigh's axis, omega = psi' the
sleigh's angular velocity, phi_i the angle of trailer i relative to the sleigh and theta_i the
combination of angles of eq_theta_i. With ``kinematics`` the state carries (x, y, psi) at
its end (eq_kin). Every sum over trailers is a running sum: O(N) work per evaluation.

The vector fields are written on rows (``reduced_rates``, ``theta_rates``): the state is a
list of its entries, each an array over any lanes, so that the ensemble engine evaluates a
whole chunk of trajectories as one fused elementwise kernel (no ``vmap``, no reductions
over a short trailer axis); ``reduced_vector_field`` and ``theta_vector_field`` are the same
functions on one flat state.

``vehicle`` is a ``Vehicle`` or its ``ReducedVehicle`` (the latter avoids recomputing b, m,
J, mu at each evaluation); ``rotor`` is any ``AbstractRotor``.
"""

import jax
import jax.numpy as jnp
import numpy as np

from .._compiled import compiled
from ._trig import sincos


def alternating_sign(N: int) -> np.ndarray:
    """(-1)^(i+1) for i = 1..N: [1, -1, 1, ...].

    Parameters
    ----------
    N
        the number of trailers.

    Returns
    -------
    numpy.ndarray
        shape (N,), the signs.
    """
    return np.where(np.arange(N) % 2 == 0, 1.0, -1.0)


# Up to this many trailers the running sums are unrolled into N - 1 additions, which XLA fuses
# with the surrounding elementwise work (about 2x faster per evaluation on the CPU than
# jnp.cumsum, whose reduce-window breaks the fusion); beyond it, jnp.cumsum. Both are O(N).
_UNROLL_MAX_N = 32


def exclusive_cumsum(x: jax.Array) -> jax.Array:
    """sum_{j<i} x_j along the last axis, in O(N) work.

    Parameters
    ----------
    x
        shape (..., N).

    Returns
    -------
    jax.Array
        shape (..., N), entry i the sum of the entries before it (0 first).
    """
    N = x.shape[-1]
    if N == 0 or N > _UNROLL_MAX_N:
        return jnp.cumsum(x, axis=-1) - x
    sums = [jnp.zeros_like(x[..., 0])]
    for i in range(N - 1):
        sums.append(sums[-1] + x[..., i])
    return jnp.stack(sums, axis=-1)


def _rows(x: jax.Array) -> list[jax.Array]:
    """The entries of x along its last axis, as a list."""
    return [x[..., i] for i in range(x.shape[-1])]


def theta_rows(phi: list) -> list:
    """theta_i = (-1)^(i+1) phi_i + 2 sum_{j<i} (-1)^(j+1) phi_j (eq_theta_i) on rows.

    Parameters
    ----------
    phi
        a list of N arrays of one shape (or scalars), one per trailer.

    Returns
    -------
    list
        the N rows theta_i.
    """
    theta, running = [], None
    for i, p in enumerate(phi):
        s = p if i % 2 == 0 else -p
        theta.append(s if running is None else s + 2 * running)
        running = s if running is None else running + s
    return theta


@compiled
def theta_from_phi(phi: jax.Array) -> jax.Array:
    """theta = B phi (eq_theta_i).

    Parameters
    ----------
    phi
        shape (..., N), the hitch angles.

    Returns
    -------
    jax.Array
        shape (..., N), the angles theta.
    """
    if phi.shape[-1] == 0:
        return phi
    return jnp.stack(theta_rows(_rows(phi)), axis=-1)


@compiled
def phi_from_theta(theta: jax.Array) -> jax.Array:
    """The exact inverse of ``theta_from_phi``: phi = B^(-1) theta = B theta.

    B is an involution (B @ B = I): with s_i = (-1)^(i+1) phi_i and S_i = sum_{j<=i} s_j,
    theta_i = S_i + S_(i-1), so S_i = sum_{j<=i} (-1)^(i-j) theta_j and
    phi_i = (-1)^(i+1) theta_i + 2 sum_{j<i} (-1)^(j+1) theta_j, the same map.

    Parameters
    ----------
    theta
        shape (..., N).

    Returns
    -------
    jax.Array
        shape (..., N), the hitch angles phi.
    """
    return theta_from_phi(theta)


def B_matrix(N: int) -> np.ndarray:
    """The unimodular integer matrix B of theta = B phi (eq_theta_i, Sec. 4).

    Parameters
    ----------
    N
        the number of trailers.

    Returns
    -------
    numpy.ndarray
        shape (N, N), integer entries.
    """
    sign = alternating_sign(N)
    B = np.tril(2 * np.broadcast_to(sign, (N, N)), k=-1) + np.diag(sign)
    return B.astype(np.int64)


def B_inverse(N: int) -> np.ndarray:
    """The exact inverse of B, which is B itself (see ``phi_from_theta``).

    Parameters
    ----------
    N
        the number of trailers.

    Returns
    -------
    numpy.ndarray
        shape (N, N), integer entries.
    """
    return B_matrix(N)


def _Phi_rows(sin_cos: list, vehicle):
    """(Phi0, Phi1, Phi2, r) from [(sin theta_i, cos theta_i)] on rows, r_i = sin theta_i / c_i
    (see ``Phi_functions``); the vehicle's fields may carry leading lane axes."""
    Phi0, Phi1, Phi2, running, r = vehicle.mass, 0.0, 0.0, 0.0, []
    for i, (s, c) in enumerate(sin_cos):
        mu = vehicle.mu[..., i]
        r.append(s * (1 / vehicle.c[..., i]))  # a product: 1 / c_i does not change between steps
        mu_s2 = mu * (2 * s * c)  # mu_i sin 2theta_i
        Phi0 = Phi0 + mu * (s * s)
        Phi1 = Phi1 + mu_s2 * (0.5 * r[i] + running)
        Phi2 = Phi2 + 0.5 * mu_s2
        running = running + r[i]
    return Phi0, Phi1, Phi2, r


@compiled
def Phi_functions(theta: jax.Array, vehicle) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(Phi0, Phi1, Phi2) of eq_TC and eq_dvdw as functions of theta.

    Phi0 = m + sum mu_i sin^2 theta_i,
    Phi1 = sum mu_i sin 2theta_i [sin theta_i / (2 c_i) + sum_{j<i} sin theta_j / c_j],
    Phi2 = (1/2) sum mu_i sin 2theta_i.

    Parameters
    ----------
    theta
        shape (..., N).
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``.

    Returns
    -------
    tuple of jax.Array
        (Phi0, Phi1, Phi2), each of shape (...).
    """
    Phi0, Phi1, Phi2, _ = _Phi_rows([sincos(th) for th in _rows(theta)], vehicle)
    shape = theta.shape[:-1]

    def full(P):
        return jnp.broadcast_to(P, jnp.broadcast_shapes(jnp.shape(P), shape))

    return full(Phi0), full(Phi1), full(Phi2)


def _velocity_rates(v1, omega, Phi0, Phi1, Phi2, vehicle, kdot):
    """(v1', omega') of eq_dvdw (identical in eq_dvdwk), kdot = k'(t)."""
    v1_dot = (
        vehicle.b * (omega * omega) + Phi1 * (v1 * v1) + Phi2 * (omega * v1)
    ) / Phi0  # eq_dvdw
    omega_dot = (-vehicle.b * (omega * v1) - kdot) * (1 / vehicle.J)  # eq_dvdw
    return v1_dot, omega_dot


def reduced_rates(y: list, vehicle, kdot) -> list:
    """d/dt of [v1, omega, phi_1..phi_N] (eq_dvdw, eq_dphi) on rows: the form that
    the ensemble engine evaluates (one fused kernel over all lanes).

    Parameters
    ----------
    y
        a list of N + 2 arrays of one shape (one entry of the state each, lanes along
        their axes).
    vehicle
        a ``Vehicle`` or ``ReducedVehicle`` (its fields unbatched or with the lanes'
        leading axes).
    kdot
        k'(t), of the rows' shape or a scalar.

    Returns
    -------
    list
        the N + 2 rates, one per entry of the state.
    """
    v1, omega = y[0], y[1]
    theta = theta_rows(y[2:])
    Phi0, Phi1, Phi2, r = _Phi_rows([sincos(th) for th in theta], vehicle)
    v1_dot, omega_dot = _velocity_rates(v1, omega, Phi0, Phi1, Phi2, vehicle, kdot)
    # eq_dphi: phi_i' = (-1)^i v1 sin(theta_i) / c_i - omega
    phi_dot = [(-v1 if i % 2 == 0 else v1) * r_i - omega for i, r_i in enumerate(r)]
    return [v1_dot, omega_dot, *phi_dot]


def theta_rates(y: list, vehicle, kdot) -> list:
    """d/dt of [v1, omega, theta_1..theta_N] (eq_dvdwk) on rows (see ``reduced_rates``).

    Parameters
    ----------
    y
        a list of N + 2 arrays of one shape [v1, omega, theta_1..theta_N].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle`` (its fields unbatched or with the lanes'
        leading axes).
    kdot
        k'(t), of the rows' shape or a scalar.

    Returns
    -------
    list
        the N + 2 rates.
    """
    v1, omega = y[0], y[1]
    Phi0, Phi1, Phi2, r = _Phi_rows([sincos(th) for th in y[2:]], vehicle)
    v1_dot, omega_dot = _velocity_rates(v1, omega, Phi0, Phi1, Phi2, vehicle, kdot)
    theta_dot, running = [], 0.0
    for r_i in r:  # eq_dvdwk: theta_i' = -r_i - 2 sum_{j<i} r_j - omega, r_i = v1 sin / c
        theta_dot.append(-v1 * (r_i + 2 * running) - omega)
        running = running + r_i
    return [v1_dot, omega_dot, *theta_dot]


def _divergence(v1, omega, sin_cos: list, vehicle):
    """div f = trace(df/dy) of eq_dvdw with eq_dphi or eq_dvdwk (see ``reduced_divergence``)
    from [(sin theta_i, cos theta_i)] on rows."""
    Phi0, Phi1, Phi2, _ = _Phi_rows(sin_cos, vehicle)
    div = (2 * Phi1 * v1 + Phi2 * omega) / Phi0 - vehicle.b * v1 * (1 / vehicle.J)
    for i, (_, c) in enumerate(sin_cos):
        div = div - v1 * c * (1 / vehicle.c[..., i])
    return div


def reduced_divergence(y: list, vehicle) -> jax.Array:
    """The divergence div f = trace(df/dy) of the vector field of [v1, omega, phi]
    (eq_dvdw, eq_dphi) on rows (as ``reduced_rates``; k'(t) does not enter it).

    Derived here, not in the paper: the Phi's depend on phi only, so d v1'/d v1 =
    (2 Phi1 v1 + Phi2 omega) / Phi0 and d omega'/d omega = -b v1 / J (eq_dvdw);
    phi_i' = (-1)^i v1 sin(theta_i) / c_i - omega with d theta_i / d phi_i = (-1)^(i+1)
    (eq_theta_i) gives d phi_i'/d phi_i = -v1 cos(theta_i) / c_i (eq_dphi). The theta form
    has the same divergence (``theta_divergence``): its Jacobian is B J B^-1
    (theta = B phi), of the same trace.

    Parameters
    ----------
    y
        a list of N + 2 arrays of one shape [v1, omega, phi_1..phi_N].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle`` (its fields unbatched or with the lanes'
        leading axes).

    Returns
    -------
    jax.Array
        div f, of the rows' shape.
    """
    return _divergence(y[0], y[1], [sincos(th) for th in theta_rows(y[2:])], vehicle)


def theta_divergence(y: list, vehicle) -> jax.Array:
    """div f of [v1, omega, theta] (eq_dvdwk) on rows: d theta_i'/d theta_i =
    -v1 cos(theta_i) / c_i, the rest as ``reduced_divergence``.

    Parameters
    ----------
    y
        a list of N + 2 arrays of one shape [v1, omega, theta_1..theta_N].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle`` (its fields unbatched or with the lanes'
        leading axes).

    Returns
    -------
    jax.Array
        div f, of the rows' shape.
    """
    return _divergence(y[0], y[1], [sincos(th) for th in y[2:]], vehicle)


@compiled
def reduced_vector_field(t, y, vehicle, rotor) -> jax.Array:
    """dy/dt of the reduced equations (eq_dvdw, eq_dphi), in diffrax's ``f(t, y, args)``
    order with the arguments spread.

    Parameters
    ----------
    t
        the time (a scalar).
    y
        shape (N+2,), the state [v1, omega, phi_1..phi_N].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, unbatched.
    rotor
        any rotor, unbatched (its ``kdot(t)`` enters).

    Returns
    -------
    jax.Array
        shape (N+2,), dy/dt.
    """
    return jnp.stack(reduced_rates(list(y), vehicle, rotor.kdot(t)))


@compiled
def theta_vector_field(t, y, vehicle, rotor) -> jax.Array:
    """dy/dt of the theta form (eq_dvdwk), in diffrax's ``f(t, y, args)`` order
    with the arguments spread.

    Parameters
    ----------
    t
        the time (a scalar).
    y
        shape (N+2,), the state [v1, omega, theta_1..theta_N].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, unbatched.
    rotor
        any rotor, unbatched (its ``kdot(t)`` enters).

    Returns
    -------
    jax.Array
        shape (N+2,), dy/dt.
    """
    return jnp.stack(theta_rates(list(y), vehicle, rotor.kdot(t)))


def kinematics_row_rates(v1, omega, psi) -> list:
    """[x', y', psi'] of point C in the fixed frame (eq_kin), on rows.

    Parameters
    ----------
    v1, omega, psi
        arrays of one shape (or scalars): the speed of point C, the sleigh's angular
        velocity and its heading.

    Returns
    -------
    list
        [x', y', psi'] = [v1 cos psi, v1 sin psi, omega].
    """
    s, c = sincos(psi)
    return [v1 * c, v1 * s, omega]


@compiled
def kinematics_rates(v1, omega, psi) -> jax.Array:
    """(x', y', psi') of point C in the fixed frame (eq_kin).

    Parameters
    ----------
    v1, omega, psi
        arrays of one shape (...): the speed of point C, the sleigh's angular velocity
        and its heading.

    Returns
    -------
    jax.Array
        shape (..., 3), [v1 cos psi, v1 sin psi, omega].
    """
    return jnp.stack(kinematics_row_rates(v1, omega, psi))


def with_kinematics(vector_field):
    """The vector field of the state extended by (x, y, psi): [core..., x, y, psi]
    (eq_kin). Works for both forms, whose first two entries are v1 and omega.

    Parameters
    ----------
    vector_field
        ``f(t, y, vehicle, rotor)`` of the core state (``reduced_vector_field``,
        ``theta_vector_field``).

    Returns
    -------
    callable
        ``f(t, y, vehicle, rotor)`` of the extended state.
    """

    def extended(t, y, vehicle, rotor):
        core = vector_field(t, y[:-3], vehicle, rotor)
        return jnp.concatenate([core, kinematics_rates(y[0], y[1], y[-1])])

    return extended


@compiled
def energy(y, vehicle) -> jax.Array:
    """The energy E = Phi0(phi) v1^2 / 2 + J omega^2 / 2 (eqE), conserved when k = 0.

    Parameters
    ----------
    y
        shape (..., N+2), states [v1, omega, phi_1..phi_N]; trailing (x, y, psi) entries
        are ignored.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``.

    Returns
    -------
    jax.Array
        shape (...), the energy of each state.
    """
    y = jnp.asarray(y)
    N = vehicle.c.shape[-1]
    v1, omega, phi = y[..., 0], y[..., 1], y[..., 2 : 2 + N]
    Phi0, _, _ = Phi_functions(theta_from_phi(phi), vehicle)
    return 0.5 * Phi0 * v1**2 + 0.5 * vehicle.J * omega**2
