"""Basin-of-attraction scans: many trajectories, classified, stored chunk by chunk, resumable.

``scan`` solves one trajectory per point of a sample (``Grid``, ``Random``,
``LowDiscrepancy``: initial states and/or vehicle and rotor parameters), a work chunk of
points at a time (each a batched, sharded ``simulate``), classifies every trajectory
(``Classifier``) and writes each finished chunk into the scan's zarr store (``_store``: one
region per chunk, its done flag last).
A scan run again (after a crash, a SIGKILL, on another machine) computes only the chunks
that are not done or fail their checks, and ends with the same arrays as an uninterrupted
run.

Where the chunks run: in this process (the default), or as tasks of a Dask distributed
cluster (``client=``: a ``distributed.Client`` of a ``LocalCluster`` from
``local_client(K)``, of dask-jobqueue on SLURM, of dask-cuda on GPUs), assigned dynamically,
retried when a worker dies; each task writes its region of the store directly (a shared file
system) and returns a small summary. One progress bar (points, points per second, ETA)
either way.

Per point the store holds (``output_spec``): "point_index", "result" (diffrax code),
"num_steps", "fate" (an index into the ``labels`` attribute: "failed", then "accelerating" /
"not accelerating" with a rotor, or for k = 0 "unsettled" and the fixed points
Sigma_s^(angles) of the paper's Sec. 3), "u_turns_sleigh", "u_turns_trailerI" (sign changes
of each platform's speed on the save grid), "jackknife" (1 when some neighbouring platforms folded:
|phi_i - phi_(i-1)| within ``jackknife_tol`` of pi at a save, phi_0 = 0; 0 when none did;
-1 not computed or a failed solve), "v1_final",
"rate" (growth rate of v1^3 over the classifier's window, over Delta with a rotor),
"entry_time" (first save with b v1 / J >= ``entry_bv_over_J``, inf if none), "omega_max";
with ``tangents=TangentOutputs(...)`` also "d_v1_d_y0" (over "component"), "d_v1_d_param"
(over "parameter": the scanned vehicle and rotor coordinates) and "lyapunov"
(over "exponent") with "divergence_mean".
"""

import json
import math
import time
from concurrent.futures import CancelledError
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np
from tqdm.auto import tqdm

from .._io import describe
from .._version import __version__
from ..solve import (
    BatchSettings,
    SolverSettings,
    check_settings,
    simulate,
)
from ..theory import lyapunov_spectrum, solve_with_final_speed_gradients
from ._classify import (
    Classifier,
    TangentOutputs,
    classify,
    labels_for,
    parameter_coordinates,
)
from ._sampling import COORDINATE, AbstractSample, apply_points
from ._store import (
    Layout,
    check_claimed,
    check_store,
    claim,
    create_store,
    open_scan,
    read_claim,
    store_id,
    wait_ready,
    write_chunk,
)


def _describe_engine(engine) -> dict:
    """The engine of a scan's definition: its class and settings ("auto": the default)."""
    if engine is None:
        return {"class": "auto"}
    return {
        "class": type(engine).__name__,
        **{
            f: getattr(engine, f)
            for f in type(engine).__dataclass_fields__
            if not f.startswith("_")
        },
    }


def _stored_points_per_chunk(store: Path, definition: dict) -> int | None:
    """The chunk size of the scan in ``store`` when it is this scan (its definition equal
    but for the chunk size), else None."""
    try:
        theirs = dict(read_claim(store)["definition"])
    except ValueError:  # no store there, or not readable: claim() reports the latter
        return None
    n = theirs.pop("points_per_chunk", None)
    ours = json.loads(json.dumps(definition))
    ours.pop("points_per_chunk", None)
    return n if theirs == ours and isinstance(n, int) and n >= 1 else None


