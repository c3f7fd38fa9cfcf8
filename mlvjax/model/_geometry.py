"""Positions of the vehicle's points in the fixed frame Oxy (paper Sec. 2, eq_f, eq.T_0).

Configuration: (x, y) of point C (the sleigh's wheel pair), the sleigh's heading psi and the
trailer angles phi (shape (..., N)); any leading axes broadcast (for example time). Each
function returns an array of shape (..., N+1, 2), index 0 for the sleigh and i for trailer i.
A configuration that is not finite (a save a failed solve never reached holds inf) gives
inf points, never NaN.
"""

import jax
import jax.numpy as jnp

from .._compiled import compiled


def _stack_xy(u, w):
    return jnp.stack([u, w], axis=-1)


def _unreached_as_inf(points, x, y, psi, phi):
    """points (..., N+1, 2) with inf wherever the configuration is not all finite."""
    finite = jnp.isfinite(x) & jnp.isfinite(y) & jnp.isfinite(psi) & jnp.all(jnp.isfinite(phi), -1)
    return jnp.where(finite[..., None, None], points, jnp.inf)


@jax.jit
def headings(psi, phi) -> jax.Array:
    """Absolute headings (psi, psi + phi_1, ..., psi + phi_N).

    Parameters
    ----------
    psi
        shape (...), the sleigh's heading.
    phi
        shape (..., N), the hitch angles.

    Returns
    -------
    jax.Array
        shape (..., N+1), the sleigh's heading, then each trailer's.
    """
    psi = jnp.asarray(psi)
    return jnp.concatenate([psi[..., None], psi[..., None] + phi], axis=-1)


@jax.jit
def tangents(psi, phi) -> jax.Array:
    """Unit vectors tau_0, tau_i along each platform's skate (eq_f notation).

    Parameters
    ----------
    psi
        shape (...), the sleigh's heading.
    phi
        shape (..., N), the hitch angles.

    Returns
    -------
    jax.Array
        shape (..., N+1, 2), the sleigh's, then each trailer's.
    """
    ang = headings(psi, phi)
    return _stack_xy(jnp.cos(ang), jnp.sin(ang))


@jax.jit
def normals(psi, phi) -> jax.Array:
    """Unit normals n_0, n_i to each platform's skate: the skate constraint is
    r' . n = 0.

    Parameters
    ----------
    psi
        shape (...), the sleigh's heading.
    phi
        shape (..., N), the hitch angles.

    Returns
    -------
    jax.Array
        shape (..., N+1, 2), the sleigh's, then each trailer's.
    """
    ang = headings(psi, phi)
    return _stack_xy(-jnp.sin(ang), jnp.cos(ang))


@jax.jit
def hinges(x, y, psi, phi, c) -> jax.Array:
    """Hinge points: index i-1 is trailer i's front hinge r_C - 2 sum_{j<i} c_j tau_j
    (hinge 1 is point C, assumption B1); index N is the rear end of trailer N.

    Parameters
    ----------
    x, y, psi
        the pose of point C and the sleigh's heading, shape (...).
    phi
        shape (..., N), the hitch angles.
    c
        shape (..., N), the trailers' hinge-to-wheel distances (``vehicle.c``).

    Returns
    -------
    jax.Array
        shape (..., N+1, 2), the points (inf where the pose is not finite).
    """
    tau = tangents(psi, phi)[..., 1:, :]
    steps = 2 * jnp.asarray(c)[..., None] * tau
    rC = _stack_xy(jnp.asarray(x), jnp.asarray(y))[..., None, :]
    zero = jnp.zeros(steps.shape[:-2] + (1, 2), steps.dtype)
    offsets = jnp.concatenate([zero, jnp.cumsum(steps, axis=-2)], axis=-2)
    return _unreached_as_inf(rC - offsets, x, y, psi, phi)


@jax.jit
def wheel_points(x, y, psi, phi, c) -> jax.Array:
    """Attachment points of the wheel pairs: r_C and r_Ci = r_C - 2 sum_{j<i} c_j tau_j
    - c_i tau_i (eq_f).

    Parameters
    ----------
    x, y, psi
        the pose of point C and the sleigh's heading, shape (...).
    phi
        shape (..., N), the hitch angles.
    c
        shape (..., N), the trailers' hinge-to-wheel distances (``vehicle.c``).

    Returns
    -------
    jax.Array
        shape (..., N+1, 2), the sleigh's point C, then each trailer's (inf where the pose
        is not finite).
    """
    tau = tangents(psi, phi)[..., 1:, :]
    h = hinges(x, y, psi, phi, c)
    trailers = h[..., :-1, :] - jnp.asarray(c)[..., None] * tau
    return _unreached_as_inf(jnp.concatenate([h[..., :1, :], trailers], axis=-2), x, y, psi, phi)


@compiled
def centres_of_mass(x, y, psi, phi, vehicle) -> jax.Array:
    """Centres of mass: the sleigh's r_C + a0 tau_0 and trailer i's front hinge - a_i tau_i
    (the positions whose velocities enter T_0 and T_i of eq.T_0).

    Parameters
    ----------
    x, y, psi
        the pose of point C and the sleigh's heading, shape (...).
    phi
        shape (..., N), the hitch angles.
    vehicle
        a ``Vehicle`` (its a0, a and c enter).

    Returns
    -------
    jax.Array
        shape (..., N+1, 2), the sleigh's centre of mass, then each trailer's (inf where
        the pose is not finite).
    """
    tau = tangents(psi, phi)
    h = hinges(x, y, psi, phi, vehicle.c)
    sleigh = h[..., 0, :] + jnp.asarray(vehicle.a0)[..., None] * tau[..., 0, :]
    trailers = h[..., :-1, :] - jnp.asarray(vehicle.a)[..., None] * tau[..., 1:, :]
    return _unreached_as_inf(
        jnp.concatenate([sleigh[..., None, :], trailers], axis=-2), x, y, psi, phi
    )
