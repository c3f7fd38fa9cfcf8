"""Point sets for scans: grids, random and low-discrepancy samples over named coordinates.

Every sample is indexable: point i is computed from i alone (and the seed), so a scan can
make any chunk's points independently, in any order, on any process, and the points do not
depend on how the scan is chunked.

Names of coordinates (``apply_points``): "v1", "omega", "phi1".."phiN" (the initial state),
"vehicle.FIELD" or "vehicle.FIELD[i]" (a vehicle parameter, e.g. "vehicle.c[0]",
"vehicle.a0"), "rotor.FIELD[i]" (a rotor coefficient, e.g. "rotor.sin[0]").
"""

import abc
import math
import re
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._checks import as_count

_BLOCK = 4096  # random points are drawn in fixed blocks, so chunking cannot change them
# a coordinate name: v1 | omega | phiI | (vehicle|rotor).FIELD[i]: groups (state, I, owner, FIELD, i)
COORDINATE = re.compile(r"^(?:(v1|omega)|phi(\d+)|(vehicle|rotor)\.([A-Za-z_]\w*)(?:\[(\d+)\])?)$")

# the units of the parameter fields a scan can name (the paper's: any consistent set)
FIELD_UNITS = {
    "m0": "mass",
    "m": "mass",
    "mass": "mass",
    "mu": "mass",
    "I0": "mass length^2",
    "I": "mass length^2",
    "J": "mass length^2",
    "a0": "length",
    "a": "length",
    "b": "length",
    "c": "length",
    "d0": "length",
    "period": "time",
    "cos": "mass length^2 / time",
    "sin": "mass length^2 / time",
    "values": "mass length^2 / time",
}


def coordinate_attrs(name: str) -> dict:
    """long_name and units of a sample coordinate (v1, omega, phiI, vehicle.FIELD[i],
    rotor.FIELD[i])."""
    match = COORDINATE.match(name)
    if match is None:
        raise ValueError(f"unknown coordinate {name!r}")
    state, trailer, owner, field, _ = match.groups()
    if state is not None:
        unit = "length / time" if state == "v1" else "rad / time"
        return {"long_name": f"initial {state}", "units": unit}
    if trailer is not None:
        return {"long_name": f"initial angle phi_{trailer} of trailer {trailer}", "units": "rad"}
    return {"long_name": f"{owner} parameter {name}", "units": FIELD_UNITS.get(field, "1")}


class AbstractSample(eqx.Module):
    """A point set over named coordinates (see the module doc): ``Grid``, ``Random`` or
    ``LowDiscrepancy``, each over the box [lo[j], hi[j]] of its ``names``."""

    names: eqx.AbstractVar[tuple[str, ...]]
    lo: eqx.AbstractVar[tuple[float, ...]]
    hi: eqx.AbstractVar[tuple[float, ...]]
    kind: ClassVar[str]  # its name in configs and in a store's definition

    def __check_init__(self):
        d = len(self.names)
        where = type(self).__name__
        if d == 0:
            raise ValueError(f"{where}: names must list at least one coordinate")
        if len(set(self.names)) != d:
            raise ValueError(f"{where}: names must be distinct, got {list(self.names)}")
        for name in self.names:
            if not COORDINATE.match(name):
                raise ValueError(
                    f"{where}: cannot read coordinate {name!r}; use v1, omega, phiI, "
                    "vehicle.FIELD[i] or rotor.FIELD[i]"
                )
        if len(self.lo) != d or len(self.hi) != d:
            raise ValueError(
                f"{where}: lo and hi need {d} entries (one per name), got {len(self.lo)}, "
                f"{len(self.hi)}"
            )
        for name, a, b in zip(self.names, self.lo, self.hi):
            if not (np.isfinite(a) and np.isfinite(b) and a <= b):
                raise ValueError(
                    f"{where}: the range of {name!r} must be finite with lo <= hi, got [{a}, {b}]"
                )

    @property
    @abc.abstractmethod
    def n_points(self) -> int:
        """How many points the sample has."""

    @property
    def grid_shape(self) -> tuple[int, ...]:
        """The grid's shape, or (n,) for samples."""
        return (self.n_points,)

    @abc.abstractmethod
    def at(self, index: np.ndarray) -> np.ndarray:
        """The points of the indices ``index`` (consecutive), shape (len(index), len(names))."""

    def points(self, start: int, stop: int) -> np.ndarray:
        """Points start..stop-1, shape (stop - start, len(names))."""
        if not 0 <= start <= stop <= self.n_points:
            raise ValueError(
                f"{type(self).__name__}.points: need 0 <= start <= stop <= {self.n_points}, "
                f"got {start}, {stop}"
            )
        return self.at(np.arange(start, stop))

    @classmethod
    @abc.abstractmethod
    def _from_fields(cls, d: dict) -> "AbstractSample":
        """The sample of this class that ``to_dict`` describes."""

    @staticmethod
    def from_dict(d: dict) -> "AbstractSample":
        """The sample ``to_dict`` describes, of the class its ``kind`` names."""
        if d.get("kind") not in SAMPLE_KINDS:
            raise ValueError(
                f"sample kind must be one of {list(SAMPLE_KINDS)}, got {d.get('kind')!r}"
            )
        return SAMPLE_KINDS[d["kind"]]._from_fields(d)

    def to_dict(self) -> dict:
        """The sample as a store's definition records it (every kind lists every key)."""
        return {
            "names": list(self.names),
            "kind": self.kind,
            "lo": list(self.lo),
            "hi": list(self.hi),
            "shape": list(getattr(self, "shape", ())),
            "n": getattr(self, "n", 0),
            "seed": getattr(self, "seed", 0),
        }


