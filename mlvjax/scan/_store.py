"""The scan's store: one zarr (format 3) store per scan, written and read through xarray.

Layout of the folder ``path``:

- ``mlvjax-scan.json``: the scan's claim, created once and exclusively (hard-linked into
  place): the definition, its fingerprint, the package versions. Of two scans started into
  one folder at the same instant one creates it; the other compares its definition against
  it and is refused with the keys that differ.
- ``scan.zarr``, the zarr store; its root group: one variable per output over the scan's dimensions (a grid: its named
  coordinates, last name fastest; a sample: ``point``, each coordinate a variable over it),
  chunked as the scan's work chunks, so concurrent writers never share a zarr chunk.
  Attributes: the definition, fingerprint, versions and the fate labels (also on ``fate``,
  as CF ``flag_values`` / ``flag_meanings``).
- the group ``chunks``: per work chunk ``done`` (written last), ``checksum`` (a hash of the
  fingerprint, the chunk number and the chunk's data as written) and ``seconds``.
  Completion is the flag, never "a chunk file exists" (zarr skips chunks equal to the fill
  value); on load every done chunk is read back, its ``point_index`` compared with the
  points it should hold and its checksum recomputed, so a truncated, copied or foreign chunk
  file is named, and recomputed by the next run.
- ``mlvjax-ready``: written once the empty store (metadata and coordinates) exists.

Chunks not done read as the fill values (NaN, -1), so a partial scan opens and maps.
"""

import hashlib
import json
import math
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .._io import create_exclusive, fingerprint, versions, write_atomic
from ._classify import TRAILING_DIMS, TangentOutputs, output_spec
from ._sampling import AbstractSample, Grid, coordinate_attrs

CLAIM = "mlvjax-scan.json"
READY = "mlvjax-ready"
ZARR = "scan.zarr"  # the store's zarr group, inside the scan's folder
CHUNKS_GROUP = "chunks"
STORE_FORMAT = 2  # 1: .npz chunks; 2: zarr through xarray
_READY_WAIT_S = 120.0


