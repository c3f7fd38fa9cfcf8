"""The theory layer: what the paper derives, made computable. Fixed points and their
stability (Proposition 1), separatrices and heteroclinic connections on M_+, the search
for other attractors, U-turns of the wheel-pair paths (Sec. 3), and the asymptotics of the
speedup (Proposition 2) in the public module ``asymptotics``; sensitivities to the initial
state and Lyapunov spectra by the variational equations."""

from .._public import expose
from . import asymptotics
from ._fixed_points import (
    FixedPoints,
    Separatrix,
    attractor_search,
    fixed_point_label,
    fixed_points,
    heteroclinic_connections,
    manifold_fixed_points,
    paper_A_matrix,
    separatrices,
    wrap_angle,
)
from ._lyapunov import (
    LyapunovSpectrum,
    ParameterSensitivities,
    Sensitivities,
    lyapunov_spectrum,
    parameter_sensitivities,
    sensitivities,
    solve_with_final_speed_gradients,
)
from ._uturns import UTurns, platform_speeds, u_turns

__all__ = [
    "FixedPoints",
    "LyapunovSpectrum",
    "ParameterSensitivities",
    "Sensitivities",
    "Separatrix",
    "UTurns",
    "asymptotics",
    "attractor_search",
    "fixed_point_label",
    "fixed_points",
    "heteroclinic_connections",
    "lyapunov_spectrum",
    "manifold_fixed_points",
    "paper_A_matrix",
    "parameter_sensitivities",
    "platform_speeds",
    "sensitivities",
    "separatrices",
    "solve_with_final_speed_gradients",
    "u_turns",
    "wrap_angle",
]

expose(globals())
