"""The rotor on the sleigh: its angular momentum k(t) (eq.T_0, k = I_r psi_r').

Every rotor is an ``equinox.Module`` with ``k(t)``, ``kdot(t)`` and ``mean_kdot_sq()``, the
period mean <kdot^2> = (1/P) int_0^P kdot^2 dt that sets the speedup rate (eq.appr). Array
fields are differentiable leaves and may carry leading batch axes (a batch of rotors).
"""

import abc
import math
from collections.abc import Callable
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._batching import batch_shape
from .._checks import as_float_array, check_bound, check_finite
from .._compiled import compiled
from .._hold import hold
from ._trig import sincos


class AbstractRotor(eqx.Module):
    """Base class of rotors. Subclasses define ``k``; ``kdot`` defaults to autodiff of ``k``.

    ``k`` and ``kdot`` take one rotor (no batch axes) and a scalar or array t; vmap over a
    batch of rotors. ``mean_kdot_sq`` works on batches too. A subclass whose array fields
    may carry leading batch axes says how many axes each field has for one rotor in the
    class variable ``_event_ndim`` (``{"amp": 0}`` for a scalar field ``amp``); without it
    the rotor is never batched.
    """

    @abc.abstractmethod
    def k(self, t: jax.Array) -> jax.Array:
        """Angular momentum of the rotor at time t."""

    def kdot(self, t: jax.Array) -> jax.Array:
        """dk/dt at time t (the torque the motor applies to the rotor)."""
        t = jnp.asarray(t, dtype=jnp.float64)
        return jax.jvp(self.k, (t,), (jnp.ones_like(t),))[1]

    @compiled
    def mean_kdot_sq(self) -> jax.Array:
        """Period mean <kdot^2> (eq.appr)."""
        return _periodic_mean(lambda t: self.kdot(t) ** 2, self.period_of())

    def check_at(self, t) -> None:
        """A ValueError when k or kdot is not finite at time t (called by ``simulate`` at
        t0, before compiling: a non-finite torque would otherwise surface as a million
        rejected steps). Rotors made of checked coefficients have nothing to check."""

    def span(self) -> jax.Array:
        """The interval [0, span) on which k takes all its values: the period of a periodic
        rotor, the horizon of a ``LinearSplineRotor``."""
        return self.period_of()

    def period_of(self) -> jax.Array:
        period = getattr(self, "period", None)
        if period is None:
            raise ValueError(f"{type(self).__name__} has no period: <kdot^2> is undefined")
        return period

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch axes (``()`` for a single rotor)."""
        return batch_shape(self)


@compiled
def period_grid(period, n: int) -> jax.Array:
    """n evenly spaced times j P / n, j = 0..n-1, over one period P: the nodes of
    the periodic trapezoidal rule.

    Parameters
    ----------
    period
        P, a scalar or shape (...) for a batch of periods.
    n
        the number of nodes.

    Returns
    -------
    jax.Array
        shape (..., n), the times.
    """
    return jnp.asarray(period)[..., None] * (jnp.arange(n) / n)


def _periodic_mean(fn: Callable, period: jax.Array, n: int = 4096) -> jax.Array:
    """(1/P) int_0^P fn(t) dt by the trapezoidal rule on n points, which is spectrally
    accurate for smooth periodic integrands (exact for trigonometric polynomials of degree
    < n)."""
    t = period_grid(period, n)
    return jnp.mean(jax.vmap(fn, in_axes=-1, out_axes=-1)(t), axis=-1)


class ZeroRotor(AbstractRotor):
    """No rotor (or a rotor at rest): k = 0, the inertial motion of the paper's Sec. 3."""

    def k(self, t):
        return jnp.zeros_like(jnp.asarray(t, dtype=jnp.float64))

    def kdot(self, t):
        return jnp.zeros_like(jnp.asarray(t, dtype=jnp.float64))

    @compiled
    def mean_kdot_sq(self):
        return jnp.zeros(())


def _rotation_sum(x, a, b):
    s1, c1 = sincos(x)
    s, c = s1, c1
    total = a[..., 0] * c + b[..., 0] * s
    for n in range(1, a.shape[-1]):
        s, c = s * c1 + c * s1, c * c1 - s * s1
        total = total + a[..., n] * c + b[..., n] * s
    return total


