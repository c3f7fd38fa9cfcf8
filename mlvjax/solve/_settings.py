"""How a solve is run: one settings object for the integrator, one for batching.

Every function of mlvjax that solves an ODE takes a ``SolverSettings`` (``settings=``)
and, where it solves batches, a ``BatchSettings`` (``batch=``). The defaults are defined here
once; three named levels cover what the package needs:

- ``SolverSettings()``: Tsit5, rtol 1e-8, atol 1e-10 (simulations, scans, objectives);
- ``PRECISE``: rtol 1e-10, atol 1e-12, up to 1e7 steps (U-turn root finding, the search
  for attractors, Proposition 2 checks over long horizons);
- ``REFERENCE``: rtol 1e-12, atol 1e-14 (separatrices and the paper's inertial figures).
"""

import dataclasses
import enum
from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from .._checks import as_count, as_float_array, check_bound


def _as_tolerance(name: str, value: Any) -> jax.Array:
    """A scalar float64 array > 0 (a leaf, so new values do not recompile)."""
    x = as_float_array(name, value)
    if x.ndim != 0:
        raise ValueError(f"{name} must be a scalar, got shape {x.shape}")
    check_bound(name, x, gt=0)
    return x


def usual_error_scale(y0, y1, rtol, atol):
    """diffrax's error scale of each state entry over a step from y0 to y1:
    atol + rtol max(|y0|, |y1|)."""
    return atol + jnp.maximum(jnp.abs(y0), jnp.abs(y1)) * rtol


class _ScaledPIDController(diffrax.PIDController):
    """diffrax's PID controller with each entry's error measured against
    ``error_scale(y0, y1, rtol, atol)`` instead of atol + rtol max(|y0|, |y1|): the error
    is rescaled by the ratio of the two scales and handed to diffrax's own rule."""

    error_scale: Callable | None = eqx.field(static=True, default=None)

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order,
                        controller_state):
        y1 = jnp.where(jnp.isnan(y1_candidate).any(), y0, y1_candidate)  # as diffrax's _scale
        usual = usual_error_scale(y0, y1, self.rtol, self.atol)
        y_error = y_error * (usual / self.error_scale(y0, y1, self.rtol, self.atol))
        return super().adapt_step_size(t0, t1, y0, y1_candidate, args, y_error, error_order,
                                       controller_state)


class SolverSettings(eqx.Module):
    """The integrator of a solve (frozen; ``replace`` makes a modified copy).

    solver: a diffrax solver instance (default ``diffrax.Tsit5()``).
    rtol, atol: the tolerances of diffrax's PID step-size controller (> 0; stored as
        arrays, so changing them does not recompile).
    dt0: the first step (> 0), or None for diffrax's heuristic.
    max_steps: steps per trajectory, rejected ones included (an integer >= 1).
    adjoint: how ``jax.grad`` differentiates the solve (a ``diffrax.AbstractAdjoint``,
        default ``RecursiveCheckpointAdjoint``; ``diffrax.ForwardMode()`` for forward mode).
    """

    solver: diffrax.AbstractSolver
    rtol: jax.Array
    atol: jax.Array
    dt0: jax.Array | None
    max_steps: int = eqx.field(static=True)
    adjoint: diffrax.AbstractAdjoint

    def __init__(self, solver=None, rtol=1e-8, atol=1e-10, dt0=None,
                 max_steps: int = 1_000_000, adjoint=None):
        solver = diffrax.Tsit5() if solver is None else solver
        if not isinstance(solver, diffrax.AbstractSolver):
            raise ValueError(
                f"solver must be a diffrax solver instance such as diffrax.Tsit5(), got {solver!r}")
        adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
        if not isinstance(adjoint, diffrax.AbstractAdjoint):
            raise ValueError(f"adjoint must be a diffrax adjoint such as diffrax.ForwardMode(), got {adjoint!r}")
        self.solver = solver
        self.rtol = _as_tolerance("rtol", rtol)
        self.atol = _as_tolerance("atol", atol)
        self.dt0 = None if dt0 is None else _as_tolerance("dt0", dt0)
        self.max_steps = as_count("max_steps", max_steps)
        self.adjoint = adjoint

    def replace(self, **changes) -> "SolverSettings":
        """A copy with some fields changed (checked like the constructor's)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - set(fields))
        if unknown:
            raise ValueError(f"SolverSettings has no field(s) {unknown}; fields: {sorted(fields)}")
        return SolverSettings(**{**fields, **changes})

    def controller(self, error_scale=None) -> diffrax.PIDController:
        """diffrax's PID controller with these tolerances. error_scale(y0, y1, rtol, atol):
        the scale each entry's error is measured against (the state on axis 0; None:
        diffrax's atol + rtol max(|y0|, |y1|))."""
        if error_scale is None:
            return diffrax.PIDController(rtol=self.rtol, atol=self.atol)
        return _ScaledPIDController(rtol=self.rtol, atol=self.atol, error_scale=error_scale)

    def diffeqsolve(self, term, t0, t1, y0, *, args=None, saveat, event=None,
                    error_scale=None) -> diffrax.Solution:
        """diffrax.diffeqsolve with these settings, never raising for a failed solve
        (``throw=False``: the result code of each trajectory is returned instead)."""
        return diffrax.diffeqsolve(
            term, self.solver, t0, t1, self.dt0, y0, args=args, saveat=saveat,
            stepsize_controller=self.controller(error_scale), max_steps=self.max_steps,
            adjoint=self.adjoint, event=event, throw=False,
        )

    @property
    def is_implicit(self) -> bool:
        return isinstance(self.solver, diffrax.AbstractImplicitSolver)

    def describe(self) -> dict:
        """A JSON description (for stores and checkpoints)."""
        return {"solver": type(self.solver).__name__, "rtol": float(self.rtol),
                "atol": float(self.atol), "dt0": None if self.dt0 is None else float(self.dt0),
                "max_steps": self.max_steps, "adjoint": type(self.adjoint).__name__}


