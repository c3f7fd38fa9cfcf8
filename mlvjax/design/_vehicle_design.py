"""Vehicle design within bounds: raw parameters to a physical ``Vehicle``.

``VehicleDesign`` frees some fields of a base vehicle (Table 1) and maps unconstrained raw
parameters into their bounds by a logistic function (lo + (hi - lo) sigmoid(raw)), so any
raw array gives an admissible vehicle and gradients pass through. The masses may instead
be redistributed at a fixed total (``mass_shares=True``: m0 and every m_i are shares of the
base total mass, by softmax), since a lighter vehicle is trivially faster (Delta = 3 <kdot^2>
/ (b m), eq.appr). The trailer's centre of mass is set as a fraction of its length 2 c_i
(``a_fraction``: a_i = f_i 2 c_i), so its bounds follow c_i.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import Vehicle

_SCALARS = ("m0", "I0", "a0")
_ARRAYS = ("m", "I", "c", "a_fraction")


class VehicleDesign(eqx.Module):
    """Which parameters of ``base`` an optimiser may change, and within which bounds.

    Parameters
    ----------
    base
        the starting ``Vehicle`` (one vehicle, no batch axes).
    bounds
        {name: (lo, hi)} for any of "m0", "I0", "a0" (scalars) and "m", "I", "c",
        "a_fraction" (per trailer; lo, hi scalars or shape (N,)). "a_fraction" is a_i / (2
        c_i), in (0, 1).
    mass_shares
        redistribute m0 and m_i at the base's total mass (then "m0" and "m" may not have
        bounds).
    """

    base: Vehicle
    lo: dict
    hi: dict
    mass_shares: bool = eqx.field(static=True)

    def __init__(self, base: Vehicle, bounds: dict, mass_shares: bool = False):
        if not isinstance(base, Vehicle) or base.batch_shape != ():
            raise ValueError("VehicleDesign: base must be one Vehicle (no batch axes)")
        unknown = sorted(set(bounds) - set(_SCALARS + _ARRAYS))
        if unknown:
            raise ValueError(
                f"VehicleDesign: unknown bounds {unknown}; allowed: {list(_SCALARS + _ARRAYS)}"
            )
        if mass_shares and ({"m0", "m"} & set(bounds)):
            raise ValueError("VehicleDesign: with mass_shares=True, m0 and m take no bounds")
        self.base = base
        N = base.N
        lo, hi = {}, {}
        for name, (a, b) in bounds.items():
            shape = () if name in _SCALARS else (N,)
            a = np.broadcast_to(np.asarray(a, dtype=float), shape)
            b = np.broadcast_to(np.asarray(b, dtype=float), shape)
            if not np.all(np.isfinite(a)) or not np.all(np.isfinite(b)) or not np.all(a < b):
                raise ValueError(
                    f"VehicleDesign: bounds[{name!r}] must satisfy lo < hi (finite), got ({a}, {b})"
                )
            if name == "a_fraction" and (np.any(a <= 0) or np.any(b >= 1)):
                raise ValueError(
                    f"VehicleDesign: bounds['a_fraction'] must lie in (0, 1), got ({a}, {b})"
                )
            if name in ("m0", "I0", "m", "I", "c") and np.any(a <= 0):
                raise ValueError(
                    f"VehicleDesign: bounds[{name!r}] lower bound must be > 0, got {a}"
                )
            if name == "a0" and np.any(a < 0):
                raise ValueError(f"VehicleDesign: bounds['a0'] lower bound must be >= 0, got {a}")
            lo[name], hi[name] = jnp.asarray(a), jnp.asarray(b)
        self.lo, self.hi = lo, hi
        self.mass_shares = bool(mass_shares)

    def initial(self) -> dict:
        """Raw parameters of the base vehicle (clipped into the bounds)."""
        raw = {}
        for name in self.lo:
            value = self._base_value(name)
            frac = jnp.clip(
                (value - self.lo[name]) / (self.hi[name] - self.lo[name]), 1e-6, 1 - 1e-6
            )
            raw[name] = jnp.log(frac) - jnp.log1p(-frac)
        if self.mass_shares:
            raw["mass_shares"] = jnp.log(jnp.concatenate([self.base.m0[None], self.base.m]))
        return raw

    def _base_value(self, name):
        if name == "a_fraction":
            return self.base.a / (2 * self.base.c)
        return getattr(self.base, name)

    def vehicle(self, raw: dict) -> Vehicle:
        """The vehicle for raw parameters (a dict like ``initial()``)."""
        fields = {k: getattr(self.base, k) for k in ("m0", "I0", "a0", "m", "I", "c")}
        frac = self.base.a / (2 * self.base.c)
        for name in self.lo:
            value = self.lo[name] + (self.hi[name] - self.lo[name]) * jax.nn.sigmoid(raw[name])
            if name == "a_fraction":
                frac = value
            else:
                fields[name] = value
        if self.mass_shares:
            total = self.base.mass
            shares = total * jax.nn.softmax(raw["mass_shares"])
            fields["m0"], fields["m"] = shares[0], shares[1:]
        return Vehicle(a=2 * fields["c"] * frac, **fields)
