"""Vehicle design for a fixed rotor: where should the mass and the wheels go?

Fig. 7 vehicle and rotor (k = sin t). adam maximises v1(T) from v1(0) = 2 over the sleigh's
a0 (distance from its centre of mass to its wheels), the trailers' c_i (hinge to wheels) and
a_i / (2 c_i) (centre of mass along the trailer), and the split of the total mass between
the platforms (fixed total: a lighter vehicle is trivially faster, Delta = 3 <kdot^2> /
(b m)). Check: a brute-force batch scan over a0, every other parameter at the optimum,
must peak where the gradient search stopped. Theory for comparison: at speed v1 the rate of
v1^3 is Delta F with F = (b v1)^2 / ((b v1)^2 + (J Omega)^2) (``finite_speed_factor``), so
b / J pulls two ways: the rate, 3 <kdot^2> b v1^2 / (m ((b v1)^2 + (J Omega)^2)), peaks at
b v1 = J Omega.

    python experiments/vehicle_design.py [--steps 300] [--T 200] [--out out/vehicle_design]
"""

import argparse
import json
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import mlvjax
from mlvjax.app.plotting import subplots
from mlvjax.design import VehicleDesign, adam_cosine, optimize_design
from mlvjax.model.presets import fig7_rotor, fig7_vehicle


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--T", type=float, default=200.0)
    p.add_argument("--out", default="out/vehicle_design")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base, rotor = fig7_vehicle(), fig7_rotor()
    y0 = jnp.array([2.0, 0.0, 0.0, 0.0])
    design = VehicleDesign(
        base, {"a0": (0.1, 1.5), "c": (0.5, 1.5), "a_fraction": (0.05, 0.95)}, mass_shares=True
    )
    start = time.perf_counter()
    result = optimize_design(
        lambda raw: (design.vehicle(raw), rotor),
        design.initial(),
        y0,
        args.T,
        steps=args.steps,
        optimizer=adam_cosine(0.05, args.steps),
        checkpoint=out / "checkpoint.npz",
        progress=False,
    )
    seconds = time.perf_counter() - start
    best = result.vehicle

    # independent check: scan a0 with everything else at the optimum (one batched solve)
    a0_grid = np.linspace(0.1, 1.5, 141)
    scan = eqx.tree_at(lambda v: v.a0, best, jnp.asarray(a0_grid))
    v1_scan = np.asarray(mlvjax.simulate(scan, rotor, y0, args.T).v1[..., -1])
    base_v1 = float(mlvjax.simulate(base, rotor, y0, args.T).v1[-1])
    red = best.reduced()
    report = {
        "T": args.T,
        "steps": result.steps,
        "stopped": result.stopped,
        "seconds": seconds,
        "v1_T_base": base_v1,
        "v1_T_optimised": result.value,
        "gain": result.value / base_v1,
        "a0": float(best.a0),
        "a0_scan_argmax": float(a0_grid[np.argmax(v1_scan)]),
        "v1_T_scan_max": float(np.max(v1_scan)),
        "m0": float(best.m0),
        "m": np.asarray(best.m).tolist(),
        "c": np.asarray(best.c).tolist(),
        "a_fraction": (np.asarray(best.a) / (2 * np.asarray(best.c))).tolist(),
        "b_v1_over_J_Omega_at_T": float(red.b * result.value / red.J),
    }
    print(json.dumps(report, indent=1))
    fig, (ax1, ax2) = subplots(1, 2, figsize=(10, 3.8))
    ax1.plot(result.history, color="tab:blue")
    ax1.axhline(base_v1, color="0.5", ls=":", label="Fig. 7 vehicle")
    ax1.set_xlabel("optimiser step")
    ax1.set_ylabel(f"v1(T = {args.T:g})")
    ax1.legend()
    ax2.plot(a0_grid, v1_scan, color="k", label="scan over a0, rest optimised")
    ax2.axvline(float(best.a0), color="tab:red", ls="--", label="gradient optimum")
    ax2.set_xlabel("a0")
    ax2.set_ylabel(f"v1(T = {args.T:g})")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "vehicle_design.png", dpi=130)
    (out / "vehicle_design.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out / 'vehicle_design.png'} and {out / 'vehicle_design.json'}")


if __name__ == "__main__":
    main()
