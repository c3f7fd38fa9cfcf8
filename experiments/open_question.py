"""The paper's open question, measured: is the stable node the only attractor on M_+^N?

For N = 2..8, 10 vehicles with random c_i in [0.3, 3] and 1000 random initial angles each
(10^4 per N), the flow on M_+ (eqInvariant) is followed to tau = 200; the table gives the
fraction that reach the stable node Sigma_+^(0..0) (within 1e-6) and the largest final
distance from it.  python experiments/open_question.py [--n-vehicles 10] [--n-angles 1000]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import mlvjax
from mlvjax import theory


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-vehicles", type=int, default=10)
    p.add_argument("--n-angles", type=int, default=1000)
    p.add_argument("--tau", type=float, default=200.0)
    p.add_argument("--out", default="out/open_question")
    args = p.parse_args(argv)
    rng = np.random.default_rng(2026)
    rows = []
    print(
        f"{'N':>3s} {'trajectories':>13s} {'at node':>9s} {'max distance':>13s} {'failed':>7s} {'s':>6s}"
    )
    for N in range(2, 9):
        n = args.n_vehicles
        c = rng.uniform(0.3, 3.0, (n, N))
        vehicles = mlvjax.Vehicle.from_reduced(
            b=np.full(n, 0.5), m=np.full(n, 3.0), J=np.ones(n), c=c
        )
        start = time.perf_counter()
        row = theory.attractor_search(vehicles, args.n_angles, tau_max=args.tau, seed=N)
        row["seconds"] = time.perf_counter() - start
        rows.append(row)
        print(
            f"{N:3d} {row['trajectories']:13d} {row['fraction_at_node']:9.4%} "
            f"{row['max_distance']:13.2e} {row['failed']:7d} {row['seconds']:6.1f}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "open_question.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
