"""Cost of sensitivities and Lyapunov spectra against the plain solve (ratios in one run).

The standard batch (N = 2, the Fig. 7 vehicle, k = sin t, random (v1, omega, phi1, phi2) in
[0.5, 10] x [-1, 1]^3, t in [0, 200], rtol 1e-8, atol 1e-10), each compiled first, then
timed (best of 2): the plain final-state solve (``simulate``), ``sensitivities`` (d y(T) /
d y(0), 4 tangents),
``parameter_sensitivities`` (d v1(T) / d every vehicle and rotor field and y(0), reverse mode),
``lyapunov_spectrum`` with every exponent, re-orthonormalised every 1 and every 2 time units
(every 4 would lose the fastest-shrinking direction of some trajectories: lambda_1 -
lambda_4 reaches 12 here), and with the largest only, every 4; the sensitivities and the
spectrum with the componentwise error control of the tangents too (``TangentControl``; the
default is normwise). Then as many random points of the same box as scans (``mlvjax.scan``:
the default classifier's 201 saves, classification and the zarr writes included, each in a
fresh store after a first scan of the same chunks has compiled it), without tangent
outputs, with the sensitivity d v1(T) / d y(0) (one reverse pass over the scan's own solve)
and with the Lyapunov spectrum (the plain scan, then the spectrum's solve without saves
along the way) (``TangentOutputs``). Targets: a sensitivity scan <= 3x, a
spectrum scan <= 6x the plain scan; the solves' ratios above for comparison.

    python benchmarks/tangent_cost.py [--n 2048] [--no-scans]
"""

import argparse
import os
import platform
import time

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2048, help="trajectories")
    p.add_argument("--t1", type=float, default=200.0)
    p.add_argument("--no-scans", action="store_true", help="the solves only")
    args = p.parse_args(argv)
    import jax

    import mlvjax
    from mlvjax.model.presets import fig7_rotor, fig7_vehicle
    from mlvjax.solve import TangentControl

    print(
        f"mlvjax {mlvjax.__version__}, jax {jax.__version__}; {os.cpu_count()} CPUs "
        f"({platform.processor() or platform.machine()}), devices {jax.devices()}"
    )
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    rng = np.random.default_rng(0)
    n, T = args.n, args.t1
    y0 = np.column_stack(
        [rng.uniform(0.5, 10, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, 2))]
    )
    cases = {
        "plain solve": lambda: np.asarray(mlvjax.simulate(vehicle, rotor, y0, T).ys),
        "sensitivities": lambda: mlvjax.sensitivities(vehicle, rotor, y0, T).jacobian,
        "parameter sens. (rev.)": lambda: (
            mlvjax.parameter_sensitivities(vehicle, rotor, y0, T).d_v1_d_y0
        ),
        "spectrum, interval 1": lambda: (
            mlvjax.lyapunov_spectrum(vehicle, rotor, y0, T, interval=1.0).exponents
        ),
        "spectrum, interval 2": lambda: (
            mlvjax.lyapunov_spectrum(vehicle, rotor, y0, T, interval=2.0).exponents
        ),
        "sensitivities, compon.": lambda: (
            mlvjax.sensitivities(
                vehicle, rotor, y0, T, control=TangentControl.COMPONENTWISE
            ).jacobian
        ),
        "spectrum, 1, compon.": lambda: (
            mlvjax.lyapunov_spectrum(
                vehicle, rotor, y0, T, interval=1.0, control=TangentControl.COMPONENTWISE
            ).exponents
        ),
        "largest, interval 4": lambda: (
            mlvjax.lyapunov_spectrum(vehicle, rotor, y0, T, interval=4.0, n_exponents=1).exponents
        ),
    }
    times = {}
    for name, fn in cases.items():
        fn()  # compile (and warm)
        runs = []
        for _ in range(2):  # best of 2: a single run moved by 30 % on a noisy machine
            start = time.perf_counter()
            fn()
            runs.append(time.perf_counter() - start)
        times[name] = min(runs)
        _report(name, times[name], times["plain solve"], n, "plain", None)
    if not args.no_scans:
        _scans(vehicle, rotor, T, n)


def _report(name, seconds, baseline, n, against, target):
    ratio = seconds / baseline
    verdict = (
        ""
        if target is None
        else f" (target <= {target:g}: {'met' if ratio <= target else 'MISSED'})"
    )
    print(
        f"{name:26s} {seconds:7.2f} s  {n / seconds:7.0f} traj/s  {ratio:5.2f}x {against}"
        + verdict,
        flush=True,
    )


def _scans(vehicle, rotor, T, n):
    """Scans of n random points without and with tangent outputs, each compiled by a first
    scan into a store of its own, then timed (best of 2, fresh stores)."""
    import tempfile

    from mlvjax.scan import Random, TangentOutputs, scan

    sample = Random(
        names=("v1", "omega", "phi1", "phi2"),
        lo=(0.5, -1, -1, -1),
        hi=(10, 1, 1, 1),
        n=n,
        seed=0,
    )
    cases = {
        "scan, plain": TangentOutputs(),
        "scan + sensitivity": TangentOutputs(sensitivity=True),
        "scan + spectrum": TangentOutputs(lyapunov=True),
    }
    targets = {"scan + sensitivity": 3.0, "scan + spectrum": 6.0}
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, tangents) in enumerate(cases.items()):
            runs = []
            for r in range(3):  # the first compiles
                store = os.path.join(tmp, f"{k}-{r}")
                start = time.perf_counter()
                scan(
                    vehicle,
                    rotor,
                    [1.0, 0.0, 0.0, 0.0],
                    T,
                    sample,
                    store,
                    progress=False,
                    tangents=tangents,
                )
                runs.append(time.perf_counter() - start)
            times[name] = min(runs[1:])
            _report(name, times[name], times["scan, plain"], n, "plain scan", targets.get(name))


if __name__ == "__main__":
    main()
