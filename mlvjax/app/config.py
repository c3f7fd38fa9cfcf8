"""Job configurations as TOML files, validated by pydantic (unknown, missing and mistyped keys
are refused with the key's name), and the one place where the strings of a config become
the library's objects (solvers, rotors, waveforms, measures, optimisers).

    [vehicle]                  # physical parameters (Table 1) ...
    m0 = 1.0
    I0 = 1.5
    a0 = 0.7
    m = [1.2, 1.2]
    I = [2.0, 2.0]
    a = [0.1, 0.2]
    c = [1.05, 1.10]
    # ... or reduced ones (eq_J_m):  [vehicle] reduced = { b = 0.5, m = 3, J = 1, c = [1, 1.5] }

    [rotor]
    kind = "fourier"           # "zero" | "fourier" | "piecewise_linear"
    period = 6.283185307179586
    sin = [1.0]                # fourier: cos, sin; piecewise_linear: values

    [initial]
    v1 = 10.0
    omega = 1.0
    phi = [0.5, 0.5]

    [solve]
    t1 = 2000.0
    n_save = 20001             # saved times, evenly spaced in [t0, t1]
    rtol = 1e-8
    atol = 1e-10
    solver = "Tsit5"           # any diffrax solver class name
    max_steps = 1000000

Missing sections fall back to the paper's Fig. 7 setup. ``mlvjax optimize`` adds [motor],
[waveform], [objective], [optimizer] (``OptimizeConfig``); ``mlvjax basin`` adds [scan] and
[classify] (``ScanConfig``).
"""

import difflib
import inspect
import math
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import diffrax
import numpy as np
import optax
import pydantic
from pydantic import BaseModel, ConfigDict, Field
from pydantic_core import ErrorDetails

from ..design import (
    CubeRate,
    FinalSpeed,
    FourierWaveform,
    Heading,
    LinearSplineWaveform,
    Mean,
    MotorLimits,
    PassNear,
    PiecewiseLinearWaveform,
    Reach,
    SoftMin,
    Waypoints,
    adam_cosine,
)
from ..model import FourierRotor, PiecewiseLinearRotor, Vehicle, ZeroRotor, presets
from ..scan import AbstractSample, Classifier, TangentOutputs
from ..solve import SolverSettings


