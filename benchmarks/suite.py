"""The performance table: every target of docs/performance.md measured in one run.

    pip install -e '.[bench]' && python benchmarks/suite.py [--quick] [--json out.json]

(a) the standard batch (Fig. 7 vehicle, k = sin t, 4096 random states, t in [0, 200], rtol
    1e-8, atol 1e-10) against the numba-parallel Dormand-Prince loop and a scipy solve_ivp
    loop (same tolerances), each with its accuracy against Dopri8 at rtol 1e-12;
(b) long horizon t1 = 1e5: cost per rotor period for one trajectory and a batch of 256,
    against t1 = 1e3;
(c) the gradient of the final speed with respect to 32 Fourier coefficients, batch 256,
    T = 200, by plain ``jax.grad`` (default settings), inside ``jax.jit(jax.value_and_grad)``
    in an optax loop, through 50 saves, by a named engine, diffrax and forward mode, over
    the forward solve; the default gradient's cold compile (the median of three fresh
    processes);
(d) N = 1, 2, 4, 8, 16, 32 at batch 1024: cost per step against N;
(e) batch sizes 256 to 65536: time per trajectory and peak memory;
(f) compile time cold and from JAX's persistent compilation cache (fresh processes).
Every ratio is against a baseline run in the same process (these machines are noisy); in
(a) and (c) the callables compared are timed in turn, round after round, each at its best
(``core_batch.interleaved``), so that a slow spell falls on all of them alike.
--quick: smaller sizes (t1 1e4 for (b), batches to 16384 for (e)), for a check of the script.
"""

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import mlvjax
from mlvjax.model.presets import fig7_initial, fig7_rotor, fig7_vehicle, random_vehicles

sys.path.insert(0, os.path.dirname(__file__))
import numba_baseline  # noqa: E402
from core_batch import best_of, initial_conditions, interleaved  # noqa: E402

P = 2 * math.pi
ROWS: list[dict] = []


def row(case, measured, target=None, ok=None, note=""):
    ROWS.append(
        {"case": case, "measured": measured, "target": target or "", "ok": ok, "note": note}
    )
    mark = "" if ok is None else ("met" if ok else "MISSED")
    print(f"  {case:58s} {measured:>26s} {target or '':>14s} {mark:>6s} {note}", flush=True)


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def standard_batch(n, repeat):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    y0 = initial_conditions(n)
    ref = np.asarray(
        mlvjax.simulate(
            vehicle,
            rotor,
            y0[:32],
            200.0,
            settings=mlvjax.SolverSettings(rtol=1e-12, atol=1e-14, solver=diffrax.Dopri8()),
        ).ys[:, -1]
    )

    def err(y):
        return float(np.max(np.abs(y[:32] - ref) / (1e-10 + np.abs(ref))))

    numba_baseline.solve(vehicle, rotor, y0[:4], 1.0)

    def run():
        return jax.block_until_ready(mlvjax.simulate(vehicle, rotor, y0, 200.0))

    start = time.perf_counter()
    run()
    first = time.perf_counter() - start
    jitted = jax.jit(lambda y: mlvjax.simulate(vehicle, rotor, y, 200.0).ys)
    jax.block_until_ready(jitted(y0))
    timed = interleaved(
        {
            "numba": lambda: numba_baseline.solve(vehicle, rotor, y0, 200.0),
            "plain": run,
            "jit": lambda: jax.block_until_ready(jitted(y0)),
        },
        repeat,
    )
    (t_nb, (y_nb, _, _)), (t_mx, sol), (t_jit, _) = timed.values()
    ratio = t_nb / t_mx
    row("(a) numba DP5(4) prange, 4096 trajectories", f"{n / t_nb:.0f} traj/s, err {err(y_nb):.1e}")
    row(
        "(a) mlvjax Tsit5, same batch, plain call",
        f"{n / t_mx:.0f} traj/s, err {err(np.asarray(sol.ys[:, -1])):.1e}",
        ">= 4x numba",
        ratio >= 4.0,
        f"{ratio:.2f}x numba",
    )
    row(
        "(a) the same under jax.jit, default settings",
        f"{n / t_jit:.0f} traj/s = {t_jit / t_mx:.2f}x plain",
        "<= 1.1x plain",
        t_jit / t_mx <= 1.1,
    )
    from scipy.integrate import solve_ivp

    from mlvjax.model import reduced_vector_field

    red = vehicle.reduced()
    f = jax.jit(lambda t, y: reduced_vector_field(t, y, red, rotor))
    m = 16
    start = time.perf_counter()
    y_sp = np.array(
        [
            solve_ivp(
                lambda t, y: np.asarray(f(t, y)),
                (0, 200.0),
                y,
                method="RK45",
                rtol=1e-8,
                atol=1e-10,
            ).y[:, -1]
            for y in y0[:m]
        ]
    )
    per = (time.perf_counter() - start) / m
    e_sp = float(np.max(np.abs(y_sp - ref[:m]) / (1e-10 + np.abs(ref[:m]))))
    row(
        "(a) scipy solve_ivp RK45 loop (jitted JAX RHS), 16 traj.",
        f"{per * 1e3:.0f} ms/traj, err {e_sp:.1e}",
        note=f"mlvjax is {per / (t_mx / n):.0f}x faster per trajectory",
    )
    return {
        "numba_traj_s": n / t_nb,
        "mlvjax_traj_s": n / t_mx,
        "jit_traj_s": n / t_jit,
        "first_call_s": first,
    }


