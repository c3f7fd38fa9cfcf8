"""Files that long jobs write: atomic writes, fingerprints, JSON descriptions of modules."""

import hashlib
import json
import os
from pathlib import Path

import diffrax
import equinox
import jax
import numpy as np

from ._version import __version__


def write_atomic(path: Path, write) -> None:
    """Write a file so that a crash never leaves a partial one under its name: ``write(f)``
    into a temporary file beside it, fsync, then rename."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def fingerprint(*parts) -> str:
    """A short hash of anything JSON-serialisable (arrays as lists): ties a checkpoint or a
    store to the problem that wrote it."""
    text = json.dumps(parts, default=lambda x: np.asarray(x).tolist(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def describe(module) -> dict:
    """A JSON description of a vehicle or rotor: its class and array fields."""
    return {"class": type(module).__name__,
            **{f: np.asarray(getattr(module, f)).tolist() for f in type(module).__dataclass_fields__
               if not f.startswith("_") and hasattr(getattr(module, f), "shape")}}


def versions() -> dict:
    """The versions of the package and of what its numbers depend on."""
    return {"mlvjax": __version__, "jax": jax.__version__, "diffrax": diffrax.__version__,
            "equinox": equinox.__version__, "numpy": np.__version__}
