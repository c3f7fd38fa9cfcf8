"""Basin-of-attraction scans: many trajectories, classified, stored chunk by chunk, resumable.

``scan`` solves one trajectory per point of a ``mlvjax.scan.Sample`` (initial states
and/or vehicle and rotor parameters), a chunk of points at a time (each chunk a batched,
sharded ``simulate``), classifies every trajectory (``Classifier``) and writes each finished
chunk at once to ``store/chunks/chunk_NNNNNN.npz`` (atomically: a temporary file, fsync,
rename), with ``store/metadata.json`` holding the scan's definition, the package versions
and a fingerprint. A scan that is run again (after a crash, a SIGKILL, or on another
process) skips the chunks that exist, so nothing finished is lost or computed twice, and
ends with the same arrays as an uninterrupted run. Several processes or hosts share one
scan by ``process_index`` / ``process_count``: process p takes the chunks c with
c % process_count == p, all writing into the same store (a shared file system), and
``load_scan`` reads whatever is there.

Per trajectory the store holds: "result" (diffrax code), "num_steps", "fate" (an index into
``labels``: "failed", then "accelerating" / "not accelerating" with a rotor, or for k = 0
"unsettled" and the fixed points Sigma_s^(angles) of the paper's Sec. 3), "u_turns" (sign
changes of each platform's speed on the save grid, shape (N+1,)), "jackknife" (some
neighbouring platforms folded: |phi_i - phi_(i-1)| within ``jackknife_tol`` of pi at a save,
phi_0 = 0), "v1_final", "rate" (growth rate of v1^3 over the classifier's window, over Delta
with a rotor), "entry_time" (first save with b v1 / J >= ``entry_bv_over_J``, inf if none),
"omega_max".
"""

import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .._io import describe
from ..solve import BatchSettings, SolverSettings, check_settings, simulate
from ._classify import Classifier, classify, labels_for
from ._sampling import Sample, apply_points
from ._store import ScanResult, check_or_write_metadata, load_scan, read_chunk, read_metadata, write_chunk


def auto_points_per_chunk(n_points: int, n_save: int, n_state: int, n_devices: int,
                          memory_bytes: float = 256e6) -> int:
    """Points per chunk so that the saved states of a chunk (with the classifier's copies,
    about 4x) stay within memory_bytes, a multiple of 256 per device, at most 65536."""
    per_point = 4 * 8 * n_save * (n_state + 3)
    unit = 256 * max(1, n_devices)
    k = max(unit, int(memory_bytes // per_point) // unit * unit)
    return int(min(k, 65536, math.ceil(n_points / unit) * unit))


def scan(vehicle, rotor, y0, T: float, sample: Sample, store, *,
         classifier: Classifier = Classifier(), points_per_chunk: int | None = None,
         process_index: int = 0, process_count: int = 1, progress: bool = True,
         settings: SolverSettings = SolverSettings(),
         batch: BatchSettings = BatchSettings()) -> ScanResult:
    """Run (or continue) a scan and return what the store holds afterwards.

    vehicle, rotor, y0: the base (one vehicle, one rotor, one state [v1, omega, phi]);
    each point of ``sample`` replaces the coordinates it names. T: final time of every
    trajectory. store: a folder (created). classifier: the thresholds. points_per_chunk:
    points per stored chunk (default ``auto_points_per_chunk``: memory-bounded).
    process_index, process_count: this process's share of the chunks. settings, batch:
    passed to ``simulate`` (the settings are part of the scan's definition).
    Raises ValueError (before any compilation) for a bad sample, a coordinate range that
    leaves the physical bounds, or a store that holds another scan.
    """
    if not isinstance(sample, Sample):
        raise ValueError(f"sample must be a mlvjax.scan.Sample, got {type(sample).__name__}")
    check_settings(settings, batch)
    if not isinstance(classifier, Classifier):
        raise ValueError(f"classifier must be a Classifier, got {type(classifier).__name__}")
    T = float(T)
    if not T > 0:
        raise ValueError(f"T must be > 0, got {T}")
    if not (isinstance(process_count, int) and process_count >= 1
            and isinstance(process_index, int) and 0 <= process_index < process_count):
        raise ValueError(f"need 0 <= process_index < process_count, got {process_index}, {process_count}")
    y0 = np.asarray(y0, dtype=float)
    if y0.shape != (vehicle.N + 2,):
        raise ValueError(f"y0 must be one state of {vehicle.N + 2} entries [v1, omega, phi], got shape {y0.shape}")
    # the corners of the box: a range outside the physical bounds fails here, clearly
    apply_points(sample.names, np.array([sample.lo, sample.hi]), vehicle, rotor, y0)
    n_devices = len(batch.device_list())
    if points_per_chunk is None:
        points_per_chunk = auto_points_per_chunk(sample.n_points, classifier.n_save, y0.size, n_devices)
    if not (isinstance(points_per_chunk, int) and points_per_chunk >= 1):
        raise ValueError(f"points_per_chunk must be an integer >= 1, got {points_per_chunk!r}")
    store = Path(store)
    (store / "chunks").mkdir(parents=True, exist_ok=True)
    definition = {
        "sample": sample.to_dict(), "vehicle": describe(vehicle), "rotor": describe(rotor),
        "y0": y0.tolist(), "T": T, "classifier": asdict(classifier),
        "points_per_chunk": points_per_chunk, "settings": settings.describe(),
        "labels": labels_for(rotor, vehicle.N),
    }
    scan_id = check_or_write_metadata(store, definition)
    meta = read_metadata(store)
    n_chunks = math.ceil(sample.n_points / points_per_chunk)
    mine = [c for c in range(n_chunks) if c % process_count == process_index
            and not _chunk_done(store, c, meta)]
    saveat = np.linspace(0.0, T, classifier.n_save)
    todo = sum(min(points_per_chunk, sample.n_points - c * points_per_chunk) for c in mine)
    bar = tqdm(total=todo, desc="scan", unit="pt", disable=not progress, smoothing=0.1)
    try:
        for c in mine:
            start, stop = c * points_per_chunk, min((c + 1) * points_per_chunk, sample.n_points)
            points = sample.points(start, stop)
            # a short last chunk is padded with its last point: one compiled shape for all
            padded = np.concatenate([points, np.repeat(points[-1:], points_per_chunk - len(points), 0)])
            veh, rot, y = apply_points(sample.names, padded, vehicle, rotor, y0)
            tic = time.perf_counter()
            sol = simulate(veh, rot, y, T, saveat=saveat, settings=settings, batch=batch)
            out = {k: v[: stop - start] for k, v in classify(sol, veh, rot, classifier).items()}
            out.update(index=np.arange(start, stop), points=points,
                       seconds=np.array(time.perf_counter() - tic), fingerprint=np.array(scan_id))
            write_chunk(store, c, out)
            bar.update(stop - start)
    finally:
        bar.close()
    return load_scan(store)


def _chunk_done(store: Path, c: int, meta: dict) -> bool:
    """Chunk c is written and sound (a damaged or foreign one is recomputed)."""
    try:
        return read_chunk(store, c, meta) is not None
    except ValueError:
        return False
