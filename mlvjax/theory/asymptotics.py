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
import numpy as np

from .._compiled import compiled
from ..model import (
    AbstractRotor,
    alternating_sign,
    exclusive_cumsum,
    kdot_max,
    period_grid,
)
from ..solve import PRECISE, SolverSettings, simulate


@compiled
def Delta(vehicle, rotor: AbstractRotor) -> jax.Array:
    """Delta = 3 <kdot^2> / (b m) (eq.appr).

    Parameters
    ----------
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.

    Returns
    -------
    jax.Array
        Delta, of the vehicle's and rotor's batch shape.
    """
    return 3 * rotor.mean_kdot_sq() / (vehicle.b * vehicle.mass)


@compiled
def v1_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """(Delta t)^(1/3), the leading term of v1(t) (eq.appr); with v1_0,
    (v1_0^3 + Delta t)^(1/3), the exact solution of the averaged eq_p.

    Parameters
    ----------
    t
        times, any shape broadcasting with the batch.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.
    v1_0
        v1(0), or None for the leading term alone; with it the law is written in the
        effective time of the averaged eq_p, (v1_0^3 + Delta t) / Delta.

    Returns
    -------
    jax.Array
        v1 by the law, at each t.
    """
    t = jnp.asarray(t)
    D = Delta(vehicle, rotor)
    return jnp.cbrt(D * t if v1_0 is None else v1_0**3 + D * t)


@compiled
def omega_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """-kdot(t) / (b Delta^(1/3)) t^(-1/3) (eq.appr), i.e. -kdot / (b v1).

    Parameters
    ----------
    t
        times, any shape broadcasting with the batch.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.
    v1_0
        v1(0), or None for the leading term alone; with it the law is written in the
        effective time of the averaged eq_p, (v1_0^3 + Delta t) / Delta.

    Returns
    -------
    jax.Array
        omega by the law, at each t.
    """
    return -rotor.kdot(t) / (vehicle.b * v1_law(t, vehicle, rotor, v1_0))


@compiled
def theta_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """(-1)^(i+1) c_i kdot(t) / b Delta^(-2/3) t^(-2/3) (eq.appr).

    Parameters
    ----------
    t
        times, any shape broadcasting with the batch.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.
    v1_0
        v1(0), or None for the leading term alone; with it the law is written in the
        effective time of the averaged eq_p, (v1_0^3 + Delta t) / Delta.

    Returns
    -------
    jax.Array
        shape (..., N), theta by the law, at each t.
    """
    sign = alternating_sign(vehicle.c.shape[-1])
    scale = rotor.kdot(t) / (vehicle.b * v1_law(t, vehicle, rotor, v1_0) ** 2)
    return sign * vehicle.c * scale[..., None]


@compiled
def phi_law(t, vehicle, rotor, v1_0=None) -> jax.Array:
    """kdot(t) / b (c_i + 2 sum_{j<i} c_j) Delta^(-2/3) t^(-2/3) (ap_phi).

    Parameters
    ----------
    t
        times, any shape broadcasting with the batch.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.
    v1_0
        v1(0), or None for the leading term alone; with it the law is written in the
        effective time of the averaged eq_p, (v1_0^3 + Delta t) / Delta.

    Returns
    -------
    jax.Array
        shape (..., N), phi by the law, at each t.
    """
    scale = rotor.kdot(t) / (vehicle.b * v1_law(t, vehicle, rotor, v1_0) ** 2)
    return _lever_arms(vehicle) * scale[..., None]


def _lever_arms(vehicle) -> jax.Array:
    """c_i + 2 sum_{j<i} c_j: the distance from point C to trailer i's wheel pair when the
    vehicle is straight (ap_phi)."""
    return vehicle.c + 2 * exclusive_cumsum(vehicle.c)


