"""Sensitivities to the initial state and Lyapunov exponents, for batches of trajectories.

Both carry tangent vectors along the solve with the variational equations
(``mlvjax.solve.TangentForm``: dV/dt = J V, J = d f / d y of the vector field, by forward-mode
differentiation of the same JAX code that defines f), so they run on the same engines as
``simulate``: the ensemble engine for concrete batches, sharded over every device.

``sensitivities``: V(T) = d y(T) / d y(0) from V(0) = I, and its first row d v1(T) / d y(0).

``parameter_sensitivities``: d v1(T) / d (every parameter of the vehicle and of the rotor)
and d v1(T) / d y(0) per trajectory, by reverse mode instead: the ensemble engine's discrete
adjoint gives one trajectory's whole gradient in one backward solve, whatever the number of
parameters (the vehicle and rotor are copied per trajectory, so each lane's gradient is its
own). ``solve_with_final_speed_gradients``: the same reverse pass over a solve with saves
(the solution and the derivatives from one forward pass; what a scan runs).

``lyapunov_spectrum``: the k largest exponents lambda_1 >= ... >= lambda_k, the time
averages of log R_jj of V(t) = Q R (R with a positive diagonal) from an orthonormal V(0)
(k columns). The whole spectrum (k = n), on the ensemble engine, by the continuous QR
method in one solve (``TangentForm(frame=True)``: Q and log R_jj integrated, Q
re-orthonormalised every ``interval``); fewer exponents by the Benettin method in one solve
(V itself integrated and replaced by its Q every ``interval``, log R_jj summed:
``TangentForm(qr_interval=)``, at the end of each lane's first accepted step past each
multiple of interval); on diffrax, Benettin by one ``simulate`` per interval, QR between.
All give the same exponents to the tolerance (V(t)'s QR is the product of the QRs along
the way, whenever they are taken). With k = n the sum of the exponents equals the time
average of div f along the trajectory (the phase-volume law), which the state integrates
independently (the trace of J): ``LyapunovSpectrum.divergence_mean`` is that check.
"""

import dataclasses
from dataclasses import dataclass
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._batching import broadcast_batch
from ..solve import (
    BatchSettings,
    EnsembleEngine,
    PhiForm,
    SolverSettings,
    TangentControl,
    TangentForm,
    check_settings,
    simulate,
    split_tangent_state,
    tangent_state,
)
from ..solve._simulate import _as_saveat, _check_inputs


@dataclass(frozen=True)
class Sensitivities:
    """What ``sensitivities`` returns (the arrays of a failed trajectory are inf).

    Attributes
    ----------
    final
        shape (..., n), y(T).
    jacobian
        shape (..., n, n), d y(T) / d y(0).
    d_v1
        shape (..., n), its first row, d v1(T) / d y(0).
    result, num_steps
        per trajectory, as ``Solution``'s.
    """

    final: np.ndarray
    jacobian: np.ndarray
    d_v1: np.ndarray
    result: np.ndarray
    num_steps: np.ndarray


def sensitivities(
    vehicle,
    rotor,
    y0,
    t1,
    *,
    form=PhiForm(),
    control: TangentControl = TangentControl.NORMWISE,
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
) -> Sensitivities:
    """d y(t1) / d y(0) for a batch of initial states, by the variational equations
    (``TangentForm``).

    Parameters
    ----------
    vehicle
        a ``Vehicle`` (or ``ReducedVehicle``), leaves optionally batched.
    rotor
        any rotor, leaves optionally batched.
    y0
        shape (..., n), the initial states in ``form``'s variables (any leading axes, as
        for ``simulate``).
    t1
        the final time (the solve starts at 0).
    form
        the base form whose variational equations are solved (default ``PhiForm()``).
    control
        what the step-size control measures of the tangents (``TangentControl``).
    settings
        the integrator (``SolverSettings``).
    batch
        how the batch is solved (``BatchSettings``).

    Returns
    -------
    Sensitivities
        the final states, the Jacobians d y(t1) / d y(0) and their v1 rows, per
        trajectory with its result code and step count.
    """
    y0 = np.asarray(y0, dtype=float)
    n = y0.shape[-1]
    sol = simulate(
        vehicle,
        rotor,
        tangent_state(y0),
        t1,
        form=TangentForm(form, control=control),
        settings=settings,
        batch=batch,
    )
    y, V, _ = split_tangent_state(np.asarray(sol.ys[..., -1, :]), n, n)
    return Sensitivities(
        final=np.asarray(y),
        jacobian=np.asarray(V),
        d_v1=np.asarray(V[..., 0, :]),
        result=np.asarray(sol.result),
        num_steps=np.asarray(sol.num_steps),
    )


