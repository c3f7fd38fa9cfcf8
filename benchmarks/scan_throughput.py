"""Scan benchmarks: the store's overhead, Dask workers, memory (ratios in one run).

The standard batch as a scan: the Fig. 7 vehicle, k = sin t, random (v1, omega, phi1, phi2)
in [0.5, 10] x [-1, 1]^3, t in [0, 200], rtol 1e-8, atol 1e-10, the default classifier
(201 saves a trajectory, every output computed, each chunk written to the zarr store).

(1) overhead: points/s of ``scan`` (in this process) against a bare ``simulate`` of the same
    points, chunk by chunk with the same saves, each compiled first: target <= 1.15x slower;
(2) workers: a LocalCluster of 1 worker against one of 2 (one core and one JAX device
    each), every worker compiled first: target >= 1.8x;
(3) memory: peak RSS of a scan in a fresh process against the number of points (flat).

    pip install -e '.[bench]' && python benchmarks/scan_throughput.py [--n 100000]
        [--n-workers 20000] [--memory 10000 100000 1000000]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = r"""
import json, resource, sys, time
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
from mlvjax.scan import Random, scan
n, store = int(sys.argv[1]), sys.argv[2]
s = Random(names=("v1", "omega", "phi1", "phi2"), lo=(0.5, -1, -1, -1),
           hi=(10, 1, 1, 1), n=n, seed=0)
t = time.perf_counter()
scan(fig7_vehicle(), fig7_rotor(), [1.0, 0.0, 0.0, 0.0], 200.0, s, store, progress=False)
print(json.dumps({"n": n, "wall_s": time.perf_counter() - t,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _sample(n):
    from mlvjax.scan import Random

    return Random(
        names=("v1", "omega", "phi1", "phi2"),
        lo=(0.5, -1, -1, -1),
        hi=(10, 1, 1, 1),
        n=n,
        seed=0,
    )


def _problem():
    from mlvjax.model.presets import fig7_rotor, fig7_vehicle

    return fig7_vehicle(), fig7_rotor(), np.array([1.0, 0.0, 0.0, 0.0]), 200.0


def overhead(n: int, tmp: Path) -> None:
    import jax

    import mlvjax
    from mlvjax.scan import Classifier, apply_points, auto_points_per_chunk, scan

    vehicle, rotor, y0, T = _problem()
    sample = _sample(n)
    per = auto_points_per_chunk(n, Classifier().n_save, 4, len(jax.devices()))
    saveat = np.linspace(0.0, T, Classifier().n_save)

    def bare(points):
        veh, rot, y = apply_points(sample.names, points, vehicle, rotor, y0)
        return np.asarray(mlvjax.simulate(veh, rot, y, T, saveat=saveat).ys)

    bare(sample.points(0, per))  # compile
    scan(vehicle, rotor, y0, T, _sample(per), tmp / "warm", points_per_chunk=per, progress=False)
    t = time.perf_counter()
    for start in range(0, n, per):
        points = sample.points(start, min(start + per, n))
        bare(np.concatenate([points, np.repeat(points[-1:], per - len(points), 0)]))
    t_bare = time.perf_counter() - t
    t = time.perf_counter()
    scan(vehicle, rotor, y0, T, sample, tmp / "scan", points_per_chunk=per, progress=False)
    t_scan = time.perf_counter() - t
    ratio = t_scan / t_bare
    print(
        f"(1) {n} points, chunks of {per}: bare simulate {n / t_bare:.0f} pt/s, scan "
        f"{n / t_scan:.0f} pt/s: scan/bare time {ratio:.3f} (target <= 1.15: "
        f"{'met' if ratio <= 1.15 else 'MISSED'})",
        flush=True,
    )


def _warm(task):
    """Compile a worker: one chunk of the same shape (its own store)."""

    from mlvjax.scan._scan import scan

    scan(
        task[0],
        task[1],
        task[2],
        task[3],
        _sample(1024),
        task[4] + f"-{os.getpid()}",
        points_per_chunk=1024,
        progress=False,
    )
    return os.getpid()


def workers(n: int, tmp: Path) -> None:
    from mlvjax.scan import local_client, scan

    vehicle, rotor, y0, T = _problem()
    times = {}
    for k in (1, 2):
        with local_client(k, cores=k) as client:
            client.run(_warm, (vehicle, rotor, y0, T, str(tmp / f"warm{k}")))
            t = time.perf_counter()
            scan(
                vehicle,
                rotor,
                y0,
                T,
                _sample(n),
                tmp / f"workers{k}",
                points_per_chunk=1024,
                client=client,
                progress=False,
            )
            times[k] = time.perf_counter() - t
        print(f"(2) {k} worker(s), one core each: {n / times[k]:.0f} pt/s", flush=True)
    ratio = times[1] / times[2]
    print(
        f"(2) 2 workers / 1 worker: {ratio:.2f}x (target >= 1.8: "
        f"{'met' if ratio >= 1.8 else 'MISSED'})",
        flush=True,
    )


def memory(ns: list[int], tmp: Path) -> None:
    rows = []
    for n in ns:
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(n), str(tmp / f"mem{n}")],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(r)
        print(
            f"(3) {n:8d} points: {r['wall_s']:7.1f} s, {n / r['wall_s']:6.0f} pt/s (with "
            f"compilation), peak RSS {r['rss_mb']:.0f} MB",
            flush=True,
        )
    print(
        f"(3) peak RSS {rows[-1]['rss_mb'] / rows[0]['rss_mb']:.2f}x from {ns[0]} to {ns[-1]} "
        "points (target: flat)"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100_000, help="points of (1)")
    p.add_argument("--n-workers", type=int, default=20_000, help="points of (2)")
    p.add_argument(
        "--memory",
        type=int,
        nargs="+",
        default=[10_000, 100_000],
        help="points of (3), each in a fresh process",
    )
    p.add_argument("--only", nargs="+", choices=["1", "2", "3"])
    args = p.parse_args(argv)
    import dask
    import jax
    import zarr

    import mlvjax

    print(
        f"mlvjax {mlvjax.__version__}, jax {jax.__version__}, zarr {zarr.__version__}, dask "
        f"{dask.__version__}; {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
        f"devices {jax.devices()}"
    )
    only = set(args.only or "123")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "1" in only:
            overhead(args.n, tmp)
        if "2" in only:
            workers(args.n_workers, tmp)
        if "3" in only:
            memory(args.memory, tmp)


if __name__ == "__main__":
    main()
