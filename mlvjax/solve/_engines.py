"""The engines that solve a chunk of trajectories: ``EnsembleEngine`` and ``DiffraxEngine``.

An engine says whether it can run a solve (``supports(settings, saveat, form)``: None, or
the reason it cannot) and solves one chunk of lanes in lockstep (``solve_chunk``), or a
device's chunks one after the other (``solve_chunks``); the knobs that belong to one
engine (the chunk's lanes, the adjoint's tape) live on it. ``simulate``
asks once (``choose_engine``): the engine ``BatchSettings.engine`` names, or by default the
ensemble engine wherever it applies, concrete or traced (under ``jit``, ``grad``, ``vmap``),
and diffrax elsewhere, in the manner of dynamiqs' methods and diffrax's adjoints.
"""

import abc
from typing import Any, ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .._batching import map_batched, map_chunks, reshape_batch
from .._checks import as_count
from ._ensemble import Driven, TracedOnce, solve_final, solve_lanes
from ._forms import AbstractForm
from ._settings import SolverSettings, replace_fields
from ._solution import Outcome, mark_unreached, result_code


def _rows_field(form: AbstractForm, rotor_axis) -> Driven | None:
    """The vector field of a chunk on rows, f(t (C,), y (n, C), params, rotor) -> (n, C), for
    a form with ``rates`` (None otherwise), as a ``Driven`` field: the rotor enters through
    k'(t) alone. params batched along a leading lane axis, the rotor as ``rotor_axis`` says
    (k'(t) by ``vmap`` over the lanes, which lie along t's last axis)."""
    rates = form.rates
    if rates is None:
        return None

    def drive(t, rotor):
        if rotor_axis is None:
            return rotor.kdot(t)
        in_axes = (rotor_axis, -1)
        return eqx.filter_vmap(lambda r, s: r.kdot(s), in_axes=in_axes, out_axes=-1)(rotor, t)

    def field(kdot, y, params):
        return jnp.stack(rates(list(y), params, kdot))

    return Driven(drive, field)


class AbstractEngine(eqx.Module):
    """How a chunk of trajectories is solved.

    Parameters
    ----------
    chunk_size
        the trajectories solved in lockstep (an integer >= 1; None: the engine's
        ``default_chunk``). Smaller chunks waste less on lockstep, larger ones less on
        dispatch.
    """

    chunk_size: int | None = eqx.field(static=True, default=None)
    sorts_batch: ClassVar[bool] = False  # chunks of like trajectories (see initial_difficulty)

    @abc.abstractmethod
    def supports(
        self, settings: SolverSettings, saveat: diffrax.SaveAt, form: AbstractForm
    ) -> str | None:
        """None when this engine can run the solve, else the reason it cannot."""

    @abc.abstractmethod
    def default_chunk(self, per_device: int, devices: list) -> int:
        """The chunk size when none is given, for ``per_device`` trajectories a device."""

    @abc.abstractmethod
    def shardable(self, settings: SolverSettings, concrete: bool) -> bool:
        """Whether a batch may be spread over several devices by ``shard_map``."""

    @abc.abstractmethod
    def solve_chunk(
        self, form, settings, saveat, args, lane_axes, t0, t1, tape_bytes: int
    ) -> Outcome:
        """Solve the lanes of ``args`` = (params, rotor, y0), batched along a leading lane
        axis as ``lane_axes`` (one ``eqx.filter_vmap`` in_axes entry per arg) says."""

    def solve_chunks(
        self, form, settings, saveat, args, lane_axes, t0, t1, tape_bytes: int, n_chunks: int
    ) -> Outcome:
        """Solve the lanes of ``args`` as ``n_chunks`` chunks of equal size, one after the
        other (``lax.map`` of ``solve_chunk``; one chunk by itself, without the map, whose
        reverse-mode linearisation would partially evaluate the solve's loop again)."""
        out = map_chunks(
            lambda part, _: self.solve_chunk(
                form, settings, saveat, part, lane_axes, t0, t1, tape_bytes
            ),
            args,
            lane_axes,
            n_chunks,
        )
        return reshape_batch(out, 2, (args[-1].shape[0],))

    def tape_budget(self) -> int:
        """The bytes one call's reverse mode may keep the forward pass's steps in."""
        return 0


