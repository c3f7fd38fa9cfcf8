"""Baseline for the benchmarks: a numba-parallel, per-trajectory Dormand-Prince 5(4) loop.

An independent, hand-written implementation of the reduced equations (eq_dvdw, eq_dphi)
with a scalar loop over the trailers, and the plain adaptive Dormand-Prince 5(4) loop a
skilled user writes: the error norm RMS of err / (atol + rtol max(|y0|, |y1|)) (diffrax's),
accept when it is <= 1, h *= clip(0.9 err^(-1/5), 0.2, 5) after every step, h0 = 0.01. It
takes fewer steps than diffrax's PID rules at the same tolerances (about 4480 against
4730 for the standard batch) at the same accuracy, which makes it the faster, fairer
baseline. One trajectory per numba thread (``prange``).

Needs the ``bench`` extra (numba). Not used by the package or its tests.
"""

import math

import numpy as np
from numba import njit, prange

# Dormand-Prince 5(4) tableau (Hairer, Norsett & Wanner, Table II.5.2).
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
H0 = 0.01  # first step
FAC_MIN, FAC_MAX = 0.2, 5.0  # step-size factor bounds, after accepted and rejected steps alike
E1, E3, E4, E5, E6, E7 = (
    71 / 57600,
    -71 / 16695,
    71 / 1920,
    -17253 / 339200,
    22 / 525,
    -1 / 40,
)


@njit(cache=True, fastmath=False)
def rhs(t, y, out, b, mass, J, mu, c, cos_c, sin_c, period):
    """eq_dvdw and eq_dphi for y = [v1, omega, phi...], k(t) a Fourier series."""
    N = c.shape[0]
    v1 = y[0]
    om = y[1]
    # theta_i (eq_theta_i) and the sums of eq_dvdw in one pass
    acc_phi = 0.0  # sum_{j<i} (-1)^(j+1) phi_j
    acc_r = 0.0  # sum_{j<i} sin(theta_j) / c_j
    Phi0 = mass
    Phi1 = 0.0
    Phi2 = 0.0
    for i in range(N):
        sgn = 1.0 if i % 2 == 0 else -1.0
        th = sgn * y[2 + i] + 2.0 * acc_phi
        acc_phi += sgn * y[2 + i]
        s = math.sin(th)
        s2 = math.sin(2.0 * th)
        r = s / c[i]
        Phi0 += mu[i] * s * s
        Phi1 += mu[i] * s2 * (0.5 * r + acc_r)
        Phi2 += 0.5 * mu[i] * s2
        acc_r += r
        out[2 + i] = -sgn * v1 * r - om
    kdot = 0.0
    for n in range(cos_c.shape[0]):
        w = 2.0 * math.pi * (n + 1) / period
        kdot += w * (sin_c[n] * math.cos(w * t) - cos_c[n] * math.sin(w * t))
    out[0] = (b * om * om + Phi1 * v1 * v1 + Phi2 * om * v1) / Phi0
    out[1] = (-b * om * v1 - kdot) / J


@njit(cache=True)
def _rms_err(y, y1, err, rtol, atol):
    n = y.shape[0]
    acc = 0.0
    for i in range(n):
        sc = atol + rtol * max(abs(y[i]), abs(y1[i]))
        e = err[i] / sc
        acc += e * e
    return math.sqrt(acc / n)


@njit(cache=True)
def solve_one(y0, t0, t1, rtol, atol, max_steps, b, mass, J, mu, c, cos_c, sin_c, period):
    """One adaptive DP5(4) solve to t1; returns (y(t1), steps taken, success)."""
    n = y0.shape[0]
    y = y0.copy()
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    k5 = np.empty(n)
    k6 = np.empty(n)
    k7 = np.empty(n)
    tmp = np.empty(n)
    y1 = np.empty(n)
    err = np.empty(n)
    t = t0
    rhs(t, y, k1, b, mass, J, mu, c, cos_c, sin_c, period)
    h = H0
    steps = 0
    while t < t1 and steps < max_steps:
        if t + h > t1:
            h = t1 - t
        for i in range(n):
            tmp[i] = y[i] + h * A21 * k1[i]
        rhs(t + C2 * h, tmp, k2, b, mass, J, mu, c, cos_c, sin_c, period)
        for i in range(n):
            tmp[i] = y[i] + h * (A31 * k1[i] + A32 * k2[i])
        rhs(t + C3 * h, tmp, k3, b, mass, J, mu, c, cos_c, sin_c, period)
        for i in range(n):
            tmp[i] = y[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i])
        rhs(t + C4 * h, tmp, k4, b, mass, J, mu, c, cos_c, sin_c, period)
        for i in range(n):
            tmp[i] = y[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
        rhs(t + C5 * h, tmp, k5, b, mass, J, mu, c, cos_c, sin_c, period)
        for i in range(n):
            tmp[i] = y[i] + h * (
                A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]
            )
        rhs(t + h, tmp, k6, b, mass, J, mu, c, cos_c, sin_c, period)
        for i in range(n):
            y1[i] = y[i] + h * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i])
        rhs(t + h, y1, k7, b, mass, J, mu, c, cos_c, sin_c, period)
        for i in range(n):
            err[i] = h * (
                E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]
            )
        e = _rms_err(y, y1, err, rtol, atol)
        steps += 1
        if e <= 1.0:
            t = t + h
            for i in range(n):
                y[i] = y1[i]
                k1[i] = k7[i]  # first-same-as-last
        fac = FAC_MAX if e == 0.0 else 0.9 * e ** (-1 / 5)
        h = h * min(FAC_MAX, max(FAC_MIN, fac))
    return y, steps, t >= t1


@njit(parallel=True, cache=True)
def solve_batch(y0s, t0, t1, rtol, atol, max_steps, b, mass, J, mu, c, cos_c, sin_c, period):
    """solve_one for every row of y0s, one trajectory per thread."""
    n_traj = y0s.shape[0]
    out = np.empty_like(y0s)
    steps = np.empty(n_traj, dtype=np.int64)
    ok = np.empty(n_traj, dtype=np.bool_)
    for i in prange(n_traj):
        y, s, good = solve_one(
            y0s[i], t0, t1, rtol, atol, max_steps, b, mass, J, mu, c, cos_c, sin_c, period
        )
        out[i] = y
        steps[i] = s
        ok[i] = good
    return out, steps, ok


def solve(vehicle, rotor, y0s, t1, *, t0=0.0, rtol=1e-8, atol=1e-10, max_steps=10**7):
    """Solve a batch for an mlvjax Vehicle and FourierRotor; returns (y(t1), steps, ok)."""
    red = vehicle.reduced()
    args = (
        float(red.b),
        float(red.mass),
        float(red.J),
        np.asarray(red.mu, dtype=np.float64),
        np.asarray(red.c, dtype=np.float64),
        np.asarray(rotor.cos, dtype=np.float64),
        np.asarray(rotor.sin, dtype=np.float64),
        float(rotor.period),
    )
    return solve_batch(
        np.ascontiguousarray(y0s, dtype=np.float64),
        float(t0),
        float(t1),
        float(rtol),
        float(atol),
        int(max_steps),
        *args,
    )
