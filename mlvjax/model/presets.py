"""The paper's parameter sets, for figures, the demo and the benchmarks."""

import math

import numpy as np

from ._rotor import FourierRotor, PiecewiseLinearRotor
from ._vehicle import Vehicle


def fig7_vehicle() -> Vehicle:
    """The three-link vehicle of Figs. 7-9 (eq. param). The paper's J0, J1, J2 are read as
    the central moments of inertia I0, I1, I2 of Table 1."""
    return Vehicle(
        m0=1.0,
        I0=1.5,
        a0=0.7,
        m=[1.2, 1.2],
        I=[2.0, 2.0],
        a=[0.1, 0.2],
        c=[1.05, 1.10],
    )


def fig7_rotor() -> FourierRotor:
    """k(t) = sin t (Fig. 7)."""
    return FourierRotor(period=2 * math.pi, sin=[1.0])


def fig7_initial() -> np.ndarray:
    """v1(0) = 10, omega(0) = 1, phi_1(0) = phi_2(0) = 0.5 (init_v)."""
    return np.array([10.0, 1.0, 0.5, 0.5])


def random_vehicles(N: int, n: int, rng: np.random.Generator) -> Vehicle:
    """A batch of n random physical vehicles with N trailers: masses and inertias in
    [0.5, 2], a0 in [0.3, 1], c_i in [0.5, 1.5] and a_i in (0, 2 c_i)."""
    c = rng.uniform(0.5, 1.5, (n, N))
    return Vehicle(
        m0=rng.uniform(0.5, 2, n),
        I0=rng.uniform(0.5, 2, n),
        a0=rng.uniform(0.3, 1.0, n),
        m=rng.uniform(0.5, 2, (n, N)),
        I=rng.uniform(0.5, 2, (n, N)),
        a=rng.uniform(0.05, 1.95, (n, N)) * c,
        c=c,
    )


def waveforms() -> dict:
    """Three rotor waveforms for the speedup checks: k = sin t, a two-harmonic waveform and
    a piecewise-linear (triangle-like) one, all of period 2 pi."""

    P = 2 * math.pi
    return {
        "sin t": FourierRotor(period=P, sin=[1.0]),
        "two harmonics": FourierRotor(period=P, cos=[0.0, 0.3], sin=[1.0, 0.4]),
        "piecewise linear": PiecewiseLinearRotor(period=P, values=[0.0, 1.0, 0.2, -0.8]),
    }