@dataclass(frozen=True)
class ParameterSensitivities:
    """What ``parameter_sensitivities`` returns (the derivatives of a failed
    trajectory are NaN).

    Attributes
    ----------
    v1
        shape (...), v1(T).
    vehicle, rotor
        d v1(T) / d each array field, as a vehicle and a rotor whose fields have the
        batch's leading axes (e.g. ``.vehicle.c[..., 0]``, ``.rotor.sin[..., 0]``).
    d_v1_d_y0
        shape (..., n), d v1(T) / d y(0).
    result, num_steps
        per trajectory, as ``Solution``'s.
    """

    v1: np.ndarray
    vehicle: Any
    rotor: Any
    d_v1_d_y0: np.ndarray
    result: np.ndarray
    num_steps: np.ndarray


def parameter_sensitivities(
    vehicle,
    rotor,
    y0,
    t1,
    *,
    form=PhiForm(),
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
) -> ParameterSensitivities:
    """d v1(t1) / d (the vehicle's and the rotor's array fields, and y(0)) for each
    trajectory of a batch, by ``jax.grad`` of the sum of the final speeds: the vehicle and
    the rotor are broadcast to one copy per trajectory first, so that the gradient with
    respect to copy i is trajectory i's own, by the solve's engine (by default the ensemble
    engine's discrete adjoint, sharded, wherever it applies).

    Parameters
    ----------
    vehicle
        a ``Vehicle`` (or ``ReducedVehicle``), leaves optionally batched.
    rotor
        any rotor, leaves optionally batched.
    y0
        shape (..., n), the initial states in ``form``'s variables (any leading axes, as
        for ``simulate``).
    t1
        the final time (the solve starts at 0).
    form
        the formulation (default ``PhiForm()``).
    settings
        the integrator (``SolverSettings``).
    batch
        how the batch is solved (``BatchSettings``).

    Returns
    -------
    ParameterSensitivities
        v1(t1) and its derivatives, per trajectory, with result codes and step counts.
    """
    sol, (g_vehicle, g_rotor, g_y0) = solve_with_final_speed_gradients(
        vehicle, rotor, y0, t1, parameters=True, form=form, settings=settings, batch=batch
    )
    return ParameterSensitivities(
        v1=np.asarray(sol.v1[..., -1]),
        vehicle=g_vehicle,
        rotor=g_rotor,
        d_v1_d_y0=g_y0,
        result=np.asarray(sol.result),
        num_steps=np.asarray(sol.num_steps),
    )


def solve_with_final_speed_gradients(
    vehicle,
    rotor,
    y0,
    t1,
    *,
    saveat=None,
    parameters=False,
    form=PhiForm(),
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
):
    """``simulate``'s solution and, from the same solve by one reverse pass, the
    gradients of each trajectory's final speed v1(t1).

    On the ensemble engine the saves come from the forward pass that the discrete adjoint
    walks back (a scan's sensitivity d v1(T) / d y(0): the scan's own solve with saves,
    then one backward pass: cheaper than the n forward tangents of ``sensitivities``). The
    inputs are checked first, then the solve and the gradient run as one compiled program,
    so that its collectives between the devices run in one order (dispatched op by op, the
    sharded backward pass and the small programs around it can wait on each other until
    XLA's CPU runtime aborts the process).

    Parameters
    ----------
    vehicle, rotor, y0, t1
        as for ``simulate``.
    saveat
        as for ``simulate``; the final state is saved last.
    parameters
        also the derivatives with respect to the vehicle's and the rotor's array fields.
    form, settings, batch
        as for ``simulate``.

    Returns
    -------
    tuple
        (the ``Solution``, d v1(t1) / d y(0) of shape (..., n)), or with ``parameters``
        (the ``Solution``, (vehicle, rotor, d v1 / d y(0))), the vehicle and rotor with one
        copy per trajectory (see ``parameter_sensitivities``); NaN where a trajectory
        failed.
    """
    check_settings(settings, batch)
    _, y0, _, t1 = _check_inputs(form, vehicle, rotor, y0, 0.0, t1, False)
    shape = y0.shape[:-1]
    subs = _as_saveat(saveat, 0.0, t1).subs
    saveat = diffrax.SaveAt(t0=subs.t0, ts=subs.ts, steps=subs.steps, t1=True)
    if parameters:
        vehicle, rotor = broadcast_batch(vehicle, shape), broadcast_batch(rotor, shape)
    diff, fixed = eqx.partition((vehicle, rotor), eqx.is_inexact_array if parameters else False)
    grads, sol = _final_speed_gradients(
        (*diff, y0), (*fixed, None), t1, saveat, form, settings, batch
    )
    failed = np.asarray(sol.result) != 0
    nan_failed = lambda g: np.where(
        failed.reshape(failed.shape + (1,) * (g.ndim - failed.ndim)), np.nan, np.asarray(g)
    )
    grads = jax.tree.map(nan_failed, grads)
    return sol, (grads if parameters else grads[2])


