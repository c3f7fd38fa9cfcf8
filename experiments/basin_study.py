"""Basin study for N = 2: the Fig. 9 vehicle with k = sin t over two planes.

1. Initial states: (v1(0), omega(0)) in [-5, 5] x [-3, 3] with phi(0) = (0.5, 0.5), a
   512 x 512 grid to T = 100: fates, U-turns of each platform, jackknifes, v1(T), entry time
   into the asymptotic regime; the wall time of the scan.
2. Parameters: (c1, c2) in [0.5, 1.5]^2, 128 x 128 to T = 100, started backwards
   (v1 = -2, omega = 0.5, phi = (0.5, 0.5)), so that the vehicle must turn around.
3. Inertial motion (k = 0): (phi1(0), phi2(0)) in [-pi, pi]^2 from v1 = 1, omega = 0,
   128 x 128 to T = 300: which fixed point each reaches.

Each scan is a resumable store under --out (rerun to continue an interrupted one).

    python experiments/basin_study.py [--n 512] [--out out/basin_study]
"""

import argparse
import json
import math
import time
from pathlib import Path

import mlvjax
from mlvjax.app.plotting import plot_basin, plot_scan_histograms
from mlvjax.model.presets import fig9_rotor, fig9_vehicle
from mlvjax.scan import Sample, scan


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=512, help="grid points per axis of study 1")
    p.add_argument("--n-params", type=int, default=128, help="grid points per axis of 2 and 3")
    p.add_argument("--out", default="out/basin_study")
    args = p.parse_args(argv)
    out = Path(args.out)
    vehicle, rotor = fig9_vehicle(), fig9_rotor()
    studies = {
        "initial_states": (rotor, [1.0, 0.0, 0.5, 0.5], 100.0,
                           Sample(names=("v1", "omega"), kind="grid", lo=(-5.0, -3.0), hi=(5.0, 3.0),
                                  shape=(args.n, args.n))),
        "trailer_lengths": (rotor, [-2.0, 0.5, 0.5, 0.5], 100.0,
                            Sample(names=("vehicle.c[0]", "vehicle.c[1]"), kind="grid", lo=(0.5, 0.5),
                                   hi=(1.5, 1.5), shape=(args.n_params, args.n_params))),
        "inertial": (mlvjax.ZeroRotor(), [1.0, 0.0, 0.0, 0.0], 300.0,
                     Sample(names=("phi1", "phi2"), kind="grid", lo=(-math.pi, -math.pi),
                            hi=(math.pi, math.pi), shape=(args.n_params, args.n_params))),
    }
    report = {}
    for name, (r, y0, T, sample) in studies.items():
        start = time.perf_counter()
        res = scan(vehicle, r, y0, T, sample, out / name)
        wall = time.perf_counter() - start
        o = res.outputs
        report[name] = {
            "points": sample.n_points, "T": T, "wall_s_this_run": wall,
            "solve_s": float(o["seconds"].sum()),
            "points_per_s": sample.n_points / float(o["seconds"].sum()),
            "fates": res.counts(), "failed": int((o["result"] != 0).sum()),
            "u_turns_max": o["u_turns"].max(axis=0).tolist(),
            "u_turns_mean": o["u_turns"].mean(axis=0).tolist(),
            "jackknife_fraction": float(o["jackknife"].mean()),
            "v1_final_range": [float(o["v1_final"].min()), float(o["v1_final"].max())],
        }
        print(name, json.dumps(report[name]))
        plot_basin(res, out / f"{name}.png")
        plot_scan_histograms(res, out / f"{name}_histograms.png")
    (out / "basin_study.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out}/*.png and {out / 'basin_study.json'}")


if __name__ == "__main__":
    main()
