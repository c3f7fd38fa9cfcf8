"""Proposition 2 verified: v1 ~ (Delta t)^(1/3), omega and theta_i following eq.appr.

For N = 0..5, random physical vehicles and three rotor waveforms (sin t, two harmonics,
piecewise linear):
  regime A, v1(0) = 10 to t1 = 1e5: the slope of v1^3 over the last decade against Delta
    (and over the decade before: the error shrinks), the fitted and local exponents;
  regime B, v1(0) = 300 to t1 = 1e4: omega and theta_i against the laws of eq.appr over the
    last two periods, written in the measured v1 (the v1-based time shift).
Then: the rate does not depend on mu (same b, m, J, c, three mu); and from small v1(0) in
(0, 10] and omega(0) in [-2, 2] (Fig. 7 vehicle, k = sin t), which accelerate and when they
enter the regime b v1 / J >= 3.

    python experiments/speedup_verification.py [--vehicles 2] [--quick] [--out out/speedup]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import mlvjax
from mlvjax import asymptotics
from mlvjax.model.presets import fig7_rotor, fig7_vehicle, random_vehicles, waveforms


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=2, help="random vehicles per N")
    p.add_argument("--quick", action="store_true", help="t1 ten times shorter")
    p.add_argument("--out", default="out/speedup")
    args = p.parse_args(argv)
    scale = 0.1 if args.quick else 1.0
    rng = np.random.default_rng(7)
    rows = []
    header = (
        f"{'N':>2s} {'rotor':17s} {'rate/Delta':>11s} {'prev decade':>11s} {'/(Delta F)':>10s} "
        f"{'exponent':>9s} {'local':>6s} {'B rate':>7s} {'omega max/rms':>14s} {'theta max/rms':>14s} {'s':>5s}"
    )
    print(header)
    for N in range(6):
        vehicles = random_vehicles(N, args.vehicles, rng)
        for name, rotor in waveforms().items():
            start = time.perf_counter()
            a = asymptotics.check_proposition2(
                vehicles,
                rotor,
                np.r_[10.0, 0.0, np.zeros(N)],
                1e5 * scale,
                settings=mlvjax.PRECISE.replace(rtol=1e-8, atol=1e-10),
            )
            b = asymptotics.check_proposition2(
                vehicles,
                rotor,
                np.r_[300.0, 0.0, np.zeros(N)],
                1e4 * scale,
                settings=mlvjax.PRECISE.replace(rtol=1e-8, atol=1e-10),
            )
            wall = time.perf_counter() - start
            for k in range(args.vehicles):
                row = {
                    "N": N,
                    "rotor": name,
                    "vehicle": k,
                    "seconds": wall / args.vehicles,
                    **{f"A_{key}": float(v[k]) for key, v in a.items() if np.ndim(v)},
                    **{f"B_{key}": float(v[k]) for key, v in b.items() if np.ndim(v)},
                }
                rows.append(row)
                print(
                    f"{N:2d} {name:17s} {row['A_rate_last']:11.4f} {row['A_rate_prev']:11.4f} "
                    f"{row['A_rate_finite_speed']:10.4f} {row['A_exponent']:9.4f} {row['A_exponent_end']:6.3f} {row['B_rate_last']:7.4f} "
                    f"{row['B_omega_err']:6.1%}/{row['B_omega_rms_err']:6.1%} "
                    f"{row['B_theta_err']:6.1%}/{row['B_theta_rms_err']:6.1%} {row['seconds']:5.1f}",
                    flush=True,
                )
    ok = [r for r in rows if r["A_success"] and r["B_success"]]
    print(
        f"\nall solves succeeded: {len(ok) == len(rows)}; "
        f"max |rate/Delta - 1| over the last decade: {max(abs(r['A_rate_last'] - 1) for r in rows):.4f}"
        f" (decade before: {max(abs(r['A_rate_prev'] - 1) for r in rows):.4f}); "
        f"max |rate/(Delta F) - 1|: {max(abs(r['A_rate_finite_speed'] - 1) for r in rows):.4f}; "
        f"max omega / theta law error at v1 ~ 300: {max(r['B_omega_err'] for r in rows):.2%} / "
        f"{max(r['B_theta_err'] for r in rows):.2%} (RMS {max(r['B_omega_rms_err'] for r in rows):.2%}"
        f" / {max(r['B_theta_rms_err'] for r in rows):.2%})"
    )

    # mu does not enter the rate: same b, m, J, c; three mu
    mus = np.array([[0.0, 0.0, 0.0], [1.0, -0.5, 0.8], [-0.5, 2.0, 0.3]])
    same = mlvjax.Vehicle.from_reduced(
        b=np.full(3, 0.7),
        m=np.full(3, 3.4),
        J=np.full(3, 2.0),
        mu=mus,
        c=np.tile([1.0, 1.2, 0.9], (3, 1)),
    )
    mu_rates = asymptotics.check_proposition2(
        same,
        fig7_rotor(),
        [10.0, 0.0, 0.0, 0.0, 0.0],
        1e5 * scale,
        settings=mlvjax.PRECISE.replace(rtol=1e-8, atol=1e-10),
    )["rate_last"]
    print(f"rate/Delta for three mu (same b, m, J, c): {np.round(mu_rates, 4).tolist()}")

    # small initial v1: which accelerate, and when they enter b v1 / J >= 3
    v1s, oms = np.linspace(0.5, 10, 20), np.linspace(-2, 2, 21)
    V, W = np.meshgrid(v1s, oms, indexing="ij")
    y0 = np.stack([V, W, np.zeros_like(V), np.zeros_like(V)], -1)
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    ts = np.linspace(0, 2000 * max(scale, 0.5), 2001)
    sol = mlvjax.simulate(vehicle, rotor, y0, float(ts[-1]), saveat=ts)
    v1 = np.asarray(sol.v1)
    rate = np.asarray(asymptotics.cube_growth_rate(ts, v1, ts[-1] / 2)) / float(
        asymptotics.Delta(vehicle, rotor)
    )
    threshold = 3 * float(vehicle.J / vehicle.b)
    entered = v1 >= threshold
    t_enter = np.where(entered.any(-1), ts[np.argmax(entered, -1)], np.nan)
    print(
        f"small v1(0) grid ({V.size} points, t1 = {ts[-1]:.0f}): accelerating (rate > 0.5 Delta) "
        f"{np.mean(rate > 0.5):.1%}; entered b v1/J >= 3 (v1 >= {threshold:.2f}): "
        f"{np.mean(np.isfinite(t_enter)):.1%}, median entry time {np.nanmedian(t_enter):.0f}, "
        f"max {np.nanmax(t_enter):.0f}"
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "proposition2.json").write_text(
        json.dumps(
            {
                "rows": rows,
                "mu_rates": mu_rates.tolist(),
                "small_v1": {
                    "v1_0": v1s.tolist(),
                    "omega_0": oms.tolist(),
                    "rate": rate.tolist(),
                    "t_enter": np.nan_to_num(t_enter, nan=-1).tolist(),
                },
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
