"""The scan's store: ``metadata.json`` (definition, versions, fingerprint) and one atomic
``chunks/chunk_NNNNNN.npz`` per finished chunk; ``load_scan`` reads whatever is there."""

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._io import fingerprint, versions, write_atomic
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


def check_or_write_metadata(store: Path, definition: dict) -> None:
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
    meta = {"fingerprint": fingerprint_, "definition": definition, "versions": versions(),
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
        f = chunk_path(store, c)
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
