"""The model layer: vehicle and rotor parameters, the reduced equations of motion, the
geometry of the wheel pairs, the system on an energy level, the full Lagrange-d'Alembert
model and the paper's parameter sets. Pure functions and ``equinox.Module`` PyTrees only:
nothing here solves an ODE.

``energy_level``, ``lagrange`` and ``presets`` are public modules (their functions read
best with the module's name); everything else is re-exported here.
"""

from .._public import expose
from . import energy_level, lagrange, presets
from ._dynamics import (
    B_inverse,
    B_matrix,
    Phi_functions,
    alternating_sign,
    energy,
    exclusive_cumsum,
    kinematics_rates,
    kinematics_row_rates,
    phi_from_theta,
    reduced_divergence,
    reduced_rates,
    reduced_vector_field,
    theta_divergence,
    theta_from_phi,
    theta_rates,
    theta_rows,
    theta_vector_field,
    with_kinematics,
)
from ._general import GeneralVehicle
from ._geometry import (
    centres_of_mass,
    headings,
    hinges,
    normals,
    tangents,
    wheel_points,
)
from ._rotor import (
    AbstractRotor,
    FourierRotor,
    FunctionRotor,
    LinearSplineRotor,
    PiecewiseLinearRotor,
    ZeroRotor,
    kdot_max,
    period_grid,
)
from ._vehicle import ReducedVehicle, Vehicle

__all__ = [
    "AbstractRotor",
    "B_inverse",
    "B_matrix",
    "FourierRotor",
    "FunctionRotor",
    "GeneralVehicle",
    "LinearSplineRotor",
    "PiecewiseLinearRotor",
    "Phi_functions",
    "ReducedVehicle",
    "Vehicle",
    "ZeroRotor",
    "alternating_sign",
    "centres_of_mass",
    "energy",
    "energy_level",
    "exclusive_cumsum",
    "headings",
    "hinges",
    "kdot_max",
    "kinematics_rates",
    "kinematics_row_rates",
    "lagrange",
    "normals",
    "period_grid",
    "phi_from_theta",
    "presets",
    "reduced_divergence",
    "reduced_rates",
    "reduced_vector_field",
    "tangents",
    "theta_divergence",
    "theta_from_phi",
    "theta_rates",
    "theta_rows",
    "theta_vector_field",
    "wheel_points",
    "with_kinematics",
]

expose(globals())
