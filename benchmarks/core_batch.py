"""Core benchmark: a batch of the Fig. 7 vehicle against a numba Dormand-Prince loop.

N = 2, the Fig. 7 vehicle (eq. param), k = sin t, 4096 random initial conditions
(v1 in [0.5, 10], omega in [-1, 1], phi in [-1, 1]^2), t in [0, 200], rtol 1e-8, atol 1e-10,
final state only. Prints trajectories per second after compilation, the compile time, the
ratio against the numba-parallel baseline run in the same process, and the accuracy of every
result against a tight-tolerance reference (rtol 1e-12) on a subset.

    pip install -e '.[bench]' && python benchmarks/core_batch.py [--n 4096] [--repeat 3]
"""

import argparse
import os
import platform
import sys
import time

import diffrax
import jax
import numpy as np

import mlvjax
from mlvjax.model.presets import fig7_rotor, fig7_vehicle

sys.path.insert(0, os.path.dirname(__file__))
import numba_baseline  # noqa: E402


def initial_conditions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(0.5, 10, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, 2))]
    )


def best_of(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def interleaved(fns: dict, rounds: int) -> dict:
    """{name: (best time, last output)} of callables timed in turn, round after round: a
    slow spell of a noisy machine then falls on all of them alike instead of on one, and
    the ratios between them, which the benchmarks report, hold."""
    times: dict = {name: [] for name in fns}
    outs: dict = {}
    for _ in range(rounds):
        for name, fn in fns.items():
            t = time.perf_counter()
            outs[name] = fn()
            times[name].append(time.perf_counter() - t)
    return {name: (min(times[name]), outs[name]) for name in fns}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=4096, help="number of trajectories")
    p.add_argument("--t1", type=float, default=200.0)
    p.add_argument("--repeat", type=int, default=3, help="timed repeats (best is reported)")
    p.add_argument(
        "--n-ref", type=int, default=64, help="trajectories checked against the reference"
    )
    args = p.parse_args(argv)

    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    y0 = initial_conditions(args.n)
    rtol, atol = 1e-8, 1e-10
    print(
        f"jax {jax.__version__}, diffrax {diffrax.__version__}, devices {jax.devices()}, "
        f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}"
    )
    print(f"N = 2, batch {args.n}, t1 = {args.t1}, rtol {rtol}, atol {atol}")

    # Reference: a tight solve of a subset (diffrax Dopri8, rtol 1e-12).
    ref = np.asarray(
        mlvjax.simulate(
            vehicle,
            rotor,
            y0[: args.n_ref],
            args.t1,
            settings=mlvjax.SolverSettings(rtol=1e-12, atol=1e-14, solver=diffrax.Dopri8()),
        ).ys[:, -1]
    )

    def err(y):
        return float(np.max(np.abs(y[: args.n_ref] - ref) / (1e-10 + np.abs(ref))))

    rows = []
    # numba: compile on a tiny batch, then time.
    numba_baseline.solve(vehicle, rotor, y0[:4], 1.0, rtol=rtol, atol=atol)
    t_nb, (y_nb, steps_nb, ok_nb) = best_of(
        lambda: numba_baseline.solve(vehicle, rotor, y0, args.t1, rtol=rtol, atol=atol),
        args.repeat,
    )
    rows.append(("numba DP5(4), prange", t_nb, float(np.mean(steps_nb)), err(y_nb), 0.0))

    for name, solver in (("mlvjax Dopri5", diffrax.Dopri5()), ("mlvjax Tsit5", diffrax.Tsit5())):

        def run():
            sol = mlvjax.simulate(
                vehicle,
                rotor,
                y0,
                args.t1,
                settings=mlvjax.SolverSettings(rtol=rtol, atol=atol, solver=solver),
            )
            return jax.block_until_ready(sol)

        t = time.perf_counter()
        run()
        t_first = time.perf_counter() - t
        t_run, sol = best_of(run, args.repeat)
        assert bool(np.all(sol.success)), sol.failures()
        rows.append(
            (
                name,
                t_run,
                float(np.mean(sol.num_steps)),
                err(np.asarray(sol.ys[:, -1])),
                t_first - t_run,
            )
        )

    print(
        f"\n{'method':24s} {'traj/s':>10s} {'vs numba':>9s} {'steps':>8s} "
        f"{'max rel err':>12s} {'compile s':>10s}"
    )
    for name, t, steps, e, compile_s in rows:
        print(
            f"{name:24s} {args.n / t:10.0f} {t_nb / t:9.2f} {steps:8.0f} {e:12.2e} "
            f"{compile_s:10.2f}"
        )
    print(
        "\n'vs numba' is throughput relative to the numba baseline in this process "
        "(> 1 is faster); errors are against diffrax Dopri8 at rtol 1e-12."
    )


if __name__ == "__main__":
    main()