@eqx.filter_jit
def _final_speed_gradients(diff, fixed, t1, saveat, form, settings, batch):
    """(d sum v1(t1) / d diff, the solution), (vehicle, rotor, y0) = combine(diff, fixed)."""

    def total(diff):
        v, r, y = eqx.combine(diff, fixed)
        sol = simulate(v, r, y, t1, saveat=saveat, form=form, settings=settings, batch=batch)
        return jnp.sum(sol.v1[..., -1]), sol

    return eqx.filter_grad(total, has_aux=True)(diff)


@dataclass(frozen=True)
class LyapunovSpectrum:
    """What ``lyapunov_spectrum`` returns.

    Attributes
    ----------
    exponents
        shape (..., k), the finite-time Lyapunov exponents over [0, T], descending (inf
        where the solve failed).
    divergence_mean
        shape (...), the time average of div f over the same trajectory, which their sum
        equals (phase-volume law; k = n only, else None).
    history
        shape (n_segments, ..., k), the running exponents at the end of each segment.
    times
        shape (n_segments,), those ends.
    result, num_steps
        the first failure code and the total steps, per trajectory.
    """

    exponents: np.ndarray
    divergence_mean: np.ndarray | None
    history: np.ndarray
    times: np.ndarray
    result: np.ndarray
    num_steps: np.ndarray


def lyapunov_spectrum(
    vehicle,
    rotor,
    y0,
    t1,
    *,
    interval: float = 1.0,
    n_exponents: int | None = None,
    basis=None,
    history: bool = True,
    form=PhiForm(),
    control: TangentControl = TangentControl.NORMWISE,
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
) -> LyapunovSpectrum:
    """The Lyapunov spectrum of each trajectory from y0 over [0, t1], by the continuous QR
    or the Benettin method (see the module doc), re-orthonormalised every ``interval`` (the
    last segment may be shorter).

    Parameters
    ----------
    vehicle
        a ``Vehicle`` (or ``ReducedVehicle``), leaves optionally batched.
    rotor
        any rotor, leaves optionally batched.
    y0
        shape (..., n), the initial states in ``form``'s variables (any leading axes, as
        for ``simulate``).
    t1
        the final time (the solve starts at 0).
    interval
        the history's spacing and how often Q is re-orthonormalised. For the whole spectrum
        on the ensemble engine (the continuous QR method) it does not limit the accuracy;
        for the Benettin method (k < n, or the diffrax engine) choose it so that the columns
        stay apart in float64: between two re-orthonormalisations column k shrinks against
        column 1 by exp(-(lambda_1 - lambda_k) interval), and below about 1e-8 its direction
        is lost to rounding ((lambda_1 - lambda_k) interval up to about 15).
    n_exponents
        k, the largest k exponents (None: all n; 1: the finite-time largest exponent, the
        cheapest).
    basis
        V(0), shape (n, >= k) or (..., n, >= k), orthonormalised first, its first k columns
        used (default: the first k unit vectors).
    history
        False keeps only the exponents at t1 (``history`` and ``times`` then have one
        entry): the solve then saves nothing along the way (a scan's choice).
    form
        the base form whose variational equations are solved (default ``PhiForm()``).
    control
        what the step-size control measures of the tangents (``TangentControl``).
    settings
        the integrator (``SolverSettings``).
    batch
        how the batch is solved (``BatchSettings``).

    Returns
    -------
    LyapunovSpectrum
        the exponents at t1 (and their history), the mean divergence, per trajectory with
        its result code and step count.
    """
    y0 = np.asarray(y0, dtype=float)
    n = y0.shape[-1]
    k = n if n_exponents is None else int(n_exponents)
    if not 1 <= k <= n:
        raise ValueError(f"n_exponents must be in [1, {n}], got {n_exponents!r}")
    t1 = float(t1)
    if not (np.isfinite(interval) and 0 < interval <= t1):
        raise ValueError(f"interval must be in (0, t1 = {t1}], got {interval!r}")
    if basis is None:
        V = np.eye(n)[:, :k]
    else:
        basis = np.asarray(basis, dtype=float)
        if basis.ndim < 2 or basis.shape[-2] != n or basis.shape[-1] < k:
            raise ValueError(
                f"basis must have shape (..., {n}, >= {k}) (columns: tangent "
                f"vectors), got {basis.shape}"
            )
        V = np.linalg.qr(basis)[0][..., :k]
    ends = np.append(np.arange(interval, t1, interval), t1)
    if len(ends) > 1 and t1 - ends[-2] < 1e-9 * interval:  # t1 a multiple of interval
        ends = ends[:-1]
        ends[-1] = t1
    V = np.broadcast_to(V, y0.shape[:-1] + (n, k))
    # one ensemble solve where the engine applies: the whole spectrum by the continuous QR
    # method (its steps are the base's; Benettin's fastest-shrinking column needs steps of
    # its own, docs/lyapunov.md), fewer exponents by Benettin inside the solve (cheaper
    # than solving segment by segment)
    engine = EnsembleEngine() if batch.engine is None else batch.engine
    in_one_solve = (
        isinstance(engine, EnsembleEngine)
        and engine.supports(settings, diffrax.SaveAt(ts=jnp.asarray(ends)), form) is None
    )
    tform = TangentForm(form, None if k == n else k, control=control, frame=in_one_solve and k == n)
    run = _spectrum_in_one_solve if in_one_solve else _spectrum_by_segments
    running, result, steps, D = run(
        vehicle,
        rotor,
        y0,
        V,
        ends if history or not in_one_solve else ends[-1:],
        interval,
        tform,
        settings,
        batch,
    )
    if not history:
        running, ends = running[-1:], ends[-1:]
    exponents = np.sort(running[-1], axis=-1)[..., ::-1]
    divergence = np.where(result == 0, D, np.inf) / t1 if k == n else None
    return LyapunovSpectrum(
        exponents=exponents,
        divergence_mean=divergence,
        history=running,
        times=ends,
        result=result,
        num_steps=steps,
    )


