"""Basin-of-attraction scans: many trajectories, classified, stored chunk by chunk, resumable.

``scan`` solves one trajectory per point of a ``mlvjax.sampling.Sample`` (initial states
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

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from . import asymptotics
from ._batching import broadcast_batch
from ._io import describe, fingerprint, write_atomic
from .analysis import fixed_point_label, platform_speeds, wrap_angle
from .rotor import ZeroRotor
from .sampling import Sample, apply_points
from .simulate import simulate

OUTPUTS = ("result", "num_steps", "fate", "u_turns", "jackknife", "v1_final", "rate",
           "entry_time", "omega_max")


@dataclass(frozen=True)
class Classifier:
    """Thresholds of the per-trajectory classes (all explicit, stored with the scan).

    n_save: saves per trajectory, evenly spaced over [0, T] (U-turns and jackknifes are
        detected on this grid; exact U-turn times: ``analysis.u_turns``).
    accel_from: the growth rate of v1^3 is fitted over [accel_from T, T].
    accel_threshold: "accelerating" when that rate >= accel_threshold Delta F, with F the
        finite-speed factor at the window's mean |v1| (``asymptotics.finite_speed_factor``:
        Proposition 2's rate Delta, corrected for the speed reached).
    entry_bv_over_J: the asymptotic regime starts at b v1 / J >= this (omega follows kdot).
    jackknife_tol: folded when |wrap(phi_i - phi_(i-1))| > pi - jackknife_tol.
    settle_tol: with k = 0, at a fixed point when |omega| <= settle_tol |v1| and every
        |sin phi_i| <= settle_tol at T.
    """

    n_save: int = 201
    accel_from: float = 0.5
    accel_threshold: float = 0.5
    entry_bv_over_J: float = 3.0
    jackknife_tol: float = 0.1
    settle_tol: float = 1e-3

    def __post_init__(self):
        if not (isinstance(self.n_save, int) and self.n_save >= 3):
            raise ValueError(f"Classifier: n_save must be an integer >= 3, got {self.n_save!r}")
        for name, lo, hi in (("accel_from", 0.0, 1.0), ("jackknife_tol", 0.0, np.pi)):
            v = getattr(self, name)
            if not lo <= v < hi:
                raise ValueError(f"Classifier: {name} must be in [{lo}, {hi}), got {v}")
        for name in ("accel_threshold", "entry_bv_over_J", "settle_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Classifier: {name} must be > 0, got {getattr(self, name)}")


def labels_for(rotor, N: int) -> list[str]:
    """The fate labels: index 0 "failed", then the classes of this kind of scan."""
    if isinstance(rotor, ZeroRotor):  # code bit 0: v1 < 0 (vartheta = pi); bit i: phi_i = pi
        return ["failed", "unsettled"] + [
            fixed_point_label(np.pi * (code & 1), [np.pi * (code >> (i + 1) & 1) for i in range(N)])
            for code in range(2 ** (N + 1))]
    return ["failed", "accelerating", "not accelerating"]


def classify(sol, vehicle, rotor, classifier: Classifier) -> dict[str, np.ndarray]:
    """The outputs of a batched solve saved on the classifier's grid (leading axis: the
    trajectories), as numpy arrays (see the module doc)."""
    ts = np.asarray(sol.ts)
    ys = np.asarray(sol.canonical)
    ok = np.asarray(sol.success)
    v1, omega, phi = ys[..., 0], ys[..., 1], ys[..., 2:]
    N = phi.shape[-1]
    red = sol.params
    T = ts[0, -1]
    speeds = np.asarray(platform_speeds(ys, red))  # (n, n_save, N+1)
    signs = np.sign(speeds)
    u_turns = np.sum(signs[:, 1:] * signs[:, :-1] < 0, axis=1)
    rel = np.diff(np.concatenate([np.zeros_like(phi[..., :1]), phi], axis=-1), axis=-1)  # phi_0 = 0
    folded = np.abs(np.asarray(wrap_angle(rel))) > np.pi - classifier.jackknife_tol
    jackknife = np.any(folded, axis=(1, 2))
    b_over_J = (np.asarray(red.b) / np.asarray(red.J))[:, None]  # params carry the batch axis
    entered = b_over_J * v1 >= classifier.entry_bv_over_J
    entry_time = np.where(entered.any(axis=1), ts[0][np.argmax(entered, axis=1)], np.inf)
    rate = np.asarray(asymptotics.cube_growth_rate(ts, v1, classifier.accel_from * T))
    if isinstance(rotor, ZeroRotor):
        settled = ((np.abs(omega[:, -1]) <= classifier.settle_tol * np.abs(v1[:, -1]))
                   & np.all(np.abs(np.sin(phi[:, -1])) <= classifier.settle_tol, axis=-1))
        bits = (v1[:, -1] < 0).astype(int)
        for i in range(N):
            bits += (np.cos(phi[:, -1, i]) < 0).astype(int) << (i + 1)
        fate = np.where(settled, 2 + bits, 1)
    else:
        D = np.asarray(asymptotics.Delta(red, rotor)) * np.ones(len(ok))
        rate = rate / D
        window = ts[0] >= classifier.accel_from * T
        v1_window = np.mean(np.abs(v1[:, window]), axis=1)
        rotor_b = broadcast_batch(rotor, (len(ok),)) if rotor.batch_shape else rotor
        F = np.asarray(jax.vmap(asymptotics.finite_speed_factor,
                                in_axes=(0, 0, 0 if rotor.batch_shape else None))(
            jnp.asarray(v1_window), red, rotor_b))
        fate = np.where(rate >= classifier.accel_threshold * F, 1, 2)
    fate = np.where(ok, fate, 0)
    out = {
        "result": np.asarray(sol.result).astype(np.int32),
        "num_steps": np.asarray(sol.num_steps).astype(np.int64),
        "fate": fate.astype(np.int32),
        "u_turns": u_turns.astype(np.int32),
        "jackknife": jackknife & ok,
        "v1_final": v1[:, -1],
        "rate": rate,
        "entry_time": entry_time,
        "omega_max": np.max(np.abs(omega), axis=1),
    }
    for key in ("v1_final", "rate", "entry_time", "omega_max"):  # unreached states: inf, not NaN
        out[key] = np.where(ok, out[key], np.inf)
    return out


def _versions() -> dict:
    import diffrax
    import equinox
    import jax

    from . import __version__

    return {"mlvjax": __version__, "jax": jax.__version__, "diffrax": diffrax.__version__,
            "equinox": equinox.__version__, "numpy": np.__version__}


def auto_points_per_chunk(n_points: int, n_save: int, n_state: int, n_devices: int,
                          memory_bytes: float = 256e6) -> int:
    """Points per chunk so that the saved states of a chunk (with the classifier's copies,
    about 4x) stay within memory_bytes, a multiple of 256 per device, at most 65536."""
    per_point = 4 * 8 * n_save * (n_state + 3)
    unit = 256 * max(1, n_devices)
    k = max(unit, int(memory_bytes // per_point) // unit * unit)
    return int(min(k, 65536, math.ceil(n_points / unit) * unit))


@dataclass
class ScanResult:
    """A scan read back from its store.

    sample: the Sample; labels: fate names (index = fate code); metadata: metadata.json;
    outputs: {name: array over the points in index order} (chunks not yet written are
    missing from ``index``); index: the point indices present; complete: all chunks there;
    missing_chunks: the chunk numbers still to run.
    """

    sample: Sample
    labels: list[str]
    metadata: dict
    outputs: dict[str, np.ndarray]
    index: np.ndarray
    complete: bool
    missing_chunks: list[int]

    def grid(self, name: str) -> np.ndarray:
        """An output reshaped to the grid (a complete grid scan); u_turns gets a last axis."""
        if not self.complete:
            raise ValueError(f"the scan is incomplete: chunks {self.missing_chunks[:10]} missing")
        if self.sample.kind != "grid":
            raise ValueError("ScanResult.grid: the scan is not a grid")
        x = self.outputs[name]
        return x.reshape(self.sample.shape + x.shape[1:])

    def counts(self) -> dict[str, int]:
        """How many points ended in each fate."""
        codes, n = np.unique(self.outputs["fate"], return_counts=True)
        return {self.labels[int(c)]: int(k) for c, k in zip(codes, n)}


def scan(vehicle, rotor, y0, T: float, sample: Sample, store, *,
         classifier: Classifier = Classifier(), points_per_chunk: int | None = None,
         process_index: int = 0, process_count: int = 1, progress: bool = True,
         rtol=1e-8, atol=1e-10, max_steps: int = 1_000_000, solver=None, devices=None,
         chunk_size: int | None = None) -> ScanResult:
    """Run (or continue) a scan and return what the store holds afterwards.

    vehicle, rotor, y0: the base (one vehicle, one rotor, one state [v1, omega, phi]);
    each point of ``sample`` replaces the coordinates it names. T: final time of every
    trajectory. store: a folder (created). classifier: the thresholds. points_per_chunk:
    points per stored chunk (default ``auto_points_per_chunk``: memory-bounded).
    process_index, process_count: this process's share of the chunks. rtol, atol,
    max_steps, solver, devices, chunk_size: passed to ``simulate``.
    Raises ValueError (before any compilation) for a bad sample, a coordinate range that
    leaves the physical bounds, or a store that holds another scan.
    """
    if not isinstance(sample, Sample):
        raise ValueError(f"sample must be a mlvjax.sampling.Sample, got {type(sample).__name__}")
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
    n_devices = len(jax.devices() if devices is None else devices)
    if points_per_chunk is None:
        points_per_chunk = auto_points_per_chunk(sample.n_points, classifier.n_save, y0.size, n_devices)
    if not (isinstance(points_per_chunk, int) and points_per_chunk >= 1):
        raise ValueError(f"points_per_chunk must be an integer >= 1, got {points_per_chunk!r}")
    store = Path(store)
    (store / "chunks").mkdir(parents=True, exist_ok=True)
    definition = {
        "sample": sample.to_dict(), "vehicle": describe(vehicle), "rotor": describe(rotor),
        "y0": y0.tolist(), "T": T, "classifier": asdict(classifier),
        "points_per_chunk": points_per_chunk, "rtol": float(rtol), "atol": float(atol),
        "max_steps": max_steps, "solver": type(solver).__name__ if solver else "Tsit5",
        "labels": labels_for(rotor, vehicle.N),
    }
    _check_or_write_metadata(store, definition)
    n_chunks = math.ceil(sample.n_points / points_per_chunk)
    mine = [c for c in range(n_chunks) if c % process_count == process_index
            and not (store / "chunks" / f"chunk_{c:06d}.npz").exists()]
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
            sol = simulate(veh, rot, y, T, saveat=saveat, rtol=rtol, atol=atol,
                           max_steps=max_steps, solver=solver, devices=devices,
                           chunk_size=chunk_size)
            out = {k: v[: stop - start] for k, v in classify(sol, veh, rot, classifier).items()}
            out.update(index=np.arange(start, stop), points=points,
                       seconds=np.array(time.perf_counter() - tic))
            write_atomic(store / "chunks" / f"chunk_{c:06d}.npz", lambda f: np.savez(f, **out))
            bar.update(stop - start)
    finally:
        bar.close()
    return load_scan(store)


def _check_or_write_metadata(store: Path, definition: dict) -> None:
    path = store / "metadata.json"
    fingerprint_ = fingerprint(definition)
    if path.exists():
        meta = json.loads(path.read_text())
        if meta.get("fingerprint") != fingerprint_:
            changed = sorted(k for k in definition if meta.get("definition", {}).get(k) != json.loads(json.dumps(definition[k])))
            raise ValueError(
                f"store {store} holds another scan (differs in {changed}): use another folder "
                "or remove it")
        return
    meta = {"fingerprint": fingerprint_, "definition": definition, "versions": _versions(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    write_atomic(path, lambda f: f.write(json.dumps(meta, indent=1).encode()))


def load_scan(store) -> ScanResult:
    """Read a scan's store (complete or not; temporary files of interrupted writes are
    ignored)."""
    store = Path(store)
    path = store / "metadata.json"
    if not path.exists():
        raise ValueError(f"{store} is not a scan store (no metadata.json)")
    meta = json.loads(path.read_text())
    d = meta["definition"]
    sample = Sample(**{**d["sample"], "names": tuple(d["sample"]["names"])})
    n_chunks = math.ceil(sample.n_points / d["points_per_chunk"])
    parts, missing = [], []
    for c in range(n_chunks):
        f = store / "chunks" / f"chunk_{c:06d}.npz"
        if f.exists():
            with np.load(f) as z:
                parts.append({k: z[k] for k in z.files})
        else:
            missing.append(c)
    keys = OUTPUTS + ("index", "points")
    outputs: dict[str, Any] = {k: (np.concatenate([p[k] for p in parts]) if parts else np.zeros(0))
                               for k in keys}
    index = outputs.pop("index")
    if parts:
        outputs["seconds"] = np.array([float(p["seconds"]) for p in parts])
    return ScanResult(sample=sample, labels=d["labels"], metadata=meta, outputs=outputs,
                      index=index, complete=not missing, missing_chunks=missing)
