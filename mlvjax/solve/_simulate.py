"""Solving the equations of motion, for one trajectory or a batch.

A batch (leading axes on y0, on the vehicle's leaves and/or on the rotor's leaves, broadcast
together) is flattened, padded, cut into chunks of the engine's ``chunk_size`` trajectories,
and spread over every JAX device with ``shard_map``; on each device the solve's engine
(``_engines``: the ensemble engine wherever it applies, concrete or traced, its points
sorted by a cheap difficulty predictor first so that a chunk's lanes take similar numbers
of steps; else ``vmap`` of ``diffrax.diffeqsolve``) solves the chunks one after the other,
each in lockstep. Under ``jit`` the same program is traced, sharded
alike. Very large batches are split further into calls of at most ``max_batch_per_call``
trajectories, so device memory stays bounded. Every trajectory's diffrax result code and
step counts are returned: a failed trajectory is flagged (and warned about), never raised
for the whole batch.
"""

import contextlib
import math
import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from .._batching import (
    batch_shape,
    broadcast_batch,
    broadcast_to,
    map_batched,
    merge_batched,
    on_host,
    reshape_batch,
    split_batched,
    take,
)
from .._checks import as_float_array, broadcast_batch_shapes, check_finite, is_concrete
from ..model import AbstractRotor, ZeroRotor
from ._engines import (
    AbstractEngine,
    BatchSettings,
    DiffraxEngine,
    check_settings,
    choose_engine,
    solve_one,
)
from ._ensemble import initial_difficulty
from ._forms import AbstractForm, PhiForm, WithPose
from ._settings import SolverSettings, reverse_mode_only
from ._solution import Outcome, Solution, SolveFailedWarning


@eqx.filter_jit
def _solve_single(form, settings, params, rotor, y0, t0, t1, saveat):
    return solve_one(form, settings, params, rotor, y0, t0, t1, saveat)


@eqx.filter_jit
def _solve_chunked(form, engine: AbstractEngine, mesh, n_chunks, in_axes, args, shared, tape_bytes):
    """Solve ``args`` = (params, rotor, y0), batched along the leading axis
    (n_devices * n_chunks * chunk) where ``in_axes`` says so (the rotor may be shared): a
    chunk in lockstep by ``engine``, the chunks of a device one after the other
    (``engine.solve_chunks``), ``shard_map`` over the devices of ``mesh`` (``mesh=None``:
    all on the default device). ``shared`` = (settings, t0, t1, saveat); ``tape_bytes``:
    the memory a chunk's discrete adjoint may keep the forward pass's steps in."""
    arrays, static = eqx.partition((args, shared), eqx.is_array)

    def per_device(arrays):
        args, (settings, t0, t1, saveat) = eqx.combine(arrays, static)
        return engine.solve_chunks(
            form, settings, saveat, args, in_axes, t0, t1, tape_bytes, n_chunks
        )

    if mesh is None:
        return per_device(arrays)
    # What every device shares (an unbatched rotor, the settings' arrays) goes in as one
    # copy per device, stacked along the mesh axis, not replicated: reverse mode then
    # returns each device's cotangents and sums them outside the sharded program. For a
    # replicated input it would psum them inside, a collective that XLA's CPU runtime
    # aborts when one device's backward pass waits for the other's over 40 s.
    n_dev = mesh.devices.size
    args_arrays, shared_arrays = arrays
    batched, per_dev = split_batched(args_arrays, in_axes)
    copies = jax.tree.map(
        lambda x: jnp.broadcast_to(x, (n_dev,) + x.shape), (per_dev, shared_arrays)
    )

    def sharded(batched, copies):
        per_dev, shared_arrays = jax.tree.map(lambda x: x[0], copies)
        return per_device((merge_batched(batched, per_dev, in_axes), shared_arrays))

    spec = PartitionSpec(mesh.axis_names[0])
    fn = jax.shard_map(sharded, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)
    return fn(batched, copies)