def _box(names, lo, hi) -> tuple[tuple[str, ...], tuple[float, ...], tuple[float, ...]]:
    return (
        tuple(names),
        tuple(float(x) for x in np.atleast_1d(lo)),
        tuple(float(x) for x in np.atleast_1d(hi)),
    )


class Grid(AbstractSample):
    """The Cartesian product of ``shape[j]`` evenly spaced values in [lo[j], hi[j]],
    the last name fastest.

    Parameters
    ----------
    names
        the coordinates scanned (``[initial]`` entries v1, omega, phi1.., vehicle fields,
        rotor fields, as ``apply_points`` reads them).
    lo, hi
        the box's corners, one bound per name.
    shape
        the values per name (each >= 1).
    """

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    kind: ClassVar[str] = "grid"

    def __init__(self, names, lo, hi, shape):
        self.names, self.lo, self.hi = _box(names, lo, hi)
        self.shape = tuple(as_count("Grid: shape", x, minimum=0) for x in np.atleast_1d(shape))

    def __check_init__(self):
        if len(self.shape) != len(self.names) or min(self.shape, default=0) < 1:
            raise ValueError(
                f"Grid: shape needs {len(self.names)} entries >= 1 (one per name), got {self.shape}"
            )

    @classmethod
    def _from_fields(cls, d):
        return cls(d["names"], d["lo"], d["hi"], shape=d["shape"])

    @property
    def n_points(self) -> int:
        return math.prod(self.shape)

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return self.shape

    def axes(self) -> list[np.ndarray]:
        """The grid's 1-D axes."""
        return [np.linspace(a, b, s) for a, b, s in zip(self.lo, self.hi, self.shape)]

    def at(self, index):
        ij = np.unravel_index(index, self.shape)
        return np.stack([ax[i] for ax, i in zip(self.axes(), ij)], axis=-1)


