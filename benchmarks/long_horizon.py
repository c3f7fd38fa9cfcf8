"""Long horizons: solver steps and wall time per rotor period against t1.

The Fig. 7 vehicle, k = sin t, v1(0) = 10, omega(0) = 1, phi(0) = 0.5, rtol 1e-8,
atol 1e-10, one trajectory (and a batch of 16 with v1(0) in [5, 15] up to --batch-max), for
explicit (Tsit5, Dopri5) and implicit (Kvaerno5) solvers at t1 = 1e2 .. 1e5 (1e6 with
--t-max 1e6). As v1
grows like t^(1/3), the relaxation rates b v1 / J and v1 / c_i grow with it: an explicit
solver's stability then bounds its step, an implicit one's only the rotor's period does.
Errors are of v1(t1) against Dopri8 at rtol 1e-12 (single trajectory).

    python benchmarks/long_horizon.py [--t-max 1e5] [--batch 16] [--batch-max 1e4]
"""

import argparse
import math
import time

import diffrax
import jax
import numpy as np

import mlvjax
from mlvjax.model.presets import fig7_initial, fig7_rotor, fig7_vehicle


def timed(fn):
    fn()  # compile
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    return time.perf_counter() - start, out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--t-max", type=float, default=1e5)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--batch-max", type=float, default=1e4, help="largest t1 for the batch")
    p.add_argument("--implicit-max", type=float, default=1e5, help="largest t1 for Kvaerno5")
    p.add_argument(
        "--ref-max",
        type=float,
        default=1e5,
        help="largest t1 with a Dopri8 rtol 1e-12 reference (it costs ~10x a solve)",
    )
    p.add_argument("--t-min", type=float, default=1e2)
    p.add_argument("--solvers", nargs="+", default=["Tsit5", "Dopri5", "Kvaerno5"])
    args = p.parse_args(argv)
    vehicle, rotor, y0 = fig7_vehicle(), fig7_rotor(), fig7_initial()
    P = 2 * math.pi
    batch = np.tile(y0, (args.batch, 1))
    batch[:, 0] = np.linspace(5, 15, args.batch)
    print(f"jax {jax.__version__}, diffrax {diffrax.__version__}, devices {len(jax.devices())}")
    print(
        f"{'solver':9s} {'t1':>7s} {'steps':>9s} {'steps/period':>12s} {'s/period (1)':>12s} "
        f"{'s/period (batch)':>16s} {'rel err v1':>10s}"
    )
    t1s = [
        10.0**k
        for k in range(int(round(math.log10(args.t_min))), int(round(math.log10(args.t_max))) + 1)
    ]
    solvers = {name: getattr(diffrax, name)() for name in args.solvers}
    for t1 in t1s:
        v_ref = np.nan
        if t1 <= args.ref_max:
            ref = mlvjax.simulate(
                vehicle,
                rotor,
                y0,
                t1,
                settings=mlvjax.SolverSettings(
                    solver=diffrax.Dopri8(), rtol=1e-12, atol=1e-14, max_steps=10**8
                ),
            )
            v_ref = float(ref.v1[-1])
        for name, solver in solvers.items():
            if name == "Kvaerno5" and t1 > args.implicit_max:
                continue
            settings = mlvjax.SolverSettings(solver=solver, rtol=1e-8, atol=1e-10, max_steps=10**8)
            wall, sol = timed(lambda: mlvjax.simulate(vehicle, rotor, y0, t1, settings=settings))
            periods = t1 / P
            per_b = "-"
            if t1 <= args.batch_max:
                wall_b, _ = timed(
                    lambda: mlvjax.simulate(vehicle, rotor, batch, t1, settings=settings)
                )
                per_b = f"{wall_b / periods:.2e}"
            print(
                f"{name:9s} {t1:7.0e} {int(sol.num_steps):9d} {int(sol.num_steps) / periods:12.1f} "
                f"{wall / periods:12.2e} {per_b:>16s} "
                f"{abs(float(sol.v1[-1]) - v_ref) / v_ref:10.1e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
