"""mlvjax: a differentiable, batched simulator of multilink nonholonomic wheeled vehicles.

A Chaplygin sleigh with a rotor (angular momentum k(t)) tows N trailer platforms; the motion
reduces to an ODE in (v1, omega, phi_1..phi_N) (Artemova & Bizyaev, eq_dvdw, eq_dphi).
Importing mlvjax turns on float64 in JAX and asks for one JAX CPU device per core.
"""

from . import _config  # noqa: F401  (must come first: float64, CPU devices)
from . import analysis, asymptotics, design, dynamics, energy_level, forms, geometry, lagrange, motor, optimize
from ._config import set_cpu_devices
from .dynamics import (
    B_inverse,
    B_matrix,
    Phi_functions,
    energy,
    kinematics_rates,
    phi_from_theta,
    reduced_vector_field,
    theta_from_phi,
    theta_vector_field,
)
from .general import GeneralVehicle
from .geometry import centres_of_mass, hinges, normals, tangents, wheel_points
from .rotor import AbstractRotor, FourierRotor, FunctionRotor, PiecewiseLinearRotor, ZeroRotor
from .simulate import RESULT_NAMES, Solution, SolveFailedWarning, simulate
from .vehicle import ReducedVehicle, Vehicle

__version__ = "0.1.0"

__all__ = [
    "AbstractRotor", "B_inverse", "B_matrix", "FourierRotor", "FunctionRotor", "GeneralVehicle",
    "PiecewiseLinearRotor", "Phi_functions", "RESULT_NAMES", "ReducedVehicle", "Solution",
    "SolveFailedWarning", "Vehicle", "ZeroRotor", "analysis", "asymptotics", "centres_of_mass",
    "design", "dynamics", "energy", "energy_level", "forms", "geometry", "hinges", "lagrange",
    "kinematics_rates", "motor", "normals", "optimize",
    "phi_from_theta", "reduced_vector_field", "set_cpu_devices", "simulate", "tangents",
    "theta_from_phi", "theta_vector_field", "wheel_points",
]