_SAVE_STATE = diffrax.SaveAt(t1=True).subs.fn  # diffrax's default: save the state y


def _check_times(ts, t0, t1) -> None:
    """Save times: finite, non-decreasing, in [t0, t1] (checked where concrete)."""
    check_finite("saveat", ts)
    if is_concrete(ts, t0, t1):
        arr = np.asarray(ts)
        if np.any(np.diff(arr) < 0):
            raise ValueError("saveat times must be non-decreasing")
        if arr[0] < float(t0) or arr[-1] > float(t1):
            raise ValueError(
                f"saveat times must lie in [t0, t1] = [{float(t0)}, {float(t1)}], got "
                f"[{arr[0]}, {arr[-1]}]"
            )


def _as_saveat(saveat, t0, t1) -> diffrax.SaveAt:
    """saveat as a ``diffrax.SaveAt``, its times checked alike whichever way it came."""
    if saveat is None:
        return diffrax.SaveAt(t1=True)
    if isinstance(saveat, diffrax.SaveAt):
        subs = saveat.subs
        if not isinstance(subs, diffrax.SubSaveAt) or subs.fn is not _SAVE_STATE:
            raise ValueError(
                "saveat: a diffrax.SaveAt must save the state at times (ts, t0, t1, "
                "steps), without subs lists or fn="
            )
        if subs.ts is not None:
            ts = as_float_array("saveat ts", subs.ts, ndim_min=1)
            if ts.ndim != 1 or ts.shape[0] == 0:
                raise ValueError(f"saveat ts must be a non-empty 1-D array, got shape {ts.shape}")
            _check_times(ts, t0, t1)
        return saveat
    ts = as_float_array("saveat", saveat, ndim_min=1)
    if ts.ndim != 1 or ts.shape[0] == 0:
        raise ValueError(f"saveat times must be a non-empty 1-D array, got shape {ts.shape}")
    _check_times(ts, t0, t1)
    return diffrax.SaveAt(ts=ts)


def _check_inputs(form, vehicle, rotor, y0, t0, t1, kinematics):
    """The checked inputs of a solve: (form, y0, t0, t1), the form ``WithPose(form)`` with
    ``kinematics`` (y0 then takes x, y, psi = 0 where it has none)."""
    if not isinstance(form, AbstractForm):
        raise ValueError(
            f"form must be a mlvjax form such as PhiForm() (AbstractForm), got {form!r}"
        )
    if not isinstance(vehicle, form.vehicle_types):
        names = " or ".join(t.__name__ for t in form.vehicle_types)
        raise ValueError(
            f"form {form.name} takes a vehicle of type {names}, got {type(vehicle).__name__}"
        )
    if not isinstance(rotor, AbstractRotor):
        raise ValueError(
            f"rotor must be a mlvjax rotor (AbstractRotor), got {type(rotor).__name__}"
        )
    if getattr(type(rotor), "_event_ndim", None) is None:  # a class that declares no batching
        shape = eqx.filter_eval_shape(lambda r: r.kdot(jnp.float64(0.0)), rotor).shape
        if shape != ():
            raise ValueError(
                f"rotor: {type(rotor).__name__}.kdot(t) has shape {shape} for one t, not (): "
                "a rotor whose fields carry batch axes names each field's own number of axes "
                "in the class variable _event_ndim (e.g. _event_ndim = {'amp': 0})"
            )
    if is_concrete(rotor, t0) and batch_shape(rotor) == ():
        rotor.check_at(t0)
    if form.inertial and not isinstance(rotor, ZeroRotor):
        raise ValueError(f"form {form.name} holds for k = 0 only: rotor must be a ZeroRotor")
    if kinematics:
        form = WithPose(form)  # refuses a base that holds the pose or runs in tau
    N = vehicle.N
    y0 = as_float_array("y0", y0, ndim_min=1)
    n_state = form.state_size(N)
    n_base = form.base.state_size(N) if isinstance(form, WithPose) else n_state
    if isinstance(form, WithPose) and y0.shape[-1] == n_base:
        y0 = jnp.concatenate([y0, jnp.zeros(y0.shape[:-1] + (3,))], axis=-1)
    if y0.shape[-1] != n_state:
        raise ValueError(
            f"y0 must have {n_base} entries"
            + (f" or {n_state}" if n_base != n_state else "")
            + f" on its last axis ({form.layout}) for a vehicle with N = {N}, got {y0.shape[-1]}"
        )
    if 0 in y0.shape[:-1]:
        raise ValueError(f"y0 must hold at least one state, got shape {y0.shape}")
    check_finite("y0", y0)
    t0 = as_float_array("t0", t0)
    t1 = as_float_array("t1", t1)
    for name, t in (("t0", t0), ("t1", t1)):
        if t.ndim != 0:
            raise ValueError(f"{name} must be a scalar, got shape {t.shape}")
        check_finite(name, t)
    if is_concrete(t0, t1) and not float(t1) > float(t0):
        raise ValueError(f"t1 must be > t0, got t0 = {float(t0)}, t1 = {float(t1)}")
    return form, y0, t0, t1


