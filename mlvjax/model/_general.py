"""Vehicles beyond the paper's assumptions B1 and C1 (its conclusion names them as open work).

B1 puts the first trailer's hitch at the sleigh's wheel pair; C1 puts each trailer's wheel
pair midway between its hinges. A ``GeneralVehicle`` has, besides the parameters of Table 1,

d0: distance of the first trailer's hitch behind the sleigh's wheel pair (B1: d0 = 0);
L: shape (N,), length of trailer i from its front hinge to its rear hinge (C1: L = 2 c),

with c_i still the distance from trailer i's front hinge to its wheel pair (0 < c_i <= L_i).
Its equations of motion come from the Lagrange-d'Alembert model of ``mlvjax.lagrange``, built
from this geometry alone; with the defaults they reproduce the paper's reduced system.
"""

from typing import ClassVar

import jax
import numpy as np

from .._batching import batch_shape
from .._checks import as_float_array, check_bound, is_concrete
from ._vehicle import Vehicle, _VehicleParameters


class GeneralVehicle(_VehicleParameters):
    """Table 1's parameters plus the hitch offset d0 and the trailer lengths L.

    Parameters
    ----------
    m0, I0, a0
        the sleigh's mass, central moment of inertia and the distance from its centre of
        mass ahead of its wheel pair (point C).
    m, I, a, c, L
        shape (N,), trailer i's mass, central moment of inertia, distance from its front
        hinge to its centre of mass, to its wheel pair, and to its rear hinge.
    d0
        the first trailer's front hinge lies d0 behind point C on the sleigh's axis.
    """

    m0: jax.Array
    I0: jax.Array
    a0: jax.Array
    m: jax.Array
    I: jax.Array  # noqa: E741 (the paper's notation)
    a: jax.Array
    c: jax.Array
    L: jax.Array
    d0: jax.Array

    _event_ndim: ClassVar[dict[str, int]] = {
        "m0": 0,
        "I0": 0,
        "a0": 0,
        "m": 1,
        "I": 1,
        "a": 1,
        "c": 1,
        "L": 1,
        "d0": 0,
    }

    def __init__(self, m0, I0, a0, m=(), I=(), a=(), c=(), L=None, d0=0.0):  # noqa: E741
        base = Vehicle(m0=m0, I0=I0, a0=a0, m=m, I=I, a=a, c=c)  # checks Table 1's bounds
        self.m0, self.I0, self.a0 = base.m0, base.I0, base.a0
        self.m, self.I, self.a, self.c = base.m, base.I, base.a, base.c
        self.L = 2 * base.c if L is None else as_float_array("L", L, ndim_min=1)
        self.d0 = as_float_array("d0", d0)
        if self.L.shape[-1] != self.c.shape[-1]:
            raise ValueError(
                f"GeneralVehicle: L must have length N = {self.c.shape[-1]}, got {self.L.shape[-1]}"
            )
        check_bound("L", self.L, gt=0)
        check_bound("d0", self.d0, ge=0)
        if is_concrete(self.c, self.L) and not np.all(np.asarray(self.c) <= np.asarray(self.L)):
            raise ValueError(
                "GeneralVehicle: each wheel pair must lie between its hinges: c_i <= L_i"
            )
        batch_shape(self)

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle, *, d0=0.0, L=None) -> "GeneralVehicle":
        """``vehicle`` with a hitch offset d0 and trailer lengths L (defaults: B1 and C1)."""
        return cls(
            m0=vehicle.m0,
            I0=vehicle.I0,
            a0=vehicle.a0,
            m=vehicle.m,
            I=vehicle.I,
            a=vehicle.a,
            c=vehicle.c,
            L=L,
            d0=d0,
        )

    def reduced(self) -> "GeneralVehicle":
        """The parameters the equations use: all of them (no reduction beyond B1 and C1)."""
        return self

    def vehicle(self) -> Vehicle:
        """The Table 1 parameters alone (valid as a paper vehicle when d0 = 0, L = 2 c)."""
        return Vehicle(m0=self.m0, I0=self.I0, a0=self.a0, m=self.m, I=self.I, a=self.a, c=self.c)
