"""mlvjax: a differentiable, batched simulator of multilink nonholonomic wheeled vehicles.

A Chaplygin sleigh with a rotor (angular momentum k(t)) tows N trailer platforms; the motion
reduces to an ODE in (v1, omega, phi_1..phi_N) (Artemova & Bizyaev, eq_dvdw, eq_dphi).
Importing mlvjax turns on float64 in JAX and asks for one JAX CPU device per core.

Layers (each imports only those before it): ``model`` (parameters, rotors, equations,
geometry), ``solve`` (settings, forms, ``simulate``), ``theory`` (fixed points, manifolds,
U-turns, asymptotics), ``design`` (motor limits, waveforms, objectives, the optimiser),
``scan`` (samples, classification, the store); ``mlvjax.app`` (CLI, configs, jobs, figures)
sits on top and is not imported here.
"""

from . import _jax_setup  # noqa: F401  (must come first: float64, CPU devices)
from . import design, model, scan, solve, theory
from ._jax_setup import set_cpu_devices
from .model import (
    AbstractRotor,
    B_inverse,
    B_matrix,
    FourierRotor,
    FunctionRotor,
    GeneralVehicle,
    PiecewiseLinearRotor,
    Phi_functions,
    ReducedVehicle,
    Vehicle,
    ZeroRotor,
    centres_of_mass,
    energy,
    energy_level,
    hinges,
    kinematics_rates,
    lagrange,
    normals,
    phi_from_theta,
    presets,
    reduced_vector_field,
    tangents,
    theta_from_phi,
    theta_vector_field,
    wheel_points,
)
from .solve import (
    PRECISE,
    REFERENCE,
    RESULT_NAMES,
    AbstractForm,
    BatchSettings,
    DiffraxEngine,
    EnergyForm,
    EnsembleEngine,
    FullForm,
    GeneralForm,
    PhiForm,
    Solution,
    SolveFailedWarning,
    SolverSettings,
    ThetaForm,
    WithPose,
    simulate,
)
from .theory import (
    asymptotics,
    fixed_points,
    lyapunov_spectrum,
    parameter_sensitivities,
    sensitivities,
    separatrices,
    u_turns,
)

from ._version import __version__

__all__ = [
    "AbstractForm", "AbstractRotor", "B_inverse", "B_matrix", "BatchSettings", "DiffraxEngine", "EnergyForm",
    "EnsembleEngine", "FourierRotor", "FullForm", "FunctionRotor", "GeneralForm", "GeneralVehicle", "PRECISE",
    "PhiForm", "PiecewiseLinearRotor", "Phi_functions", "REFERENCE", "RESULT_NAMES",
    "ReducedVehicle", "Solution", "SolveFailedWarning", "SolverSettings", "ThetaForm", "Vehicle", "WithPose",
    "ZeroRotor", "asymptotics", "centres_of_mass", "design", "energy", "energy_level",
    "fixed_points", "hinges", "kinematics_rates", "lagrange", "lyapunov_spectrum", "model",
    "normals", "parameter_sensitivities", "phi_from_theta", "presets", "reduced_vector_field", "scan", "sensitivities",
    "separatrices",
    "__version__", "set_cpu_devices", "simulate", "solve", "tangents", "theory", "theta_from_phi",
    "theta_vector_field", "u_turns", "wheel_points",
]