def simulate(
    vehicle,
    rotor: AbstractRotor,
    y0,
    t1,
    *,
    t0=0.0,
    saveat=None,
    form: AbstractForm = PhiForm(),
    kinematics: bool = False,
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
) -> Solution:
    """Integrate the equations of motion from t0 to t1.

    The batch shape is the broadcast of y0's leading axes and the vehicle's and rotor's batch
    shapes. A batch gives its trajectories' one-by-one results to rounding (about 1e-14:
    a chunk's lanes share their kernels, whose summation order varies with the chunk).
    ``jax.jit``, ``jax.grad`` (through final and saved states) and ``jax.vmap`` pass through,
    on the same engine as a plain call, to the rotor's and vehicle's leaves and to y0.

    Parameters
    ----------
    vehicle
        a ``Vehicle`` (or ``ReducedVehicle``; a ``GeneralVehicle`` for ``GeneralForm`` and
        ``FullForm``), leaves optionally batched.
    rotor
        any rotor, leaves optionally batched.
    y0
        shape (*batch, N+2): [v1, omega, phi_1..phi_N] (or theta_i with ``ThetaForm()``; [q,
        qdot] with ``FullForm()``, see ``lagrange.full_from_reduced``); with
        ``kinematics=True`` (x, y, psi) may follow (default 0, 0, 0).
    t1
        the final time (with ``EnergyForm()`` the rescaled time tau).
    t0
        the initial time (< t1).
    saveat
        None (final state only), an array of times in [t0, t1], or a ``diffrax.SaveAt``.
    form
        the formulation (``PhiForm()``, ``ThetaForm()``, ``GeneralForm()``,
        ``FullForm(alpha)``, ``EnergyForm()``, ``TangentForm(base)``, ``WithPose(base)``).
    kinematics
        solve the pose (x, y, psi) too (eq_kin): the form ``WithPose(form)``.
    settings
        the integrator (``SolverSettings``: solver, tolerances, dt0, max_steps, adjoint:
        reverse mode by default, ``diffrax.ForwardMode()`` for ``jax.jvp``).
    batch
        how a batch is solved (``BatchSettings``: the engine, calls, devices, progress).

    Returns
    -------
    Solution
        the save times and states of every trajectory, each one's diffrax result code
        and step counts.
    """
    check_settings(settings, batch)
    form, y0, t0, t1 = _check_inputs(form, vehicle, rotor, y0, t0, t1, kinematics)
    saveat = _as_saveat(saveat, t0, t1)
    # a concrete vehicle's parameters are computed now, even under an outer jit, so that the
    # lanes share them (_solve_batch) rather than each copying traced ones
    with jax.ensure_compile_time_eval() if is_concrete(vehicle) else contextlib.nullcontext():
        params = vehicle.reduced()
    shape = broadcast_batch_shapes(
        {"y0": y0.shape[:-1], "vehicle": params.batch_shape, "rotor": batch_shape(rotor)}
    )
    shared = (settings, t0, t1, saveat)
    engine = choose_engine(batch.engine, settings, saveat, form)
    with reverse_mode_only(settings):
        if shape == () and isinstance(engine, DiffraxEngine):
            out = _solve_single(form, settings, params, rotor, y0, t0, t1, saveat)
        else:
            out = _solve_batch(form, engine, batch, params, rotor, y0, shape, shared)
    sol = Solution(
        ts=out.ts,
        ys=out.ys,
        params=broadcast_batch(params, shape) if shape else params,
        result=out.result,
        num_steps=out.num_steps,
        num_accepted_steps=out.num_accepted_steps,
        num_rejected_steps=out.num_rejected_steps,
        N=vehicle.N,
        form=form,
    )
    if is_concrete(out.result):
        failed = sol.failures()
        if failed:
            warnings.warn(
                f"{sum(failed.values())} of {max(1, math.prod(shape))} trajectories did not "
                f"reach t1: {failed}; see Solution.result and Solution.success",
                SolveFailedWarning,
                stacklevel=2,
            )
    return sol


