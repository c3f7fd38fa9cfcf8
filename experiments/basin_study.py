"""Basin study for N = 2: the Fig. 7 vehicle with k = sin t over two planes.

1. Initial states: (v1(0), omega(0)) in [-5, 5] x [-3, 3] with phi(0) = (0.5, 0.5), a
   512 x 512 grid to T = 100: fates, U-turns of each platform, jackknifes, v1(T), entry time
   into the asymptotic regime; the wall time of the scan.
2. Parameters: (c1, c2) in [0.5, 1.5]^2, 128 x 128 to T = 100, started backwards
   (v1 = -2, omega = 0.5, phi = (0.5, 0.5)), so that the vehicle must turn around.
3. Inertial motion (k = 0): (phi1(0), phi2(0)) in [-pi, pi]^2 from v1 = 1, omega = 0,
   128 x 128 to T = 300: which fixed point each reaches.

Each scan is a resumable store under --out (rerun to continue an interrupted one), opened
by ``mlvjax.scan.open_scan(out / name)`` as an xarray Dataset; --workers K runs the chunks on
a Dask LocalCluster of K processes.

    python experiments/basin_study.py [--n 512] [--out out/basin_study] [--workers 2]
"""

import argparse
import json
import math
import time
from pathlib import Path

import mlvjax
from mlvjax.app.plotting import plot_basin, plot_scan_histograms
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
from mlvjax.scan import Grid, chunk_seconds, fate_counts, scan


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=512, help="grid points per axis of study 1")
    p.add_argument("--n-params", type=int, default=128, help="grid points per axis of 2 and 3")
    p.add_argument("--out", default="out/basin_study")
    p.add_argument("--workers", type=int, help="a Dask LocalCluster of this many processes")
    args = p.parse_args(argv)
    client = mlvjax.scan.local_client(args.workers) if args.workers else None
    out = Path(args.out)
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    studies = {
        "initial_states": (
            rotor,
            [1.0, 0.0, 0.5, 0.5],
            100.0,
            Grid(
                names=("v1", "omega"),
                lo=(-5.0, -3.0),
                hi=(5.0, 3.0),
                shape=(args.n, args.n),
            ),
        ),
        "trailer_lengths": (
            rotor,
            [-2.0, 0.5, 0.5, 0.5],
            100.0,
            Grid(
                names=("vehicle.c[0]", "vehicle.c[1]"),
                lo=(0.5, 0.5),
                hi=(1.5, 1.5),
                shape=(args.n_params, args.n_params),
            ),
        ),
        "inertial": (
            mlvjax.ZeroRotor(),
            [1.0, 0.0, 0.0, 0.0],
            300.0,
            Grid(
                names=("phi1", "phi2"),
                lo=(-math.pi, -math.pi),
                hi=(math.pi, math.pi),
                shape=(args.n_params, args.n_params),
            ),
        ),
    }
    report = {}
    for name, (r, y0, T, sample) in studies.items():
        start = time.perf_counter()
        ds = scan(vehicle, r, y0, T, sample, out / name, client=client).load()
        wall = time.perf_counter() - start
        solve_s = float(chunk_seconds(out / name).sum())
        u_turns = [k for k in ds.data_vars if k.startswith("u_turns_")]
        report[name] = {
            "points": sample.n_points,
            "T": T,
            "wall_s_this_run": wall,
            "solve_s": solve_s,
            "points_per_s": sample.n_points / solve_s,
            "fates": fate_counts(ds),
            "failed": int((ds.result != 0).sum()),
            "u_turns_max": {k: int(ds[k].max()) for k in u_turns},
            "u_turns_mean": {k: float(ds[k].mean()) for k in u_turns},
            "jackknife_fraction": float((ds.jackknife == 1).sum() / (ds.jackknife >= 0).sum()),
            "v1_final_range": [float(ds.v1_final.min()), float(ds.v1_final.max())],
        }
        print(name, json.dumps(report[name]))
        plot_basin(ds, out / f"{name}.png")
        plot_scan_histograms(ds, out / f"{name}_histograms.png")
    if client is not None:
        client.close()
    (out / "basin_study.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out}/*.png and {out / 'basin_study.json'}")


if __name__ == "__main__":
    main()
