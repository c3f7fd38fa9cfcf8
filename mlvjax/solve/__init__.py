"""The solve layer: settings, formulations, ``simulate`` and what it returns.

Everything that integrates the equations of motion goes through here: ``SolverSettings``
(solver, tolerances, max_steps, adjoint; the defaults defined once) and ``BatchSettings``
(chunking, calls, devices), the forms (``PhiForm``, ``ThetaForm``, ``GeneralForm``,
``FullForm``, ``EnergyForm``; ``TangentForm`` adds the variational equations to any of
them), ``simulate`` and its ``Solution``.
"""

from ._forms import (
    AbstractForm,
    EnergyForm,
    FullForm,
    GeneralForm,
    PhiForm,
    TangentControl,
    TangentForm,
    ThetaForm,
    split_tangent_state,
    tangent_state,
)
from ._settings import (
    PRECISE,
    REFERENCE,
    BatchSettings,
    Engine,
    SolverSettings,
    check_settings,
)
from ._simulate import ode_term, simulate
from ._solution import (
    RESULT_NAMES,
    Solution,
    SolveFailedWarning,
    count_failures,
    result_code,
)

__all__ = [
    "AbstractForm", "BatchSettings", "Engine", "EnergyForm", "FullForm", "GeneralForm", "PRECISE",
    "PhiForm", "REFERENCE", "RESULT_NAMES", "Solution", "SolveFailedWarning", "SolverSettings",
    "TangentControl", "TangentForm", "ThetaForm", "check_settings", "count_failures", "ode_term", "result_code",
    "simulate", "split_tangent_state", "tangent_state",
]