def _layout(
    n_total: int, n_dev: int, batch: BatchSettings, engine: AbstractEngine
) -> tuple[int, int, int]:
    """(calls, chunks per device per call, trajectories per call) for a batch."""
    chunk_size = engine.chunk_size or engine.default_chunk(
        math.ceil(n_total / n_dev), batch.device_list()
    )
    per_dev_chunk = n_dev * chunk_size
    n_calls = math.ceil(n_total / max(batch.max_batch_per_call, per_dev_chunk))
    n_chunks = math.ceil(n_total / (n_calls * per_dev_chunk))
    return n_calls, n_chunks, n_chunks * per_dev_chunk


def _solve_batch(form, engine, batch, params, rotor, y0, shape, shared) -> Outcome:
    """Flatten the batch, pad it, and solve it in calls of at most max_batch_per_call."""
    n_total = math.prod(shape)
    devices = batch.device_list()
    n_dev = max(1, min(len(devices), n_total))
    if not engine.shardable(shared[0], is_concrete(params, rotor, y0, shared)):
        n_dev = 1
    mesh = Mesh(np.asarray(devices[:n_dev]), ("batch",)) if n_dev > 1 else None
    n_calls, n_chunks, per_call = _layout(n_total, n_dev, batch, engine)

    rotor_batched = batch_shape(rotor) != ()
    if rotor_batched:
        rotor = reshape_batch(broadcast_batch(rotor, shape), len(shape), (n_total,))
    # one vehicle for the whole batch, concrete (so not differentiated), is shared by the
    # lanes instead of copied to each (the ensemble's backward pass reads fewer arrays); a
    # traced one keeps a copy per lane, whose cotangents then add up lane by lane rather
    # than across the lanes at every step
    params_batched = params.batch_shape != () or not is_concrete(params)
    if params_batched:
        params = reshape_batch(broadcast_batch(params, shape), len(shape), (n_total,))
    elif not is_concrete(rotor, y0, shared):
        # traced around concrete parameters (simulate computes them at trace time): values
        # the program reads, not constants for XLA to fold, so that the arithmetic rounds
        # as a plain call's does, bit for bit
        arrays, static = eqx.partition(params, eqx.is_array)
        params = eqx.combine(jax.lax.optimization_barrier(arrays), static)
    y0 = broadcast_to(y0, tuple(shape) + y0.shape[-1:]).reshape(n_total, -1)
    in_axes = (
        eqx.if_array(0) if params_batched else None,
        eqx.if_array(0) if rotor_batched else None,
        eqx.if_array(0),
    )
    args = (params, rotor, y0)
    chunk = per_call // (n_chunks * n_dev)
    order = None
    # more than one chunk: similar lanes together (in the traced program too when the
    # initial states or vehicles are traced, as under jit or grad in them)
    if engine.sorts_batch and n_total > chunk:
        difficulty = _difficulty(form, in_axes, args)
        order = (
            np.argsort(np.asarray(difficulty), kind="stable")
            if is_concrete(difficulty)
            else jnp.argsort(difficulty, stable=True)
        )
    placed, where = _placement(n_total, n_calls * per_call, chunk, n_dev, n_chunks, order)
    # under reverse mode every chunk's tape lives until the backward pass: the budget is shared
    tape_bytes = engine.tape_budget() // (n_calls * n_dev * n_chunks)
    args = map_batched(lambda x: take(x, placed), args, in_axes)
    outs = []
    calls = range(n_calls)
    if batch.progress:
        calls = tqdm(calls, desc="simulate", unit="call", total=n_calls)
    for i in calls:
        part = map_batched(
            lambda x: _on_mesh(take(x, slice(i * per_call, (i + 1) * per_call)), mesh),
            args,
            in_axes,
        )
        outs.append(_solve_chunked(form, engine, mesh, n_chunks, in_axes, part, shared, tape_bytes))
    out = outs[0] if n_calls == 1 else jax.tree.map(lambda *xs: _concatenate(xs), *outs)
    return reshape_batch(take(out, where), 1, tuple(shape))


