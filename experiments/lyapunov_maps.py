"""Lyapunov-exponent maps for N = 2 (the Fig. 7 vehicle), by scans with tangent outputs.

1. The rotor-driven vehicle over the rotor's amplitude A and period P of k = A sin(2 pi t / P)
   (A in [0.25, 2], P in [2, 12]), from v1 = 2, omega = 0, phi = (0.3, -0.3) to T = 100: the
   largest exponent and the sensitivity |d v1(T) / d y(0)|.
2. The inertial vehicle (k = 0) over the initial angles (phi1, phi2) on the torus (the n x n
   cell centres of [-pi, pi]^2) from
   v1 = 1, omega = 0, to T = 100: the largest exponent (the rate at which nearby motions meet
   or part on the way to the fixed point they reach) and the sensitivity.

Each map is a resumable scan store under --out (``mlvjax.scan.open_scan``).

    python experiments/lyapunov_maps.py [--n 64] [--out out/lyapunov_maps]
"""

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import mlvjax
from mlvjax.app.plotting import plot_basin
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
from mlvjax.scan import Grid, TangentOutputs, fate_counts, scan


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=64, help="grid points per axis")
    p.add_argument("--out", default="out/lyapunov_maps")
    args = p.parse_args(argv)
    out = Path(args.out)
    vehicle, n = fig7_vehicle(), args.n
    edge = math.pi * (1 - 1 / n)
    both = TangentOutputs(sensitivity=True, lyapunov=True, interval=1.0)
    studies = {
        "rotor_amplitude_period": (
            fig7_rotor(),
            [2.0, 0.0, 0.3, -0.3],
            both,
            Grid(
                names=("rotor.sin[0]", "rotor.period"),
                lo=(0.25, 2.0),
                hi=(2.0, 12.0),
                shape=(n, n),
            ),
        ),
        "inertial_angles": (
            mlvjax.ZeroRotor(),
            [1.0, 0.0, 0.0, 0.0],
            both,
            # cell centres of the torus: off the invariant lines phi_i = +-pi,
            # where a motion stays on the folded-back fixed points' manifold
            Grid(
                names=("phi1", "phi2"),
                lo=(-edge, -edge),
                hi=(edge, edge),
                shape=(n, n),
            ),
        ),
    }
    report = {}
    for name, (rotor, y0, tangents, sample) in studies.items():
        start = time.perf_counter()
        ds = scan(vehicle, rotor, y0, 100.0, sample, out / name, tangents=tangents).load()
        lam = ds.lyapunov.isel(exponent=0).values
        report[name] = {
            "points": sample.n_points,
            "wall_s": time.perf_counter() - start,
            "fates": fate_counts(ds),
            "failed": int((ds.result != 0).sum()),
            "largest_exponent_range": [float(np.nanmin(lam)), float(np.nanmax(lam))],
            "phase_volume_check_max_rel": float(
                np.nanmax(
                    np.abs(ds.lyapunov.sum("exponent").values / ds.divergence_mean.values - 1)
                )
            ),
        }
        print(name, json.dumps(report[name]), flush=True)
        plot_basin(ds, out / f"{name}.png")
    (out / "lyapunov_maps.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out}/*.png and {out / 'lyapunov_maps.json'}")


if __name__ == "__main__":
    main()
