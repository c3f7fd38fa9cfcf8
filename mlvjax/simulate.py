"""Solving the reduced equations with diffrax, for one trajectory or a batch.

A batch (leading axes on y0, on the vehicle's leaves and/or on the rotor's leaves, broadcast
together) is flattened, padded, cut into chunks of ``chunk_size`` trajectories, and spread
over every JAX device with ``shard_map``; on each device ``lax.map`` walks over its chunks and
``vmap`` solves a chunk in lockstep. Under a JAX transformation (grad, jit, vmap of
``simulate``) the same chunks run on the default device only: reverse-mode autodiff cannot
pass through ``shard_map`` around diffrax's checkpointed loop. Very large batches are split
further into calls of at most ``max_batch_per_call`` trajectories, so device memory stays
bounded. Every trajectory's
diffrax result code and step counts are returned: a failed trajectory is flagged (and warned
about), never raised for the whole batch.
"""

import math
import warnings
from dataclasses import dataclass
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec
from tqdm.auto import tqdm

from ._batching import batch_shape, broadcast_batch, reshape_batch
from ._checks import as_float_array, broadcast_batch_shapes, check_bound, check_finite, is_concrete
from .dynamics import theta_from_phi, with_kinematics
from .forms import Form, get_form
from .rotor import AbstractRotor, ZeroRotor
from .vehicle import Vehicle

RESULT_NAMES: dict[int, str] = {
    int(item._value): name for name, item in diffrax.RESULTS._name_to_item.items()
}


def count_failures(result) -> dict[str, int]:
    """Failed trajectories by diffrax result name, from an array of result codes."""
    codes, counts = np.unique(np.asarray(result), return_counts=True)
    return {RESULT_NAMES[int(c)]: int(n) for c, n in zip(codes, counts) if c != 0}


class SolveFailedWarning(UserWarning):
    """Some trajectories of a solve did not reach t1 (see ``Solution.result``)."""


class Solution(eqx.Module):
    """What ``simulate`` returns.

    ts: shape (*batch, n_save), the save times.
    ys: shape (*batch, n_save, n_state), the states in the solve's form, with (x, y, psi)
        at the end when kinematics were on.
    result: shape (*batch,), the diffrax result code of each trajectory (0 = success; see
        ``RESULT_NAMES`` and ``failures()``).
    num_steps, num_accepted_steps, num_rejected_steps: shape (*batch,), step counts.
    params: the parameters solved with (``vehicle.reduced()``, broadcast to the batch shape).
    N: number of trailers; form: the ``mlvjax.forms.Form`` solved; kinematics: whether
    (x, y, psi) were appended to the state. With ``form="energy"`` ts is the rescaled time
    tau; the physical time is then ``sol.t``.
    """

    ts: jax.Array
    ys: jax.Array
    params: Any
    result: jax.Array
    num_steps: jax.Array
    num_accepted_steps: jax.Array
    num_rejected_steps: jax.Array
    N: int = eqx.field(static=True)
    form: Form = eqx.field(static=True)
    kinematics: bool = eqx.field(static=True)

    @property
    def canonical(self) -> jax.Array:
        """The states as [v1, omega, phi_1..phi_N], shape (*batch, n_save, N+2)."""
        return self._per_trajectory(self.form.to_phi, self.ys[..., : self.form.n_core(self.N)])

    def _per_trajectory(self, fn, ys):
        """fn(ys of one trajectory, its params), mapped over the batch axes."""
        for _ in range(ys.ndim - 2):
            fn = jax.vmap(fn)
        return fn(ys, self.params)

    @property
    def v1(self) -> jax.Array:
        """Speed of the sleigh's wheel pair along its axis, shape (*batch, n_save)."""
        return self.canonical[..., 0]

    @property
    def omega(self) -> jax.Array:
        """Angular velocity of the sleigh, shape (*batch, n_save)."""
        return self.canonical[..., 1]

    @property
    def phi(self) -> jax.Array:
        """Trailer angles relative to the sleigh, shape (*batch, n_save, N)."""
        return self.canonical[..., 2:]

    @property
    def theta(self) -> jax.Array:
        """theta_i of eq_theta_i, shape (*batch, n_save, N)."""
        return theta_from_phi(self.phi)

    def _pose(self, i: int) -> jax.Array:
        if self.form.pose is not None:
            return self._per_trajectory(lambda y, p: self.form.pose(y, p)[i], self.ys)
        if not self.kinematics:
            raise ValueError("x, y, psi were not solved: call simulate(..., kinematics=True)")
        return self.ys[..., self.form.n_core(self.N) + i]

    @property
    def x(self) -> jax.Array:
        """x of point C (the sleigh's wheel pair) in the fixed frame."""
        return self._pose(0)

    @property
    def y(self) -> jax.Array:
        """y of point C in the fixed frame."""
        return self._pose(1)

    @property
    def psi(self) -> jax.Array:
        """Heading of the sleigh in the fixed frame."""
        return self._pose(2)

    @property
    def t(self) -> jax.Array:
        """Physical time of each save: ts, or the t carried in the state by a form in a
        rescaled time (the energy-level form)."""
        if self.form.physical_time is None:
            return self.ts
        return self._per_trajectory(self.form.physical_time, self.ys)

    @property
    def success(self) -> jax.Array:
        """Boolean array: which trajectories reached t1."""
        return self.result == 0

    def failures(self) -> dict[str, int]:
        """Number of failed trajectories by diffrax result name (empty when all succeeded)."""
        return count_failures(self.result)

    def select_saves(self, index) -> "Solution":
        """The same solution with only the saves ``index`` (an index along the save axis)."""
        k = self.ts.ndim - 1  # batch axes come first
        pick = (slice(None),) * k + (index,)
        return eqx.tree_at(lambda s: (s.ts, s.ys), self, (self.ts[pick], self.ys[pick]))

    def raise_if_failed(self) -> "Solution":
        """Raise RuntimeError listing the failures, if any; else return self."""
        failed = self.failures()
        if failed:
            raise RuntimeError(f"{sum(failed.values())} trajectories failed: {failed}")
        return self


