"""The scan's store: ``metadata.json`` (definition, versions, fingerprint) and one atomic
``chunks/chunk_NNNNNN.npz`` per finished chunk; ``load_scan`` reads whatever is there."""

import json
import math
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._io import create_exclusive, fingerprint, versions, write_atomic
from ._classify import OUTPUTS
from ._sampling import Sample


def chunk_path(store: Path, c: int) -> Path:
    return Path(store) / "chunks" / f"chunk_{c:06d}.npz"


def write_chunk(store: Path, c: int, out: dict) -> None:
    write_atomic(chunk_path(store, c), lambda f: np.savez(f, **out))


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


def read_metadata(store: Path) -> dict:
    """metadata.json of a store; a ValueError naming the file when it is missing or damaged."""
    path = Path(store) / "metadata.json"
    if not path.exists():
        raise ValueError(f"{store} is not a scan store (no metadata.json)")
    try:
        meta = json.loads(path.read_text())
        meta["definition"]["sample"], meta["definition"]["points_per_chunk"], meta["fingerprint"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path} is damaged ({type(e).__name__}: {e}); the store cannot be "
                         "read: remove the folder and rerun the scan") from None
    return meta


def read_chunk(store: Path, c: int, meta: dict) -> dict | None:
    """Chunk c's arrays, None when it has not been written; a ValueError naming the file
    when it is damaged (unreadable, truncated), belongs to another scan, or holds other
    points than chunk c's."""
    f = chunk_path(store, c)
    if not f.exists():
        return None
    per = meta["definition"]["points_per_chunk"]
    try:
        with np.load(f) as z:
            part = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{f} is damaged ({type(e).__name__}: {e})") from None
    if str(part.get("fingerprint", "")) != meta["fingerprint"]:
        raise ValueError(f"{f} belongs to another scan (its fingerprint differs)")
    index = part.get("index")
    expected = np.arange(c * per, min((c + 1) * per, Sample(**_sample_args(meta)).n_points))
    if index is None or not np.array_equal(index, expected):
        raise ValueError(f"{f} holds other points than chunk {c}")
    if any(k not in part or len(part[k]) != len(expected) for k in OUTPUTS):
        raise ValueError(f"{f} is incomplete (outputs missing or of the wrong length)")
    return part


def _sample_args(meta: dict) -> dict:
    s = meta["definition"]["sample"]
    return {**s, "names": tuple(s["names"])}


def check_or_write_metadata(store: Path, definition: dict) -> str:
    """Write the store's metadata.json, or check that the one there describes the same
    scan; returns the scan's fingerprint (stored in every chunk too)."""
    path = store / "metadata.json"
    fingerprint_ = fingerprint(definition)
    meta = {"fingerprint": fingerprint_, "definition": definition, "versions": versions(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    # created once, exclusively: of two scans started into one folder at the same instant,
    # one creates it and the other compares against it
    if not create_exclusive(path, json.dumps(meta, indent=1).encode()):
        meta = read_metadata(store)
        if meta.get("fingerprint") != fingerprint_:
            changed = sorted(k for k in definition if meta.get("definition", {}).get(k) != json.loads(json.dumps(definition[k])))
            raise ValueError(
                f"store {store} holds another scan (differs in {changed}): use another folder "
                "or remove it")
    return fingerprint_


def load_scan(store) -> ScanResult:
    """Read a scan's store (complete or not; temporary files of interrupted writes are
    ignored). Every chunk is checked against its point indices and the scan's fingerprint:
    a damaged or foreign chunk is a ValueError naming the files (rerunning the scan
    recomputes them)."""
    store = Path(store)
    meta = read_metadata(store)
    d = meta["definition"]
    sample = Sample(**_sample_args(meta))
    n_chunks = math.ceil(sample.n_points / d["points_per_chunk"])
    parts, missing, damaged = [], [], []
    for c in range(n_chunks):
        try:
            part = read_chunk(store, c, meta)
        except ValueError as e:
            damaged.append(str(e))
            continue
        if part is None:
            missing.append(c)
        else:
            parts.append(part)
    if damaged:
        raise ValueError(f"{len(damaged)} chunk file(s) of {store} cannot be used: {damaged[0]}"
                         + (f" (and {len(damaged) - 1} more)" if len(damaged) > 1 else "")
                         + "; rerun the scan to recompute them")
    keys = OUTPUTS + ("index", "points")
    outputs: dict[str, Any] = {k: (np.concatenate([p[k] for p in parts]) if parts else np.zeros(0))
                               for k in keys}
    index = outputs.pop("index")
    if parts:
        outputs["seconds"] = np.array([float(p["seconds"]) for p in parts])
    return ScanResult(sample=sample, labels=d["labels"], metadata=meta, outputs=outputs,
                      index=index, complete=not missing, missing_chunks=missing)
