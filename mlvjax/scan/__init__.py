"""The scan layer: basin-of-attraction and parameter scans. Indexable samples over named
coordinates (``Sample``), per-trajectory classes (``Classifier``, ``classify``), a store
written chunk by chunk (``load_scan``, ``ScanResult``) and ``scan`` itself, resumable and
shared between processes."""

from ._classify import OUTPUTS, Classifier, classify, labels_for
from ._sampling import KINDS, Sample, apply_points
from ._scan import auto_points_per_chunk, scan
from ._store import ScanResult, load_scan

__all__ = [
    "Classifier", "KINDS", "OUTPUTS", "Sample", "ScanResult", "apply_points",
    "auto_points_per_chunk", "classify", "labels_for", "load_scan", "scan",
]