@dataclass(frozen=True)
class _Static:
    """The parts of a solve that are fixed at compile time."""

    form: Form
    kinematics: bool
    solver: Any
    adjoint: Any
    max_steps: int


def _solve_one(static: _Static, params, rotor, y0, t0, t1, rtol, atol, dt0, saveat):
    """One trajectory: diffrax.diffeqsolve with an adaptive PID step-size controller."""
    vf = with_kinematics(static.form.vector_field) if static.kinematics else static.form.vector_field
    term = diffrax.ODETerm(lambda t, y, args: vf(t, y, *args))
    sol = diffrax.diffeqsolve(
        term,
        static.solver,
        t0,
        t1,
        dt0,
        y0,
        args=(params, rotor),
        saveat=saveat,
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=static.max_steps,
        adjoint=static.adjoint,
        throw=False,
    )
    stats = sol.stats
    return (
        sol.ts,
        sol.ys,
        sol.result._value,
        stats["num_steps"],
        stats["num_accepted_steps"],
        stats["num_rejected_steps"],
    )


@eqx.filter_jit
def _solve_single(static, params, rotor, y0, t0, t1, rtol, atol, dt0, saveat):
    return _solve_one(static, params, rotor, y0, t0, t1, rtol, atol, dt0, saveat)


@eqx.filter_jit
def _solve_chunked(static, mesh, n_chunks, batched, shared):
    """Solve ``batched`` (leading axis n_devices * n_chunks * chunk): ``vmap`` over a chunk,
    ``lax.map`` over the chunks of a device, ``shard_map`` over the devices of ``mesh``
    (``mesh=None``: all on the default device)."""
    batched_arrays, batched_static = eqx.partition(batched, eqx.is_array)
    shared_arrays, shared_static = eqx.partition(shared, eqx.is_array)

    def per_device(b_arrays, s_arrays):
        params, rotor_b, y0 = eqx.combine(b_arrays, batched_static)
        rotor_s, t0, t1, rtol, atol, dt0, saveat = eqx.combine(s_arrays, shared_static)
        local = y0.shape[0]
        chunked = reshape_batch((params, rotor_b, y0), 1, (n_chunks, local // n_chunks))

        def solve_chunk(chunk):
            def one(p, r_b, y):
                rotor = rotor_s if r_b is None else r_b
                return _solve_one(static, p, rotor, y, t0, t1, rtol, atol, dt0, saveat)

            return jax.vmap(one)(*chunk)

        out = jax.lax.map(solve_chunk, chunked)
        return reshape_batch(out, 2, (local,))

    if mesh is None:
        return per_device(batched_arrays, shared_arrays)
    spec = PartitionSpec(mesh.axis_names[0])
    fn = jax.shard_map(
        per_device,
        mesh=mesh,
        in_specs=(spec, PartitionSpec()),
        out_specs=spec,
        check_vma=False,
    )
    return fn(batched_arrays, shared_arrays)


def _as_saveat(saveat, t0, t1) -> diffrax.SaveAt:
    if saveat is None:
        return diffrax.SaveAt(t1=True)
    if isinstance(saveat, diffrax.SaveAt):
        return saveat
    ts = as_float_array("saveat", saveat, ndim_min=1)
    if ts.ndim != 1:
        raise ValueError(f"saveat times must be 1-D, got shape {ts.shape}")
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
    return diffrax.SaveAt(ts=ts)


_LAYOUTS = {
    "phi": "v1, omega, phi_1..phi_N", "theta": "v1, omega, theta_1..theta_N",
    "general": "v1, omega, phi_1..phi_N", "full": "x, y, psi, phi_1..phi_N and their rates",
    "energy": "vartheta, phi_1..phi_N, t, h",
}


def _check_inputs(form, vehicle, rotor, y0, t0, t1, rtol, atol, max_steps, kinematics):
    if not isinstance(vehicle, form.vehicle_types):
        names = " or ".join(t.__name__ for t in form.vehicle_types)
        raise ValueError(
            f"form {form.name!r} takes a vehicle of type {names}, got {type(vehicle).__name__}"
        )
    if not isinstance(rotor, AbstractRotor):
        raise ValueError(f"rotor must be a mlvjax rotor (AbstractRotor), got {type(rotor).__name__}")
    if kinematics and form.pose is not None:
        raise ValueError(f"form {form.name!r} holds x, y, psi in its state: leave kinematics off")
    if form.inertial and not isinstance(rotor, ZeroRotor):
        raise ValueError(f"form {form.name!r} holds for k = 0 only: rotor must be a ZeroRotor")
    if kinematics and form.physical_time is not None:
        raise ValueError(f"kinematics=True needs the physical time t; form {form.name!r} uses tau")
    N = vehicle.N
    y0 = as_float_array("y0", y0, ndim_min=1)
    n_core = form.n_core(N)
    if kinematics and y0.shape[-1] == n_core:
        y0 = jnp.concatenate([y0, jnp.zeros(y0.shape[:-1] + (3,))], axis=-1)
    n_state = n_core + 3 * bool(kinematics)
    if y0.shape[-1] != n_state:
        layout = _LAYOUTS.get(form.name, form.name) + (" [, x, y, psi]" if kinematics else "")
        raise ValueError(
            f"y0 must have {n_core} entries" + (f" or {n_state}" if kinematics else "")
            + f" on its last axis ({layout}) for a vehicle with N = {N}, got {y0.shape[-1]}"
        )
    check_finite("y0", y0)
    t0 = as_float_array("t0", t0)
    t1 = as_float_array("t1", t1)
    for name, t in (("t0", t0), ("t1", t1)):
        if t.ndim != 0:
            raise ValueError(f"{name} must be a scalar, got shape {t.shape}")
        check_finite(name, t)
    if is_concrete(t0, t1) and not float(t1) > float(t0):
        raise ValueError(f"t1 must be > t0, got t0 = {float(t0)}, t1 = {float(t1)}")
    rtol = as_float_array("rtol", rtol)
    atol = as_float_array("atol", atol)
    check_bound("rtol", rtol, gt=0)
    check_bound("atol", atol, gt=0)
    if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
        raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
    return y0, t0, t1, rtol, atol


def simulate(
    vehicle: Vehicle,
    rotor: AbstractRotor,
    y0,
    t1,
    *,
    t0=0.0,
    saveat=None,
    form: "str | Form" = "phi",
    solver=None,
    rtol=1e-8,
    atol=1e-10,
    dt0=None,
    max_steps: int = 1_000_000,
    kinematics: bool = False,
    adjoint=None,
    chunk_size: int | None = None,
    max_batch_per_call: int = 65536,
    devices=None,
    progress: bool = False,
) -> Solution:
    """Integrate the reduced equations from t0 to t1.

    vehicle: a ``Vehicle`` (or ``ReducedVehicle``; a ``GeneralVehicle`` for the forms
        "general" and "full"), leaves optionally batched.
    rotor: any rotor, leaves optionally batched.
    y0: shape (*batch, N+2): [v1, omega, phi_1..phi_N] (or theta_i with ``form="theta"``;
        [q, qdot] with ``form="full"``, see ``lagrange.full_from_reduced``); with
        ``kinematics=True`` (x, y, psi) may follow (default 0, 0, 0).
    form: "phi", "theta", "general", "full" or a ``mlvjax.forms.Form``.
    saveat: None (final state only), an array of times in [t0, t1], or a ``diffrax.SaveAt``.
    solver: a diffrax solver (default ``diffrax.Tsit5()``); rtol, atol: the PID controller's
        tolerances; dt0: first step (default: diffrax's heuristic); max_steps: per trajectory.
    adjoint: diffrax adjoint for gradients (default ``RecursiveCheckpointAdjoint``).
    chunk_size: trajectories solved in lockstep by one vmap (default min(256, batch/devices)).
    max_batch_per_call: larger batches are solved in several compiled calls of this size.
    devices: JAX devices to spread a batch over (default: all of the default backend).
    progress: show a progress bar over the calls of a large batch.

    The batch shape is the broadcast of y0's leading axes and the vehicle's and rotor's batch
    shapes; results are identical to one-by-one solves. ``jax.grad`` flows through to the
    rotor's and vehicle's leaves and to y0.
    """
    form = get_form(form)
    y0, t0, t1, rtol, atol = _check_inputs(
        form, vehicle, rotor, y0, t0, t1, rtol, atol, max_steps, kinematics
    )
    saveat = _as_saveat(saveat, t0, t1)
    if dt0 is not None:
        dt0 = as_float_array("dt0", dt0)
        check_bound("dt0", dt0, gt=0)
    static = _Static(
        form=form,
        kinematics=bool(kinematics),
        solver=diffrax.Tsit5() if solver is None else solver,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        max_steps=max_steps,
    )
    params = vehicle.reduced()
    shape = broadcast_batch_shapes(
        {"y0": y0.shape[:-1], "vehicle": params.batch_shape, "rotor": batch_shape(rotor)}
    )
    if shape == ():
        out = _solve_single(static, params, rotor, y0, t0, t1, rtol, atol, dt0, saveat)
    else:
        out = _solve_batch(
            static, params, rotor, y0, shape, (t0, t1, rtol, atol, dt0, saveat),
            chunk_size, max_batch_per_call, devices, progress,
        )
    ts, ys, result, n_steps, n_acc, n_rej = out
    sol = Solution(
        ts=ts, ys=ys, params=broadcast_batch(params, shape) if shape else params,
        result=result, num_steps=n_steps, num_accepted_steps=n_acc,
        num_rejected_steps=n_rej, N=vehicle.N, form=form, kinematics=bool(kinematics),
    )
    if is_concrete(result):
        failed = sol.failures()
        if failed:
            warnings.warn(
                f"{sum(failed.values())} of {max(1, math.prod(shape))} trajectories did not "
                f"reach t1: {failed}; see Solution.result and Solution.success",
                SolveFailedWarning,
                stacklevel=2,
            )
    return sol


def _solve_batch(static, params, rotor, y0, shape, shared_args, chunk_size,
                 max_batch_per_call, devices, progress):
    """Flatten the batch, pad it, and solve it in calls of at most max_batch_per_call."""
    n_total = math.prod(shape)
    devices = list(jax.devices() if devices is None else devices)
    n_dev = max(1, min(len(devices), n_total))
    # shard_map cannot be transposed through diffrax's checkpointed while loop (reverse-mode
    # AD fails), so under any JAX transformation the batch runs on the default device.
    if not is_concrete(params, rotor, y0, shared_args):
        n_dev = 1
    # lineax's linear solves inside diffrax's implicit solvers fail under shard_map
    # ("pytree does not match out_structure", diffrax 0.7.2 / lineax 0.1.1): one device
    if isinstance(static.solver, diffrax.AbstractImplicitSolver):
        n_dev = 1
    mesh = Mesh(np.asarray(devices[:n_dev]), ("batch",)) if n_dev > 1 else None
    if chunk_size is None:
        chunk_size = min(256, math.ceil(n_total / n_dev))
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    if not isinstance(max_batch_per_call, int) or max_batch_per_call < 1:
        raise ValueError(f"max_batch_per_call must be an integer >= 1, got {max_batch_per_call!r}")
    per_dev_chunk = n_dev * chunk_size
    n_calls = math.ceil(n_total / max(max_batch_per_call, per_dev_chunk))
    n_chunks = math.ceil(n_total / (n_calls * per_dev_chunk))
    per_call = n_chunks * per_dev_chunk

    y0 = jnp.broadcast_to(y0, tuple(shape) + y0.shape[-1:]).reshape(n_total, -1)
    params = reshape_batch(broadcast_batch(params, shape), len(shape), (n_total,))
    if batch_shape(rotor) != ():
        rotor_b = reshape_batch(broadcast_batch(rotor, shape), len(shape), (n_total,))
        rotor_s = None
    else:
        rotor_b, rotor_s = None, rotor
    batched = (params, rotor_b, y0)
    shared = (rotor_s,) + tuple(shared_args)

    n_padded = n_calls * per_call
    if n_padded > n_total:  # pad by repeating the last trajectory: no spurious failures
        batched = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], n_padded - n_total, axis=0)]),
            batched,
        )
    outs = []
    calls = range(n_calls)
    if progress:
        calls = tqdm(calls, desc="simulate", unit="call", total=n_calls)
    for i in calls:
        part = jax.tree_util.tree_map(lambda x: x[i * per_call : (i + 1) * per_call], batched)
        outs.append(_solve_chunked(static, mesh, n_chunks, part, shared))
    out = outs[0] if n_calls == 1 else jax.tree_util.tree_map(
        lambda *xs: jnp.concatenate(xs), *outs
    )
    return reshape_batch(jax.tree_util.tree_map(lambda x: x[:n_total], out), 1, tuple(shape))
