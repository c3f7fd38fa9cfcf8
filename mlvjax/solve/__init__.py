"""The solve layer: settings, formulations, ``simulate`` and what it returns.

Everything that integrates the equations of motion goes through here: ``SolverSettings``
(solver, tolerances, max_steps, adjoint; the defaults defined once) and ``BatchSettings``
(the engine, calls, devices), the engines (``EnsembleEngine``, ``DiffraxEngine``), the forms
(``PhiForm``, ``ThetaForm``, ``GeneralForm``, ``FullForm``, ``EnergyForm``; ``TangentForm``
adds the variational equations to any of them, ``WithPose`` the pose), ``simulate`` and its
``Solution``.
"""

from .._public import expose
from ._engines import (
    AbstractEngine,
    BatchSettings,
    DiffraxEngine,
    EnsembleEngine,
    check_settings,
    choose_engine,
    ode_term,
)
from ._forms import (
    AbstractForm,
    EnergyForm,
    FullForm,
    GeneralForm,
    PhiForm,
    TangentControl,
    TangentForm,
    ThetaForm,
    WithPose,
    split_tangent_state,
    tangent_state,
)
from ._settings import PRECISE, REFERENCE, SolverSettings
from ._simulate import simulate
from ._solution import (
    RESULT_NAMES,
    Solution,
    SolveFailedWarning,
    count_failures,
    result_code,
)

__all__ = [
    "AbstractEngine",
    "AbstractForm",
    "BatchSettings",
    "DiffraxEngine",
    "EnergyForm",
    "EnsembleEngine",
    "FullForm",
    "GeneralForm",
    "PRECISE",
    "PhiForm",
    "REFERENCE",
    "RESULT_NAMES",
    "Solution",
    "SolveFailedWarning",
    "SolverSettings",
    "TangentControl",
    "TangentForm",
    "ThetaForm",
    "WithPose",
    "check_settings",
    "choose_engine",
    "count_failures",
    "ode_term",
    "result_code",
    "simulate",
    "split_tangent_state",
    "tangent_state",
]

expose(globals())