def _split(M: int) -> tuple[int, int]:
    """(p, q): n - 1 = p h + l with l < p, h < q covers n = 1..M, p = ceil(sqrt M)."""
    p = math.isqrt(M - 1) + 1
    return p, -(-M // p)


def _harmonic_bases(x, M: int):
    """(L, H) for n - 1 = p h + l (``_split``): L = [cos, sin]((l + 1) x), l < p, and
    H = [cos, sin](p h x), h < q, each stacked on a new last axis ((..., 2p), (..., 2q)),
    so that e^{inx} = L_l H_h. 2 (p + q) rows by the rotation recurrence instead of a table
    of M sincos an element. Each row is held (``hold``): XLA's CPU runtime materialises it
    once instead of recomputing the recurrence in every contraction that uses it (held,
    the coefficients' cotangent costs about half of what a table of sincos does)."""
    p, q = _split(M)

    def rotate(u, v):
        return hold(u[0] * v[0] - u[1] * v[1], u[0] * v[1] + u[1] * v[0])

    s1, c1 = sincos(x)
    L = [hold(c1, s1)]
    for _ in range(p - 1):
        L.append(rotate(L[-1], L[0]))
    H = [(jnp.ones_like(x), jnp.zeros_like(x)), L[-1]][:q]
    for _ in range(q - 2):
        H.append(rotate(H[-1], L[-1]))
    stack = lambda B: jnp.stack([u for u, _ in B] + [v for _, v in B], axis=-1)  # noqa: E731
    return stack(L), stack(H)


def _harmonic_sum(L, H, a, b):
    """sum_n a[n-1] cos(n x) + b[n-1] sin(n x) from the bases of ``_harmonic_bases``, as
    sum_{h,l} H_h W_hl L_l (cos n x = Lc Hc - Ls Hs, sin n x = Ls Hc + Lc Hs): linear in
    (a, b) through the (2q, 2p) matrix W, so its transpose in them is one matrix product
    H^T diag(g) L over all the points."""
    p, q = L.shape[-1] // 2, H.shape[-1] // 2
    pad = lambda c: jnp.pad(c, (0, p * q - c.shape[-1])).reshape(q, p)  # noqa: E731
    A, B = pad(a), pad(b)
    W = jnp.block([[A, B], [B, -A]])
    return jnp.sum((H @ W) * L, axis=-1)


@jax.custom_jvp
@jax.jit
def _fourier_series(x, a, b):
    """sum_{n=1}^M a[n-1] cos(n x) + b[n-1] sin(n x) for x of any shape, a and b of shape (M,).

    One ``sincos`` of x, the harmonics by the rotation e^{i(n+1)x} = e^{inx} e^{ix} (error
    growing like n ulp: 4e-15 relative at M = 16): M multiply-adds an element instead of M
    transcendentals on an (..., M) array, 14x faster at M = 16 on a CPU core. The
    derivative in the coefficients goes through the factored harmonics of
    ``_harmonic_bases`` (``_harmonic_sum``), so their cotangent is one matrix product; the
    derivative in x is the series of the differentiated coefficients.
    """
    return _rotation_sum(x, a, b)


@_fourier_series.defjvp
@jax.jit
def _fourier_series_jvp(primals, tangents):
    (x, a, b), (dx, da, db) = primals, tangents
    n = jnp.arange(1, a.shape[-1] + 1, dtype=x.dtype)
    L, H = _harmonic_bases(x, a.shape[-1])
    tangent = _harmonic_sum(L, H, da, db) + dx * _rotation_sum(x, n * b, -n * a)
    return _rotation_sum(x, a, b), tangent


class FourierRotor(AbstractRotor):
    """k(t) = sum_{n=1}^M cos[n-1] cos(2 pi n t / P) + sin[n-1] sin(2 pi n t / P).

    ``FourierRotor(period=2*pi, sin=[1.0])`` is the paper's k = sin t (Fig. 7).

    Parameters
    ----------
    period
        the period P > 0.
    cos, sin
        shape (M,), the coefficients (either may be omitted: zeros).
    """

    period: jax.Array
    cos: jax.Array
    sin: jax.Array

    _event_ndim: ClassVar[dict[str, int]] = {"period": 0, "cos": 1, "sin": 1}

    def __init__(self, period, cos=None, sin=None):
        if cos is None and sin is None:
            raise ValueError("FourierRotor: give at least one of cos, sin")
        self.period = as_float_array("period", period)
        check_bound("period", self.period, gt=0)
        cos_ = None if cos is None else as_float_array("cos", cos, ndim_min=1)
        sin_ = None if sin is None else as_float_array("sin", sin, ndim_min=1)
        self.cos = jnp.zeros_like(sin_) if cos_ is None else cos_
        self.sin = jnp.zeros_like(cos_) if sin_ is None else sin_
        if self.cos.shape[-1] != self.sin.shape[-1]:
            raise ValueError(
                f"FourierRotor: cos and sin must have the same number of harmonics, got "
                f"{self.cos.shape[-1]} and {self.sin.shape[-1]}"
            )
        check_finite("cos", self.cos)
        check_finite("sin", self.sin)
        batch_shape(self)

    def _frequencies(self) -> jax.Array:
        n = jnp.arange(1, self.cos.shape[-1] + 1)
        return 2 * jnp.pi * n / self.period[..., None]

    def _series(self, t, a, b):
        """sum_n a[n-1] cos(n x) + b[n-1] sin(n x), x = 2 pi t / P, with t reduced by the
        period first (x stays in [0, 2 pi) at any time, rotor times beyond 1e6 included)."""
        t = jnp.asarray(t)
        return _fourier_series(
            (2 * jnp.pi / self.period) * (t - self.period * jnp.floor(t / self.period)), a, b
        )

    @compiled
    def k(self, t):
        return self._series(t, self.cos, self.sin)

    @compiled
    def kdot(
        self, t
    ):  # d/dt cos(n x) = -(2 pi n / P) sin(n x), d/dt sin(n x) = (2 pi n / P) cos(n x)
        w = self._frequencies()
        return self._series(t, w * self.sin, -w * self.cos)

    @compiled
    def mean_kdot_sq(self):
        w = self._frequencies()
        return 0.5 * jnp.sum(w**2 * (self.cos**2 + self.sin**2), axis=-1)


def _node_values(owner: str, values) -> jax.Array:
    """Finite node values, at least 2 on the last axis (a ValueError naming ``values``)."""
    values = as_float_array("values", values, ndim_min=1)
    if values.shape[-1] < 2:
        raise ValueError(f"{owner}: values needs at least 2 nodes, got {values.shape[-1]}")
    check_finite("values", values)
    return values


class PiecewiseLinearRotor(AbstractRotor):
    """k(t) linear between M nodes values[j] = k(j P / M), j = 0..M-1, periodic with period P.

    kdot is piecewise constant, so <kdot^2> = mean of the M squared slopes. A triangle wave
    (bang-bang torque) is ``values = [-A, A]``.

    Parameters
    ----------
    period
        the period P > 0.
    values
        shape (M,), the node values, M >= 2.
    """

    period: jax.Array
    values: jax.Array

    _event_ndim: ClassVar[dict[str, int]] = {"period": 0, "values": 1}

    def __init__(self, period, values):
        self.period = as_float_array("period", period)
        check_bound("period", self.period, gt=0)
        self.values = _node_values("PiecewiseLinearRotor", values)
        batch_shape(self)

    def _segment(self, t):
        M = self.values.shape[-1]
        h = self.period / M
        s = jnp.mod(jnp.asarray(t), self.period) / h
        j = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, M - 1)
        return j, s - j

    def slopes(self) -> jax.Array:
        """kdot on each of the M segments (shape (..., M)): constant between the nodes."""
        return (jnp.roll(self.values, -1, axis=-1) - self.values) / (
            self.period[..., None] / self.values.shape[-1]
        )

    @compiled
    def k(self, t):
        j, frac = self._segment(t)
        v = self.values
        return v[j] + frac * (jnp.roll(v, -1)[j] - v[j])

    @compiled
    def kdot(self, t):
        j, _ = self._segment(t)
        return self.slopes()[j]

    @compiled
    def mean_kdot_sq(self):
        return jnp.mean(self.slopes() ** 2, axis=-1)


