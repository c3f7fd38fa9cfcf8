"""Goals on the pose of the sleigh, for steering by the rotor.

The pose (x, y, psi) of the sleigh's wheel pair C follows from v1 and omega by eq_kin
(``simulate(..., kinematics=True)``). Each goal is a measure (``AbstractMeasure``): a score
per trajectory, to maximise, that composes with the aggregates of ``speed_objective``
(``Mean()``; ``SoftMin(temperature)`` for a waveform robust to where the vehicle starts).
The score is minus a squared miss, smooth in the rotor's parameters; ``miss(sol)`` is the
miss itself, unsmoothed, in the goal's units (a length, or radians for a heading):

- ``Reach(target)``: C at the target at time T;
- ``PassNear(target, radius)``: C within ``radius`` of the target at some time in [0, T]
  (a smooth minimum over ``n_save`` saved states, through which the gradient flows);
- ``Heading(psi, speed_weight)``: the heading psi at T, plus ``speed_weight`` v1(T);
- ``Waypoints(points, radius)``: C within ``radius`` of each point in turn, in the order
  given (a smooth minimum over the ordered assignments of saved states to the points, by
  dynamic programming).
"""

import abc
import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._checks import as_count, as_float_array, check_bound, check_finite
from ..solve import BatchSettings, Solution, SolverSettings, simulate
from ._maximize import OptimizeResult, adam_cosine, maximize
from ._motor import AbstractWaveform
from ._objectives import AbstractMeasure, speed_objective


def _soft_min(values: jax.Array, temperature: jax.Array, axis: int = -1) -> jax.Array:
    """-T log sum exp(-x / T) along ``axis``: at most the minimum, and above it by at most
    T log n (the minimum itself as T -> 0)."""
    return -temperature * jax.nn.logsumexp(-values / temperature, axis=axis)


def _point(name: str, value) -> jax.Array:
    p = as_float_array(name, value, ndim_min=1)
    if p.shape[-1] != 2:
        raise ValueError(f"{name} must be a point (x, y): last axis of size 2, got {p.shape}")
    check_finite(name, p)
    return p


def _nonnegative(name: str, value) -> jax.Array:
    value = as_float_array(name, value)
    check_bound(name, value, ge=0)
    return value


def _positive(name: str, value) -> jax.Array:
    value = as_float_array(name, value)
    check_bound(name, value, gt=0)
    return value


class AbstractPoseMeasure(AbstractMeasure):
    """A measure of the pose: solves with the kinematics (eq_kin) and scores the
    solution. ``score(sol)``: per trajectory, to maximise; ``miss(sol)``: per trajectory,
    the unsmoothed miss (>= 0); ``saveat(T)``: the saves both read."""

    def saveat(self, T: float) -> diffrax.SaveAt | None:
        """The states the goal reads: the final one (None) unless it says otherwise."""
        return None

    @abc.abstractmethod
    def score(self, sol: Solution) -> jax.Array: ...

    @abc.abstractmethod
    def miss(self, sol: Solution) -> jax.Array: ...

    def tolerance(self, path_length: jax.Array) -> jax.Array:
        """The miss counted as reached by default: 1e-3 of the distance travelled."""
        return 1e-3 * path_length

    def solve(self, vehicle, rotor, y0, T, settings, batch) -> Solution:
        """The solution the goal reads (pose included, at ``saveat(T)``)."""
        return simulate(
            vehicle,
            rotor,
            y0,
            T,
            saveat=self.saveat(T),
            kinematics=True,
            settings=settings,
            batch=batch,
        )

    def __call__(self, vehicle, rotor, y0, T, settings, batch):
        sol = self.solve(vehicle, rotor, y0, T, settings, batch)
        return self.score(sol), sol.result, sol.num_steps


class _Saved(AbstractPoseMeasure):
    """A goal on the states at n_save evenly spaced times in [0, T]."""

    n_save: eqx.AbstractVar[int]

    def saveat(self, T):
        return diffrax.SaveAt(ts=jnp.linspace(0.0, T, self.n_save))


def _distances(sol: Solution, points: jax.Array) -> jax.Array:
    """|C(t) - p| for each save t (last axis) and point p (second to last), (*batch, K, n)."""
    dx = sol.x[..., None, :] - points[..., :, 0, None]
    dy = sol.y[..., None, :] - points[..., :, 1, None]
    return jnp.hypot(dx, dy)


