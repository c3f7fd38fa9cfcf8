"""Does the unbounded speedup survive without assumptions B1 and C1?

A scan over the hitch offset d0 (B1: d0 = 0) and the position of every trailer's wheel pair
between its hinges, c_i = r L_i with L_i = 2 c_i of the Fig. 7 vehicle (C1: r = 1/2), with
k(t) = sin t and v1(0) = 3. The criterion is the growth rate of v1^3 over t in [T/2, T]
against the paper's Delta = 3 <kdot^2> / (b m) (Proposition 2, exact for B1 and C1).
The equations come from the Lagrange-d'Alembert model (``form=GeneralForm()``).

    python experiments/beyond_b1_c1.py [--n-d0 11] [--n-r 10] [--t1 400] [--out out/beyond_b1_c1]
"""

import argparse
import time
from pathlib import Path

import numpy as np

import mlvjax
from mlvjax import asymptotics
from mlvjax.app.plotting import subplots
from mlvjax.model.presets import fig7_rotor, fig7_vehicle


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-d0", type=int, default=11)
    p.add_argument("--n-r", type=int, default=10)
    p.add_argument("--t1", type=float, default=400.0)
    p.add_argument("--out", default="out/beyond_b1_c1")
    args = p.parse_args(argv)

    base, rotor = fig7_vehicle(), fig7_rotor()
    L = 2 * np.asarray(base.c)
    d0s = np.linspace(0.0, 1.0, args.n_d0)
    rs = np.linspace(0.1, 1.0, args.n_r)
    D, R = np.meshgrid(d0s, rs, indexing="ij")
    vehicles = mlvjax.GeneralVehicle(
        m0=base.m0,
        I0=base.I0,
        a0=base.a0,
        m=base.m,
        I=base.I,
        a=base.a,
        c=R[..., None] * L,
        L=np.broadcast_to(L, R.shape + (2,)),
        d0=D,
    )
    ts = np.linspace(0.0, args.t1, 81)
    start = time.perf_counter()
    sol = mlvjax.simulate(
        vehicles,
        rotor,
        [3.0, 0.0, 0.0, 0.0],
        args.t1,
        saveat=ts,
        form=mlvjax.GeneralForm(),
        batch=mlvjax.BatchSettings(progress=True),
    )
    wall = time.perf_counter() - start
    rate = np.asarray(asymptotics.cube_growth_rate(ts, sol.v1, args.t1 / 2))
    delta = float(asymptotics.Delta(base, rotor))
    ratio = rate / delta

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(
        out / "scan.npz",
        d0=d0s,
        r=rs,
        rate=rate,
        delta=delta,
        success=np.asarray(sol.success),
        v1_final=np.asarray(sol.v1[..., -1]),
    )
    fig, ax = subplots(figsize=(6.5, 5), layout="constrained")
    im = ax.pcolormesh(rs, d0s, ratio, shading="nearest", cmap="viridis")
    ax.contour(rs, d0s, ratio, levels=[0.0], colors="white", linewidths=1.5)
    ax.plot([0.5], [0.0], "r*", ms=14, label="paper (B1, C1)")
    ax.set(
        xlabel=r"wheel position $c_i / L_i$ (C1: 1/2)",
        ylabel=r"hitch offset $d_0$ (B1: 0)",
        title=r"growth rate of $v_1^3$ over $\Delta$, $k = \sin t$",
    )
    fig.colorbar(im, ax=ax, label=r"$(d v_1^3/dt) / \Delta$")
    ax.legend(loc="upper right")
    fig.savefig(out / "beyond_b1_c1.png", dpi=130)

    i0, j0 = 0, int(np.argmin(np.abs(rs - 0.5)))
    print(
        f"{args.n_d0 * args.n_r} vehicles to t = {args.t1} in {wall:.1f} s "
        f"(compile included), all succeeded: {bool(np.all(sol.success))}"
    )
    print(f"paper geometry (d0 = 0, r = 0.5): rate / Delta = {ratio[i0, j0]:.3f}")
    print(
        f"rate / Delta over the scan: min {ratio.min():.3f} at d0 = {D.flat[ratio.argmin()]:.2f}, "
        f"r = {R.flat[ratio.argmin()]:.2f}; max {ratio.max():.3f} at d0 = "
        f"{D.flat[ratio.argmax()]:.2f}, r = {R.flat[ratio.argmax()]:.2f}"
    )
    print(f"accelerating (rate > 0.1 Delta): {np.mean(ratio > 0.1):.1%} of the scan")
    print(f"wrote {out / 'scan.npz'} and {out / 'beyond_b1_c1.png'}")


if __name__ == "__main__":
    main()