class LinearSplineRotor(AbstractRotor):
    """k(t) linear between M nodes values[j] = k(j D / (M - 1)), j = 0..M-1, on [0, D], and
    held at its end values outside (kdot = 0 there): a torque schedule over a horizon, not a
    periodic waveform (steering; ``PiecewiseLinearRotor`` is the periodic one).

    ``mean_kdot_sq`` is the mean of kdot^2 over [0, D], the M - 1 squared slopes' mean.

    Parameters
    ----------
    duration
        the horizon D > 0.
    values
        shape (M,), the node values, M >= 2.
    """

    duration: jax.Array
    values: jax.Array

    _event_ndim: ClassVar[dict[str, int]] = {"duration": 0, "values": 1}

    def __init__(self, duration, values):
        self.duration = as_float_array("duration", duration)
        check_bound("duration", self.duration, gt=0)
        self.values = _node_values("LinearSplineRotor", values)
        batch_shape(self)

    def _segment(self, t):
        n_seg = self.values.shape[-1] - 1
        s = jnp.clip(jnp.asarray(t) / (self.duration / n_seg), 0.0, n_seg)
        j = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, n_seg - 1)
        inside = (jnp.asarray(t) >= 0) & (jnp.asarray(t) < self.duration)
        return j, s - j, inside

    def slopes(self) -> jax.Array:
        """kdot on each of the M - 1 segments (shape (..., M - 1))."""
        v = self.values
        return jnp.diff(v, axis=-1) / (self.duration[..., None] / (v.shape[-1] - 1))

    @compiled
    def k(self, t):
        j, frac, _ = self._segment(t)
        v = self.values
        return v[j] + frac * (v[j + 1] - v[j])

    @compiled
    def kdot(self, t):
        j, _, inside = self._segment(t)
        return jnp.where(inside, self.slopes()[j], 0.0)

    @compiled
    def mean_kdot_sq(self):
        return jnp.mean(self.slopes() ** 2, axis=-1)

    def span(self) -> jax.Array:
        return self.duration


