"""The full-coordinate model: Lagrange-d'Alembert equations built by autodiff from geometry.

An independent route to the equations of motion, which the reduced system (eq_dvdw,
eq_dphi) must agree with. Coordinates q = (x, y, psi, phi_1..phi_N) (paper Sec. 2); from the
positions of every centre of mass, hinge and wheel pair, JAX computes

- the kinetic energy T(q, qdot, t) = sum of (1/2) m |velocity of the centre of mass|^2
  + (1/2) I (absolute angular velocity)^2, plus the rotor's k(t) psi' (eq.L, eq.T_0);
- one skate constraint per platform, (velocity of its wheel pair) . n = 0, as A(q) qdot = 0
  (eq_f), with A = the normal components of the Jacobians of the wheel points;
- the mass matrix M = d^2T/dqdot^2, the force f = dT/dq - (d^2T/dqdot dq) qdot
  - d^2T/dqdot dt, and dA/dt qdot, all by jax.hessian / jacfwd / jvp;

and solves the KKT system  M qddot = f + A^T lambda,  A qddot = -(dA/dt) qdot - alpha A qdot
(the velocity constraint differentiated once, with Baumgarte stabilisation alpha >= 0 that
pulls a drifting A qdot back to zero). lambda_j is the lateral force the ground exerts on
wheel pair j along its normal n_j.

The vehicle is a ``GeneralVehicle`` (a Vehicle with hitch offset d0 and trailer lengths L),
so the same code covers vehicles without the paper's assumptions B1 and C1.
"""

import jax
import jax.numpy as jnp

from ._general import GeneralVehicle
from ._trig import sincos


def _frames(psi, phi):
    ang = jnp.concatenate([psi[None], psi + phi])
    s, c = sincos(ang)
    tau = jnp.stack([c, s], axis=-1)
    n = jnp.stack([-s, c], axis=-1)
    return tau, n


def positions(q, vehicle: GeneralVehicle):
    """Points of the vehicle for q = (x, y, psi, phi...): a dict of arrays with
    "C" (2,) the sleigh's wheel pair, "G0" (2,) its centre of mass, "hinges" (N+1, 2),
    "wheels" (N, 2) and "coms" (N, 2) of the trailers."""
    N = vehicle.N
    rC = q[:2]
    tau, _ = _frames(q[2], q[3 : 3 + N])
    tau0, tau_t = tau[0], tau[1:]
    first = rC - vehicle.d0 * tau0
    rear = first - jnp.cumsum(vehicle.L[:, None] * tau_t, axis=0)
    hinges = jnp.concatenate([first[None], rear], axis=0)
    front = hinges[:-1]
    return {
        "C": rC,
        "G0": rC + vehicle.a0 * tau0,
        "hinges": hinges,
        "wheels": front - vehicle.c[:, None] * tau_t,
        "coms": front - vehicle.a[:, None] * tau_t,
    }


def kinetic_energy(t, q, qdot, vehicle: GeneralVehicle, rotor) -> jax.Array:
    """T(q, qdot, t), the rotor's k(t) psi' included (eq.L, eq.T_0)."""
    N = vehicle.N
    _, vel = jax.jvp(lambda q: positions(q, vehicle), (q,), (qdot,))
    psi_dot = qdot[2]
    Omega = psi_dot + qdot[3 : 3 + N]  # absolute angular velocities of the trailers
    return (
        0.5 * vehicle.m0 * jnp.sum(vel["G0"] ** 2)
        + 0.5 * vehicle.I0 * psi_dot**2
        + rotor.k(t) * psi_dot
        + 0.5 * jnp.sum(vehicle.m * jnp.sum(vel["coms"] ** 2, axis=-1))
        + 0.5 * jnp.sum(vehicle.I * Omega**2)
    )


def constraint_matrix(q, vehicle: GeneralVehicle) -> jax.Array:
    """A(q), shape (N+1, N+3): row 0 is n_0 . dr_C/dq, row i is n_i . dr_Ci/dq (eq_f)."""
    N = vehicle.N
    _, n = _frames(q[2], q[3 : 3 + N])
    jac = jax.jacfwd(lambda q: positions(q, vehicle))(q)
    rows_c = n[0] @ jac["C"]
    rows_w = jnp.einsum("ik,ikq->iq", n[1:], jac["wheels"])
    return jnp.concatenate([rows_c[None], rows_w], axis=0)


