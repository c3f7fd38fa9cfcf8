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
from dataclasses import dataclass, field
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


def initial_from_dict(d: dict, N: int) -> np.ndarray:
    _unknown("initial", d, {"v1", "omega", "phi"})
    phi = np.asarray(d.get("phi", np.zeros(N)), dtype=float).reshape(-1)
    if phi.shape != (N,):
        raise ValueError(f"[initial] phi must have N = {N} entries, got {phi.shape[0]}")
    return np.concatenate([[float(d.get("v1", 1.0)), float(d.get("omega", 0.0))], phi])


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


def load(path) -> RunConfig:
    """Parse a TOML run configuration."""
    with open(path, "rb") as f:
        return from_dict(tomllib.load(f))
