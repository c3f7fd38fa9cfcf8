"""Motor limits and rotor waveform families that respect them by construction.

A real rotor has a peak torque |kdot| <= tau_max and a peak angular momentum |k| <= k_max
(its speed limit). A periodic waveform family maps unconstrained raw parameters to a rotor
of fixed period P that meets both limits: the raw waveform is scaled by the largest factor that keeps
it inside them. The map is differentiable almost everywhere (through a max over the period)
and homogeneous of degree 0, so an optimiser moves over shapes while the binding limit is
always met with equality. Only kdot enters the reduced equations (eq_dvdw), so a constant
offset of k costs nothing but range: the piecewise-linear family centres k on its midrange.
The steering family ``LinearSplineWaveform`` (a schedule over [0, T], not periodic) bounds
each slope by a tanh instead, so that small torques are reachable too.

Bounds are exact, not sampled: for a piecewise-linear k the extremes of k and kdot lie on
the nodes; for a Fourier waveform with M harmonics, the peak over a grid of n points is
raised by the Bernstein bound ||p|| <= max_grid |p| / (1 - (pi M / n)^2 / 2), valid for
any trigonometric polynomial of degree M (at the peak p' = 0 and |p''| <= (2 pi M / P)^2 ||p||).
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._checks import as_float_array, check_bound
from .._compiled import compiled
from ..model import (
    AbstractRotor,
    FourierRotor,
    LinearSplineRotor,
    PiecewiseLinearRotor,
    period_grid,
)


class MotorLimits(eqx.Module):
    """What the rotor's motor can do.

    Parameters
    ----------
    tau_max
        peak torque, |kdot(t)| <= tau_max (> 0).
    k_max
        peak angular momentum of the rotor, |k(t)| <= k_max (> 0), or None (no limit).
    """

    tau_max: jax.Array
    k_max: jax.Array | None

    def __init__(self, tau_max, k_max=None):
        self.tau_max = as_float_array("tau_max", tau_max)
        check_bound("tau_max", self.tau_max, gt=0)
        if k_max is not None:
            k_max = as_float_array("k_max", k_max)
            check_bound("k_max", k_max, gt=0)
        self.k_max = k_max

    def scale(self, peak_kdot: jax.Array, peak_k: jax.Array) -> jax.Array:
        """The largest factor s with s peak_kdot <= tau_max and s peak_k <= k_max."""
        s = self.tau_max / peak_kdot
        return s if self.k_max is None else jnp.minimum(s, self.k_max / peak_k)


class AbstractWaveform(eqx.Module):
    """A family of rotors under MotorLimits: ``rotor(raw)`` maps raw parameters (a flat
    array of ``n_params``) to an admissible rotor."""

    limits: eqx.AbstractVar[MotorLimits]

    @abc.abstractmethod
    def rotor(self, raw: jax.Array) -> AbstractRotor:
        """The admissible rotor for raw parameters ``raw``."""

    @property
    @abc.abstractmethod
    def n_params(self) -> int:
        """Number of raw parameters."""

    @abc.abstractmethod
    def sinusoid(self, n: int = 1) -> jax.Array:
        """Raw parameters of k ~ sin(2 pi n t / P) (n = 1: the usual starting point)."""

    @abc.abstractmethod
    def has_harmonic(self, n: int) -> bool:
        """Whether the family holds sin(2 pi n t / P) (sampled, for piecewise-linear k)."""


class AbstractPeriodicWaveform(AbstractWaveform):
    """A family of rotors of period P scaled to the limits: the raw waveform times the
    largest factor that keeps it inside them (module doc), so the binding limit is met with
    equality."""

    period: eqx.AbstractVar[jax.Array]

    @compiled
    def rotor(self, raw: jax.Array) -> AbstractRotor:
        """The admissible rotor for raw parameters ``raw`` (any nonzero array of n_params)."""
        raw = jnp.asarray(raw, dtype=jnp.float64)
        unit = self._unscaled(raw)
        return self._scaled(unit, self.limits.scale(*self._peaks(unit)))

    @abc.abstractmethod
    def _unscaled(self, raw) -> AbstractRotor:
        """The rotor of raw parameters before scaling to the limits."""

    @abc.abstractmethod
    def _peaks(self, unit) -> tuple[jax.Array, jax.Array]:
        """Upper bounds of max |kdot| and max |k| of an unscaled rotor."""

    @abc.abstractmethod
    def _scaled(self, unit, s) -> AbstractRotor:
        """The unscaled rotor times s."""


def _check_limits(limits):
    if not isinstance(limits, MotorLimits):
        raise ValueError(f"limits must be a MotorLimits, got {type(limits).__name__}")
    return limits


def _check_count(name: str, value, minimum: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def _check_period(period):
    period = as_float_array("period", period)
    check_bound("period", period, gt=0)
    if period.ndim:
        raise ValueError(f"period must be a scalar, got shape {period.shape}")
    return period


class FourierWaveform(AbstractPeriodicWaveform):
    """k(t) = s sum_{n=1}^M (cos_n cos(2 pi n t / P) + sin_n sin(2 pi n t / P)) / n with the
    limits' scale s; raw = [cos_1..cos_M, sin_1..sin_M]. The 1/n makes raw the torque's
    harmonic amplitudes (up to 2 pi / P), so every harmonic moves kdot alike.

    Parameters
    ----------
    period
        the period P > 0.
    limits
        the motor's ``MotorLimits``.
    harmonics
        M >= 1.
    n_grid
        points per period for the peak bound (default 128 M: the bound then costs at most
        0.03 % of the amplitude).
    """

    period: jax.Array
    limits: MotorLimits
    harmonics: int = eqx.field(static=True)
    n_grid: int = eqx.field(static=True)

    def __init__(self, period, limits: MotorLimits, harmonics: int, n_grid: int | None = None):
        self.period, self.limits = _check_period(period), _check_limits(limits)
        self.harmonics = _check_count("harmonics", harmonics, 1)
        n_grid = 128 * harmonics if n_grid is None else n_grid
        if not isinstance(n_grid, int) or n_grid < 4 * harmonics:
            raise ValueError(
                f"n_grid must be an integer >= 4 * harmonics = {4 * harmonics}, got {n_grid!r}"
            )
        self.n_grid = n_grid

    @property
    def n_params(self) -> int:
        return 2 * self.harmonics

    def sinusoid(self, n: int = 1) -> jax.Array:
        if not self.has_harmonic(n):
            raise ValueError(f"sinusoid: n must be in 1..{self.harmonics}, got {n!r}")
        return jnp.zeros(2 * self.harmonics).at[self.harmonics + n - 1].set(1.0)

    def has_harmonic(self, n: int) -> bool:
        return 1 <= n <= self.harmonics

    def _unscaled(self, raw):
        if raw.shape != (2 * self.harmonics,):
            raise ValueError(
                f"FourierWaveform: raw must have shape ({2 * self.harmonics},), got {raw.shape}"
            )
        n = jnp.arange(1, self.harmonics + 1)
        return FourierRotor(
            self.period, cos=raw[: self.harmonics] / n, sin=raw[self.harmonics :] / n
        )

    def _peaks(self, unit):
        t = period_grid(self.period, self.n_grid)
        bound = 1 - 0.5 * (np.pi * self.harmonics / self.n_grid) ** 2  # Bernstein, module doc
        return (
            jnp.max(jnp.abs(jax.vmap(unit.kdot)(t))) / bound,
            jnp.max(jnp.abs(jax.vmap(unit.k)(t))) / bound,
        )

    def _scaled(self, unit, s):
        return FourierRotor(self.period, cos=s * unit.cos, sin=s * unit.sin)


class PiecewiseLinearWaveform(AbstractPeriodicWaveform):
    """k linear between M nodes on a periodic grid (``PiecewiseLinearRotor``), centred on its
    midrange and scaled to the limits; raw = the M node values.

    Parameters
    ----------
    period
        the period P > 0.
    limits
        the motor's ``MotorLimits``.
    nodes
        M >= 2 (an even M admits the bang-bang optimum, see ``optimum_mean_kdot_sq``).
    """

    period: jax.Array
    limits: MotorLimits
    nodes: int = eqx.field(static=True)

    def __init__(self, period, limits: MotorLimits, nodes: int):
        self.period, self.limits = _check_period(period), _check_limits(limits)
        self.nodes = _check_count("nodes", nodes, 2)

    @property
    def n_params(self) -> int:
        return self.nodes

    def sinusoid(self, n: int = 1) -> jax.Array:
        if not self.has_harmonic(n):
            raise ValueError(f"sinusoid: n must be in 1..{self.nodes // 4}, got {n!r}")
        return jnp.sin(2 * jnp.pi * n * jnp.arange(self.nodes) / self.nodes)

    def has_harmonic(self, n: int) -> bool:
        return n == 1 or 1 <= n <= self.nodes // 4  # >= 4 nodes per period of the harmonic

    def _unscaled(self, raw):
        if raw.shape != (self.nodes,):
            raise ValueError(
                f"PiecewiseLinearWaveform: raw must have shape ({self.nodes},), got {raw.shape}"
            )
        centred = raw - 0.5 * (jnp.max(raw) + jnp.min(raw))
        return PiecewiseLinearRotor(self.period, centred)

    def _peaks(self, unit):
        return jnp.max(jnp.abs(unit.slopes())), jnp.max(jnp.abs(unit.values))

    def _scaled(self, unit, s):
        return PiecewiseLinearRotor(self.period, s * unit.values)


class LinearSplineWaveform(AbstractWaveform):
    """k linear between M nodes on [0, D], held outside (``LinearSplineRotor``): a torque
    schedule over a horizon, for steering. raw = M - 1 unconstrained numbers, one a
    segment: the slopes are tau_max tanh(raw), k their running integral from 0 centred on
    its midrange, and with k_max the whole of k is scaled by min(1, k_max / half-range).
    Every admissible piecewise-linear k (up to the constant offset, which only costs range:
    kdot alone enters eq_dvdw) is some raw's image, small torques included: unlike the
    periodic families' scaling, nothing forces a limit to be met with equality, since the
    best steering waveform need not use the motor's whole torque.

    Parameters
    ----------
    duration
        D > 0 (the objective's horizon T).
    limits
        the motor's ``MotorLimits``.
    nodes
        M >= 2.
    """

    duration: jax.Array
    limits: MotorLimits
    nodes: int = eqx.field(static=True)

    def __init__(self, duration, limits: MotorLimits, nodes: int):
        self.duration = as_float_array("duration", duration)
        check_bound("duration", self.duration, gt=0)
        if self.duration.ndim:
            raise ValueError(f"duration must be a scalar, got shape {self.duration.shape}")
        self.limits = _check_limits(limits)
        self.nodes = _check_count("nodes", nodes, 2)

    @property
    def n_params(self) -> int:
        return self.nodes - 1

    @compiled
    def rotor(self, raw: jax.Array) -> LinearSplineRotor:
        raw = jnp.asarray(raw, dtype=jnp.float64)
        if raw.shape != (self.nodes - 1,):
            raise ValueError(
                f"LinearSplineWaveform: raw must have shape ({self.nodes - 1},), got {raw.shape}"
            )
        h = self.duration / (self.nodes - 1)
        k = jnp.concatenate([jnp.zeros(1), jnp.cumsum(self.limits.tau_max * jnp.tanh(raw) * h)])
        half = 0.5 * (jnp.max(k) - jnp.min(k))
        k = k - 0.5 * (jnp.max(k) + jnp.min(k))
        if self.limits.k_max is not None:
            safe = jnp.where(half > 0, half, 1.0)
            k = k * jnp.minimum(1.0, self.limits.k_max / safe)
        return LinearSplineRotor(self.duration, k)

    def sinusoid(self, n: int = 1) -> jax.Array:
        """Raw parameters of k ~ sin(2 pi n t / D) at half the peak torque."""
        if not self.has_harmonic(n):
            raise ValueError(f"sinusoid: n must be in 1..{(self.nodes - 1) // 4}, got {n!r}")
        mid = (jnp.arange(self.nodes - 1) + 0.5) / (self.nodes - 1)
        return jnp.arctanh(0.5 * jnp.cos(2 * jnp.pi * n * mid))

    def has_harmonic(self, n: int) -> bool:
        return 1 <= n <= (self.nodes - 1) // 4  # >= 4 segments per period of the harmonic


def limit_usage(rotor: AbstractRotor, limits: MotorLimits, n: int = 65536) -> dict[str, float]:
    """max |kdot| / tau_max and max |k| / k_max over one period (a
    ``LinearSplineRotor``'s horizon) sampled on n points (a fine grid, independent of the
    families' bounds).

    Parameters
    ----------
    rotor
        a periodic rotor or a ``LinearSplineRotor``.
    limits
        the motor's ``MotorLimits``.
    n
        the sample points.

    Returns
    -------
    dict[str, float]
        the two ratios, both <= 1 for an admissible rotor.
    """
    t = period_grid(rotor.span(), n)
    out = {"torque": float(jnp.max(jnp.abs(jax.vmap(rotor.kdot)(t))) / float(limits.tau_max))}
    if limits.k_max is not None:
        out["momentum"] = float(jnp.max(jnp.abs(jax.vmap(rotor.k)(t))) / float(limits.k_max))
    return out


def optimum_mean_kdot_sq(waveform: AbstractWaveform) -> float | None:
    """The largest <kdot^2> the family admits under its limits, where it is known in
    closed form (docs/optimisation.md).

    Any admissible rotor has <kdot^2> <= tau_max^2, with equality iff |kdot| = tau_max
    almost everywhere (bang-bang torque). A piecewise-linear family with M nodes (step
    h = P / M) reaches it when M is even and tau_max h <= 2 k_max: slopes +-tau_max
    alternating, or any triangle wave of period P / n with 2 n | M and amplitude
    tau_max P / (4 n) <= k_max. Otherwise each slope is capped at
    tau_eff = min(tau_max, 2 k_max / h) and an odd M loses one segment:
    <kdot^2> = tau_eff^2 (M - M mod 2) / M. A Fourier family cannot reach bang-bang with
    finitely many harmonics; its optimum is found numerically (``family_optimum``).

    Parameters
    ----------
    waveform
        a waveform family with its limits.

    Returns
    -------
    float or None
        the optimum, or None where no closed form is known.
    """
    if not isinstance(waveform, PiecewiseLinearWaveform):
        return None
    M = waveform.nodes
    tau = float(waveform.limits.tau_max)
    if waveform.limits.k_max is not None:
        tau = min(tau, 2 * float(waveform.limits.k_max) * M / float(waveform.period))
    return tau**2 * (M - M % 2) / M


def bang_bang_rotor(period, limits: MotorLimits) -> PiecewiseLinearRotor:
    """The asymptotic optimum under the limits: |kdot| = tau_max throughout, a
    triangle wave k of period P / n with n = ceil(tau_max P / (4 k_max)) (n = 1 without
    k_max), the fewest turns that keep its amplitude tau_max P / (4 n) within k_max.
    <kdot^2> = tau_max^2, twice the tau_max^2 / 2 of a sinusoid with the same peak torque.

    Parameters
    ----------
    period
        the period P > 0.
    limits
        the motor's ``MotorLimits``.

    Returns
    -------
    PiecewiseLinearRotor
    """
    period = _check_period(period)
    tau = float(limits.tau_max)
    n = (
        1
        if limits.k_max is None
        else max(1, int(np.ceil(tau * float(period) / (4 * float(limits.k_max)) - 1e-12)))
    )
    amplitude = tau * float(period) / (4 * n)
    return PiecewiseLinearRotor(period, np.tile([-amplitude, amplitude], n))


def sinusoid_rotor(period, limits: MotorLimits, n: int | None = None) -> FourierRotor:
    """k = A sin(2 pi n t / P) with the largest A the limits allow (the usual baseline).

    Parameters
    ----------
    period
        the period P > 0.
    limits
        the motor's ``MotorLimits``.
    n
        the harmonic; default, the best sinusoid under the limits: the smallest n whose
        torque-limited amplitude tau_max P / (2 pi n) fits within k_max, so <kdot^2> =
        tau_max^2 / 2 (n = 1 without k_max).

    Returns
    -------
    FourierRotor
    """
    period = _check_period(period)
    tau = float(limits.tau_max)
    if n is None:
        n = (
            1
            if limits.k_max is None
            else max(
                1, int(np.ceil(tau * float(period) / (2 * np.pi * float(limits.k_max)) - 1e-12))
            )
        )
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"sinusoid_rotor: n must be an integer >= 1, got {n!r}")
    A = tau * float(period) / (2 * np.pi * n)
    if limits.k_max is not None:
        A = min(A, float(limits.k_max))
    return FourierRotor(period, sin=np.eye(n)[n - 1] * A)


def family_optimum(
    waveform, *, restarts: int = 4, steps: int = 4000, learning_rate=0.003, seed: int = 0
) -> tuple[float, jax.Array]:
    """The largest <kdot^2> that a waveform family reaches under its limits, found by
    adam (cosine-decayed rate) over raw parameters from the sinusoids of periods P, P/2,
    P/3, P/4 (where the family has them) and random starts (no ODE: this is the
    asymptotic figure of merit alone, Delta = 3 <kdot^2> / (b m)). For families with a
    closed form (``optimum_mean_kdot_sq``) it reproduces it; for Fourier families it is the
    reference the speedup optimiser is measured against.

    Parameters
    ----------
    waveform
        a periodic waveform family with its limits.
    restarts
        the random starts.
    steps, learning_rate
        adam's steps and initial rate from each start.
    seed
        the random starts' seed.

    Returns
    -------
    tuple
        (the best <kdot^2>, its raw parameters).
    """
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps))

    def loss(raw):
        return -waveform.rotor(raw).mean_kdot_sq()

    @jax.jit
    def run(raw):
        def body(carry, _):
            raw, state = carry
            g = jax.grad(loss)(raw)
            updates, state = opt.update(g, state, raw)
            return (optax.apply_updates(raw, updates), state), None

        (raw, _), _ = jax.lax.scan(body, (raw, opt.init(raw)), None, length=steps)
        return -loss(raw), raw

    rng = np.random.default_rng(seed)
    starts = [np.asarray(waveform.sinusoid(n)) for n in range(1, 5) if waveform.has_harmonic(n)]
    starts += [rng.normal(size=waveform.n_params) for _ in range(restarts)]
    values, raws = jax.vmap(run)(jnp.asarray(np.stack([s / np.linalg.norm(s) for s in starts])))
    i = int(jnp.argmax(values))
    return float(values[i]), raws[i]