class _Counted(AbstractSample):
    """A sample of ``n`` points from ``seed``."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    n: int
    seed: int

    def __init__(self, names, lo, hi, n: int, seed: int = 0):
        where = type(self).__name__
        self.names, self.lo, self.hi = _box(names, lo, hi)
        self.n = as_count(f"{where}: n", n, minimum=0)
        self.seed = as_count(f"{where}: seed", seed, minimum=0)

    def __check_init__(self):
        where = type(self).__name__
        if self.n < 1:
            raise ValueError(f"{where}: a {self.kind} sample needs n >= 1 points, got {self.n!r}")

    @classmethod
    def _from_fields(cls, d):
        return cls(d["names"], d["lo"], d["hi"], n=d["n"], seed=d["seed"])

    @property
    def n_points(self) -> int:
        return self.n

    @abc.abstractmethod
    def unit(self, index: np.ndarray) -> np.ndarray:
        """The points of ``index`` in the unit box."""

    def at(self, index):
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return lo + (hi - lo) * self.unit(index)


class Random(_Counted):
    """``n`` points uniform in the box, drawn from ``seed`` in fixed blocks (so that
    how a scan is chunked cannot change them).

    Parameters
    ----------
    names
        the coordinates scanned (``[initial]`` entries v1, omega, phi1.., vehicle fields,
        rotor fields, as ``apply_points`` reads them).
    lo, hi
        the box's corners, one bound per name.
    n
        the number of points (>= 1).
    seed
        an integer >= 0.
    """

    kind: ClassVar[str] = "random"

    def unit(self, index):
        d = len(self.names)
        if index.size == 0:
            return np.zeros((0, d))
        start, stop = int(index[0]), int(index[-1]) + 1
        blocks = range(start // _BLOCK, (stop - 1) // _BLOCK + 1)
        u = np.concatenate(
            [np.random.default_rng([self.seed, b]).uniform(size=(_BLOCK, d)) for b in blocks]
        )
        return u[start - (start // _BLOCK) * _BLOCK :][: stop - start]


class LowDiscrepancy(_Counted):
    """``n`` points of the R_d additive recurrence of Roberts (2018), x_i = frac(1/2 +
    i alpha), alpha_j = g^-(j+1) with g^(d+1) = g + 1; ``seed`` shifts the start index.

    Parameters
    ----------
    names
        the coordinates scanned (``[initial]`` entries v1, omega, phi1.., vehicle fields,
        rotor fields, as ``apply_points`` reads them).
    lo, hi
        the box's corners, one bound per name.
    n
        the number of points (>= 1).
    seed
        an integer >= 0.
    """

    kind: ClassVar[str] = "lowdiscrepancy"

    def unit(self, index):
        d = len(self.names)
        alpha = _plastic(d) ** -np.arange(1.0, d + 1)
        return np.mod(0.5 + np.outer(index + 1 + self.seed, alpha), 1.0)


SAMPLE_KINDS: dict[str, type[AbstractSample]] = {
    c.kind: c for c in (Grid, Random, LowDiscrepancy)
}  # the config's and the store's names of the kinds


def _plastic(d: int) -> float:
    """The root g > 1 of g^(d+1) = g + 1 (Newton from 2)."""
    g = 2.0
    for _ in range(60):
        g -= (g ** (d + 1) - g - 1) / ((d + 1) * g**d - 1)
    return g


def apply_points(names, values, vehicle, rotor, y0):
    """The batch (vehicle, rotor, y0) for a set of points: each coordinate replaces its
    entry of the base vehicle, rotor or initial state y0. Vehicle parameters are rebuilt
    through the vehicle's constructor when it validates, so a range that leaves the
    physical bounds raises a ValueError naming the parameter.

    Parameters
    ----------
    names
        the coordinates.
    values
        shape (n, len(names)), the points.
    vehicle, rotor, y0
        the base.

    Returns
    -------
    tuple
        (vehicle, rotor, y0), batched over the n points where a coordinate replaced them.
    """
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    N = vehicle.N
    y = np.array(np.broadcast_to(np.asarray(y0, dtype=float), (n, np.shape(y0)[-1])))
    objects = {"vehicle": vehicle, "rotor": rotor}
    fields: dict[tuple[str, str], np.ndarray] = {}
    for j, name in enumerate(names):
        state, phi_index, owner, field, index = COORDINATE.match(name).groups()
        if state is not None or phi_index is not None:
            col = {"v1": 0, "omega": 1}[state] if state else 1 + int(phi_index)
            if phi_index is not None and not 1 <= int(phi_index) <= N:
                raise ValueError(f"coordinate {name!r}: the vehicle has phi1..phi{N}")
            y[:, col] = values[:, j]
            continue
        obj = objects[owner]
        own = [
            f
            for f in type(obj).__dataclass_fields__
            if not f.startswith("_") and hasattr(getattr(obj, f), "shape")
        ]
        if field not in own:
            derived = (
                " is derived from the others (eq_J_m)" if hasattr(obj, field) else " is not a field"
            )
            raise ValueError(
                f"coordinate {name!r}: {field!r} of {type(obj).__name__}{derived}; scan one of its "
                f"array fields {own}"
                + (
                    " (or scan a ReducedVehicle base for b, mass, J, mu, c)"
                    if owner == "vehicle"
                    else ""
                )
            )
        base = getattr(obj, field)
        key = (owner, field)
        if key not in fields:
            fields[key] = np.array(np.broadcast_to(np.asarray(base), (n,) + np.shape(base)))
        arr = fields[key]
        if index is None:
            if arr.ndim != 1:
                raise ValueError(
                    f"coordinate {name!r}: field {field!r} has entries; name one as {name}[i]"
                )
            arr[:] = values[:, j]
        else:
            if arr.ndim != 2 or not int(index) < arr.shape[1]:
                raise ValueError(
                    f"coordinate {name!r}: index out of range for field {field!r} of shape {np.shape(base)}"
                )
            arr[:, int(index)] = values[:, j]
    for owner in ("vehicle", "rotor"):
        touched = {f: a for (o, f), a in fields.items() if o == owner}
        if touched:
            objects[owner] = _replace(objects[owner], touched)
    return objects["vehicle"], objects["rotor"], jnp.asarray(y)


def _replace(module, touched: dict):
    """The module with fields replaced, through its constructor (which validates) when it
    takes the fields by name, else by ``eqx.tree_at``."""
    names = [f for f in type(module).__dataclass_fields__ if not f.startswith("_")]
    kwargs = {f: touched.get(f, getattr(module, f)) for f in names}
    try:
        return type(module)(**kwargs)
    except TypeError:
        return eqx.tree_at(
            lambda m: [getattr(m, f) for f in touched],
            module,
            [jnp.asarray(a) for a in touched.values()],
        )
