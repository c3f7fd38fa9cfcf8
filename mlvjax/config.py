"""Run configurations as TOML files (read with tomllib).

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
    kinematics = true

Missing sections fall back to the paper's Fig. 9 setup.
"""

import tomllib
from dataclasses import dataclass, field, fields
from typing import Any

import diffrax
import numpy as np

from .presets import fig9_initial, fig9_rotor, fig9_vehicle
from .rotor import FourierRotor, PiecewiseLinearRotor, ZeroRotor
from .vehicle import Vehicle

SOLVE_DEFAULTS: dict[str, Any] = {
    "t0": 0.0, "t1": 2000.0, "n_save": 20001, "rtol": 1e-8, "atol": 1e-10,
    "solver": "Tsit5", "kinematics": True, "max_steps": 1_000_000,
}


@dataclass
class RunConfig:
    """A parsed configuration: what to simulate and how."""

    vehicle: Vehicle
    rotor: Any
    y0: np.ndarray
    solve: dict[str, Any] = field(default_factory=lambda: dict(SOLVE_DEFAULTS))

    def solver(self):
        name = self.solve["solver"]
        cls = getattr(diffrax, name, None)
        if cls is None or not isinstance(cls, type) or not issubclass(cls, diffrax.AbstractSolver):
            raise ValueError(f"[solve] solver must name a diffrax solver, got {name!r}")
        return cls()

    def saveat(self) -> np.ndarray:
        n = int(self.solve["n_save"])
        if n < 2:
            raise ValueError(f"[solve] n_save must be >= 2, got {n}")
        return np.linspace(float(self.solve["t0"]), float(self.solve["t1"]), n)


def _unknown(section: str, given: dict, allowed) -> None:
    extra = sorted(set(given) - set(allowed))
    if extra:
        raise ValueError(f"[{section}] has unknown keys {extra}; allowed: {sorted(allowed)}")


def vehicle_from_dict(d: dict) -> Vehicle:
    if "reduced" in d:
        _unknown("vehicle", d, {"reduced"})
        _unknown("vehicle.reduced", d["reduced"], {"b", "m", "J", "mu", "c"})
        return Vehicle.from_reduced(**d["reduced"])
    _unknown("vehicle", d, {"m0", "I0", "a0", "m", "I", "a", "c"})
    return Vehicle(**d)


def rotor_from_dict(d: dict):
    d = dict(d)
    kind = d.pop("kind", "fourier")
    if kind == "zero":
        _unknown("rotor", d, set())
        return ZeroRotor()
    if kind == "fourier":
        _unknown("rotor", d, {"period", "cos", "sin"})
        return FourierRotor(**d)
    if kind == "piecewise_linear":
        _unknown("rotor", d, {"period", "values"})
        return PiecewiseLinearRotor(**d)
    raise ValueError(f"[rotor] kind must be 'zero', 'fourier' or 'piecewise_linear', got {kind!r}")


def initial_from_dict(d: dict, N: int, batch: bool = False) -> np.ndarray:
    """[initial] as one state [v1, omega, phi] of shape (N+2,); with ``batch``, v1 and omega
    may be lists (and phi a list of N-lists) of equal length: shape (n, N+2), or (N+2,)
    for a single state."""
    _unknown("initial", d, {"v1", "omega", "phi"})
    v1 = np.atleast_1d(np.asarray(d.get("v1", 1.0), dtype=float))
    if v1.ndim != 1 or (v1.size > 1 and not batch):
        raise ValueError(f"[initial] v1 must be a number{' or a list' if batch else ''}, got {d.get('v1')!r}")
    n = v1.size
    phi = np.asarray(d.get("phi", np.zeros(N)), dtype=float)
    if phi.shape[-1:] != (N,) and not (N == 0 and phi.size == 0):
        raise ValueError(f"[initial] phi must have N = {N} entries, got {phi.shape[-1] if phi.ndim else 1}")
    try:
        omega = np.broadcast_to(np.asarray(d.get("omega", 0.0), dtype=float), (n,))
        phi = np.broadcast_to(phi.reshape(-1, N) if N else np.zeros((n, 0)), (n, N))
    except ValueError:
        raise ValueError(f"[initial] v1, omega and phi must give the same number of states ({n})") from None
    y0 = np.concatenate([v1[:, None], omega[:, None], phi], axis=1)
    return y0[0] if n == 1 else y0


