"""A rotor designed for a whole basin against the optimum for one state.

The Fig. 7 vehicle (N = 2); Fourier rotors of period P = 2 pi with 8 harmonics under the
torque limit |kdot| <= 1 (``mlvjax.design.FourierWaveform``). The basin: initial
(v1, omega) in [-4, 4] x [-2, 2] with phi(0) = (0.5, 0.5), to T = 30 (about five periods);
the figure of merit of a trajectory is the growth rate of v1^3 over [T/2, T]
(``CubeRate``: its limit is Delta = 3 <kdot^2> / (b m), Proposition 2). From the same
sinusoid, adam (--steps, learning rate --lr decayed by a cosine schedule) maximises

  single: the rate of one state, (v1, omega) = (1, 0);
  basin:  the soft minimum (``SoftMin``) of the rates of --design-points states (an R_d
          low-discrepancy sample of the basin), the gradient of the whole batch by the
          ensemble engine's discrete adjoint (the default engine under ``jax.grad``).

Both (and the sinusoid) are compared on --eval-points other states of the basin (uniform
random): the fraction whose rate reaches half the sinusoid's Delta, the worst rate, the soft
minimum and the mean; and the basins themselves, a --grid x --grid scan of the plane for
each rotor, side by side (v1(T) on one colour scale; beneath, the sinusoid's fate classes,
single's v1(T) less the sinusoid's and basin's less single's).

    python experiments/basin_rotor.py [--steps 150] [--lr 0.02] [--out out/basin_rotor]
"""

import argparse
import json
import math
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import mlvjax
from mlvjax import design as motor
from mlvjax.app.plotting import plot_scan_comparison
from mlvjax.design import (
    CubeRate,
    SoftMin,
    adam_cosine,
    optimize_design,
    speed_objective,
)
from mlvjax.model.presets import fig7_vehicle
from mlvjax.scan import (
    AbstractSample,
    Grid,
    LowDiscrepancy,
    Random,
    apply_points,
    fate_counts,
    scan,
)

P = 2 * math.pi
T = 30.0
BASE = np.array([1.0, 0.0, 0.5, 0.5])  # v1, omega, phi1, phi2: the single design's state
BASIN = dict(names=("v1", "omega"), lo=(-4.0, -2.0), hi=(4.0, 2.0))


def states(sample: AbstractSample, vehicle) -> np.ndarray:
    """The initial states of a sample of (v1, omega) over BASE."""
    _, _, y0 = apply_points(
        sample.names, sample.points(0, sample.n_points), vehicle, mlvjax.ZeroRotor(), BASE
    )
    return np.asarray(y0)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=150, help="adam steps per design (no early stop)")
    p.add_argument("--lr", type=float, default=0.02, help="adam's learning rate (cosine decay)")
    p.add_argument("--design-points", type=int, default=512, help="states the basin design sees")
    p.add_argument("--eval-points", type=int, default=1024, help="other states both are judged on")
    p.add_argument("--grid", type=int, default=128, help="grid points per axis of each basin map")
    p.add_argument("--out", default="out/basin_rotor")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = fig7_vehicle()
    waveform = motor.FourierWaveform(P, motor.MotorLimits(tau_max=1.0), 8)
    measure = CubeRate((T / 2, T))
    sinusoid = waveform.rotor(waveform.sinusoid())
    delta_sin = float(3 * sinusoid.mean_kdot_sq() / (vehicle.reduced().b * vehicle.reduced().mass))
    design = states(LowDiscrepancy(n=args.design_points, **BASIN), vehicle)
    judge = states(Random(n=args.eval_points, seed=1, **BASIN), vehicle)

    objectives = {
        "single": (BASE, {"measure": measure}),
        "basin": (design, {"measure": measure, "aggregate": SoftMin(0.05 * delta_sin)}),
    }
    rotors, report = {"sinusoid": sinusoid}, {"delta_sinusoid": delta_sin}
    for name, (y0, objective) in objectives.items():
        start = time.perf_counter()
        result = optimize_design(
            lambda raw: (vehicle, waveform.rotor(raw)),
            waveform.sinusoid(),
            jnp.asarray(y0),
            T,
            objective=objective,
            steps=args.steps,
            optimizer=adam_cosine(args.lr, args.steps),
            patience=args.steps,
            checkpoint=out / f"design_{name}.npz",
            progress=False,
        )
        rotors[name] = result.rotor
        report[f"design_{name}"] = {
            "objective_start": result.history[0],
            "objective_end": result.value,
            "steps": result.steps,
            "stopped": result.stopped,
            "seconds": time.perf_counter() - start,
        }
        print(name, json.dumps(report[f"design_{name}"]), flush=True)

    scans = []
    for name, rotor in rotors.items():
        _, aux = speed_objective(vehicle, rotor, judge, T, measure=measure)
        rate = np.asarray(aux.per_trajectory)
        ds = scan(
            vehicle,
            rotor,
            BASE,
            T,
            Grid(shape=(args.grid, args.grid), **BASIN),
            out / f"scan_{name}",
            progress=False,
        ).load()
        report[name] = {
            "mean_kdot_sq": float(rotor.mean_kdot_sq()),
            "eval_fraction_rate_ge_half_delta_sin": float(np.mean(rate >= 0.5 * delta_sin)),
            "eval_worst_rate": float(np.min(rate)),
            "eval_mean_rate": float(np.mean(rate)),
            "eval_soft_min_rate": float(SoftMin(0.05 * delta_sin)(jnp.asarray(rate))),
            "eval_failed": int(np.sum(~np.isfinite(rate))),
            "scan_fates": fate_counts(ds),
            "scan_v1_final_min_median": [float(np.min(ds.v1_final)), float(np.median(ds.v1_final))],
            "scan_fraction_forward_at_T": float(np.mean(ds.v1_final.values > 0)),
        }
        print(name, json.dumps(report[name]), flush=True)
        scans.append((name, ds))
    plot_scan_comparison(scans, out / "basin_rotor.png")
    (out / "basin_rotor.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out / 'basin_rotor.png'} and {out / 'basin_rotor.json'}")


if __name__ == "__main__":
    main()