class Reach(AbstractPoseMeasure):
    """C at the target at time T: score -|C(T) - target|^2, miss |C(T) - target|.

    Parameters
    ----------
    target
        (x*, y*), in the vehicle's length units (a batch of targets: leading axes, broadcast
        against the batch of trajectories).
    """

    target: jax.Array

    def __init__(self, target):
        self.target = _point("target", target)

    def miss(self, sol):
        return jnp.hypot(sol.x[..., -1] - self.target[..., 0], sol.y[..., -1] - self.target[..., 1])

    def score(self, sol):
        dx, dy = sol.x[..., -1] - self.target[..., 0], sol.y[..., -1] - self.target[..., 1]
        return -(dx**2 + dy**2)


class PassNear(_Saved):
    """C within ``radius`` of the target at some time in [0, T]: score minus the smooth
    minimum over the saves of max(0, |C(t) - target| - radius)^2; miss the minimum over the
    saves of max(0, |C(t) - target| - radius).

    Parameters
    ----------
    target
        (x*, y*).
    radius
        >= 0 (default 0).
    temperature
        of the smooth minimum, in length^2 (default 1e-2).
    n_save
        saved times in [0, T] (default 401: the path between two saves is short against
        the vehicle's size for the paper's speeds and T ~ 50).
    """

    target: jax.Array
    radius: jax.Array
    temperature: jax.Array
    n_save: int = eqx.field(static=True)

    def __init__(self, target, radius=0.0, temperature=1e-2, n_save: int = 401):
        self.target = _point("target", target)
        self.radius = _nonnegative("radius", radius)
        self.temperature = _positive("temperature", temperature)
        self.n_save = as_count("n_save", n_save, minimum=2)

    def _gap(self, sol):
        return jax.nn.relu(_distances(sol, self.target[..., None, :])[..., 0, :] - self.radius)

    def miss(self, sol):
        return jnp.min(self._gap(sol), axis=-1)

    def score(self, sol):
        return -_soft_min(self._gap(sol) ** 2, self.temperature)


class Heading(AbstractPoseMeasure):
    """The heading psi at time T, and the speed as a secondary term: score
    -2 (1 - cos(psi(T) - psi*)) + speed_weight v1(T); miss |psi(T) - psi*| wrapped to
    [0, pi].

    Parameters
    ----------
    psi
        the target heading psi* (radians).
    speed_weight
        >= 0 (default 0), per unit of v1.
    """

    psi: jax.Array
    speed_weight: jax.Array

    def __init__(self, psi, speed_weight=0.0):
        self.psi = as_float_array("psi", psi)
        check_finite("psi", self.psi)
        self.speed_weight = _nonnegative("speed_weight", speed_weight)

    def tolerance(self, path_length):
        """1e-3 rad, whatever the distance travelled."""
        return jnp.full_like(path_length, 1e-3)

    def miss(self, sol):
        d = sol.psi[..., -1] - self.psi
        return jnp.abs(jnp.arctan2(jnp.sin(d), jnp.cos(d)))

    def score(self, sol):
        return -2 * (1 - jnp.cos(sol.psi[..., -1] - self.psi)) + self.speed_weight * sol.v1[..., -1]