class _Section(BaseModel):
    """A TOML table: no unknown keys, no silent coercion (``t1 = "5"`` is an error)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @pydantic.model_validator(mode="before")
    @classmethod
    def _empty_tables_are_defaults(cls, data):
        # a table given empty ("[vehicle]" with at most a comment under it) means its
        # defaults, as a table left out does
        if isinstance(data, dict):
            data = {
                k: v
                for k, v in data.items()
                if not (v == {} and k in cls.model_fields and not cls.model_fields[k].is_required())
            }
        return data

    def _inapplicable(self) -> tuple[set[str], str]:
        """The keys that do not apply to this table's choice, and the reason why (``{given}``
        in it: those given): refused when given, left out of the table's dump (so that the
        resolved config reads back)."""
        return set(), ""

    @pydantic.model_validator(mode="after")
    def _no_inapplicable_keys(self):
        keys, reason = self._inapplicable()
        if given := keys & self.model_fields_set:
            raise ValueError(reason.format(given=sorted(given)))
        return self

    @pydantic.model_serializer(mode="wrap")
    def _applicable_only(self, handler):
        data = handler(self)
        for key in self._inapplicable()[0]:
            data.pop(key, None)
        return data


# ------------------------------------------------------------------------------------------
# [vehicle], [rotor], [initial], [solve]


class ReducedSection(_Section):
    b: float
    m: float
    J: float
    c: list[float]
    mu: list[float] | None = None


class VehicleSection(_Section):
    """Physical parameters (Table 1; m0, I0, a0 required) or ``reduced`` ones (eq_J_m)."""

    m0: float | None = None
    I0: float | None = None
    a0: float | None = None
    m: list[float] = []
    I: list[float] = []  # noqa: E741
    a: list[float] = []
    c: list[float] = []
    reduced: ReducedSection | None = None

    @pydantic.model_validator(mode="after")
    def _physical_given(self):
        if self.reduced is None:
            missing = [k for k in ("m0", "I0", "a0") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"missing {missing} (or give reduced = {{ b, m, J, c }})")
        return self

    def _inapplicable(self):
        if self.reduced is None:
            return set(), ""
        return (
            set(type(self).model_fields) - {"reduced"},
            "give either reduced or the physical parameters, not both (got {given})",
        )

    def build(self) -> Vehicle:
        if self.reduced is not None:
            return Vehicle.from_reduced(**self.reduced.model_dump())
        return Vehicle(m0=self.m0, I0=self.I0, a0=self.a0, m=self.m, I=self.I, a=self.a, c=self.c)


class ZeroRotorSection(_Section):
    kind: Literal["zero"]

    def build(self):
        return ZeroRotor()


class FourierRotorSection(_Section):
    kind: Literal["fourier"]
    period: float = 2 * math.pi
    cos: list[float] | None = None
    sin: list[float] | None = None

    def build(self):
        return FourierRotor(period=self.period, cos=self.cos, sin=self.sin)


class PiecewiseLinearRotorSection(_Section):
    kind: Literal["piecewise_linear"]
    period: float = 2 * math.pi
    values: list[float]

    def build(self):
        return PiecewiseLinearRotor(period=self.period, values=self.values)


RotorSection = Annotated[
    ZeroRotorSection | FourierRotorSection | PiecewiseLinearRotorSection,
    Field(discriminator="kind"),
]


def _with_default(data: Any, table: str, key: str, default: str) -> Any:
    """``data`` with ``[table] key = default`` filled in where the table omits it (the
    discriminator of a table with several kinds)."""
    given = data.get(table) if isinstance(data, dict) else None
    if isinstance(given, dict) and given and key not in given:  # empty: the table's default
        data = {**data, table: {key: default, **data[table]}}
    return data


class InitialSection(_Section):
    """One initial state (or, for ``mlvjax optimize``, lists of equal length: a batch)."""

    v1: float | Annotated[list[float], Field(min_length=1)] = 1.0
    omega: float | Annotated[list[float], Field(min_length=1)] = 0.0
    phi: list[float] | list[list[float]] | None = None

    def build(self, N: int, batch: bool = False) -> np.ndarray:
        """[v1, omega, phi] of shape (N+2,), or (n, N+2) for a batch."""
        v1 = np.atleast_1d(np.asarray(self.v1, dtype=float))
        if v1.size > 1 and not batch:
            raise ValueError(f"[initial] v1 must be a number, got {self.v1!r}")
        n = v1.size
        phi = np.asarray(np.zeros(N) if self.phi is None else self.phi, dtype=float)
        if phi.shape[-1:] != (N,) and not (N == 0 and phi.size == 0):
            raise ValueError(
                f"[initial] phi must have N = {N} entries, got {phi.shape[-1] if phi.ndim else 1}"
            )
        try:
            omega = np.broadcast_to(np.asarray(self.omega, dtype=float), (n,))
            phi = np.broadcast_to(phi.reshape(-1, N) if N else np.zeros((n, 0)), (n, N))
        except ValueError:
            raise ValueError(
                f"[initial] v1, omega and phi must give the same number of states ({n})"
            ) from None
        y0 = np.concatenate([v1[:, None], omega[:, None], phi], axis=1)
        return y0[0] if n == 1 else y0


# diffrax's ODE solvers with an error estimate (the step size is adaptive) and one vector
# field: the ones a config can name (explicit, then implicit).
SOLVERS = (
    "Tsit5",
    "Dopri5",
    "Dopri8",
    "Bosh3",
    "Heun",
    "Midpoint",
    "Ralston",
    "Kvaerno3",
    "Kvaerno4",
    "Kvaerno5",
    "ImplicitEuler",
)


def diffrax_solver(name: str) -> diffrax.AbstractSolver:
    """A diffrax solver instance from its class name, any case ("Tsit5", "dopri8", ...):
    one of ``SOLVERS``."""
    known = {s.lower(): s for s in SOLVERS}
    if not isinstance(name, str) or name.lower() not in known:
        raise ValueError(
            f"must name a diffrax solver with adaptive steps, one of {', '.join(SOLVERS)}; "
            f"got {name!r}"
        )
    return getattr(diffrax, known[name.lower()])()


class SolverSection(_Section):
    """The integrator: the fields of ``SolverSettings`` (solver by its diffrax name)."""

    rtol: float = 1e-8
    atol: float = 1e-10
    solver: str = "Tsit5"
    max_steps: Annotated[int, Field(ge=1)] = 1_000_000

    @pydantic.field_validator("solver")
    @classmethod
    def known_solver(cls, name: str) -> str:
        return type(diffrax_solver(name)).__name__

    def settings(self) -> SolverSettings:
        return SolverSettings(
            solver=diffrax_solver(self.solver),
            rtol=self.rtol,
            atol=self.atol,
            max_steps=self.max_steps,
        )


class SolveSection(SolverSection):
    t0: float = 0.0
    t1: float = 2000.0
    # at most 10^7 saves: the states alone are then ~0.5 GB for N = 2
    n_save: Annotated[int, Field(ge=2, le=10_000_000)] = 20001

    def saveat(self) -> np.ndarray:
        return np.linspace(self.t0, self.t1, self.n_save)


def _fig7_vehicle() -> VehicleSection:
    v = presets.fig7_vehicle()
    return VehicleSection(
        **{k: np.asarray(getattr(v, k)).tolist() for k in ("m0", "I0", "a0", "m", "I", "a", "c")}
    )


def _fig7_rotor() -> FourierRotorSection:
    r = presets.fig7_rotor()
    return FourierRotorSection(
        kind="fourier",
        period=float(r.period),
        cos=np.asarray(r.cos).tolist(),
        sin=np.asarray(r.sin).tolist(),
    )


def _fig7_initial() -> InitialSection:
    y = presets.fig7_initial()
    return InitialSection(v1=float(y[0]), omega=float(y[1]), phi=y[2:].tolist())


class _Problem(_Section):
    """[vehicle], [rotor] and [initial]: the Fig. 7 setup (eq. param, k = sin t, init_v)
    where they are missing."""

    vehicle: VehicleSection = _fig7_vehicle()
    rotor: RotorSection = _fig7_rotor()
    initial: InitialSection = _fig7_initial()

    @pydantic.model_validator(mode="before")
    @classmethod
    def fill_rotor_kind(cls, data):
        return _with_default(data, "rotor", "kind", "fourier")

    def build_initial(self, N: int) -> np.ndarray:
        if "initial" not in self.model_fields_set and N != 2:
            raise ValueError(
                f"[initial] is missing for a vehicle with N = {N} (the default "
                "initial state is the Fig. 7 one, N = 2)"
            )
        return self.initial.build(N)


class RunConfig(_Problem):
    """``mlvjax simulate``: one trajectory."""

    solve: SolveSection = SolveSection()


# ------------------------------------------------------------------------------------------
# mlvjax optimize


class MotorSection(_Section):
    tau_max: float = 1.0
    k_max: float | None = None

    def build(self) -> MotorLimits:
        return MotorLimits(self.tau_max, self.k_max)


class PiecewiseLinearWaveformSection(_Section):
    family: Literal["piecewise_linear"]
    period: float = 2 * math.pi
    nodes: Annotated[int, Field(ge=2)] = 16
    start_harmonic: Annotated[int, Field(ge=1)] = 1

    def build(self, limits: MotorLimits, T: float):
        return PiecewiseLinearWaveform(self.period, limits, self.nodes)


class FourierWaveformSection(_Section):
    family: Literal["fourier"]
    period: float = 2 * math.pi
    harmonics: Annotated[int, Field(ge=1)] = 8
    start_harmonic: Annotated[int, Field(ge=1)] = 1

    def build(self, limits: MotorLimits, T: float):
        return FourierWaveform(self.period, limits, self.harmonics)


class LinearSplineWaveformSection(_Section):
    """A torque schedule over the objective's horizon [0, T] (``LinearSplineWaveform``), for
    the steering objectives."""

    family: Literal["linear_spline"]
    nodes: Annotated[int, Field(ge=2)] = 26
    start_harmonic: Annotated[int, Field(ge=1)] = 1

    def build(self, limits: MotorLimits, T: float):
        return LinearSplineWaveform(T, limits, self.nodes)


WaveformSection = Annotated[
    PiecewiseLinearWaveformSection | FourierWaveformSection | LinearSplineWaveformSection,
    Field(discriminator="family"),
]


class _ObjectiveBase(SolverSection):
    """What every [objective] has: the horizon T, the aggregate over a batch of initial
    states ("mean", or "softmin" with a temperature) and the solver."""

    T: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 12 * math.pi
    aggregate: Literal["mean", "softmin"] = "mean"
    temperature: Annotated[float, Field(gt=0)] | None = None

    @pydantic.model_validator(mode="after")
    def _consistent(self):
        if self.aggregate == "softmin" and self.temperature is None:
            raise ValueError("aggregate = 'softmin' needs a temperature > 0")
        if self.aggregate == "mean" and self.temperature is not None:
            raise ValueError("temperature applies to aggregate = 'softmin' only")
        return self

    def _aggregate(self):
        return SoftMin(self.temperature) if self.aggregate == "softmin" else Mean()


class ObjectiveSection(_ObjectiveBase):
    """[objective] of the speedup: the measure ("cube_rate" over window, or
    "final_speed")."""

    kind: Literal["cube_rate", "final_speed"] = "cube_rate"
    window: Annotated[list[float], Field(min_length=2, max_length=2)] = [2 * math.pi, 12 * math.pi]

    def _inapplicable(self):
        return (
            {"window"} if self.kind == "final_speed" else set(),
            "window applies to kind = 'cube_rate' only",
        )

    def build(self) -> dict:
        """The keyword arguments of ``speed_objective``."""
        measure = (
            CubeRate((self.window[0], self.window[1])) if self.kind == "cube_rate" else FinalSpeed()
        )
        return {"measure": measure, "aggregate": self._aggregate(), "settings": self.settings()}


Point = Annotated[list[float], Field(min_length=2, max_length=2)]


class SteerObjectiveSection(_ObjectiveBase):
    """[objective] of steering (``mlvjax.design``'s pose measures): "reach" (target at T),
    "pass" (within radius of target at some time), "heading" (psi at T, speed_weight v1(T)
    beside it) or "waypoints" (within radius of each point in order). tolerance: the miss
    counted as reached (default 1e-3 of the path's length; 1e-3 rad for a heading)."""

    kind: Literal["reach", "pass", "heading", "waypoints"]
    T: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 50.0
    target: Point | None = None
    points: Annotated[list[Point], Field(min_length=1)] | None = None
    psi: float | None = None
    speed_weight: Annotated[float, Field(ge=0)] = 0.0
    radius: Annotated[float, Field(ge=0)] = 0.0
    smoothing: Annotated[float, Field(gt=0)] = 1e-2
    n_save: Annotated[int, Field(ge=2, le=100_000)] = 401
    tolerance: Annotated[float, Field(gt=0)] | None = None

    _KEYS: ClassVar[dict[str, set[str]]] = {
        "reach": {"target"},
        "pass": {"target", "radius", "smoothing", "n_save"},
        "heading": {"psi", "speed_weight"},
        "waypoints": {"points", "radius", "smoothing", "n_save"},
    }

    @pydantic.model_validator(mode="after")
    def _given(self):
        needed = {"reach": "target", "pass": "target", "heading": "psi", "waypoints": "points"}
        if getattr(self, needed[self.kind]) is None:
            raise ValueError(f"kind = {self.kind!r} needs {needed[self.kind]}")
        return self

    def _inapplicable(self):
        every = set().union(*self._KEYS.values())
        return every - self._KEYS[self.kind], f"{{given}} do not apply to kind = {self.kind!r}"

    def measure(self):
        if self.kind == "reach":
            return Reach(self.target)
        if self.kind == "pass":
            return PassNear(self.target, self.radius, self.smoothing, self.n_save)
        if self.kind == "heading":
            return Heading(self.psi, self.speed_weight)
        return Waypoints(self.points, self.radius, self.smoothing, self.n_save)

    def build(self) -> dict:
        """The keyword arguments of ``speed_objective``."""
        return {
            "measure": self.measure(),
            "aggregate": self._aggregate(),
            "settings": self.settings(),
        }


_SPEED_KINDS, _STEER_KINDS = ("cube_rate", "final_speed"), ("reach", "pass", "heading", "waypoints")


def _objective_tag(data) -> str | None:
    kind = data.get("kind", "cube_rate") if isinstance(data, dict) else getattr(data, "kind", None)
    return "speed" if kind in _SPEED_KINDS else "steer" if kind in _STEER_KINDS else None


AnyObjectiveSection = Annotated[
    Annotated[ObjectiveSection, pydantic.Tag("speed")]
    | Annotated[SteerObjectiveSection, pydantic.Tag("steer")],
    pydantic.Discriminator(
        _objective_tag,
        custom_error_type="objective_kind",
        custom_error_message="kind must be one of "
        + ", ".join(repr(k) for k in _SPEED_KINDS + _STEER_KINDS),
    ),
]


class OptimizerSection(_Section):
    """[optimizer]: "adam" (learning_rate, schedule "cosine" or "constant") or "lbfgs"."""

    name: Literal["adam", "lbfgs"] = "adam"
    learning_rate: Annotated[float, Field(gt=0)] = 0.01
    schedule: Literal["cosine", "constant"] = "cosine"
    steps: Annotated[int, Field(ge=1)] = 150
    patience: Annotated[int, Field(ge=1)] = 30
    tol: Annotated[float, Field(ge=0)] = 1e-6

    def _inapplicable(self):
        return (
            {"learning_rate", "schedule"} if self.name == "lbfgs" else set(),
            "{given} apply to name = 'adam' only (L-BFGS sets its steps by a line search)",
        )

    def build(self) -> optax.GradientTransformation:
        if self.name == "lbfgs":
            return optax.lbfgs()
        if self.schedule == "cosine":
            return adam_cosine(self.learning_rate, self.steps)
        return optax.adam(self.learning_rate)


class OptimizeConfig(_Section):
    """``mlvjax optimize``: [vehicle] and [initial] (v1, omega, phi may be lists of equal
    length: a batch of initial states, for robust design; default v1 = 300), then [motor],
    [waveform], [objective], [optimizer]."""

    vehicle: VehicleSection = _fig7_vehicle()
    initial: InitialSection = InitialSection(v1=300.0)
    motor: MotorSection = MotorSection()
    waveform: WaveformSection = PiecewiseLinearWaveformSection(family="piecewise_linear")
    objective: AnyObjectiveSection = ObjectiveSection()
    optimizer: OptimizerSection = OptimizerSection()

    @pydantic.model_validator(mode="before")
    @classmethod
    def fill_family(cls, data):
        return _with_default(data, "waveform", "family", "piecewise_linear")

    @pydantic.model_validator(mode="after")
    def _schedule_for_steering(self):
        if self.waveform.family == "linear_spline" and not self.steering:
            raise ValueError(
                "[waveform] family = 'linear_spline' (a schedule over [0, T]) is for the "
                "steering objectives: [objective] kind = 'reach', 'pass', 'heading' or "
                "'waypoints'; the speedup's objectives take a periodic family"
            )
        return self

    @property
    def steering(self) -> bool:
        """Whether the objective is on the pose (``SteerObjectiveSection``)."""
        return isinstance(self.objective, SteerObjectiveSection)

    def build_waveform(self):
        return self.waveform.build(self.motor.build(), self.objective.T)


# ------------------------------------------------------------------------------------------
# mlvjax basin


class SampleSection(SolverSection):
    """[scan]: the sample (``mlvjax.scan.Grid``, ``Random`` or ``LowDiscrepancy``, by its
    kind), the horizon T and the solver. A grid takes ``shape`` (default 64 points along
    each of one or two names), a random or lowdiscrepancy sample ``n`` and ``seed``
    (default 0); the keys of the other kind are refused, and left out of the resolved
    config."""

    kind: Literal["grid", "random", "lowdiscrepancy"] = "grid"
    names: list[str] = ["v1", "omega"]
    lo: list[float] = [-5.0, -3.0]
    hi: list[float] = [5.0, 3.0]
    shape: list[int] | None = None
    n: int | None = None
    seed: int | None = None
    T: float = 100.0
    points_per_chunk: Annotated[int, Field(ge=1)] | None = None

    @pydantic.model_validator(mode="after")
    def _kind_defaults(self):
        # the defaults of the kind, filled in so that the resolved config says them
        if self.kind == "grid" and self.shape is None:
            if len(self.names) > 2:  # 64 along each of d names would be 64^d points
                raise ValueError(
                    f"a grid of {len(self.names)} names needs shape (the default, "
                    "64 points along each name, is for one or two)"
                )
            object.__setattr__(self, "shape", [64] * len(self.names))
        if self.kind != "grid" and self.seed is None:
            object.__setattr__(self, "seed", 0)
        self.sample()  # the sample's own checks (n >= 1, one grid size a name), at parse time
        return self

    def _inapplicable(self):
        if self.kind == "grid":
            return {
                "n",
                "seed",
            }, "n and seed apply to a random or lowdiscrepancy sample, not a grid"
        return {"shape"}, f"shape applies to a grid, not a {self.kind} sample (give n)"

    def sample(self) -> AbstractSample:
        fields = {"shape": self.shape or [], "n": self.n or 0, "seed": self.seed or 0}
        return AbstractSample.from_dict(
            {"kind": self.kind, "names": self.names, "lo": self.lo, "hi": self.hi, **fields}
        )


class ClassifySection(_Section):
    """[classify]: the fields of ``mlvjax.scan.Classifier``."""

    n_save: Annotated[int, Field(ge=3)] = Classifier.n_save
    accel_from: float = Classifier.accel_from
    accel_threshold: float = Classifier.accel_threshold
    entry_bv_over_J: float = Classifier.entry_bv_over_J
    jackknife_tol: float = Classifier.jackknife_tol
    settle_tol: float = Classifier.settle_tol

    def build(self) -> Classifier:
        return Classifier(**self.model_dump())


class TangentsSection(_Section):
    """[tangents]: the fields of ``mlvjax.scan.TangentOutputs`` (sensitivity = true adds
    d v1(T) / d y(0), lyapunov = true the Lyapunov spectrum, re-orthonormalised every
    interval, parameters = true d v1(T) / d each scanned vehicle or rotor coordinate)."""

    sensitivity: bool = False
    lyapunov: bool = False
    interval: Annotated[float, Field(gt=0)] = 1.0
    parameters: bool = False

    def build(self) -> TangentOutputs:
        return TangentOutputs(**self.model_dump())


class ScanConfig(_Problem):
    """``mlvjax basin``: [vehicle], [rotor], [initial] (the base point), [scan], [classify],
    [tangents]. Coordinates: v1, omega, phiI, vehicle.FIELD[i], rotor.FIELD[i]
    (``mlvjax.scan``)."""

    scan: SampleSection = SampleSection()
    classify: ClassifySection = ClassifySection()
    tangents: TangentsSection = TangentsSection()


# ------------------------------------------------------------------------------------------
# reading


_TAGGED_TABLES = ("rotor", "waveform", "objective")  # discriminated: the tag is in the path
_UNION_MEMBERS = ("float", "int", "str", "bool", "list", "dict", "none", "tuple")


def _key(err: ErrorDetails) -> str:
    """ "[table] key" of a pydantic error, without the parts that pydantic adds to the path
    (the tag of a discriminated table, the member of a union such as float | list[float])."""
    loc = [str(x) for x in err["loc"]]
    if len(loc) >= 2 and loc[0] in _TAGGED_TABLES:
        loc = [loc[0]] + loc[2:]
    if err["type"] != "extra_forbidden":  # there the last part is the user's unknown key
        while len(loc) > 2 and (loc[-1] in _UNION_MEMBERS or "[" in loc[-1]):
            loc.pop()
    if not loc:
        return ""
    return f"[{loc[0]}] {'.'.join(loc[1:])}" if len(loc) > 1 else f"[{loc[0]}]"


def _models_in(annotation) -> list[type[BaseModel]]:
    """The pydantic models an annotation admits (through unions and Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for a in typing.get_args(annotation) for m in _models_in(a)]


def _did_you_mean(cls: type[BaseModel], err: ErrorDetails) -> str:
    """For an unknown key or table: the nearest known name, if one is near."""
    loc = [str(x) for x in err["loc"]]
    if err["type"] != "extra_forbidden" or not loc:
        return ""
    models = [cls]
    for part in loc[:-1]:  # down to the table that holds the unknown key
        fields = [m.model_fields[part] for m in models if part in m.model_fields]
        models = [m for f in fields for m in _models_in(f.annotation)] or models
    known = sorted({k for m in models for k in m.model_fields})
    near = difflib.get_close_matches(loc[-1], known, n=1, cutoff=0.6)
    return f"; did you mean {near[0]!r}?" if near else ""


def _message(e: pydantic.ValidationError, source: str, cls: type[BaseModel] | None = None) -> str:
    """One line naming the key of the first error (and how many more there are)."""
    err = e.errors()[0]
    key = _key(err)
    msg = err["msg"].removeprefix("Value error, ")
    if cls is not None:
        msg += _did_you_mean(cls, err)
    given = (
        f" (got {err['input']!r})" if "input" in err and not isinstance(err["input"], dict) else ""
    )
    more = f" (and {e.error_count() - 1} more)" if e.error_count() > 1 else ""
    return f"{source}: {key}: {msg}{given}{more}".replace(": : ", ": ")


def parse(cls: type[BaseModel], data: dict, source: str = "config"):
    """Validate ``data`` (a parsed TOML document) as ``cls``; a ValueError of one line
    naming the key otherwise."""
    try:
        cfg = cls.model_validate(data)
    except pydantic.ValidationError as e:
        raise ValueError(_message(e, source, cls)) from None
    _check_builds(cfg, source)
    return cfg


def _check_builds(cfg: BaseModel, source: str) -> None:
    """Build each table that builds on its own (a vehicle, a rotor, the solver settings,
    ...): a value the library refuses (``m0 = -1.0``, ``rtol = 0``) is named with the file
    and the table, before any run."""
    for table in type(cfg).model_fields:
        section = getattr(cfg, table)
        for name in ("build", "settings"):
            method = getattr(type(section), name, None)
            if method is None or len(inspect.signature(method).parameters) != 1:
                continue
            try:
                method(section)
            except ValueError as e:
                raise ValueError(f"{source}: [{table}]: {e}") from None


def load(cls: type[BaseModel], path) -> Any:
    """Read and validate a TOML file; a ValueError naming the file when it cannot be read."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not UTF-8 text (TOML files are UTF-8)") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror})") from None
    return parse(cls, data, str(path))


def to_toml(cfg: BaseModel) -> str:
    """The resolved configuration (every default filled in) as TOML."""
    data = cfg.model_dump(exclude_none=True)
    lines = []
    for table, values in data.items():
        if not isinstance(values, dict):
            lines.append(f"{table} = {_toml_value(values)}")
            continue
        lines.append(f"\n[{table}]")
        for k, v in values.items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines).lstrip() + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)