def _check_chunk(engine: AbstractEngine, chunk_size) -> int | None:
    return (
        None if chunk_size is None else as_count(f"{type(engine).__name__}: chunk_size", chunk_size)
    )


class EnsembleEngine(AbstractEngine):
    """The lockstep ensemble engine (``solve._ensemble``): a chunk of lanes as one
    ``(n, C)`` array stepped by one while loop, with diffrax's tableau, controller rule and
    dense interpolation. It runs explicit first-same-as-last Runge-Kutta solvers (Tsit5,
    Dopri5, ...) saved at given times; reverse-mode derivatives by its discrete adjoint
    (``SolverSettings.adjoint`` = ``diffrax.RecursiveCheckpointAdjoint()``, the default:
    the same gradient, of final and saved states), forward mode with
    ``diffrax.ForwardMode()``.

    Parameters
    ----------
    chunk_size
        lanes per chunk (default: 512 on a CPU, down to 256 so that every device gets two
        chunks; 16384 on an accelerator, where lanes are nearly free). A chunk whose lane
        rows fill whole 4 KiB pages (a multiple of 512 float64 lanes) is solved with 8
        lanes more, which keep its buffers from sharing cache sets.
    tape_mib
        memory (MiB, an integer >= 0) that one call's reverse mode may fill with the forward
        pass's steps, shared by its chunks, so that the backward pass reads them instead of
        solving each segment again from its checkpoint (about a forward solve saved). A
        chunk takes at most what 6000 loop iterations need (about 150 MiB for 512 lanes of
        N = 2); beyond the budget the last segments are kept and the earlier ones solved
        again; 0 solves them all again. The share is allocated whatever the steps need.
    """

    tape_mib: int = eqx.field(static=True, default=1024)
    sorts_batch: ClassVar[bool] = True

    def __init__(self, chunk_size: int | None = None, tape_mib: int = 1024):
        self.chunk_size = _check_chunk(self, chunk_size)
        self.tape_mib = as_count("EnsembleEngine: tape_mib", tape_mib, minimum=0)

    def tape_budget(self) -> int:
        return self.tape_mib * 2**20

    def supports(self, settings, saveat, form):
        solver = settings.solver
        if not isinstance(solver, diffrax.AbstractERK) or isinstance(solver.tableau, tuple):
            return f"the solver {type(solver).__name__} is not an explicit Runge-Kutta method"
        if not solver.tableau.fsal:
            return f"the solver {type(solver).__name__} is not first-same-as-last"
        if saveat.subs.steps or saveat.dense:
            return "it saves at given times only (not steps= or dense=)"
        if not isinstance(
            settings.adjoint, (diffrax.RecursiveCheckpointAdjoint, diffrax.ForwardMode)
        ):
            return (
                f"adjoint {type(settings.adjoint).__name__}: it differentiates by its discrete "
                "adjoint (RecursiveCheckpointAdjoint) or by forward mode (ForwardMode)"
            )
        return None

    def default_chunk(self, per_device, devices):
        if all(d.platform == "cpu" for d in devices):
            return min(per_device, max(256, min(512, -(-per_device // 2))))
        return min(16384, per_device)

    def shardable(self, settings, concrete):
        return not settings.is_implicit

    def solve_chunk(self, form, settings, saveat, args, lane_axes, t0, t1, tape_bytes):
        return self._solve_padded(form, settings, saveat, args, lane_axes, t0, t1, tape_bytes, 1)

    def solve_chunks(self, form, settings, saveat, args, lane_axes, t0, t1, tape_bytes, n_chunks):
        if not _discrete_adjoint(form, settings):
            return super().solve_chunks(
                form, settings, saveat, args, lane_axes, t0, t1, tape_bytes, n_chunks
            )
        # the chunks under one custom VJP (solve_final): JAX's linearisation of a lax.map
        # around it would partially evaluate the forward pass's loop again, several times
        return self._solve_padded(
            form, settings, saveat, args, lane_axes, t0, t1, tape_bytes, n_chunks
        )

    def _solve_padded(self, form, settings, saveat, args, lane_axes, t0, t1, tape_bytes, n_chunks):
        """Each chunk's lanes with ``_alias_padding``'s lanes more, solved, and dropped."""
        n_lanes = args[-1].shape[0] // n_chunks
        pad = _alias_padding(n_lanes, args[-1].dtype.itemsize)
        if pad:
            args = map_batched(lambda x: _repeat_last(x, n_chunks, pad), args, lane_axes)
        (params, rotor, y0), axes = args, lane_axes[:2]
        solve = (form.vector_field, settings, (params, rotor), axes, y0, t0, t1)
        common = dict(
            rows_vf=_rows_field(form, lane_axes[1]),
            error_scale=form.error_scale(params.N),
            held_stages=form.held_stages,
            saveat=saveat,
        )
        if _discrete_adjoint(form, settings):
            out = solve_final(*solve, tape_bytes=tape_bytes, n_chunks=n_chunks, **common)
        else:  # an ordinary while loop: forward mode passes through it
            renormalise = None
            if form.renormalise is not None:
                interval, fn = form.renormalise
                renormalise = (interval, lambda y, f, params, rotor: fn(y, f, params))
            out = solve_lanes(*solve, renormalise=renormalise, **common)
        if not pad:
            return out
        return jax.tree.map(
            lambda x: x.reshape((n_chunks, -1) + x.shape[1:])[:, :n_lanes].reshape(
                (n_chunks * n_lanes,) + x.shape[1:]
            ),
            out,
        )


def _discrete_adjoint(form: AbstractForm, settings: SolverSettings) -> bool:
    """Whether the ensemble engine solves by ``solve_final`` (reverse mode by its discrete
    adjoint), else by ``solve_lanes`` (forward mode, or a form that renormalises)."""
    return form.renormalise is None and not isinstance(settings.adjoint, diffrax.ForwardMode)


_PAGE = 4096  # bytes: addresses this far apart share a set of the CPU's L1 cache


def _alias_padding(n_lanes: int, itemsize: int) -> int:
    """Lanes added to a chunk of ``n_lanes`` (copies of its last, their results dropped):
    8 where a lane row fills whole 4 KiB pages (512 float64 lanes, the default chunk),
    else none. A chunk's arrays are (n, lanes) rows, so at such a size every buffer starts
    at the same offset within a page; a step kernel that reads a dozen of them at one
    index then maps them all to one set of the L1 cache, which thrashes (the standard
    batch solves about 15 % faster padded to 520 lanes; 256 or 384 lanes gain nothing)."""
    return 8 if (n_lanes * itemsize) % _PAGE == 0 else 0


def _repeat_last(x, n_chunks: int, pad: int):
    """x, whose lane axis (0) holds n_chunks chunks, with each chunk's last lane repeated
    ``pad`` times after it."""
    x = x.reshape((n_chunks, -1) + x.shape[1:])
    x = jnp.concatenate([x, jnp.repeat(x[:, -1:], pad, axis=1)], axis=1)
    return x.reshape((-1,) + x.shape[2:])


def ode_term(form: AbstractForm) -> diffrax.ODETerm:
    """The diffrax term of a form (args = (params, rotor)).

    Parameters
    ----------
    form
        any ``AbstractForm``.

    Returns
    -------
    diffrax.ODETerm
        the term of ``form.vector_field``, traced once however often the solver calls it
        (one ``jax.jit`` call, which XLA inlines).
    """
    vf = TracedOnce(form.vector_field)
    return diffrax.ODETerm(lambda t, y, args: vf(t, y, *args))


def solve_one(form, settings: SolverSettings, params, rotor, y0, t0, t1, saveat) -> Outcome:
    """One trajectory by ``diffrax.diffeqsolve``: its save times, states (inf where the solve
    did not reach them, with non-finite derivatives), result code and step counts."""
    sol = settings.diffeqsolve(
        ode_term(form),
        t0,
        t1,
        y0,
        args=(params, rotor),
        saveat=saveat,
        error_scale=form.error_scale(params.N),
    )
    code = result_code(sol.result)
    # a failed solve stops before t1: diffrax marks the requested times past the stop with
    # inf, but writes the state where it stopped into the next free slot and into a t1 save.
    # A save at a requested time (t0, ts) was reached where its time is that time, a step's
    # save where its time is finite, a t1 save where the solve succeeded (its time stays
    # where the solve stopped); the times of unreached requested saves are inf
    assert sol.ts is not None and sol.ys is not None  # saveat saves
    subs, requested = saveat.subs, []
    if subs.t0:
        requested.append(jnp.reshape(t0, (1,)))
    if subs.ts is not None:
        requested.append(jnp.asarray(subs.ts, sol.ts.dtype))
    n_req = sum(r.shape[0] for r in requested)
    missed = [jnp.concatenate(requested) != sol.ts[:n_req]] if requested else []
    if subs.steps:
        missed.append(~jnp.isfinite(sol.ts[n_req : sol.ts.shape[0] - bool(subs.t1)]))
    if subs.t1:
        missed.append(jnp.reshape(code != 0, (1,)))
    unreached = jnp.concatenate(missed)
    ys = mark_unreached(sol.ys, unreached[..., None])
    ts = sol.ts.at[:n_req].set(jnp.where(unreached[:n_req], jnp.inf, sol.ts[:n_req]))
    if subs.t1:  # where the solve stopped: the latest time diffrax wrote
        stop = jnp.max(jnp.where(jnp.isfinite(sol.ts), sol.ts, -jnp.inf))
        ts = ts.at[-1].set(jnp.where(code != 0, stop, ts[-1]))
    stats = sol.stats
    return Outcome(
        ts, ys, code, stats["num_steps"], stats["num_accepted_steps"], stats["num_rejected_steps"]
    )


class DiffraxEngine(AbstractEngine):
    """``diffrax.diffeqsolve`` under ``vmap``: any solver, adjoint and ``SaveAt``; the
    engine for implicit solvers, dense or per-step saves and diffrax's other adjoints.

    Parameters
    ----------
    chunk_size
        lanes per chunk (default 256, at most the batch per device).
    """

    def __init__(self, chunk_size: int | None = None):
        self.chunk_size = _check_chunk(self, chunk_size)

    def supports(self, settings, saveat, form):
        if form.renormalise is not None:
            return (
                f"{type(form).__name__} re-orthonormalises inside the solve (qr_interval), "
                "which only the ensemble engine does"
            )
        return None

    def default_chunk(self, per_device, devices):
        return min(256, per_device)

    def shardable(self, settings, concrete):
        # reverse-mode autodiff cannot be transposed through shard_map around diffrax's
        # checkpointed while loop, and lineax's linear solves inside diffrax's implicit
        # solvers fail under shard_map: one device for those
        return concrete and not settings.is_implicit

    def solve_chunk(self, form, settings, saveat, args, lane_axes, t0, t1, tape_bytes):
        return eqx.filter_vmap(
            lambda p, r, y: solve_one(form, settings, p, r, y, t0, t1, saveat), in_axes=lane_axes
        )(*args)


class BatchSettings(eqx.Module):
    """How a batch of trajectories is solved and spread over the hardware (frozen;
    ``replace`` makes a modified copy).

    Parameters
    ----------
    engine
        an engine (``EnsembleEngine(chunk_size=, tape_mib=)``,
        ``DiffraxEngine(chunk_size=)``), or None (default): the ensemble engine wherever it
        applies (explicit first-same-as-last Runge-Kutta solvers, saves at given times,
        reverse mode by its discrete adjoint or forward mode), under ``jit``, ``grad`` and
        ``vmap`` too, and diffrax elsewhere.
    max_batch_per_call
        larger batches are solved in several compiled calls of this size, so memory stays
        bounded.
    devices
        the JAX devices to spread a batch over (default: all of the default backend).
    progress
        a progress bar over the calls of a large batch.
    """

    engine: Any
    max_batch_per_call: int = eqx.field(static=True)
    devices: tuple | None = eqx.field(static=True)
    progress: bool = eqx.field(static=True)

    def __init__(
        self, engine=None, max_batch_per_call: int = 65536, devices=None, progress: bool = False
    ):
        if engine is not None and not isinstance(engine, AbstractEngine):
            raise ValueError(
                "engine must be an mlvjax engine (EnsembleEngine(), DiffraxEngine()) "
                f"or None, got {engine!r}"
            )
        self.engine = engine
        self.max_batch_per_call = as_count("max_batch_per_call", max_batch_per_call)
        if devices is not None:
            devices = tuple(devices)
            if not devices:
                raise ValueError("devices must name at least one JAX device (or be None)")
            bad = [d for d in devices if not isinstance(d, jax.Device)]
            if bad:
                raise ValueError(f"devices must be JAX devices (jax.devices()), got {bad[0]!r}")
        self.devices = devices
        if not isinstance(progress, bool):
            raise ValueError(f"progress must be True or False, got {progress!r}")
        self.progress = progress

    def replace(self, **changes) -> "BatchSettings":
        """A copy with some fields changed (checked like the constructor's)."""
        return replace_fields(self, changes)

    def device_list(self) -> list:
        return list(jax.devices() if self.devices is None else self.devices)


_AUTOMATIC = (EnsembleEngine(), DiffraxEngine())


def choose_engine(engine: AbstractEngine | None, settings, saveat, form) -> AbstractEngine:
    """The engine of a solve.

    Parameters
    ----------
    engine
        an engine, or None: the first of the ensemble and the diffrax engine that can run
        the solve.
    settings
        the solve's ``SolverSettings``.
    saveat
        the solve's ``diffrax.SaveAt``.
    form
        the solve's form.

    Returns
    -------
    AbstractEngine
        ``engine`` itself (a ValueError with its reason when it cannot run the solve), or
        the engine chosen for None.
    """
    if engine is not None:
        reason = engine.supports(settings, saveat, form)
        if reason is not None:
            raise ValueError(
                f"batch: engine {type(engine).__name__} cannot run this solve: "
                f"{reason}; leave BatchSettings(engine=None) to choose one that can"
            )
        return engine
    reasons = []
    for candidate in _AUTOMATIC:
        reason = candidate.supports(settings, saveat, form)
        if reason is None:
            return candidate
        reasons.append(f"{type(candidate).__name__}: {reason}")
    raise ValueError("no engine can run this solve (" + "; ".join(reasons) + ")")


def check_settings(settings: Any, batch: Any = None) -> None:
    """A ValueError naming the argument when ``settings`` / ``batch`` are not settings
    objects (a common slip: passing ``diffrax.Tsit5()`` as ``settings=``).

    Parameters
    ----------
    settings
        what was passed as a ``SolverSettings``.
    batch
        what was passed as a ``BatchSettings`` (None: not checked).
    """
    if not isinstance(settings, SolverSettings):
        hint = (
            " (wrap it: SolverSettings(solver=...))"
            if isinstance(settings, diffrax.AbstractSolver)
            else ""
        )
        raise ValueError(
            f"settings must be a mlvjax SolverSettings, got {type(settings).__name__}{hint}"
        )
    if batch is not None and not isinstance(batch, BatchSettings):
        raise ValueError(f"batch must be a mlvjax BatchSettings, got {type(batch).__name__}")