def from_dict(d: dict) -> RunConfig:
    _unknown("config", d, {"vehicle", "rotor", "initial", "solve"})
    vehicle = vehicle_from_dict(d["vehicle"]) if "vehicle" in d else fig9_vehicle()
    rotor = rotor_from_dict(d["rotor"]) if "rotor" in d else fig9_rotor()
    y0 = initial_from_dict(d["initial"], vehicle.N) if "initial" in d else fig9_initial()
    if y0.shape[0] != vehicle.N + 2:
        raise ValueError(
            f"[initial] is missing for a vehicle with N = {vehicle.N} (the default initial "
            "state is the Fig. 9 one, N = 2)"
        )
    solve = dict(SOLVE_DEFAULTS)
    _unknown("solve", d.get("solve", {}), SOLVE_DEFAULTS)
    solve.update(d.get("solve", {}))
    return RunConfig(vehicle=vehicle, rotor=rotor, y0=y0, solve=solve)


def _read_toml(path) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


def load(path) -> RunConfig:
    """Parse a TOML run configuration."""
    return from_dict(_read_toml(path))


OPTIMIZE_DEFAULTS: dict[str, dict[str, Any]] = {
    "motor": {"tau_max": 1.0, "k_max": None},
    "waveform": {"family": "piecewise_linear", "period": 2 * np.pi, "nodes": 16,
                 "harmonics": 8, "start_harmonic": 1},
    "objective": {"kind": "cube_rate", "T": 12 * np.pi, "window": [2 * np.pi, 12 * np.pi],
                  "aggregate": "mean", "temperature": None, "rtol": 1e-8, "atol": 1e-10,
                  "max_steps": 1_000_000},
    "optimizer": {"name": "adam", "learning_rate": 0.01, "schedule": "cosine", "steps": 150,
                  "patience": 30, "tol": 1e-6},
}


@dataclass
class OptimizeConfig:
    """A rotor-design job (``mlvjax optimize``): the vehicle and initial state(s) as in a
    RunConfig, plus [motor], [waveform], [objective] and [optimizer] sections.

        [motor]      tau_max = 1.0, k_max = 0.8 (optional)
        [waveform]   family = "piecewise_linear" | "fourier", period, nodes | harmonics,
                     start_harmonic (start from sin(2 pi n t / P))
        [objective]  kind = "cube_rate" | "final_speed", T, window = [t_a, t_b],
                     aggregate = "mean" | "softmin", temperature, rtol, atol, max_steps
        [optimizer]  name = "adam" | "lbfgs", learning_rate, schedule, steps, patience, tol

    [initial] may give v1, omega, phi as lists of equal length: a batch of initial states
    (robust design over them).
    """

    vehicle: Vehicle
    y0: np.ndarray
    sections: dict[str, dict[str, Any]]
    source: dict

    def limits(self):
        from .motor import MotorLimits

        m = self.sections["motor"]
        return MotorLimits(m["tau_max"], m["k_max"])

    def waveform(self):
        from .motor import FourierWaveform, PiecewiseLinearWaveform

        w = self.sections["waveform"]
        if w["family"] == "piecewise_linear":
            return PiecewiseLinearWaveform(w["period"], self.limits(), int(w["nodes"]))
        if w["family"] == "fourier":
            return FourierWaveform(w["period"], self.limits(), int(w["harmonics"]))
        raise ValueError(f"[waveform] family must be 'piecewise_linear' or 'fourier', got {w['family']!r}")

    def objective_kwargs(self) -> dict[str, Any]:
        o = dict(self.sections["objective"])
        o.pop("T")
        if o["kind"] != "cube_rate":
            o.pop("window")
        if o["temperature"] is None:
            o.pop("temperature")
        return o