def _on_mesh(x, mesh):
    """x split along its leading axis over the devices of ``mesh`` (None: x), from the
    host where concrete: the sharded program then takes it as it is, where JAX would split
    it in a compiled program of its own, once per shape."""
    if mesh is None or not is_concrete(x):
        return x
    return jax.device_put(np.asarray(x), NamedSharding(mesh, PartitionSpec(mesh.axis_names[0])))


def _concatenate(xs):
    """The calls' results joined, on the host where concrete (``on_host``)."""
    return on_host(lambda xp, xs: xp.concatenate(xs), xs)


def _placement(n_total, n_padded, chunk, n_dev, n_chunks, order=None):
    """(placed, where): which trajectory goes to each slot of the padded batch (calls of
    n_dev devices of n_chunks chunks), and the slot of each trajectory (a slice where each
    is in its own). Without ``order``:
    in turn, the last repeated as padding (a copy, so no spurious failure). With ``order``
    (easiest first; numpy, or a traced array under a transformation): the sorted chunks
    dealt to the devices forth and back, so every device gets a like share of easy and
    hard chunks."""
    if order is None:  # the trajectories in place: their results are the first n_total
        return np.minimum(np.arange(n_padded), n_total - 1), slice(0, n_total)
    xp = np if isinstance(order, np.ndarray) else jnp
    ranked = xp.concatenate([order, xp.repeat(order[-1:], n_padded - n_total)])
    j, lane = np.divmod(np.arange(n_padded), chunk)  # sorted chunk j, its lane
    per_call = n_dev * n_chunks
    call, w = np.divmod(j, per_call)
    # in rounds of n_dev chunks, forth then back (0, 1, 1, 0 for two devices of two
    # chunks), which evens the devices' loop iterations better than in turn
    rnd, w = np.divmod(w, n_dev)
    device, slot = np.where(rnd % 2 == 0, w, n_dev - 1 - w), rnd
    position = ((call * n_dev + device) * n_chunks + slot) * chunk + lane
    if xp is np:
        placed, where = np.empty(n_padded, dtype=np.int64), np.empty(n_total, dtype=np.int64)
        placed[position] = ranked
        where[order] = position[:n_total]
        return placed, where
    return (
        jnp.zeros(n_padded, order.dtype).at[position].set(ranked),
        jnp.zeros(n_total, order.dtype).at[order].set(position[:n_total]),
    )


@eqx.filter_jit
def _difficulty(form, in_axes, args):
    params, _, y0 = args
    return initial_difficulty(form, params, y0, in_axes[0])
