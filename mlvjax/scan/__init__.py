"""The scan layer: basin-of-attraction and parameter scans. Indexable samples over named
coordinates (``Grid``, ``Random``, ``LowDiscrepancy``), per-trajectory classes
(``Classifier``, ``classify``), a zarr store written chunk by chunk and read as an xarray
Dataset (``open_scan``), ``scan`` itself (resumable; in-process or on a Dask cluster:
``local_client``), with optional sensitivity and Lyapunov outputs (``TangentOutputs``)."""

from .._public import expose
from ._classify import (
    Classifier,
    TangentOutputs,
    classify,
    labels_for,
    output_spec,
    platform_names,
)
from ._executor import local_client
from ._sampling import (
    SAMPLE_KINDS,
    AbstractSample,
    Grid,
    LowDiscrepancy,
    Random,
    apply_points,
)
from ._scan import ChunkWriteFailed, ClusterLost, auto_points_per_chunk, scan
from ._store import ZARR, Layout, chunk_seconds, fate_counts, open_scan

__all__ = [
    "AbstractSample",
    "ChunkWriteFailed",
    "ClusterLost",
    "Classifier",
    "Grid",
    "Layout",
    "LowDiscrepancy",
    "Random",
    "SAMPLE_KINDS",
    "ZARR",
    "apply_points",
    "auto_points_per_chunk",
    "chunk_seconds",
    "classify",
    "fate_counts",
    "labels_for",
    "local_client",
    "open_scan",
    "output_spec",
    "platform_names",
    "scan",
    "TangentOutputs",
]

expose(globals())