def accelerations(t, q, qdot, vehicle: GeneralVehicle, rotor, alpha=0.0):
    """(qddot, lambda) from the KKT system of the Lagrange-d'Alembert equations."""
    grad_qdot = jax.grad(kinetic_energy, argnums=2)
    M = jax.jacfwd(grad_qdot, argnums=2)(t, q, qdot, vehicle, rotor)
    dT_dq = jax.grad(kinetic_energy, argnums=1)(t, q, qdot, vehicle, rotor)
    _, mixed = jax.jvp(lambda q: grad_qdot(t, q, qdot, vehicle, rotor), (q,), (qdot,))
    _, dp_dt = jax.jvp(lambda t: grad_qdot(t, q, qdot, vehicle, rotor), (t,), (jnp.ones_like(t),))
    f = dT_dq - mixed - dp_dt
    A, A_dot = jax.jvp(lambda q: constraint_matrix(q, vehicle), (q,), (qdot,))
    n_c, n_q = A.shape
    kkt = jnp.block([[M, -A.T], [A, jnp.zeros((n_c, n_c))]])
    rhs = jnp.concatenate([f, -A_dot @ qdot - alpha * (A @ qdot)])
    sol = jnp.linalg.solve(kkt, rhs)
    return sol[:n_q], sol[n_q:]


def full_vector_field(t, y, vehicle: GeneralVehicle, rotor, alpha=0.0) -> jax.Array:
    """d/dt [q, qdot] for the state y = [q, qdot] of length 2 (N+3)."""
    n_q = vehicle.N + 3
    q, qdot = y[:n_q], y[n_q:]
    qddot, _ = accelerations(t, q, qdot, vehicle, rotor, alpha)
    return jnp.concatenate([qdot, qddot])


def constrained_velocities(q, v1, omega, vehicle: GeneralVehicle) -> jax.Array:
    """qdot with every skate constraint satisfied, given v1 and omega: x' = v1 cos psi,
    y' = v1 sin psi, psi' = omega (eq_kin), and phi' from the trailers' constraints (their
    block of A is lower triangular with diagonal -c_i, so always solvable)."""
    N = vehicle.N
    psi = q[2]
    s, c = sincos(psi)
    base = jnp.stack([v1 * c, v1 * s, omega])
    A = constraint_matrix(q, vehicle)
    phi_dot = jnp.linalg.solve(A[1:, 3:].reshape(N, N), -A[1:, :3] @ base) if N else jnp.zeros(0)
    return jnp.concatenate([base, phi_dot])


def full_from_reduced(y, vehicle: GeneralVehicle, pose=(0.0, 0.0, 0.0)) -> jax.Array:
    """The full state [q, qdot] for a reduced state y = [v1, omega, phi...] and the pose
    (x, y, psi) of point C."""
    N = vehicle.N
    q = jnp.concatenate([jnp.asarray(pose, dtype=jnp.float64), y[2 : 2 + N]])
    return jnp.concatenate([q, constrained_velocities(q, y[0], y[1], vehicle)])


def reduced_from_full(y, N: int) -> jax.Array:
    """[v1, omega, phi...] from a full state [q, qdot]; v1 = x' cos psi + y' sin psi."""
    q, qdot = y[..., : N + 3], y[..., N + 3 :]
    psi = q[..., 2]
    v1 = qdot[..., 0] * jnp.cos(psi) + qdot[..., 1] * jnp.sin(psi)
    return jnp.concatenate([v1[..., None], qdot[..., 2:3], q[..., 3:]], axis=-1)


def general_vector_field(t, y, vehicle: GeneralVehicle, rotor) -> jax.Array:
    """d/dt [v1, omega, phi...] from the full model on the constraint manifold: the reduced
    system of a vehicle without B1/C1 (with the defaults, the paper's eq_dvdw, eq_dphi).
    The motion does not depend on x, y, psi (symmetry), so the pose is taken as zero."""
    full = full_from_reduced(y, vehicle)
    n_q = vehicle.N + 3
    qdot = full[n_q:]
    qddot, _ = accelerations(t, full[:n_q], qdot, vehicle, rotor)
    # v1 = x' cos psi + y' sin psi at psi = 0, with v2 = 0: v1' = x'' (+ psi' v2 = 0)
    return jnp.concatenate([jnp.stack([qddot[0], qddot[2]]), qdot[3:]])


def multipliers(t, y, vehicle: GeneralVehicle, rotor) -> jax.Array:
    """Lateral ground reactions at the wheel pairs (sleigh first), shape (N+1,), at a full
    state y = [q, qdot]."""
    n_q = vehicle.N + 3
    return accelerations(t, y[:n_q], y[n_q:], vehicle, rotor)[1]


def constraint_violation(y, vehicle: GeneralVehicle) -> jax.Array:
    """|A(q) qdot| for full states y = [q, qdot] (any leading axes), shape (..., N+1)."""
    n_q = vehicle.N + 3
    fn = lambda y: constraint_matrix(y[:n_q], vehicle) @ y[n_q:]  # noqa: E731
    flat = y.reshape(-1, y.shape[-1])
    return jnp.abs(jax.vmap(fn)(flat)).reshape(y.shape[:-1] + (vehicle.N + 1,))
