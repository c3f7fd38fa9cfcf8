"""U-turns (cusps) of the wheel-pair paths, root-found by diffrax events (paper Sec. 3)."""

from dataclasses import dataclass

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._compiled import compiled
from ..model import theta_from_phi, wheel_points
from ..solve import (
    PRECISE,
    PhiForm,
    SolverSettings,
    WithPose,
    check_settings,
    ode_term,
    result_code,
)


@compiled
def platform_speeds(y, vehicle) -> jax.Array:
    """Speed of each wheel pair along its skate: v1 for the sleigh, v1 cos theta_i
    for trailer i; a U-turn (cusp of its path) is where it changes sign.

    Parameters
    ----------
    y
        shape (..., N+2 or more), states [v1, omega, phi_1..phi_N, ...].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``.

    Returns
    -------
    jax.Array
        shape (..., N+1), the sleigh's speed, then each trailer's.
    """
    N = vehicle.c.shape[-1]
    v1 = y[..., 0]
    theta = theta_from_phi(y[..., 2 : 2 + N])
    return jnp.concatenate([v1[..., None], v1[..., None] * jnp.cos(theta)], axis=-1)


@eqx.filter_jit
def _solve_to_event(settings: SolverSettings, params, rotor, y0, t0, t1, armed, n_save=2):
    """Solve with kinematics from t0 until the first sign change of an armed platform speed
    (or t1); returns the end time and state, the result code and n_save states to t1."""
    N = params.c.shape[-1]
    conds = [
        (
            lambda i: (
                lambda t, y, args, **kw: jnp.where(armed[i], platform_speeds(y, params)[i], 1.0)
            )
        )(i)
        for i in range(N + 1)
    ]
    event = diffrax.Event(conds, root_finder=optx.Newton(rtol=1e-13, atol=1e-13))
    saveat = diffrax.SaveAt(
        subs=[diffrax.SubSaveAt(t1=True), diffrax.SubSaveAt(ts=jnp.linspace(t0, t1, n_save))]
    )
    sol = settings.diffeqsolve(
        ode_term(WithPose(PhiForm())), t0, t1, y0, args=(params, rotor), saveat=saveat, event=event
    )
    assert sol.ts is not None and sol.ys is not None
    (t_end, path_t), (y_end, path_y) = sol.ts, sol.ys
    return t_end[-1], y_end[-1], result_code(sol.result), path_t, path_y


def _time(t: float) -> jax.Array:
    """t as the float64 array an event's time is (not weakly typed): one program for every
    segment's solve."""
    return jnp.asarray(t, dtype=jnp.float64)


@dataclass(frozen=True)
class UTurns:
    """What ``u_turns`` returns.

    The trajectory is that of the same solves, for plotting it with its U-turns (near a
    saddle, another solve of the same initial state can part from it by rounding).

    Attributes
    ----------
    times
        times[i], the U-turns of platform i (0 the sleigh).
    positions
        positions[i], shape (k, 2), the wheel-point positions at those times.
    result
        the diffrax code of the last solve.
    complete
        False when max_events stopped the search before t1.
    ts, ys
        the trajectory ([v1, omega, phi, x, y, psi]), sampled.
    """

    times: list[np.ndarray]
    positions: list[np.ndarray]
    result: int
    complete: bool
    ts: np.ndarray
    ys: np.ndarray


def u_turns(
    vehicle,
    rotor,
    y0,
    t1,
    *,
    t0=0.0,
    settings: SolverSettings = PRECISE,
    max_events=1000,
    n_save=2000,
) -> UTurns:
    """U-turns (cusps) of every platform's wheel-pair path between t0 and t1, root-found by
    diffrax events: the solve stops at the first sign change of any platform speed
    (``platform_speeds``), steps past the root with every event disarmed for 1e-9 of the
    time scale, records a U-turn for each platform whose speed changed sign (all of them
    at once when v1 itself vanishes), and goes on.

    Parameters
    ----------
    vehicle
        a ``Vehicle``, unbatched.
    rotor
        any rotor, unbatched.
    y0
        one initial state [v1, omega, phi_1..phi_N], optionally followed by (x, y, psi)
        (default 0, 0, 0).
    t1
        the final time.
    t0
        the initial time (< t1).
    settings
        the integrator (default ``PRECISE``).
    max_events
        the most U-turn events followed (the solve stops after them).
    n_save
        states each segment saves, evenly spaced up to t1 (those past its event are
        dropped), returned as the trajectory.

    Returns
    -------
    UTurns
        the times and positions of the U-turns, whether t1 was reached, and the
        trajectory.
    """
    check_settings(settings)
    params = vehicle.reduced()
    N = vehicle.N
    y = jnp.asarray(y0, dtype=jnp.float64)
    if y.shape[-1] == N + 2:
        y = jnp.concatenate([y, jnp.zeros(3)])
    if y.shape != (N + 5,):
        raise ValueError(f"y0 must have N+2 = {N + 2} or N+5 entries, got shape {y.shape}")
    armed, disarmed = jnp.ones(N + 1, bool), jnp.zeros(N + 1, bool)
    times: list[list[float]] = [[] for _ in range(N + 1)]
    positions: list[list[np.ndarray]] = [[] for _ in range(N + 1)]
    t, t_end_all = float(t0), float(t1)
    dead = 1e-9 * max(1.0, abs(t_end_all))
    signs = np.sign(np.asarray(platform_speeds(y, params)))
    result, event_code = 0, int(result_code(diffrax.RESULTS.event_occurred))
    path_t, path_y = [], []
    for _ in range(max_events):
        t_e, y_e, result, seg_t, seg_y = _solve_to_event(
            settings, params, rotor, y, _time(t), _time(t_end_all), armed, n_save
        )
        keep = np.isfinite(np.asarray(seg_t)) & (np.asarray(seg_t) <= float(t_e))
        path_t.append(np.asarray(seg_t)[keep])
        path_y.append(np.asarray(seg_y)[keep])
        result = int(result)
        if result != event_code:
            t = float(t_e)
            break
        t_d, y, _, _, _ = _solve_to_event(
            settings,
            params,
            rotor,
            y_e,
            t_e,
            _time(min(float(t_e) + dead, t_end_all)),
            disarmed,
            n_save,  # unused saves: the same program as the search's
        )
        t = float(t_d)
        new_signs = np.sign(np.asarray(platform_speeds(y, params)))
        turned = np.flatnonzero(new_signs != signs)
        signs = new_signs
        if len(turned):
            pts = np.asarray(wheel_points(y_e[-3], y_e[-2], y_e[-1], y_e[2 : 2 + N], params.c))
            for i in turned:
                times[i].append(float(t_e))
                positions[i].append(pts[i])
        if t >= t_end_all:
            break
    return UTurns(
        times=[np.asarray(x) for x in times],
        positions=[np.asarray(x).reshape(-1, 2) for x in positions],
        result=0 if result == event_code else result,
        complete=t >= t_end_all,
        ts=np.concatenate(path_t),
        ys=np.concatenate(path_y),
    )