def _log_diagonal(V):
    """log |R_jj| of V = Q R (..., n, k), and Q with R's diagonal made positive."""
    Q, R = np.linalg.qr(V)
    d = np.diagonal(R, axis1=-2, axis2=-1)
    signs = np.where(np.sign(d) == 0, 1.0, np.sign(d))
    return np.log(np.abs(d)), Q * signs[..., None, :]


def _spectrum_in_one_solve(vehicle, rotor, y0, V, ends, interval, tform, settings, batch):
    """One ensemble solve of ``tform`` re-orthonormalised every interval (Benettin, or the
    continuous QR method for ``tform.frame``): the running exponents at each save t are
    (accumulated log R_jj + log R_jj of the state's V(t)) / t.
    Returns (history, result, num_steps, D(t1))."""
    n, k = V.shape[-2:]
    sol = simulate(
        vehicle,
        rotor,
        tangent_state(y0, V, logs=True),
        float(ends[-1]),
        saveat=ends,
        form=dataclasses.replace(tform, qr_interval=float(interval)),
        settings=settings,
        batch=batch,
    )
    ys = np.moveaxis(np.asarray(sol.ys), -2, 0)  # (n_saves, ..., state)
    ok = np.all(np.isfinite(ys), axis=-1)
    _, Vt, D = split_tangent_state(ys[..., :-k], n, k)
    logs, _ = _log_diagonal(np.where(ok[..., None, None], Vt, np.eye(n)[:, :k]))
    times = ends.reshape((-1,) + (1,) * (ys.ndim - 1))
    history = np.where(ok[..., None], (ys[..., -k:] + logs) / times, np.inf)
    return history, np.asarray(sol.result), np.asarray(sol.num_steps), None if D is None else D[-1]


def _spectrum_by_segments(vehicle, rotor, y0, V, ends, interval, tform, settings, batch):
    """Benettin by one ``simulate`` per segment (any engine), QR between them. Returns
    (history, result, num_steps, D(t1))."""
    n, k = V.shape[-2:]
    state = np.asarray(tangent_state(y0, V))
    sums = np.zeros(y0.shape[:-1] + (k,))
    result = np.zeros(y0.shape[:-1], dtype=np.int32)
    steps = np.zeros(y0.shape[:-1], dtype=np.int64)
    history, start = [], 0.0
    for end in ends:
        sol = simulate(
            vehicle, rotor, state, float(end), t0=start, form=tform, settings=settings, batch=batch
        )
        final = np.asarray(sol.ys[..., -1, :])
        code = np.asarray(sol.result)
        result = np.where(result == 0, code, result)
        steps = steps + np.asarray(sol.num_steps)
        y, Vt, D = split_tangent_state(final, n, k)
        ok = np.all(np.isfinite(final), axis=-1)
        logs, Q = _log_diagonal(np.where(ok[..., None, None], Vt, np.eye(n)[:, :k]))
        sums = np.where(ok[..., None], sums + logs, np.inf)
        parts = [y, np.swapaxes(Q, -1, -2).reshape(y.shape[:-1] + (n * k,))]
        if k == n:
            parts.append(D[..., None])
        state = np.where(ok[..., None], np.concatenate(parts, axis=-1), state)
        history.append(sums / end)
        start = float(end)
    return np.stack(history), result, steps, state[..., -1] if k == n else None
