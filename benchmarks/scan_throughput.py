"""Scan throughput and memory: mlvjax.scan at 1e4 and 1e5 points against the numba baseline.

The core benchmark's setup (Fig. 9 vehicle, k = sin t, t in [0, 200], rtol 1e-8, atol 1e-10)
as a scan over a random sample of (v1, omega, phi1, phi2) in [0.5, 10] x [-1, 1]^3, with
the default classifier (201 saves a trajectory, every output computed and each chunk
written to disk). Each scan runs in a fresh process (its peak RSS is the memory); the numba
Dormand-Prince loop (final state only) runs on a subset in this process. Prints points per
second, the ratio against numba, and peak memory against the number of points.

    pip install -e '.[bench]' && python benchmarks/scan_throughput.py [--n 10000 100000]
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

CHILD = r"""
import json, resource, sys, time
import mlvjax
from mlvjax.model.presets import fig9_rotor, fig9_vehicle
from mlvjax.scan import Sample, scan
n, store = int(sys.argv[1]), sys.argv[2]
s = Sample(names=("v1", "omega", "phi1", "phi2"), kind="random", lo=(0.5, -1, -1, -1),
           hi=(10, 1, 1, 1), n=n, seed=0)
t = time.perf_counter()
res = scan(fig9_vehicle(), fig9_rotor(), [1.0, 0.0, 0.0, 0.0], 200.0, s, store, progress=False)
wall = time.perf_counter() - t
print(json.dumps({"n": n, "wall_s": wall, "solve_s": float(res.outputs["seconds"].sum()),
                  "chunks": len(res.outputs["seconds"]), "failed": int((res.outputs["result"] != 0).sum()),
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, nargs="+", default=[10_000, 100_000])
    p.add_argument("--n-numba", type=int, default=16384)
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(__file__))
    import jax
    import numba_baseline

    from mlvjax.model.presets import fig9_rotor, fig9_vehicle

    print(f"jax {jax.__version__}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    rng = np.random.default_rng(1)
    y0 = np.column_stack([rng.uniform(0.5, 10, args.n_numba), rng.uniform(-1, 1, (args.n_numba, 3))])
    numba_baseline.solve(fig9_vehicle(), fig9_rotor(), y0[:4], 1.0)
    t = time.perf_counter()
    numba_baseline.solve(fig9_vehicle(), fig9_rotor(), y0, 200.0)
    numba_rate = args.n_numba / (time.perf_counter() - t)
    print(f"numba DP5(4) prange: {numba_rate:.0f} traj/s ({args.n_numba} trajectories)")
    print(f"{'points':>8s} {'wall s':>8s} {'pt/s (wall)':>12s} {'vs numba':>9s} {'pt/s (solve)':>13s} "
          f"{'chunks':>7s} {'peak RSS MB':>12s}")
    for n in args.n:
        with tempfile.TemporaryDirectory() as store:
            out = subprocess.run([sys.executable, "-c", CHILD, str(n), store], capture_output=True,
                                 text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rate = n / r["wall_s"]
        print(f"{n:8d} {r['wall_s']:8.1f} {rate:12.0f} {rate / numba_rate:9.2f} "
              f"{n / r['solve_s']:13.0f} {r['chunks']:7d} {r['rss_mb']:12.0f}")
    print("\nwall: the whole scan in its process (compilation, sampling, classification, disk "
          "writes included); solve: the chunks' simulate + classify time.")


if __name__ == "__main__":
    main()
