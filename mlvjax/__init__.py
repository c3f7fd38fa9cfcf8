"""mlvjax: a differentiable, batched simulator of multilink nonholonomic wheeled vehicles.

A Chaplygin sleigh with a rotor (angular momentum k(t)) tows N trailer platforms; the motion
reduces to an ODE in (v1, omega, phi_1..phi_N) (Artemova & Bizyaev, eq_dvdw, eq_dphi).
Importing mlvjax turns on float64 in JAX and asks for one JAX CPU device per core.

Layers (each imports only those before it): ``model`` (parameters, rotors, equations,
geometry), ``solve`` (settings, forms, ``simulate``), ``theory`` (fixed points, manifolds,
U-turns, asymptotics), ``design`` (motor limits, waveforms, objectives, the optimiser),
``scan`` (samples, classification, the store); ``mlvjax.app`` (CLI, configs, jobs, figures)
sits on top and is not imported here. The top level holds what a run needs (vehicles,
rotors, ``simulate`` and its settings, forms and engines, the geometry of a pose, the
theory's entry points); the equations' parts (``B_matrix``, ``Phi_functions``,
``theta_vector_field``, ...) are in ``mlvjax.model``.
"""

import importlib

from . import _jax_setup  # noqa: F401  (first: float64, CPU devices; it imports no JAX)
from ._jax_setup import set_cpu_devices as set_cpu_devices
from ._version import __version__ as __version__

_SUBPACKAGES = ("design", "model", "scan", "solve", "theory")
# each top-level name and the sub-package it comes from, imported on first use: importing
# mlvjax imports no JAX until a name is used (the command line's --help stays fast)
_EXPORTS = {
    **dict.fromkeys(
        [
            "AbstractRotor",
            "FourierRotor",
            "FunctionRotor",
            "GeneralVehicle",
            "LinearSplineRotor",
            "PiecewiseLinearRotor",
            "ReducedVehicle",
            "Vehicle",
            "ZeroRotor",
            "centres_of_mass",
            "energy",
            "energy_level",
            "hinges",
            "lagrange",
            "presets",
            "reduced_vector_field",
            "theta_from_phi",
            "wheel_points",
        ],
        "model",
    ),
    **dict.fromkeys(
        [
            "PRECISE",
            "REFERENCE",
            "AbstractForm",
            "BatchSettings",
            "DiffraxEngine",
            "EnergyForm",
            "EnsembleEngine",
            "FullForm",
            "GeneralForm",
            "PhiForm",
            "Solution",
            "SolveFailedWarning",
            "SolverSettings",
            "ThetaForm",
            "WithPose",
            "simulate",
        ],
        "solve",
    ),
    **dict.fromkeys(
        [
            "asymptotics",
            "fixed_points",
            "lyapunov_spectrum",
            "parameter_sensitivities",
            "sensitivities",
            "separatrices",
            "u_turns",
        ],
        "theory",
    ),
}


def _import(subpackage: str):
    """A sub-package, imported with JAX evaluating eagerly: a name first used inside a
    traced function (``jax.jit(f)`` where f calls ``mlvjax.simulate``) imports its
    sub-package there, and the module-level arrays it makes (the default settings'
    tolerances, the presets) would otherwise be tracers of that trace, which every later
    trace closes over."""
    import jax

    with jax.ensure_compile_time_eval():
        return importlib.import_module(f".{subpackage}", __name__)


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return _import(name)
    if name in _EXPORTS:
        value = getattr(_import(_EXPORTS[name]), name)
        globals()[name] = value  # looked up once
        return value
    raise AttributeError(f"module 'mlvjax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = sorted([*_EXPORTS, *_SUBPACKAGES, "__version__", "set_cpu_devices"])
