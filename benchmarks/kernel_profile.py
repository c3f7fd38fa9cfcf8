"""Where suite (c)'s gradient spends its time, kernel by kernel, as shares of one run.

The gradient of sum v1(T) in the 32 coefficients of a 16-harmonic Fourier rotor (Fig. 7
vehicle, the suite's initial states, default settings; T = 20 by default, about 700 loop
iterations, which keeps the trace small), run once under JAX's profiler with
XLA's per-kernel trace events on: the time of the backward pass's loop (the longest
while-loop event; the other loops' own events do not always span their bodies) and the
kernels of the whole gradient that take the most time (summed over the devices), each as a
share of that loop, with the dot products (the rotor coefficients' cotangent, all in the
backward pass) counted apart.
Shares within one run hold where absolute times drift between processes (these machines
are noisy); the trace events cost about 0.3 us a kernel and inflate small dots the most
(an (8 x 64)(64 x 8) dot: 1-3 us plain, 7.5 us traced), so the shares rank the kernels
rather than time them.

    python benchmarks/kernel_profile.py [--batch 64] [--T 20] [--devices 1] [--top 15]
"""

import argparse
import collections
import math
import os
import sys
import tempfile

# before JAX starts: XLA's CPU runtime emits a trace event for each kernel it runs
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_xprof_traceme=true"
).strip()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import mlvjax  # noqa: E402
from mlvjax.model.presets import fig7_vehicle  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from core_batch import initial_conditions  # noqa: E402


def kernel_times(fn, *args):
    """{event name: (total ns, count)} of one traced call of fn(*args) (compiled before)."""
    jax.block_until_ready(fn(*args))
    with tempfile.TemporaryDirectory() as out:
        jax.profiler.start_trace(out)
        jax.block_until_ready(fn(*args))
        jax.profiler.stop_trace()
        path = next(
            os.path.join(d, f) for d, _, fs in os.walk(out) for f in fs if f.endswith(".xplane.pb")
        )
        data = jax.profiler.ProfileData.from_file(path)
    total, count = collections.Counter(), collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            for event in line.events:
                total[event.name] += event.duration_ns
                count[event.name] += 1
    return {k: (total[k], count[k]) for k in total}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--T", type=float, default=20.0)
    p.add_argument(
        "--devices", type=int, default=1, help="CPU devices to shard over (one chunk each)"
    )
    p.add_argument("--top", type=int, default=15)
    args = p.parse_args(argv)
    for name in ("batch", "devices", "top"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if not args.T > 0:
        p.error(f"--T must be > 0, got {args.T}")
    devices = jax.devices()[: args.devices]
    vehicle, y0 = fig7_vehicle(), initial_conditions(args.batch)
    coef = jnp.zeros(32).at[16].set(1.0).at[17:20].set(0.05)
    batch = mlvjax.BatchSettings(
        devices=devices, engine=mlvjax.EnsembleEngine(chunk_size=-(-args.batch // len(devices)))
    )

    def total(c):
        rotor = mlvjax.FourierRotor(2 * math.pi, cos=c[:16], sin=c[16:])
        return jnp.sum(mlvjax.simulate(vehicle, rotor, y0, args.T, batch=batch).v1[..., -1])

    times = kernel_times(jax.jit(jax.grad(total)), coef)
    print(f"jax {jax.__version__}, {len(devices)} device(s), batch {args.batch}, T = {args.T:g}")
    base, name = max((ns, k) for k, (ns, _) in times.items() if k.startswith("while"))
    print(f"  the backward pass's loop ({name}): {base / 1e6:.2f} ms")
    kernels = {
        k: v
        for k, v in times.items()
        if not k.startswith(("while", "end:", "ThunkExecutor", "Rendezvous", "Wait", "$"))
    }
    dots = [v for k, v in kernels.items() if k.startswith("dot")]
    dot_ns, dot_n = sum(ns for ns, _ in dots), sum(n for _, n in dots)
    if dot_n:
        print(
            f"  dots: {dot_ns / 1e6:.2f} ms in {dot_n} calls ({dot_ns / dot_n / 1e3:.2f} us each), "
            f"{dot_ns / base:.1%} of it"
        )
    print(f"  {'kernel':40s} {'ms':>8s} {'calls':>7s} {'us/call':>8s} {'share':>6s}")
    for k, (ns, n) in sorted(kernels.items(), key=lambda kv: -kv[1][0])[: args.top]:
        print(f"  {k[:40]:40s} {ns / 1e6:8.2f} {n:7d} {ns / n / 1e3:8.2f} {ns / base:6.1%}")


if __name__ == "__main__":
    main()
