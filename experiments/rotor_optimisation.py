"""Rotor waveform optimisation under motor limits, checked against the theory.

Fig. 7 vehicle, period P = 2 pi, peak torque tau_max = 1. From a sinusoid, adam maximises
the growth rate of v1^3 over [P, 6P] started at v1(0) = 300 (the asymptotic regime, where
the rate tends to Delta = 3 <kdot^2> / (b m)), for:
  A  piecewise-linear k, 16 nodes, |kdot| <= tau_max            (optimum: triangle wave)
  B  Fourier k, 16 harmonics,  |kdot| <= tau_max                 (optimum: c_16 tau_max^2)
  C  piecewise-linear k, 16 nodes, and |k| <= k_max = tau_max P / 8  (triangle of period P/2),
     started from the sinusoid of period P/2 (from period P adam stops at a local optimum:
     case C1)
  D  as A, but maximising v1(T = 100) from v1(0) = 1, where transients dominate.
Each: <kdot^2> reached over the family's optimum, and the rate of v1^3 over [2P, 22P]
against the sinusoid with the same limits. Also L-BFGS on case A, for comparison.

    python experiments/rotor_optimisation.py [--steps 150] [--out out/rotor_optimisation]
"""

import argparse
import json
import math
import time
from pathlib import Path

import jax.numpy as jnp
import optax

import mlvjax
from mlvjax import design as motor
from mlvjax.app.plotting import plot_rotor_designs
from mlvjax.design import (
    CubeRate,
    FinalSpeed,
    adam_cosine,
    family_optimum,
    optimize_design,
    speed_objective,
)
from mlvjax.model.presets import fig7_vehicle

P = 2 * math.pi


def rate(vehicle, rotor, v1_0):
    """Growth rate of v1^3 over [2P, 22P] from v1(0) = v1_0 (omega = phi = 0)."""
    y0 = jnp.array([v1_0, 0.0, 0.0, 0.0])
    value, _ = speed_objective(
        vehicle, rotor, y0, 22 * P, measure=CubeRate((2 * P, 22 * P)), settings=mlvjax.PRECISE
    )
    return float(value)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=150, help="optimiser steps per case")
    p.add_argument("--out", default="out/rotor_optimisation")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vehicle = fig7_vehicle()
    torque = motor.MotorLimits(tau_max=1.0)
    both = motor.MotorLimits(tau_max=1.0, k_max=P / 8)
    asymptotic = {"measure": CubeRate((P, 6 * P))}
    # name: waveform family, v1(0), T, objective, adam's learning rate, start harmonic
    cases = {
        "A": (motor.PiecewiseLinearWaveform(P, torque, 16), 300.0, 6 * P, asymptotic, 0.01, 1),
        "B": (motor.FourierWaveform(P, torque, 16), 300.0, 6 * P, asymptotic, 0.03, 1),
        "C": (motor.PiecewiseLinearWaveform(P, both, 16), 300.0, 6 * P, asymptotic, 0.01, 2),
        "C1": (motor.PiecewiseLinearWaveform(P, both, 16), 300.0, 6 * P, asymptotic, 0.01, 1),
        "D": (
            motor.PiecewiseLinearWaveform(P, torque, 16),
            1.0,
            100.0,
            {"measure": FinalSpeed()},
            0.01,
            1,
        ),
    }
    report, panels = {}, []
    for name, (waveform, v1_0, T, objective, lr, harmonic) in cases.items():
        start = time.perf_counter()
        y0 = jnp.array([v1_0, 0.0, 0.0, 0.0])
        raw0 = waveform.sinusoid(harmonic)
        result = optimize_design(
            lambda raw, w=waveform: (vehicle, w.rotor(raw)),
            raw0,
            y0,
            T,
            objective=objective,
            steps=args.steps,
            optimizer=adam_cosine(lr, args.steps),
            checkpoint=out / f"case_{name}.npz",
            progress=False,
        )
        rotor = result.rotor
        closed = motor.optimum_mean_kdot_sq(waveform)
        optimum = closed if closed is not None else family_optimum(waveform)[0]
        baseline = motor.sinusoid_rotor(P, waveform.limits)
        kd2 = float(rotor.mean_kdot_sq())
        row = {
            "family": type(waveform).__name__,
            "v1_0": v1_0,
            "objective": type(objective["measure"]).__name__,
            "start": f"sinusoid of period P/{harmonic}",
            "learning_rate": lr,
            "steps": result.steps,
            "stopped": result.stopped,
            "mean_kdot_sq": kd2,
            "family_optimum": optimum,
            "bang_bang": float(waveform.limits.tau_max) ** 2,
            "kdot_sq_over_optimum": kd2 / optimum,
            "objective_gain": result.value / result.history[0],
            "limit_usage": motor.limit_usage(rotor, waveform.limits),
            "seconds": time.perf_counter() - start,
        }
        if name == "D":
            sin_v1 = float(speed_objective(vehicle, baseline, y0, T)[0])
            row["v1_T_optimised"], row["v1_T_sinusoid"] = result.value, sin_v1
            row["gain_over_sinusoid"] = result.value / sin_v1
        else:
            row["rate_ratio_vs_sinusoid"] = rate(vehicle, rotor, v1_0) / rate(
                vehicle, baseline, v1_0
            )
        report[name] = row
        print(name, json.dumps(row))
        panels.append(
            {
                "title": f"{name}: {row['family'][:-8]}, v1(0)={v1_0:g}",
                "rotor": rotor,
                "history": result.history,
                "start": waveform.rotor(raw0),
                "reference": motor.bang_bang_rotor(P, waveform.limits),
            }
        )
    # L-BFGS on case A, for comparison with adam
    waveform, v1_0, T, objective, _, _ = cases["A"]
    start = time.perf_counter()
    lbfgs = optimize_design(
        lambda raw: (vehicle, waveform.rotor(raw)),
        waveform.sinusoid(),
        jnp.array([v1_0, 0.0, 0.0, 0.0]),
        T,
        objective=objective,
        optimizer=optax.lbfgs(),
        steps=max(5, args.steps // 10),
        progress=False,
    )
    report["A_lbfgs"] = {
        "steps": lbfgs.steps,
        "stopped": lbfgs.stopped,
        "kdot_sq_over_optimum": float(lbfgs.rotor.mean_kdot_sq()),
        "objective_gain": lbfgs.value / lbfgs.history[0],
        "seconds": time.perf_counter() - start,
    }
    print("A_lbfgs", json.dumps(report["A_lbfgs"]))
    plot_rotor_designs(panels, out / "rotor_optimisation.png")
    (out / "rotor_optimisation.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out / 'rotor_optimisation.png'} and {out / 'rotor_optimisation.json'}")


if __name__ == "__main__":
    main()