class FunctionRotor(AbstractRotor):
    """k(t) from any JAX-traceable function; kdot by forward-mode autodiff.

    Parameters
    ----------
    fn
        t -> k(t). To make its parameters differentiable, pass an ``equinox.Module`` with a
        ``__call__(t)``: its array fields are then leaves of this rotor.
    period
        the period P, needed only for ``mean_kdot_sq`` (trapezoidal rule on 4096 points).
    """

    fn: Callable
    period: jax.Array | None = None

    def __init__(self, fn: Callable, period=None):
        if not callable(fn):
            raise ValueError(f"FunctionRotor: fn must be callable, got {fn!r}")
        try:
            out = jax.eval_shape(fn, jax.ShapeDtypeStruct((), jnp.float64))
        except Exception as e:  # noqa: BLE001  (any failure of the user's function)
            raise ValueError(
                f"FunctionRotor: fn(t) fails for a scalar float t: {type(e).__name__}: {e}"
            ) from None
        if getattr(out, "shape", None) != ():
            raise ValueError(
                f"FunctionRotor: fn must return a scalar k(t) for a scalar t, got "
                f"{getattr(out, 'shape', type(out).__name__)}"
            )
        self.fn = fn
        if period is not None:
            period = as_float_array("period", period)
            check_bound("period", period, gt=0)
        self.period = period

    def k(self, t):
        return jnp.asarray(self.fn(t), dtype=jnp.float64)

    def check_at(self, t) -> None:
        t = jnp.asarray(t, dtype=jnp.float64)
        k, kdot = self.k(t), self.kdot(t)
        if not (np.isfinite(k) and np.isfinite(kdot)):
            raise ValueError(
                f"FunctionRotor: k or kdot is not finite at t = {float(t)} "
                f"(k = {float(k)}, kdot = {float(kdot)})"
            )


@compiled
def kdot_max(rotor: AbstractRotor, n: int = 4096) -> jax.Array:
    """max |kdot| over one period (or a ``LinearSplineRotor``'s horizon), sampled on n
    points (exact at the nodes for the piecewise-linear rotors, whose kdot is constant on
    each segment).

    Parameters
    ----------
    rotor
        a periodic rotor or a ``LinearSplineRotor``, leaves optionally batched.
    n
        the number of sample points.

    Returns
    -------
    jax.Array
        the peak torque, of the rotor's batch shape.
    """
    t = period_grid(rotor.span(), n)
    return jnp.max(jnp.abs(jax.vmap(rotor.kdot, in_axes=-1, out_axes=-1)(t)), axis=-1)
