"""The design layer: motor limits and the rotor waveforms that respect them, figures of
merit of the speedup and goals on the pose (steering), their gradients through diffrax,
the optax loop that maximises them, and vehicle design within bounds."""

from .._public import expose
from ._gradients import value_and_grad
from ._maximize import (
    DesignResult,
    OptimizeResult,
    adam_cosine,
    maximize,
    minimize,
    optimize_design,
)
from ._motor import (
    AbstractPeriodicWaveform,
    AbstractWaveform,
    FourierWaveform,
    LinearSplineWaveform,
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
from ._steering import (
    AbstractPoseMeasure,
    Heading,
    PassNear,
    Reach,
    Reachability,
    SteerReport,
    Waypoints,
    reachability,
    steer_report,
)
from ._vehicle_design import VehicleDesign

__all__ = [
    "AbstractAggregate",
    "AbstractPoseMeasure",
    "AbstractMeasure",
    "AbstractPeriodicWaveform",
    "AbstractWaveform",
    "CubeRate",
    "DesignResult",
    "FinalSpeed",
    "FourierWaveform",
    "Heading",
    "LinearSplineWaveform",
    "Mean",
    "MotorLimits",
    "ObjectiveAux",
    "OptimizeResult",
    "PassNear",
    "PiecewiseLinearWaveform",
    "Reach",
    "Reachability",
    "SoftMin",
    "SteerReport",
    "VehicleDesign",
    "Waypoints",
    "adam_cosine",
    "bang_bang_rotor",
    "family_optimum",
    "limit_usage",
    "maximize",
    "minimize",
    "optimize_design",
    "optimum_mean_kdot_sq",
    "reachability",
    "sinusoid_rotor",
    "speed_objective",
    "steer_report",
    "value_and_grad",
]

expose(globals())
