"""The design layer: motor limits and the rotor waveforms that respect them, figures of
merit of the speedup, their gradients through diffrax, the optax loop that maximises them,
and vehicle design within bounds."""

from ._gradients import value_and_grad
from ._maximize import (
    DesignResult,
    OptimizeResult,
    adam_cosine,
    maximize,
    optimize_design,
)
from ._motor import (
    AbstractWaveform,
    FourierWaveform,
    MotorLimits,
    PiecewiseLinearWaveform,
    bang_bang_rotor,
    family_optimum,
    limit_usage,
    optimum_mean_kdot_sq,
    sinusoid_rotor,
)
from ._objectives import (
    AbstractAggregate,
    AbstractMeasure,
    CubeRate,
    FinalSpeed,
    Mean,
    ObjectiveAux,
    SoftMin,
    speed_objective,
)
from ._vehicle_design import VehicleDesign

__all__ = [
    "AbstractAggregate",
    "AbstractMeasure",
    "AbstractWaveform",
    "CubeRate",
    "DesignResult",
    "FinalSpeed",
    "FourierWaveform",
    "Mean",
    "MotorLimits",
    "ObjectiveAux",
    "OptimizeResult",
    "PiecewiseLinearWaveform",
    "SoftMin",
    "VehicleDesign",
    "adam_cosine",
    "bang_bang_rotor",
    "family_optimum",
    "limit_usage",
    "maximize",
    "optimize_design",
    "optimum_mean_kdot_sq",
    "sinusoid_rotor",
    "speed_objective",
    "value_and_grad",
]