def auto_points_per_chunk(
    n_points: int, n_save: int, n_state: int, n_devices: int, memory_bytes: float = 256e6
) -> int:
    """Points per chunk so that the saved states of a chunk (with the classifier's
    copies, about 4x) stay within memory_bytes, a multiple of 512 per device, at most 65536.

    Parameters
    ----------
    n_points
        the sample's points.
    n_save, n_state
        the saves per trajectory and the state's size.
    n_devices
        the devices a chunk is spread over.
    memory_bytes
        the budget of one chunk's saved states.

    Returns
    -------
    int
    """
    per_point = 4 * 8 * n_save * (n_state + 3)
    unit = 512 * max(1, n_devices)
    k = max(unit, int(memory_bytes // per_point) // unit * unit)
    return int(min(k, 65536, math.ceil(n_points / unit) * unit))


@dataclass(frozen=True)
class ChunkTask:
    """Everything a worker needs to compute and write any chunk of one scan (picklable:
    array leaves as numpy, so unpickling never starts JAX before mlvjax sets float64)."""

    vehicle: Any
    rotor: Any
    y0: np.ndarray
    T: float
    layout: Layout
    classifier: Classifier
    settings: SolverSettings
    batch: BatchSettings
    store: str
    fingerprint: str
    tangents: TangentOutputs = TangentOutputs()
    store_id: str = ""

    @property
    def key_prefix(self) -> str:
        """The Dask key prefix of this scan's chunks: the scan and the store (identical
        scans into two stores are two sets of tasks, never merged)."""
        return f"mlvjax-{self.fingerprint}-{self.store_id}"

    def _parameter_columns(self, g_vehicle, g_rotor) -> np.ndarray:
        """d v1(T) / d each scanned parameter coordinate, (points, parameters)."""
        columns = []
        for name in parameter_coordinates(self.layout.sample.names):
            match = COORDINATE.match(name)
            assert match is not None  # the sample checked its names
            _, _, owner, field, index = match.groups()
            g = getattr(g_vehicle if owner == "vehicle" else g_rotor, field)
            columns.append(g if index is None else g[:, int(index)])
        return np.stack(columns, axis=-1)

    def __call__(self, c: int) -> dict:
        """Compute chunk c, write it, return its summary."""
        check_claimed(Path(self.store), self.fingerprint, self.store_id)
        sample = self.layout.sample
        start, stop = self.layout.point_range(c)
        points = sample.points(start, stop)
        full = math.prod(self.layout.chunk_shape)  # one compiled shape for every chunk
        padded = np.concatenate([points, np.repeat(points[-1:], full - len(points), 0)])
        veh, rot, y = apply_points(sample.names, padded, self.vehicle, self.rotor, self.y0)
        tic = time.perf_counter()
        saves = np.linspace(0.0, self.T, self.classifier.n_save)
        tangents = self.tangents
        if tangents.sensitivity or tangents.parameters:
            # the scan's own solve, then one reverse pass for d v1(T) / d y(0) and the
            # parameters (the variational solve in its place: 4.6x the plain scan)
            sol, grads = solve_with_final_speed_gradients(
                veh,
                rot,
                y,
                self.T,
                saveat=saves,
                parameters=tangents.parameters,
                settings=self.settings,
                batch=self.batch,
            )
            sol = eqx.tree_at(lambda s: (s.ts, s.ys), sol, (sol.ts[:, :-1], sol.ys[:, :-1]))
        else:
            sol = simulate(
                veh, rot, y, self.T, saveat=saves, settings=self.settings, batch=self.batch
            )
        out: dict[str, Any] = classify(sol, veh, rot, self.classifier)
        if tangents.sensitivity:
            out["d_v1_d_y0"] = grads[2] if tangents.parameters else grads
        if tangents.parameters:
            out["d_v1_d_param"] = self._parameter_columns(*grads[:2])
        if tangents.lyapunov:
            spectrum = lyapunov_spectrum(
                veh,
                rot,
                y,
                self.T,
                interval=tangents.interval,
                history=False,
                settings=self.settings,
                batch=self.batch,
            )
            out["lyapunov"], out["divergence_mean"] = spectrum.exponents, spectrum.divergence_mean
        out = {k: v[: stop - start] for k, v in out.items()}
        out["point_index"] = np.arange(start, stop)
        seconds = time.perf_counter() - tic
        write_chunk(Path(self.store), self.layout, self.fingerprint, c, out, seconds)
        return {
            "chunk": c,
            "points": stop - start,
            "seconds": seconds,
            "failed": int(np.count_nonzero(out["result"])),
        }


def scan(
    vehicle,
    rotor,
    y0,
    T: float,
    sample: AbstractSample,
    store,
    *,
    classifier: Classifier = Classifier(),
    points_per_chunk: int | None = None,
    client=None,
    progress: bool = True,
    settings: SolverSettings = SolverSettings(),
    batch: BatchSettings = BatchSettings(),
    tangents: TangentOutputs = TangentOutputs(),
):
    """Run (or continue) a scan. Raises ValueError (before any compilation) for a bad
    sample, a coordinate range that leaves the physical bounds, or a store that holds
    another scan.

    Parameters
    ----------
    vehicle, rotor, y0
        the base (one vehicle, one rotor, one state [v1, omega, phi]); each point of
        ``sample`` replaces the coordinates it names.
    T
        the final time of every trajectory.
    sample
        the points (``Grid``, ``Random``, ``LowDiscrepancy``).
    store
        a folder (created).
    classifier
        the thresholds.
    points_per_chunk
        points per work chunk (default ``auto_points_per_chunk``: memory-bounded; a grid's
        chunks are blocks of whole rows, see ``Layout``).
    client
        a ``distributed.Client`` to run the chunks on (None: in this process).
    progress
        a progress bar over the chunks.
    settings, batch
        passed to ``simulate`` (the settings are part of the scan's definition; on a
        cluster the batch's devices are each worker's own).
    tangents
        optional outputs from tangent vectors (``TangentOutputs``: sensitivities, Lyapunov
        spectra), part of the definition.

    Returns
    -------
    xarray.Dataset
        the store, as ``open_scan`` reads it.
    """
    if not isinstance(sample, AbstractSample):
        raise ValueError(
            "sample must be a mlvjax.scan sample (Grid, Random, LowDiscrepancy), got "
            f"{type(sample).__name__}"
        )
    check_settings(settings, batch)
    if not isinstance(classifier, Classifier):
        raise ValueError(f"classifier must be a Classifier, got {type(classifier).__name__}")
    if not isinstance(tangents, TangentOutputs):
        raise ValueError(f"tangents must be a TangentOutputs, got {type(tangents).__name__}")
    T = float(T)
    if not (math.isfinite(T) and T > 0):
        raise ValueError(f"T must be finite and > 0, got {T}")
    y0 = np.asarray(y0, dtype=float)
    if y0.shape != (vehicle.N + 2,):
        raise ValueError(
            f"y0 must be one state of {vehicle.N + 2} entries [v1, omega, phi], got shape {y0.shape}"
        )
    # the corners of the box: a range outside the physical bounds fails here, clearly
    apply_points(sample.names, np.array([sample.lo, sample.hi]), vehicle, rotor, y0)
    if points_per_chunk is not None and not (
        isinstance(points_per_chunk, int) and points_per_chunk >= 1
    ):
        raise ValueError(f"points_per_chunk must be an integer >= 1, got {points_per_chunk!r}")
    # absolute, resolved here: a worker in another working directory writes the same store
    store = Path(store).absolute()
    definition = {
        "sample": sample.to_dict(),
        "vehicle": describe(vehicle),
        "rotor": describe(rotor),
        "y0": y0.tolist(),
        "T": T,
        "classifier": asdict(classifier),
        "points_per_chunk": points_per_chunk,
        "settings": settings.describe(),
        # the engine and the package decide the last bits: a store holds one of each
        "engine": _describe_engine(batch.engine),
        "mlvjax": __version__,
        "labels": labels_for(rotor, vehicle.N),
    }
    if tangents.parameters and not parameter_coordinates(sample.names):
        raise ValueError(
            f"tangents: parameters = True needs a sample over vehicle.FIELD or "
            f"rotor.FIELD coordinates, got {list(sample.names)}"
        )
    if tangents != TangentOutputs():  # (absent: the stores made before these outputs)
        definition["tangents"] = asdict(tangents)
    if points_per_chunk is None:
        # a resumed scan keeps the chunks it was started with, whatever the devices now;
        # a new one sizes them for this machine
        points_per_chunk = _stored_points_per_chunk(store, definition) or auto_points_per_chunk(
            sample.n_points, classifier.n_save, y0.size, len(batch.device_list())
        )
    definition["points_per_chunk"] = points_per_chunk
    meta, created = claim(store, definition)
    if created:
        create_store(store, meta, vehicle.N)
    else:
        wait_ready(store, meta, vehicle.N)
    status = check_store(store, meta)
    todo = status.missing + sorted(status.damaged)
    layout = Layout(sample, points_per_chunk)
    task = ChunkTask(
        _as_numpy(vehicle),
        _as_numpy(rotor),
        y0,
        T,
        layout,
        classifier,
        settings,
        batch,
        str(store),
        meta["fingerprint"],
        tangents,
        store_id(meta),
    )
    total = sum(layout.point_range(c)[1] - layout.point_range(c)[0] for c in todo)
    with tqdm(total=total, desc="scan", unit="pt", disable=not progress, smoothing=0.1) as bar:
        try:
            if client is None:
                for c in todo:
                    bar.update(task(c)["points"])
            else:
                _run_on_cluster(client, task, todo, bar)
        except OSError as e:  # in this process or on a worker: the chunks done are kept
            raise ChunkWriteFailed(e.errno, e.strerror or str(e), e.filename or str(store)) from e
    # every chunk was checked above or written now: no second read of the whole store
    return open_scan(store, check=False)


def _as_numpy(module):
    """The module with its array leaves as numpy arrays (other leaves kept)."""
    return jax.tree.map(lambda x: np.asarray(x) if eqx.is_array(x) else x, module)


class ClusterLost(RuntimeError):
    """The Dask cluster went away during a scan (its scheduler lost, or no workers for
    ``NO_WORKERS_S`` seconds): the chunks written so far are kept, a rerun continues."""


class ChunkWriteFailed(OSError):
    """A chunk could not be written mid-scan (no space left, its path taken, a lost mount),
    in this process or on a worker: the chunks written so far are kept, a rerun continues."""


NO_WORKERS_S = 120.0  # a cluster without workers this long is given up on
_POLL_S = 5.0


def _results(client, futures, bar) -> None:
    """Read the chunks' results as they finish; ClusterLost when the scheduler goes away
    or no worker is left to run what remains."""
    from distributed import TimeoutError as DaskTimeout
    from distributed import wait

    pending, idle_since = set(futures), None
    while pending:
        try:
            done, pending = wait(pending, timeout=_POLL_S, return_when="FIRST_COMPLETED")
        except DaskTimeout:
            done = set()
        for future in done:
            bar.update(future.result()["points"])
            # its result is read: forgotten now, so that a worker lost later does not run
            # it again (a rerun rewrites the chunk, its done flag included, while the store
            # is read: a scan returned with 7 of 8 chunks done)
            future.cancel()
        if done:
            idle_since = None
        elif not client.scheduler_info().get("workers"):
            idle_since = idle_since if idle_since is not None else time.monotonic()
            if time.monotonic() - idle_since > NO_WORKERS_S:
                raise ClusterLost(
                    f"no Dask workers for {NO_WORKERS_S:.0f} s with {len(pending)} chunks to "
                    "go: the chunks written are kept; start workers and rerun to continue"
                )


def _run_on_cluster(client, task: ChunkTask, todo: list[int], bar) -> None:
    """One Dask task per chunk (dynamic assignment; retried, and rescheduled when a worker
    dies); each writes its own region and returns its summary. The task (a few kB) goes
    inside each chunk's own submission, not scattered: Dask's active memory manager keeps
    one replica of scattered data, and a worker lost with it would cancel every chunk not
    yet run ("already forgotten"); a self-contained chunk is simply run again elsewhere."""
    futures = [
        client.submit(
            _run_chunk, task, c, key=f"{task.key_prefix}-chunk-{c}", retries=2, pure=False
        )
        for c in todo
    ]
    from distributed.comm.core import CommClosedError

    lost = "the Dask scheduler went away ({}): the chunks written are kept; rerun to continue"
    try:
        _results(client, futures, bar)
    except (CancelledError, CommClosedError) as e:  # the connection, never a chunk's error
        raise ClusterLost(lost.format(type(e).__name__)) from None
    except OSError as e:
        if client.status == "running":  # the cluster is there: the chunk's own error
            raise
        raise ClusterLost(lost.format(type(e).__name__)) from None
    finally:
        if client.status == "running":
            client.cancel(futures)


def _run_chunk(task: ChunkTask, c: int) -> dict:
    return task(c)
