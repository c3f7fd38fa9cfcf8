"""The paper's parameter sets, for figures, the demo and the benchmarks."""

import math

import numpy as np

from .rotor import FourierRotor
from .vehicle import Vehicle


def fig9_vehicle() -> Vehicle:
    """The three-link vehicle of Figs. 9-11 (eq. param). The paper's J0, J1, J2 are read as
    the central moments of inertia I0, I1, I2 of Table 1."""
    return Vehicle(
        m0=1.0, I0=1.5, a0=0.7,
        m=[1.2, 1.2], I=[2.0, 2.0], a=[0.1, 0.2], c=[1.05, 1.10],
    )


def fig9_rotor() -> FourierRotor:
    """k(t) = sin t (Fig. 9)."""
    return FourierRotor(period=2 * math.pi, sin=[1.0])


def fig9_initial() -> np.ndarray:
    """v1(0) = 10, omega(0) = 1, phi_1(0) = phi_2(0) = 0.5 (init_v)."""
    return np.array([10.0, 1.0, 0.5, 0.5])