PRECISE = SolverSettings(rtol=1e-10, atol=1e-12, max_steps=10_000_000)
REFERENCE = SolverSettings(rtol=1e-12, atol=1e-14)


class Engine(enum.Enum):
    """Which engine ``simulate`` solves a batch with (``BatchSettings.engine``).

    AUTO: the ensemble engine for concrete solves it applies to, diffrax otherwise (under
    grad, jit and vmap of ``simulate`` too);
    ENSEMBLE: the ensemble engine (a ValueError says why when it does not apply), also under
    JAX transformations: reverse-mode gradients of final states by its discrete adjoint,
    sharded over the devices (suite (c): 3.7-4.0x a forward solve against diffrax's
    33-44x; it compiles slower, about 12 s against 4-5 s);
    DIFFRAX: ``diffrax.diffeqsolve`` under ``vmap``, always.
    """

    AUTO = "auto"
    ENSEMBLE = "ensemble"
    DIFFRAX = "diffrax"


@dataclasses.dataclass(frozen=True)
class BatchSettings:
    """How a batch of trajectories is spread over the hardware.

    chunk_size: trajectories solved in lockstep (default: see ``default_chunk``, at most
        the batch per device); smaller chunks waste less on lockstep, larger ones less on
        dispatch.
    max_batch_per_call: larger batches are solved in several compiled calls of this size,
        so memory stays bounded.
    devices: the JAX devices to spread a batch over (default: all of the default backend).
    progress: a progress bar over the calls of a large batch.
    engine: ``Engine.AUTO`` (default), ``Engine.ENSEMBLE`` or ``Engine.DIFFRAX``.
    adjoint_tape_mib: memory (MiB, an integer >= 0; default 1024) that the ensemble
        engine's reverse mode may fill per call with the forward pass's steps, so that its
        backward pass reads them instead of solving each segment again from its checkpoint
        (about a forward solve saved), shared by the call's chunks; a chunk takes at most
        what 6000 loop iterations' steps need (about 150 MiB for 512 lanes of N = 2;
        the standard batch to T = 200 takes up to ~4400). Beyond it, the last segments'
        steps are kept and the earlier ones solved again; 0 solves them all again. A
        chunk's share is allocated (and zeroed: about 0.25 s per GiB on a CPU core)
        whatever its steps need.
    """

    chunk_size: int | None = None
    max_batch_per_call: int = 65536
    devices: tuple | None = None
    progress: bool = False
    engine: Engine = Engine.AUTO
    adjoint_tape_mib: int = 1024

    def __post_init__(self):
        if self.chunk_size is not None:
            object.__setattr__(self, "chunk_size", as_count("chunk_size", self.chunk_size))
        object.__setattr__(self, "max_batch_per_call",
                           as_count("max_batch_per_call", self.max_batch_per_call))
        object.__setattr__(self, "adjoint_tape_mib",
                           as_count("adjoint_tape_mib", self.adjoint_tape_mib, minimum=0))
        if self.devices is not None:
            devices = tuple(self.devices)
            if not devices:
                raise ValueError("devices must name at least one JAX device (or be None)")
            object.__setattr__(self, "devices", devices)
        if not isinstance(self.engine, Engine):
            raise ValueError(f"engine must be an mlvjax Engine (Engine.AUTO, Engine.ENSEMBLE, "
                             f"Engine.DIFFRAX), got {self.engine!r}")

    def default_chunk(self, ensemble: bool, per_device: int) -> int:
        """The chunk size when none is given, for ``per_device`` trajectories a device:
        256 for vmapped diffrax; for the ensemble engine on a CPU 512 lanes, down to 256 so
        that a device gets two chunks (sorted chunks then balance the devices; measured:
        4096 trajectories 1926 traj/s at 512 against 1631-1758 at 256-1024; 1024
        trajectories 1707 at 256 against 1238 at 512 and 1016 at 128), and 16384 on an
        accelerator, where lanes are nearly free until the device is full."""
        if not ensemble:
            return min(256, per_device)
        if all(d.platform == "cpu" for d in self.device_list()):
            return min(per_device, max(256, min(512, -(-per_device // 2))))
        return min(16384, per_device)

    def device_list(self) -> list:
        return list(jax.devices() if self.devices is None else self.devices)


def check_settings(settings: Any, batch: Any = None) -> None:
    """A ValueError naming the argument when ``settings`` / ``batch`` are not settings
    objects (a common slip: passing ``diffrax.Tsit5()`` as ``settings=``)."""
    if not isinstance(settings, SolverSettings):
        hint = (" (wrap it: SolverSettings(solver=...))"
                if isinstance(settings, diffrax.AbstractSolver) else "")
        raise ValueError(f"settings must be a mlvjax SolverSettings, got {type(settings).__name__}{hint}")
    if batch is not None and not isinstance(batch, BatchSettings):
        raise ValueError(f"batch must be a mlvjax BatchSettings, got {type(batch).__name__}")