def long_horizon(t1_long, batch):
    vehicle, rotor, y0 = fig7_vehicle(), fig7_rotor(), fig7_initial()
    out = {}
    ys = np.tile(y0, (batch, 1))
    ys[:, 0] = np.linspace(5, 15, batch)
    for label, y, t1s in (
        ("one trajectory", y0, (1e3, t1_long)),
        (f"batch of {batch}", ys, (1e3, t1_long)),
    ):
        per_period = []
        for k, t1 in enumerate(t1s):
            run = lambda: jax.block_until_ready(
                mlvjax.simulate(
                    vehicle, rotor, y, t1, settings=mlvjax.SolverSettings(max_steps=10**8)
                )
            )  # noqa: E731
            if k == 0:
                run()  # compiles; t1 is a traced argument, so the longer run reuses it
            t, sol = best_of(run, 1)
            per_period.append((t / (t1 / P), float(np.mean(sol.num_steps)) / (t1 / P)))
        growth = per_period[1][0] / per_period[0][0]
        row(
            f"(b) {label}: s per rotor period, t1 = 1e3 -> {t1s[1]:.0e}",
            f"{per_period[0][0]:.2e} -> {per_period[1][0]:.2e}",
            "flat in t",
            growth <= 1.5,
            f"x{growth:.2f}; steps/period {per_period[0][1]:.0f} -> {per_period[1][1]:.0f}",
        )
        out[label] = per_period
    return out