def optimize_from_dict(d: dict) -> OptimizeConfig:
    _unknown("config", d, {"vehicle", "initial", *OPTIMIZE_DEFAULTS})
    vehicle = vehicle_from_dict(d["vehicle"]) if "vehicle" in d else fig9_vehicle()
    sections = {}
    for name, defaults in OPTIMIZE_DEFAULTS.items():
        given = d.get(name, {})
        _unknown(name, given, defaults)
        sections[name] = {**defaults, **given}
    y0 = initial_from_dict(d.get("initial", {"v1": 300.0}), vehicle.N, batch=True)
    cfg = OptimizeConfig(vehicle=vehicle, y0=y0, sections=sections, source=d)
    cfg.waveform()  # validates [motor] and [waveform] now, before any compilation
    return cfg


def load_optimize(path) -> OptimizeConfig:
    """Parse a TOML rotor-design configuration."""
    return optimize_from_dict(_read_toml(path))


SCAN_DEFAULTS: dict[str, Any] = {
    "kind": "grid", "names": ["v1", "omega"], "lo": [-5.0, -3.0], "hi": [5.0, 3.0],
    "shape": [64, 64], "n": 0, "seed": 0, "T": 100.0, "points_per_chunk": None,
    "rtol": 1e-8, "atol": 1e-10, "max_steps": 1_000_000,
}


@dataclass
class ScanConfig:
    """A basin scan (``mlvjax basin``): [vehicle], [rotor], [initial] as in a RunConfig
    (the base point), then

        [scan]      kind = "grid" | "random" | "lowdiscrepancy", names = ["v1", "omega"],
                    lo = [...], hi = [...], shape = [512, 512] (grid) or n = 100000,
                    seed, T, points_per_chunk (default: memory-bounded), rtol, atol, max_steps
        [classify]  the fields of mlvjax.scan.Classifier (n_save, accel_threshold, ...)

    Coordinates: v1, omega, phiI, vehicle.FIELD[i], rotor.FIELD[i] (``mlvjax.sampling``).
    """

    vehicle: Vehicle
    rotor: Any
    y0: np.ndarray
    sample: Any
    classifier: Any
    solve: dict[str, Any]


def scan_from_dict(d: dict) -> ScanConfig:
    from .sampling import Sample
    from .scan import Classifier

    _unknown("config", d, {"vehicle", "rotor", "initial", "scan", "classify"})
    base = from_dict({k: d[k] for k in ("vehicle", "rotor", "initial") if k in d})
    s = dict(SCAN_DEFAULTS)
    _unknown("scan", d.get("scan", {}), SCAN_DEFAULTS)
    s.update(d.get("scan", {}))
    if s["kind"] != "grid" and "shape" not in d.get("scan", {}):
        s["shape"] = ()
    sample = Sample(names=tuple(s["names"]), kind=s["kind"], lo=s["lo"], hi=s["hi"],
                    shape=s["shape"], n=int(s["n"]), seed=int(s["seed"]))
    allowed = {f.name for f in fields(Classifier)}
    _unknown("classify", d.get("classify", {}), allowed)
    classifier = Classifier(**d.get("classify", {}))
    solve = {k: s[k] for k in ("T", "points_per_chunk", "rtol", "atol", "max_steps")}
    return ScanConfig(vehicle=base.vehicle, rotor=base.rotor, y0=base.y0, sample=sample,
                      classifier=classifier, solve=solve)


def load_scan_config(path) -> ScanConfig:
    """Parse a TOML basin-scan configuration."""
    return scan_from_dict(_read_toml(path))