class Waypoints(_Saved):
    """C within ``radius`` of each point in turn, in the order given, at times in [0, T].

    With g_j(t) = max(0, |C(t) - p_j| - radius), the score is minus the smooth minimum,
    over the assignments of saves t_1 < ... < t_K to the K points, of sum_j g_j(t_j)^2
    (-temperature log sum exp(-cost / temperature) over all the assignments, exactly, by a
    dynamic program over the saves); the miss is the least, over the same assignments, of
    max_j g_j(t_j) (every point is passed within radius + miss, in order).

    Parameters
    ----------
    points
        shape (K, 2).
    radius, temperature
        as for ``PassNear``.
    n_save
        saved times in [0, T], >= K (default 401).
    """

    points: jax.Array
    radius: jax.Array
    temperature: jax.Array
    n_save: int = eqx.field(static=True)

    def __init__(self, points, radius=0.0, temperature=1e-2, n_save: int = 401):
        self.points = _point("points", points)
        if self.points.ndim < 2:
            raise ValueError(f"points must have shape (K, 2), got {self.points.shape}")
        self.radius = _nonnegative("radius", radius)
        self.temperature = _positive("temperature", temperature)
        self.n_save = as_count("n_save", n_save, minimum=max(2, self.points.shape[-2]))

    def _gaps(self, sol):
        return jax.nn.relu(_distances(sol, self.points) - self.radius)  # (*batch, K, n)

    @staticmethod
    def _ordered(cost, combine, better):
        """The best over ordered assignments by the recursion over saves i:
        G_i[j] = better(G_{i-1}[j], combine(G_{i-1}[j-1], cost[j, i])), G[-1] = 0 (no
        point yet), G_{-1}[j >= 0] = "unassigned" (a large finite number: an infinity
        would make the soft minimum's gradient NaN); returns G_{n-1}[K-1]."""
        cost = jnp.moveaxis(cost, -1, 0)  # (n, *batch, K)
        unassigned = jnp.full(cost.shape[1:], 1e100)

        def step(G, c):
            before = jnp.concatenate([jnp.zeros_like(G[..., :1]), G[..., :-1]], axis=-1)
            return better(G, combine(before, c)), None

        G, _ = jax.lax.scan(step, unassigned, cost)
        return G[..., -1]

    def miss(self, sol):
        return self._ordered(self._gaps(sol), jnp.maximum, jnp.minimum)

    def score(self, sol):
        T = self.temperature

        def soft_min2(a, b):
            return -T * jnp.logaddexp(-a / T, -b / T)

        return -self._ordered(self._gaps(sol) ** 2, jnp.add, soft_min2)


@dataclasses.dataclass
class SteerReport:
    """How close a rotor steers to a goal, per trajectory (NumPy arrays of the batch's
    shape).

    Attributes
    ----------
    miss
        the measure's miss (inf for a failed solve).
    path_length
        the distance travelled, the integral of |v1| (the wheel pair C moves along the
        sleigh's axis, eq_kin).
    tolerance
        the miss counted as reached.
    reached
        a successful solve with miss <= tolerance.
    result, num_steps
        the diffrax result codes and step counts.
    path
        the solution with the pose on the dense save times, for figures and datasets.
    """

    miss: np.ndarray
    path_length: np.ndarray
    tolerance: np.ndarray
    reached: np.ndarray
    result: np.ndarray
    num_steps: np.ndarray
    path: Solution


def steer_report(
    measure: AbstractPoseMeasure,
    vehicle,
    rotor,
    y0,
    T,
    *,
    tolerance=None,
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
    n_path: int = 2001,
) -> SteerReport:
    """Re-solve ``rotor`` and measure the miss of the goal ``measure`` at horizon T.

    Parameters
    ----------
    measure
        the goal (``Reach``, ``PassNear``, ``Heading``, ``Waypoints``).
    vehicle, rotor, y0, T
        as for ``speed_objective``.
    tolerance
        the miss counted as reached (default: the measure's, 1e-3 of the distance travelled
        or 1e-3 rad for a heading).
    settings, batch
        as for ``simulate``.
    n_path
        save times of the dense path (>= 2).

    Returns
    -------
    SteerReport
    """
    if not isinstance(measure, AbstractPoseMeasure):
        raise ValueError(f"measure must be a pose measure such as Reach(target), got {measure!r}")
    n_path = as_count("n_path", n_path, minimum=2)
    T = float(T)
    check_bound("T", as_float_array("T", T), gt=0)
    sol = measure.solve(vehicle, rotor, y0, T, settings, batch)
    ts = jnp.linspace(0.0, T, n_path)
    path = simulate(
        vehicle, rotor, y0, T, saveat=ts, kinematics=True, settings=settings, batch=batch
    )
    speed = jnp.abs(path.v1)
    length = np.asarray(jnp.sum(0.5 * (speed[..., 1:] + speed[..., :-1]) * jnp.diff(ts), -1))
    ok = (np.asarray(sol.result) == 0) & (np.asarray(path.result) == 0)
    miss = np.where(ok, np.asarray(measure.miss(sol)), np.inf)
    length = np.where(ok, length, np.nan)
    if tolerance is None:
        tol = np.asarray(measure.tolerance(jnp.asarray(length)))
    else:
        check_bound("tolerance", as_float_array("tolerance", tolerance), gt=0)
        tol = np.broadcast_to(np.asarray(tolerance, dtype=float), miss.shape)
    return SteerReport(
        miss=miss,
        path_length=length,
        tolerance=tol,
        reached=ok & (miss <= tol),
        result=np.asarray(sol.result),
        num_steps=np.asarray(sol.num_steps),
        path=path,
    )