@compiled
def envelopes(t, vehicle, rotor, v1_0=None) -> dict[str, jax.Array]:
    """Amplitudes of the laws above, max|kdot| in place of kdot(t).

    Parameters
    ----------
    t
        times, any shape broadcasting with the batch.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.
    v1_0
        v1(0), or None for the leading term alone; with it the law is written in the
        effective time of the averaged eq_p, (v1_0^3 + Delta t) / Delta.

    Returns
    -------
    dict[str, jax.Array]
        "v1_scaled" (t^(-1/3) v1_law), "v1_limit" (Delta^(1/3), its limit), "omega",
        "phi" (shape (..., N)).
    """
    t = jnp.asarray(t)
    v1 = v1_law(t, vehicle, rotor, v1_0)
    kmax = kdot_max(rotor)
    return {
        "v1_scaled": v1 / jnp.cbrt(t),
        "v1_limit": jnp.cbrt(Delta(vehicle, rotor)) * jnp.ones_like(t),
        "omega": kmax / (vehicle.b * v1),
        "phi": _lever_arms(vehicle) * (kmax / (vehicle.b * v1**2))[..., None],
    }


@compiled
def coefficients(Psi, vehicle, rotor) -> tuple[jax.Array, jax.Array]:
    """The centre-manifold coefficients (coeffs) at the rotor phase Psi = t mod P:
    alpha_2 = -kdot(Psi) / b and beta_2^(i) = (-1)^i c_i alpha_2 (alpha_3 = beta_3 = 0):
    q = alpha_2 p^2, theta_i = beta_2^(i) p^2 + O(p^4).

    Parameters
    ----------
    Psi
        the rotor phase, any shape.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.

    Returns
    -------
    tuple of jax.Array
        (alpha_2, beta_2 of shape (..., N)).
    """
    alpha2 = -rotor.kdot(Psi) / vehicle.b
    sign = -alternating_sign(vehicle.c.shape[-1])  # (-1)^i
    return alpha2, sign * vehicle.c * jnp.asarray(alpha2)[..., None]


def _line_fit(x, y, w):
    """Weighted (0/1) least squares y = a + s x along the last axis: (s, a, stderr of s)."""
    n = jnp.sum(w, axis=-1)
    x_mean = jnp.sum(w * x, axis=-1, keepdims=True) / n[..., None]
    y_mean = jnp.sum(w * y, axis=-1, keepdims=True) / n[..., None]
    sxx = jnp.sum(w * (x - x_mean) ** 2, axis=-1)
    slope = jnp.sum(w * (x - x_mean) * (y - y_mean), axis=-1) / sxx
    intercept = y_mean[..., 0] - slope * x_mean[..., 0]
    resid = w * (y - intercept[..., None] - slope[..., None] * x)
    stderr = jnp.sqrt(jnp.sum(resid**2, axis=-1) / jnp.maximum(n - 2, 1) / sxx)
    return slope, intercept, stderr


@compiled
def cube_growth_rate(ts, v1, t_from, t_to=None, with_error: bool = False):
    """Least-squares slope of v1^3 against t over t_from <= ts <= t_to, along the
    last axis: Delta for a trajectory in the regime of Proposition 2, where
    v1^3 ~ v1(0)^3 + Delta t.

    Parameters
    ----------
    ts, v1
        shape (..., n_save), save times and speeds (any leading batch axes).
    t_from, t_to
        the window (t_to None: to the last save).
    with_error
        also return the slope's standard error.

    Returns
    -------
    jax.Array or tuple
        the slope, shape (...), or (slope, standard error).
    """
    ts = jnp.asarray(ts)
    w = (ts >= t_from) & (ts <= (jnp.inf if t_to is None else t_to))
    slope, _, err = _line_fit(ts, jnp.asarray(v1) ** 3, w.astype(jnp.float64))
    return (slope, err) if with_error else slope


