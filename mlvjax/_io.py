"""Files that long jobs write: atomic writes, fingerprints, JSON descriptions of modules."""

import hashlib
import json
import os
import uuid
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
    tmp = _temporary(path)
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _temporary(path: Path) -> Path:
    """A name beside ``path`` that no other process or thread uses."""
    return path.with_name(f"{path.name}.tmp{os.getpid()}-{uuid.uuid4().hex[:12]}")


def fingerprint(*parts) -> str:
    """A short hash of anything JSON-serialisable (arrays as lists): ties a checkpoint or a
    store to the problem that wrote it."""
    text = json.dumps(parts, default=lambda x: np.asarray(x).tolist(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def describe(module) -> dict:
    """A JSON description of a vehicle or rotor: its class and array fields, and for a
    module that holds a Python function (``FunctionRotor``) a fingerprint of what it
    computes: the jaxpr of its ``k`` with the constants it closes over."""
    fields = [f for f in type(module).__dataclass_fields__ if not f.startswith("_")]
    out = {
        "class": type(module).__name__,
        **{
            f: np.asarray(getattr(module, f)).tolist()
            for f in fields
            if hasattr(getattr(module, f), "shape")
        },
    }
    if any(callable(getattr(module, f)) for f in fields):
        closed = jax.make_jaxpr(module.k)(jax.numpy.zeros(()))
        out["k_jaxpr"] = fingerprint(
            str(closed.jaxpr), [np.asarray(c).tolist() for c in closed.consts]
        )
    return out


def create_exclusive(path: Path, data: bytes) -> bool:
    """Publish ``data`` under ``path`` whole and only if no file is there: written beside it,
    then hard-linked into place (atomic, and refused when another process published
    first). Returns whether this call created it."""
    path = Path(path)
    tmp = _temporary(path)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    try:
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    finally:
        tmp.unlink()


def versions() -> dict:
    """The versions of the package and of what its numbers depend on."""
    return {
        "mlvjax": __version__,
        "jax": jax.__version__,
        "diffrax": diffrax.__version__,
        "equinox": equinox.__version__,
        "numpy": np.__version__,
    }