@dataclasses.dataclass
class Reachability:
    """What ``reachability`` returns.

    Attributes
    ----------
    targets
        shape (n, 2).
    raw
        shape (n, n_params), the raw parameters of each target's best waveform.
    rotor
        their rotors (a batch).
    report
        a ``SteerReport`` over the targets.
    start
        shape (n,), the start that gave each best.
    optimize
        the optimisation of every (start, target) pair.
    """

    targets: np.ndarray
    raw: jax.Array
    rotor: object
    report: SteerReport
    start: np.ndarray
    optimize: OptimizeResult


def reachability(
    vehicle,
    waveform: AbstractWaveform,
    y0,
    T,
    targets,
    *,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 400,
    raw0=None,
    restarts: int = 1,
    seed: int = 0,
    settings: SolverSettings = SolverSettings(),
    progress: bool = False,
) -> Reachability:
    """Steer to each of a batch of targets by one batch of optimisations: one waveform per
    target and start, all solved together (the mean of the scores ``Reach`` is
    maximised; its gradient with respect to one waveform's parameters is that waveform's
    own, so adam's per-parameter steps make them independent optimisations), and the
    best start kept for each target. Reaching is not convex: a target the first start
    misses may be reached from another.

    Parameters
    ----------
    vehicle
        a ``Vehicle``, unbatched.
    waveform
        the schedule's family (a ``LinearSplineWaveform`` with its limits).
    y0
        one initial state, shape (N+2,).
    T
        the horizon.
    targets
        shape (n, 2).
    optimizer
        default ``adam_cosine(0.2, steps)``.
    steps
        adam's steps for each start.
    raw0
        the first start, shape (n, n_params) or (n_params,) (default zeros: k = 0).
    restarts
        the starts in all: restarts - 1 more from raw parameters drawn from N(0, 2^2).
    seed
        the random starts' seed.
    settings
        the integrator.
    progress
        a progress bar over the steps.

    Returns
    -------
    Reachability
        the best waveform of each target; its report says which targets are reached
        (miss <= 1e-3 of the distance travelled).
    """
    if not isinstance(waveform, AbstractWaveform):
        raise ValueError(f"waveform must be a mlvjax waveform, got {waveform!r}")
    targets = _point("targets", targets)
    if targets.ndim != 2:
        raise ValueError(f"targets must have shape (n, 2), got {targets.shape}")
    steps = as_count("steps", steps)
    restarts = as_count("restarts", restarts)
    n, m = targets.shape[0], waveform.n_params
    first = jnp.zeros((n, m)) if raw0 is None else jnp.asarray(raw0, dtype=jnp.float64)
    try:
        first = jnp.broadcast_to(first, (n, m))
    except ValueError:
        raise ValueError(f"raw0 must have shape ({n}, {m}) or ({m},), got {first.shape}") from None
    others = 2.0 * jax.random.normal(jax.random.PRNGKey(seed), (restarts - 1, n, m))
    starts = jnp.concatenate([first[None], others]).reshape(restarts * n, m)
    measure = Reach(jnp.tile(targets, (restarts, 1)))
    build = jax.vmap(waveform.rotor)

    def objective(raw):
        return speed_objective(vehicle, build(raw), y0, T, measure=measure, settings=settings)

    result = maximize(
        objective,
        starts,
        optimizer=optimizer if optimizer is not None else adam_cosine(0.2, steps),
        steps=steps,
        patience=steps,
        progress=progress,
    )
    best = np.zeros(n, dtype=int)
    if restarts > 1:  # each target's best start, by its own score
        final = speed_objective(
            vehicle, build(result.params), y0, T, measure=measure, settings=settings
        )
        score = np.asarray(final[1].per_trajectory).reshape(restarts, n)
        best = np.argmax(np.where(np.isfinite(score), score, -np.inf), axis=0)
    raw = jnp.asarray(result.params).reshape(restarts, n, m)[best, np.arange(n)]
    rotor = build(raw)
    report = steer_report(Reach(targets), vehicle, rotor, y0, T, settings=settings)
    return Reachability(np.asarray(targets), raw, rotor, report, best, result)