@compiled
def fit_power_law(ts, v1, t_from, t_to=None) -> dict[str, jax.Array]:
    """Fit v1 = A t^gamma over t_from <= ts <= t_to by least squares in log-log.

    Parameters
    ----------
    ts, v1
        shape (..., n_save), save times and speeds.
    t_from, t_to
        the window (t_to None: to the last save).

    Returns
    -------
    dict[str, jax.Array]
        the exponent gamma (1/3 in Proposition 2), the prefactor A (Delta^(1/3)) and their
        standard errors (from the residuals; the rotor's ripple makes them small but not
        zero).
    """
    ts = jnp.asarray(ts)
    w = ((ts >= t_from) & (ts <= (jnp.inf if t_to is None else t_to)) & (ts > 0)).astype(
        jnp.float64
    )
    log_t = jnp.log(jnp.where(ts > 0, ts, 1.0))
    gamma, log_a, err = _line_fit(log_t, jnp.log(jnp.abs(jnp.asarray(v1))), w)
    n = jnp.sum(w, axis=-1)
    mean_log_t = jnp.sum(w * log_t, axis=-1) / n
    # stderr of the intercept at log t = 0, propagated to A
    sxx = jnp.sum(w * (log_t - mean_log_t[..., None]) ** 2, axis=-1)
    err_log_a = err * jnp.sqrt(sxx / n + mean_log_t**2)
    A = jnp.exp(log_a)
    return {"exponent": gamma, "exponent_err": err, "prefactor": A, "prefactor_err": A * err_log_a}


@compiled
def local_exponent(ts, v1) -> jax.Array:
    """d ln v1 / d ln t between consecutive saves, which tends to 1/3 as
    v1^3 = v1(0)^3 + Delta t comes to be dominated by Delta t.

    Parameters
    ----------
    ts, v1
        shape (..., n_save), save times and speeds.

    Returns
    -------
    jax.Array
        shape (..., n_save - 1).
    """
    ts = jnp.asarray(ts)
    return jnp.diff(jnp.log(jnp.abs(jnp.asarray(v1))), axis=-1) / jnp.diff(jnp.log(ts), axis=-1)


@compiled
def finite_speed_factor(v1, vehicle, rotor, n: int = 1024) -> jax.Array:
    """The rate of v1^3 at finite speed, over Delta: sum_n w_n (b v1)^2 / ((b v1)^2 +
    (J Omega_n)^2), with w_n the share of <kdot^2> in harmonic n (Omega_n = 2 pi n / P).

    From J omega' = -b v1 omega - kdot (eq_dvdw), each harmonic of kdot drives omega through
    a first-order lag, and m v1' ~ b <omega^2>; the paper's Delta is the limit b v1 >> J
    Omega_n. Waveforms with strong high harmonics (a piecewise-linear k has kdot jumps, so
    w_n ~ 1/n^2) approach Delta more slowly. Trailer terms are of higher order (theta ~ 1/v1^2).

    Parameters
    ----------
    v1
        speeds, any shape broadcasting with the batch.
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, leaves optionally batched.
    rotor
        a periodic rotor.
    n
        the sample points of kdot's harmonics over one period.

    Returns
    -------
    jax.Array
        the factor (1 in the limit of high speed).
    """
    period = jnp.asarray(rotor.period_of())
    t = period_grid(period, n)
    spectrum = jnp.abs(jnp.fft.rfft(jax.vmap(rotor.kdot)(t))) ** 2
    spectrum = spectrum.at[0].set(0.0)  # a mean torque is no harmonic (and <kdot> = 0)
    w = spectrum / jnp.sum(spectrum)
    omega_n = 2 * jnp.pi * jnp.arange(spectrum.shape[0]) / period
    bv = vehicle.b * jnp.asarray(v1)[..., None]
    return jnp.sum(w * bv**2 / (bv**2 + (vehicle.J * omega_n) ** 2), axis=-1)


def _save_times(t1: float, period: float, n_log: int, n_dense: int) -> np.ndarray:
    """Log-spaced saves over [t1 / 1000, t1] for the fits, dense over the last two rotor
    periods for the laws."""
    log = np.geomspace(t1 / 1000, t1, n_log)
    dense = np.linspace(t1 - 2 * period, t1, n_dense)
    return np.unique(np.concatenate([[0.0], log, dense]))