def gradient(batch, steps=20, rounds=5):
    """The gradient targets, on the path JAX users write: plain ``jax.grad`` and ``jax.jit``
    with default settings (the ensemble engine's discrete adjoint), against the forward
    solve, an explicitly named engine and diffrax's reverse mode."""
    import optax

    vehicle = fig7_vehicle()
    y0 = initial_conditions(batch)
    coef = jnp.zeros(32).at[16].set(1.0).at[17:20].set(0.05)
    ts = jnp.linspace(20.0, 200.0, 50)

    def rotor(c):
        return mlvjax.FourierRotor(P, cos=c[:16], sin=c[16:])

    def total(c, adjoint=None, engine=None):
        settings = (
            mlvjax.SolverSettings() if adjoint is None else mlvjax.SolverSettings(adjoint=adjoint)
        )
        return jnp.sum(
            mlvjax.simulate(
                vehicle,
                rotor(c),
                y0,
                200.0,
                settings=settings,
                batch=mlvjax.BatchSettings(engine=engine),
            ).v1[..., -1]
        )

    def fit(c):  # the spread of t^(-1/3) v1 over 50 saves (Fig. 7's growth law), least squares
        w = mlvjax.simulate(vehicle, rotor(c), y0, 200.0, saveat=ts).v1 * ts ** (-1 / 3)
        return jnp.mean((w - jnp.mean(w, axis=-1, keepdims=True)) ** 2)

    def timed(fn, repeat=2):
        jax.block_until_ready(fn())
        return best_of(lambda: jax.block_until_ready(fn()), repeat)

    fwd_jit = jax.jit(total)
    grad = jax.grad(total)
    named = jax.grad(lambda c: total(c, engine=mlvjax.EnsembleEngine()))
    fit_grad = jax.grad(fit)

    # a learning rate small enough that the waveform, and so the solve's steps, stay those
    # the gradient alone was timed at: the loop's own cost, not a harder problem's
    optimiser = optax.adam(1e-6)

    @jax.jit
    def step(c, state):
        value, g = jax.value_and_grad(total)(c)
        updates, state = optimiser.update(-g, state)  # ascent on the final speed
        return optax.apply_updates(c, updates), state, value

    loop = {"c": coef, "state": optimiser.init(coef)}
    per_round = max(1, steps // rounds)

    def optax_steps(n=per_round):
        for _ in range(n):
            loop["c"], loop["state"], value = step(loop["c"], loop["state"])
        return jax.block_until_ready(value)

    calls = {
        "fwd": lambda: total(coef),
        "fwd_jit": lambda: fwd_jit(coef),
        "rev": lambda: grad(coef),
        "named": lambda: named(coef),
        "optax": optax_steps,
        "fit_fwd": lambda: fit(coef),
        "fit": lambda: fit_grad(coef),
    }
    # compiled first; the optax loop twice: for coef as given, then again for the
    # parameters as its first step returns them, replicated over the devices
    # (docs/sharp-bits.md)
    for name, fn in calls.items():
        jax.block_until_ready(fn(2) if name == "optax" else fn())
    best = interleaved(
        {k: lambda fn=fn: jax.block_until_ready(fn()) for k, fn in calls.items()}, rounds
    )
    t_fwd, t_fwd_jit, t_named = (best[k][0] for k in ("fwd", "fwd_jit", "named"))
    t_rev, g_rev = best["rev"]
    per_step = best["optax"][0] / per_round
    t_fit_fwd, t_fit = best["fit_fwd"][0], best["fit"][0]
    row(f"(c) forward solve, batch {batch}, T = 200: plain", f"{t_fwd:.2f} s")
    row(
        "(c) the same under jax.jit",
        f"{t_fwd_jit:.2f} s = {t_fwd_jit / t_fwd:.2f}x plain",
        "<= 1.1x plain",
        t_fwd_jit / t_fwd <= 1.1,
    )
    row(
        "(c) jax.grad, 32 coefficients, default settings",
        f"{t_rev:.2f} s = {t_rev / t_fwd:.1f}x fwd",
        "<= 3x forward",
        t_rev / t_fwd <= 3,
        "the ensemble engine's discrete adjoint, sharded",
    )
    row(
        "(c) the same, EnsembleEngine() named",
        f"{t_named:.2f} s",
        note=f"default / named {t_rev / t_named:.2f}x (target <= 1.1x)",
    )
    row(
        "(c) default gradient within 1.1x of the named engine's",
        f"{t_rev / t_named:.2f}x",
        "<= 1.1x",
        t_rev / t_named <= 1.1,
    )
    row(
        f"(c) jit(value_and_grad) in an optax loop, {per_round * rounds} steps",
        f"{per_step:.2f} s/step = {per_step / t_rev:.2f}x grad",
        "<= 1.2x grad",
        per_step / t_rev <= 1.2,
    )
    row(
        "(c) jax.grad through 50 saves in [20, 200] (t^(-1/3) v1 fit)",
        f"{t_fit:.2f} s = {t_fit / t_fit_fwd:.1f}x fwd",
        "<= 4x forward",
        t_fit / t_fit_fwd <= 4,
        f"forward with the same saves {t_fit_fwd:.2f} s",
    )

    dfx = jax.jit(jax.grad(lambda c: total(c, engine=mlvjax.DiffraxEngine())))
    t_dfx, g_dfx = timed(lambda: dfx(coef), 1)
    agree_dfx = float(jnp.max(jnp.abs(g_rev - g_dfx)) / jnp.max(jnp.abs(g_dfx)))
    row(
        "(c) jax.grad with DiffraxEngine() (diffrax's reverse mode)",
        f"{t_dfx:.2f} s = {t_dfx / t_fwd:.1f}x fwd",
        note=f"one device; agrees with the default gradient to {agree_dfx:.1e}",
    )
    fm = jax.jit(jax.jacfwd(lambda c: total(c, diffrax.ForwardMode())))
    t_fm, g_fm = timed(lambda: fm(coef))
    agree = float(jnp.max(jnp.abs(g_rev - g_fm)) / jnp.max(jnp.abs(g_rev)))
    row(
        "(c) jax.jacfwd, ForwardMode (the ensemble engine's while loop)",
        f"{t_fm:.2f} s = {t_fm / t_fwd:.1f}x fwd",
        note=f"modes agree to {agree:.1e}",
    )
    colds = sorted(
        float(
            subprocess.run(
                [sys.executable, "-c", COMPILE_GRADIENT], capture_output=True, text=True, check=True
            ).stdout.split()[-1]
        )
        for _ in range(3)
    )
    cold = colds[1]
    row(
        "(c) compile of the default gradient, cold: median of 3",
        f"{cold:.2f} s ({colds[0]:.2f}-{colds[-1]:.2f} s)",
        "<= 10 s",
        cold <= 10,
        "each in a fresh process",
    )
    return {
        "forward_s": t_fwd,
        "forward_jit_s": t_fwd_jit,
        "reverse_s": t_rev,
        "reverse_named_s": t_named,
        "optax_step_s": per_step,
        "fit_forward_s": t_fit_fwd,
        "fit_grad_s": t_fit,
        "reverse_diffrax_s": t_dfx,
        "forward_mode_s": t_fm,
        "compile_gradient_s": cold,
    }


COMPILE_GRADIENT = """
import time, sys
sys.path.insert(0, %r)
import jax, jax.numpy as jnp
import mlvjax
from mlvjax.model.presets import fig7_vehicle
from core_batch import initial_conditions
y0, coef = initial_conditions(256), jnp.zeros(32).at[16].set(1.0)
def total(c, t1):
    rotor = mlvjax.FourierRotor(6.283185307179586, cos=c[:16], sin=c[16:])
    return jnp.sum(mlvjax.simulate(fig7_vehicle(), rotor, y0, t1).v1[..., -1])
grad = jax.grad(total)
mlvjax.simulate  # its modules imported (lazily, on first use) before the clock starts
t0 = time.perf_counter()
jax.block_until_ready(grad(coef, 1.0))
t1 = time.perf_counter()
jax.block_until_ready(grad(coef, 1.0))
print((t1 - t0) - (time.perf_counter() - t1))
""" % os.path.dirname(os.path.abspath(__file__))


def n_scaling(batch):
    rng = np.random.default_rng(3)
    rotor = fig7_rotor()
    out = {}
    for N in (1, 2, 4, 8, 16, 32):
        vehicle = random_vehicles(N, 1, rng)
        vehicle = jax.tree_util.tree_map(lambda x: x[0], vehicle)
        y0 = np.concatenate(
            [
                rng.uniform(2, 10, (batch, 1)),
                rng.uniform(-0.5, 0.5, (batch, 1)),
                rng.uniform(-0.3, 0.3, (batch, N)),
            ],
            axis=1,
        )
        run = lambda: jax.block_until_ready(mlvjax.simulate(vehicle, rotor, y0, 50.0))  # noqa: E731
        run()
        t, sol = best_of(run, 1)
        steps = float(np.sum(sol.num_steps))
        out[N] = t / steps * 1e9
    base = out[1]
    ratios = {N: out[N] / base for N in out}
    linear = ratios[32] <= 32 * 1.2 / 1  # no worse than linear from N = 1
    per_N = (out[32] - out[8]) / (32 - 8)
    row(
        "(d) ns per step per trajectory, N = 1, 2, 4, 8, 16, 32",
        " ".join(f"{out[N]:.0f}" for N in out),
        "linear in N",
        linear,
        f"N=32 / N=1 = {ratios[32]:.1f}; +{per_N:.0f} ns per trailer (N 8..32)",
    )
    return out


def batch_sizes(sizes):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    out = {}
    for n in sizes:
        y0 = initial_conditions(n, seed=5)
        run = lambda: jax.block_until_ready(mlvjax.simulate(vehicle, rotor, y0, 50.0))  # noqa: E731
        run()
        t, _ = best_of(run, 3)  # the first call after compiling runs slow on this runtime
        out[n] = (t / n * 1e3, peak_rss_mb())
    per = [v[0] for v in out.values()]
    # scaling: a larger batch never costs more per trajectory (small batches may cost more:
    # their few chunks pay for the lockstep of their slowest lanes)
    growth = max(b / a for a, b in zip(per, per[1:]))
    row(
        f"(e) ms per trajectory, batch {sizes[0]} .. {sizes[-1]}",
        " ".join(f"{v[0]:.2f}" for v in out.values()),
        "no growth",
        growth <= 1.3,
        f"largest step up {growth:.2f}x; max/min {max(per) / min(per):.2f}",
    )
    row(
        "(e) peak RSS (MB) after each batch size",
        " ".join(f"{v[1]:.0f}" for v in out.values()),
        "flat",
        out[sizes[-1]][1] <= 1.5 * out[sizes[0]][1],
    )
    return out


COMPILE = r"""
import time, sys
t = time.perf_counter()
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
import mlvjax, numpy as np
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
mlvjax.simulate  # its modules imported (lazily, on first use) before the clock starts
t0 = time.perf_counter()
y0 = np.tile([10.0, 1.0, 0.5, 0.5], (512, 1))
jax.block_until_ready(mlvjax.simulate(fig7_vehicle(), fig7_rotor(), y0, 1.0))
t1 = time.perf_counter()
jax.block_until_ready(mlvjax.simulate(fig7_vehicle(), fig7_rotor(), y0, 1.0))
print((t1 - t0) - (time.perf_counter() - t1))
"""


def compile_times():
    with tempfile.TemporaryDirectory() as cache:
        times = [
            float(
                subprocess.run(
                    [sys.executable, "-c", COMPILE, cache],
                    capture_output=True,
                    text=True,
                    check=True,
                ).stdout.split()[-1]
            )
            for _ in range(2)
        ]
    row("(f) compile time of a batched solve: cold", f"{times[0]:.2f} s", "<= 10 s", times[0] <= 10)
    row(
        "(f) compile time from the persistent cache",
        f"{times[1]:.2f} s",
        "<= 2 s",
        times[1] <= 2,
        "the CLI turns the cache on",
    )
    return times


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", help="also write the rows to this file")
    p.add_argument("--only", nargs="+", choices=list("abcdef"), help="run only these parts")
    args = p.parse_args(argv)
    import numba
    import scipy

    print(
        f"jax {jax.__version__}, diffrax {diffrax.__version__}, numba {numba.__version__}, "
        f"scipy {scipy.__version__}"
    )
    print(
        f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), devices {jax.devices()}, "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )
    print(f"  {'case':58s} {'measured':>26s} {'target':>14s} {'':>6s} note")
    parts = {
        "a": lambda: standard_batch(4096, 5),
        "b": lambda: long_horizon(1e4 if args.quick else 1e5, 256 if not args.quick else 32),
        "c": lambda: gradient(256),
        "d": lambda: n_scaling(1024),
        "e": lambda: batch_sizes([256, 1024, 4096, 16384] + ([] if args.quick else [65536])),
        "f": compile_times,
    }
    results = {k: fn() for k, fn in parts.items() if not args.only or k in args.only}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "rows": ROWS,
                    "results": {k: str(v) for k, v in results.items()},
                    "jax": jax.__version__,
                    "machine": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(),
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