@dataclass(frozen=True)
class Layout:
    """How a sample's points map to work chunks and to the store's dimensions.

    A random or low-discrepancy sample: dimension ``point``, chunks of ``points_per_chunk``.
    A grid: its dimensions; a chunk is a block of whole trailing sub-grids (the leading
    dimensions one index at a time, the next one ``rows`` at a time, the others whole), so
    every chunk is a contiguous range of point indices and one zarr chunk.

    Parameters
    ----------
    sample
        the scan's sample.
    points_per_chunk
        the points of a work chunk (a grid rounds it to whole rows).
    """

    sample: AbstractSample
    points_per_chunk: int

    @property
    def dims(self) -> tuple[str, ...]:
        return self.sample.names if isinstance(self.sample, Grid) else ("point",)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.sample.grid_shape

    @property
    def chunk_shape(self) -> tuple[int, ...]:
        shape, per = self.shape, self.points_per_chunk
        k = next(k for k in range(len(shape) + 1) if math.prod(shape[k:]) <= per)
        if k == 0:
            return shape
        rows = max(1, min(shape[k - 1], per // math.prod(shape[k:])))
        return (1,) * (k - 1) + (rows,) + shape[k:]

    @property
    def counts(self) -> tuple[int, ...]:
        return tuple(math.ceil(s / c) for s, c in zip(self.shape, self.chunk_shape))

    @property
    def n_chunks(self) -> int:
        return math.prod(self.counts)

    def region(self, c: int) -> dict[str, slice]:
        block = np.unravel_index(c, self.counts)
        return {
            d: slice(int(b) * n, min((int(b) + 1) * n, s))
            for d, b, n, s in zip(self.dims, block, self.chunk_shape, self.shape)
        }

    def block_shape(self, c: int) -> tuple[int, ...]:
        return tuple(r.stop - r.start for r in self.region(c).values())

    def point_range(self, c: int) -> tuple[int, int]:
        """The chunk's points: indices start..stop-1 (C order over the grid)."""
        first = np.ravel_multi_index([r.start for r in self.region(c).values()], self.shape)
        return int(first), int(first) + math.prod(self.block_shape(c))


def checksum(fingerprint_: str, c: int, block: dict[str, np.ndarray]) -> int:
    """A 63-bit hash of chunk c's data (every output in name order, as stored)."""
    h = hashlib.blake2b(f"{fingerprint_}:{c}".encode(), digest_size=8)
    for name in sorted(block):
        a = np.ascontiguousarray(block[name])
        h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return int.from_bytes(h.digest(), "little") >> 1


def claim(path: Path, definition: dict) -> tuple[dict, bool]:
    """Create the store's claim, or check that the one there describes the same scan;
    returns the claim (definition, fingerprint, versions, created) and whether this call
    created it."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    fp = fingerprint(definition)
    meta: dict[str, Any] = {
        "format": STORE_FORMAT,
        "fingerprint": fp,
        "store_id": uuid.uuid4().hex,  # this store, apart from any other of the same scan
        "definition": definition,
        "versions": versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    created = create_exclusive(path / CLAIM, json.dumps(meta, indent=1).encode())
    if not created:
        meta = read_claim(path)
        if meta["fingerprint"] != fp:
            theirs = meta["definition"]
            changed = sorted(
                k
                for k in set(definition) | set(theirs)
                if theirs.get(k) != json.loads(json.dumps(definition.get(k)))
            )
            raise ValueError(
                f"store {path} holds another scan (differs in {changed}): use "
                "another folder or remove it"
            )
    return meta, created


def read_claim(path: Path) -> dict:
    """The claim of a store; a ValueError naming the file when it is missing or damaged."""
    f = Path(path) / CLAIM
    if not f.exists():
        old = (Path(path) / "metadata.json").exists()
        raise ValueError(
            f"{path} is not a scan store (no {CLAIM})"
            + (
                "; it is a store of an earlier format (.npz chunks): rerun the scan into a new folder"
                if old
                else ""
            )
        )
    try:
        meta = json.loads(f.read_text())
        meta["definition"]["sample"], meta["definition"]["points_per_chunk"], meta["fingerprint"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(
            f"{f} is damaged ({type(e).__name__}: {e}); the store cannot be "
            "read: remove the folder and rerun the scan"
        ) from None
    if fingerprint(meta["definition"]) != meta["fingerprint"]:
        raise ValueError(
            f"{f} is damaged (its definition does not match its fingerprint: edited?); "
            "remove the folder and rerun the scan"
        )
    return meta


def store_id(meta: dict) -> str:
    """The identity of one store (a claim of an earlier version: its creation time)."""
    return meta.get("store_id", meta["created"])


def check_claimed(path: Path, fingerprint_: str, store_id_: str) -> None:
    """A ValueError unless ``path`` holds the store of this claim: what a worker checks
    before it writes, so that it never writes into another store that happens to sit at
    the path it was given (another folder of the same name on its machine)."""
    try:
        meta = read_claim(path)
    except ValueError as e:
        raise ValueError(f"the worker cannot open the scan's store: {e}") from None
    if meta["fingerprint"] != fingerprint_ or store_id(meta) != store_id_:
        raise ValueError(
            f"{path} on the worker is not the store the client claimed (another scan or "
            "another copy): give every worker the same filesystem path to the store"
        )


def layout_of(meta: dict) -> Layout:
    d = meta["definition"]
    s = d["sample"]
    return Layout(AbstractSample.from_dict(s), d["points_per_chunk"])


def create_store(path: Path, meta: dict, N: int, mode: Literal["w", "w-"] = "w-") -> None:
    """The empty store (metadata, coordinates, fill values; no data chunks), then the ready
    marker. Called by the process that created the claim; the others wait for the marker
    (``wait_ready``)."""
    import dask.array as da
    import xarray as xr

    layout = layout_of(meta)
    dims, shape, chunks = layout.dims, layout.shape, layout.chunk_shape
    data, encoding = {}, {}
    tangents = TangentOutputs(**meta["definition"].get("tangents", {}))
    extra_coords = {}
    for name, (dtype, fill, attrs, trailing) in output_spec(
        N, meta["definition"]["labels"], tangents, layout.sample.names
    ).items():
        d, sh, ch = dims, shape, chunks
        if trailing is not None:  # a dimension of its own after the points', one chunk
            dim, values = trailing
            d, sh, ch = dims + (dim,), shape + (len(values),), chunks + (len(values),)
            # stored as indices, the names in an attribute (zarr format 3 has no string
            # type in its specification yet); open_scan puts the names back
            extra_coords[dim] = (
                dim,
                np.arange(len(values)),
                {"names": " ".join(map(str, values)), "long_name": f"{dim} index", "units": "1"},
            )
        data[name] = (d, da.full(sh, fill, dtype=dtype, chunks=ch), attrs)
        encoding[name] = {"chunks": ch, "fill_value": fill}
    sample = layout.sample
    if isinstance(sample, Grid):
        coords = {n: (n, ax, coordinate_attrs(n)) for n, ax in zip(sample.names, sample.axes())}
    else:
        pts = sample.points(0, sample.n_points)
        coords = {n: ("point", pts[:, j], coordinate_attrs(n)) for j, n in enumerate(sample.names)}
        coords["point"] = (
            "point",
            np.arange(sample.n_points),
            {"long_name": "index of the point in the sample", "units": "1"},
        )
    coords.update(extra_coords)
    attrs = {
        "mlvjax_fingerprint": meta["fingerprint"],
        "mlvjax_format": STORE_FORMAT,
        "labels": meta["definition"]["labels"],
        "definition": json.dumps(meta["definition"]),
        "versions": json.dumps(meta["versions"]),
        "created": meta["created"],
        "variables": list(data),
    }
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    ds.to_zarr(
        Path(path) / ZARR,
        mode=mode,
        compute=False,
        zarr_format=3,
        consolidated=False,
        encoding=encoding,
    )
    n = layout.n_chunks
    per_chunk = xr.Dataset(
        {
            "done": ("chunk", da.zeros(n, dtype=bool, chunks=1)),
            "checksum": ("chunk", da.full(n, -1, dtype=np.int64, chunks=1)),
            "seconds": ("chunk", da.full(n, np.nan, dtype=np.float64, chunks=1)),
        }
    )
    per_chunk.to_zarr(
        Path(path) / ZARR,
        group=CHUNKS_GROUP,
        mode="a",
        compute=False,
        zarr_format=3,
        consolidated=False,
        encoding={k: {"chunks": (1,)} for k in per_chunk},
    )
    write_atomic(Path(path) / READY, lambda f: f.write(meta["fingerprint"].encode()))


def _made(path: Path, meta: dict) -> bool:
    """Whether the store's arrays were all made for this claim (the marker is written
    after them): the main group of this fingerprint and every per-chunk array exist."""
    import zarr

    try:
        group = zarr.open_group(str(Path(path) / ZARR), mode="r")
        chunks = group[CHUNKS_GROUP]
        return (
            group.attrs.get("mlvjax_fingerprint") == meta["fingerprint"]
            and isinstance(chunks, zarr.Group)
            and all(k in chunks for k in ("done", "checksum", "seconds"))
        )
    except Exception:  # noqa: BLE001  (absent, partial or unreadable: not made)
        return False


def wait_ready(path: Path, meta: dict, N: int) -> None:
    """Wait until the store's creator has made the empty store. A store whose arrays are
    all there gets its lost marker back (its chunks are kept); one still without them after
    two minutes is taken to have lost its creator, and is made here."""
    deadline = time.monotonic() + _READY_WAIT_S
    while not (Path(path) / READY).exists():
        if _made(path, meta):
            write_atomic(Path(path) / READY, lambda f: f.write(meta["fingerprint"].encode()))
            return
        if time.monotonic() > deadline:  # nothing was written without the arrays
            create_store(path, meta, N, mode="w")
            return
        time.sleep(0.1)


def write_chunk(
    path: Path,
    layout: Layout,
    fingerprint_: str,
    c: int,
    outputs: dict[str, np.ndarray],
    seconds: float,
) -> None:
    """Write chunk c's outputs (flat over its points) into its region, then its checksum
    and time, then its done flag."""
    import xarray as xr

    shape = layout.block_shape(c)
    block = {k: np.asarray(v).reshape(shape + np.shape(v)[1:]) for k, v in outputs.items()}
    dims = layout.dims
    region = layout.region(c)
    xr.Dataset(
        {
            k: (dims + ((TRAILING_DIMS[k],) if k in TRAILING_DIMS else ()), v)
            for k, v in block.items()
        }
    ).to_zarr(Path(path) / ZARR, region=region, mode="r+", consolidated=False)
    one = {"chunk": slice(c, c + 1)}
    xr.Dataset(
        {
            "checksum": ("chunk", [checksum(fingerprint_, c, block)]),
            "seconds": ("chunk", [float(seconds)]),
        }
    ).to_zarr(Path(path) / ZARR, group=CHUNKS_GROUP, region=one, mode="r+", consolidated=False)
    xr.Dataset({"done": ("chunk", [True])}).to_zarr(
        Path(path) / ZARR, group=CHUNKS_GROUP, region=one, mode="r+", consolidated=False
    )


@dataclass
class StoreStatus:
    """What a store holds: ``sound`` (done chunks that passed the checks), ``damaged``
    ({chunk: why}) and ``missing`` (not done) chunk numbers."""

    sound: list[int]
    damaged: dict[int, str]
    missing: list[int]


def _check_layout(path: Path, ds, meta: dict, layout: Layout) -> None:
    """The coordinates and the variables' types are those the definition implies (the
    chunks' checksums cover their data only): an edited axis or dtype is named."""
    definition = meta["definition"]
    sample = layout.sample
    expected = (
        dict(zip(sample.names, sample.axes()))
        if isinstance(sample, Grid)
        else dict(zip(sample.names, sample.points(0, sample.n_points).T))
    )
    for name, values in expected.items():
        if name not in ds.coords or not np.array_equal(np.asarray(ds[name].values), values):
            raise ValueError(
                f"the coordinate {name!r} of {path} is not the scan's (edited?): "
                "remove the folder and rerun the scan"
            )
    tangents = TangentOutputs(**definition.get("tangents", {}))
    spec = output_spec(len(definition["y0"]) - 2, definition["labels"], tangents, sample.names)
    for name, (dtype, *_rest) in spec.items():
        if name not in ds.data_vars or ds[name].dtype != np.dtype(dtype):
            found = ds[name].dtype if name in ds.data_vars else "missing"
            raise ValueError(
                f"the variable {name!r} of {path} is {found}, not {np.dtype(dtype)}: the "
                "store's metadata was changed; remove the folder and rerun the scan"
            )


def check_store(path: Path, meta: dict) -> StoreStatus:
    """Read every done chunk back and check its points and checksum."""
    import xarray as xr

    layout = layout_of(meta)
    try:  # read here, without dask: never through a distributed client that may be set
        ds = xr.open_zarr(Path(path) / ZARR, consolidated=False, chunks=None)
        per = xr.open_zarr(
            Path(path) / ZARR, group=CHUNKS_GROUP, consolidated=False, chunks=None
        ).load()
    except Exception as e:  # noqa: BLE001 - zarr raises many kinds for damaged metadata
        raise ValueError(
            f"the zarr store {path} cannot be opened ({type(e).__name__}: {e}); "
            "remove the folder and rerun the scan"
        ) from None
    if ds.attrs.get("mlvjax_fingerprint") != meta["fingerprint"]:
        raise ValueError(f"the zarr store in {path} belongs to another scan than its {CLAIM}")
    _check_layout(path, ds, meta, layout)
    done = np.asarray(per["done"].values)
    sums = np.asarray(per["checksum"].values)
    names = list(ds.data_vars)
    sound, damaged, missing = [], {}, []
    for c in range(layout.n_chunks):
        if not done[c]:
            missing.append(c)
            continue
        start, stop = layout.point_range(c)
        try:
            block = {str(k): np.asarray(ds[k].isel(layout.region(c)).values) for k in names}
        except Exception as e:  # noqa: BLE001 - a truncated chunk file fails to decode
            damaged[c] = f"unreadable ({type(e).__name__}: {e})"
            continue
        index = block["point_index"].reshape(-1)
        if not np.array_equal(index, np.arange(start, stop)):
            damaged[c] = f"holds other points than chunk {c}"
        elif checksum(meta["fingerprint"], c, block) != int(sums[c]):
            damaged[c] = "its data does not match its checksum (copied from another store?)"
        else:
            sound.append(c)
    return StoreStatus(sound=sound, damaged=damaged, missing=missing)


def open_scan(path, *, check: bool = True):
    """A scan's store as an ``xarray.Dataset`` (lazy, dask-backed), complete or not.

    Dimensions: a grid's named coordinates, or ``point`` for a sample (each sampled
    coordinate a variable over it). Variables: ``output_spec`` (see ``mlvjax.scan``); chunks not
    finished (no done flag: not yet computed, or a run killed before it flagged them) read as
    the fill values (NaN, -1), so the data shown are the ``chunks_done`` counted.
    The dataset's attributes: the definition, fingerprint, versions and labels as stored,
    and ``complete`` / ``chunks_done`` / ``chunks_total`` as of this call.

    Parameters
    ----------
    path
        the store's folder.
    check
        read every done chunk back and raise a ValueError naming the damaged ones (a
        rerun of the scan recomputes them).

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    path = Path(path)
    meta = read_claim(path)
    if not (path / READY).exists():
        raise ValueError(f"the store {path} is still being created (no {READY} yet)")
    if check:
        status = check_store(path, meta)
        if status.damaged:
            (c, why), more = next(iter(status.damaged.items())), len(status.damaged) - 1
            raise ValueError(
                f"{len(status.damaged)} chunk(s) of {path} cannot be used: chunk {c} "
                f"{why}"
                + (f" (and {more} more)" if more else "")
                + "; rerun the scan to recompute them"
            )
        usable: Any = status.sound
    else:
        per = xr.open_zarr(path / ZARR, group=CHUNKS_GROUP, consolidated=False, chunks=None)
        usable = np.flatnonzero(per["done"].values)
    layout = layout_of(meta)
    ds = xr.open_zarr(path / ZARR, consolidated=False)
    ds = ds[list(ds.attrs.get("variables", ds.data_vars))]  # in the order of output_spec
    if len(usable) < layout.n_chunks:
        ds = _fill_unfinished(ds, layout, usable)
    for dim in set(TRAILING_DIMS.values()) & set(ds.dims):  # the names of their entries
        attrs = dict(ds[dim].attrs)
        names = attrs.pop("names").split()
        ds = ds.assign_coords({dim: (dim, [int(x) if x.isdigit() else x for x in names], attrs)})
    n_chunks, n_done = layout.n_chunks, len(usable)
    ds.attrs.update(complete=n_done == n_chunks, chunks_done=n_done, chunks_total=n_chunks)
    return ds


def _fill_unfinished(ds, layout: Layout, usable):
    """The dataset with every chunk not in ``usable`` read as the fill values: a run killed
    between a chunk's data and its done flag leaves data that no count includes (and a
    rerun recomputes), which must not show as results."""
    import dask.array as da
    import xarray as xr

    done = np.zeros(layout.shape, bool)
    for c in usable:
        done[tuple(layout.region(c).values())] = True
    keep = xr.DataArray(da.from_array(done, chunks=layout.chunk_shape), dims=layout.dims)
    return ds.assign({k: v.where(keep, v.encoding["fill_value"]) for k, v in ds.data_vars.items()})


def chunk_seconds(path) -> np.ndarray:
    """The solve time of each chunk of a scan.

    Parameters
    ----------
    path
        the store's folder.

    Returns
    -------
    numpy.ndarray
        seconds per chunk (NaN for the chunks not finished).
    """
    import xarray as xr

    return np.asarray(
        xr.open_zarr(Path(path) / ZARR, group=CHUNKS_GROUP, consolidated=False, chunks=None)[
            "seconds"
        ].values
    )


def fate_counts(ds) -> dict[str, int]:
    """How many points of a scan ended in each fate (chunks not yet computed left out).

    Parameters
    ----------
    ds
        a scan's dataset (``open_scan``).

    Returns
    -------
    dict[str, int]
        the count of each fate label.
    """
    fate = np.asarray(ds["fate"].values).reshape(-1)
    codes, n = np.unique(fate[fate >= 0], return_counts=True)
    labels = list(ds.attrs["labels"])
    return {labels[int(c)]: int(k) for c, k in zip(codes, n)}