def check_proposition2(
    vehicle,
    rotor,
    y0,
    t1,
    *,
    n_log: int = 3000,
    n_dense: int = 400,
    settings: SolverSettings = PRECISE,
) -> dict[str, np.ndarray]:
    """Solve to t1 and measure Proposition 2 (eq.appr, ap_phi) along the way.

    Parameters
    ----------
    vehicle
        a ``Vehicle``, optionally a batch.
    rotor
        a periodic rotor.
    y0
        the initial state(s) [v1, omega, phi_1..phi_N].
    t1
        the final time.
    n_log, n_dense
        saves log-spaced over [t1 / 1000, t1] for the fits, and dense over the last two
        rotor periods for the laws.
    settings
        the integrator (default ``PRECISE``).

    Returns
    -------
    dict[str, numpy.ndarray]
        per trajectory: rate_last, rate_prev: slope of v1^3 against t over the last decade
        [t1/10, t1] and the one before, each over Delta (1 in the limit, the error
        shrinking decade by decade); rate_err: the standard error of rate_last (over
        Delta); rate_finite_speed: rate_last over Delta times ``finite_speed_factor``
        averaged over the last decade's v1 (1 when the finite-speed correction holds);
        exponent: d ln v1 / d ln t fitted over the last decade, and exponent_end, the local
        exponent over the last saves; omega_err, theta_err: max |omega - law| / max |law|
        over the last two rotor periods with the laws written in the measured v1
        (t_eff = v1^3 / Delta): omega ~ -kdot / (b v1), theta_i ~ (-1)^(i+1) c_i kdot /
        (b v1^2) (theta_err is the max over i); omega_rms_err, theta_rms_err: the same in
        the RMS norm (the fair measure when kdot jumps: omega is continuous and cannot
        follow a jump of the law); v1_final, steps, success.
    """
    red = vehicle.reduced()
    period = float(np.max(np.asarray(rotor.period_of())))
    ts = _save_times(float(t1), period, n_log, n_dense)
    sol = simulate(vehicle, rotor, y0, float(t1), saveat=ts, settings=settings)
    D = np.asarray(Delta(red, rotor))
    v1 = np.asarray(sol.v1)
    last, prev = float(t1) / 10, float(t1) / 100
    rate_last, rate_err = cube_growth_rate(ts, v1, last, with_error=True)
    rate_prev = cube_growth_rate(ts, v1, prev, last)
    in_last = ts >= last
    if red.batch_shape:
        factor = jax.vmap(lambda v, p: finite_speed_factor(v, p, rotor))(
            jnp.asarray(v1[..., in_last]), red
        )
    else:
        factor = finite_speed_factor(jnp.asarray(v1[..., in_last]), red, rotor)
    mean_factor = np.mean(np.asarray(factor), axis=-1)
    fit = fit_power_law(ts, v1, last)
    dense = ts >= float(t1) - 2 * period
    td = ts[dense]
    kd = np.asarray(rotor.kdot(jnp.asarray(td)))
    b = np.asarray(red.b)[..., None]
    omega_law_v1 = -kd / (b * v1[..., dense])

    def rel_errors(x, law):  # over the time axis -2 ... of (..., T, k): (max, rms) per k
        dev = x - law
        return (
            np.max(np.abs(dev), -2) / np.max(np.abs(law), -2),
            np.sqrt(np.mean(dev**2, -2) / np.mean(law**2, -2)),
        )

    omega_err, omega_rms = (
        e[..., 0]
        for e in rel_errors(np.asarray(sol.omega)[..., dense, None], omega_law_v1[..., None])
    )
    N = red.N
    if N:
        sign = alternating_sign(N)
        c = np.asarray(red.c)[..., None, :]
        theta_law_v1 = sign * c * (kd / (b * v1[..., dense] ** 2))[..., None]
        theta_err, theta_rms = (
            np.max(e, -1) for e in rel_errors(np.asarray(sol.theta)[..., dense, :], theta_law_v1)
        )
    else:
        theta_err = theta_rms = np.zeros_like(omega_err)
    return {
        "Delta": D,
        "rate_last": np.asarray(rate_last) / D,
        "rate_err": np.asarray(rate_err) / D,
        "rate_finite_speed": np.asarray(rate_last) / (D * mean_factor),
        "rate_prev": np.asarray(rate_prev) / D,
        "exponent": np.asarray(fit["exponent"]),
        "exponent_end": np.asarray(local_exponent(ts[-n_dense:], v1[..., -n_dense:]).mean(-1)),
        "omega_err": omega_err,
        "theta_err": theta_err,
        "omega_rms_err": omega_rms,
        "theta_rms_err": theta_rms,
        "v1_final": v1[..., -1],
        "steps": np.asarray(sol.num_steps),
        "success": np.asarray(sol.success),
    }
