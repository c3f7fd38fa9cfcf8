"""Steering the Fig. 7 vehicle by its rotor: which targets it reaches, and how.

From the demo's initial state (v1 = 10, omega = 1, phi = 0.5; Fig. 7) in T = 50 with a
motor of peak torque tau_max = 1 and no momentum limit, a 26-node torque schedule
(``LinearSplineWaveform``) is optimised by adam for each target of a polar grid (12
distances in [100, 650] x 18 bearings) from two starts (k = 0 and a random schedule), all
in one batch (``mlvjax.design.reachability``), keeping each target's better one. Then, for
the target of the shipped config (350, 350): the miss against the horizon T and against
tau_max, and the best hand-built gait, the sinusoid with a torque bias,
k = (1 - |b|) sin t + b t (a constant added to k itself changes nothing: only kdot enters
eq_dvdw), against the optimised schedule.

    python experiments/steering.py [--steps 600] [--out out/steering]
"""

import argparse
import json
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mlvjax
from mlvjax.app.plotting import plot_reachability
from mlvjax.design import LinearSplineWaveform, MotorLimits, Reach, reachability, steer_report
from mlvjax.model.presets import fig7_initial, fig7_vehicle

TARGET = (350.0, 350.0)


class BiasedSine(eqx.Module):
    """k = (1 - |b|) sin t + b t: peak torque 1 for |b| <= 1."""

    b: jax.Array

    def __call__(self, t):
        return (1 - jnp.abs(self.b)) * jnp.sin(t) + self.b * t


def best_gait(vehicle, y0, T, target, n=81):
    """The bias b in [-1, 1] (a grid of n) whose gait ends nearest the target."""
    goal, misses = Reach(target), []
    for b in np.linspace(-1, 1, n):
        rotor = mlvjax.FunctionRotor(BiasedSine(jnp.asarray(b)))
        sol = goal.solve(vehicle, rotor, y0, T, mlvjax.SolverSettings(), mlvjax.BatchSettings())
        misses.append(float(goal.miss(sol)))
    b = float(np.linspace(-1, 1, n)[int(np.argmin(misses))])
    rotor = mlvjax.FunctionRotor(BiasedSine(jnp.asarray(b)))
    return b, rotor, steer_report(goal, vehicle, rotor, y0, T)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=600, help="adam steps per batch")
    p.add_argument("--out", default="out/steering")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vehicle, y0, T = fig7_vehicle(), jnp.asarray(fig7_initial()), 50.0

    def waveform(T=T, tau_max=1.0):
        return LinearSplineWaveform(T, MotorLimits(tau_max=tau_max), 26)

    start = time.perf_counter()
    distance = np.linspace(100.0, 650.0, 12)
    bearing = np.deg2rad(np.arange(-180.0, 180.0, 20.0))
    D, B = np.meshgrid(distance, bearing, indexing="ij")
    targets = np.stack([D * np.cos(B), D * np.sin(B)], -1).reshape(-1, 2)
    grid = reachability(vehicle, waveform(), y0, T, targets, steps=args.steps, restarts=2)
    grid_seconds = time.perf_counter() - start
    coast = mlvjax.simulate(
        vehicle, mlvjax.ZeroRotor(), y0, T, saveat=np.linspace(0, T, 201), kinematics=True
    )

    runs = {}  # (T, tau_max) -> the optimisation to TARGET; the two sweeps share (50, 1)

    def to_target(T_i, tau):
        if (T_i, tau) not in runs:
            runs[T_i, tau] = reachability(
                vehicle, waveform(T_i, tau), y0, T_i, [TARGET], steps=args.steps, restarts=2
            )
        return runs[T_i, tau]

    sweeps = {
        "T": {
            T_i: float(to_target(T_i, 1.0).report.miss[0]) for T_i in (40.0, 45.0, 50.0, 55.0, 60.0)
        },
        "tau_max": {
            tau: float(to_target(T, tau).report.miss[0]) for tau in (0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
        },
    }
    chosen = to_target(T, 1.0)
    b, gait, gait_report = best_gait(vehicle, y0, T, TARGET)

    report = grid.report
    peak = np.max(np.abs(np.asarray(grid.rotor.slopes())), axis=-1)  # / tau_max = 1
    plot_reachability(
        grid,
        coast,
        {"T": sweeps["T"], "tau_max": sweeps["tau_max"]},
        {"optimised": chosen, "gait": (b, gait, gait_report)},
        out / "steering.png",
        shape=D.shape,
        target=TARGET,
        tau_max=1.0,
    )
    summary = {
        "targets": int(len(targets)),
        "reached": int(report.reached.sum()),
        "batch_seconds": grid_seconds,
        "adam_steps": grid.optimize.steps,
        "path_length_range": [float(np.min(report.path_length)), float(np.max(report.path_length))],
        "reached_distance_range": [
            float(np.min(D.ravel()[report.reached])),
            float(np.max(D.ravel()[report.reached])),
        ]
        if report.reached.any()
        else None,
        "peak_torque_reached": [
            float(np.min(peak[report.reached], initial=np.inf)),
            float(np.max(peak[report.reached], initial=0.0)),
        ],
        "peak_torque_not_reached": [
            float(np.min(peak[~report.reached], initial=np.inf)),
            float(np.max(peak[~report.reached], initial=0.0)),
        ],
        "target": TARGET,
        "miss_vs_T": sweeps["T"],
        "miss_vs_tau_max": sweeps["tau_max"],
        "optimised_miss": float(chosen.report.miss[0]),
        "gait_bias": b,
        "gait_miss": float(gait_report.miss),
        "wall_seconds": time.perf_counter() - start,
    }
    (out / "steering.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))
    print(f"wrote {out / 'steering.png'}, {out / 'steering.json'}")


if __name__ == "__main__":
    main()
