"""Peak memory and cost of the gradient of the final speed, against the horizon T.

Fig. 7 vehicle (N = 2), v1(0) = 10, a 16-harmonic Fourier rotor (32 coefficients, k = sin t
plus small harmonics), d v1(T) / d coefficients by reverse mode (diffrax's
RecursiveCheckpointAdjoint, the default) for T = 1e2, 1e3, 1e4, each in a fresh process:
peak resident memory after the forward solve and after the gradient, the gradient's wall time
over the forward solve's (both compiled), and the memory that storing every step would take
(steps x stages x state), for contrast: the checkpointed gradient's memory does not grow with T.

    python benchmarks/gradient_memory.py [--T 100 1000 10000]
"""

import argparse
import json
import platform
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import jax, jax.numpy as jnp, numpy as np
import mlvjax
from mlvjax.model.presets import fig7_vehicle

def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

T = float(sys.argv[1])
vehicle = fig7_vehicle()
y0 = jnp.array([10.0, 0.0, 0.0, 0.0])
coef = jnp.zeros(32).at[16].set(1.0).at[17:20].set(0.05)

def final_v1(c):
    rotor = mlvjax.FourierRotor(2 * np.pi, cos=c[:16], sin=c[16:])
    return mlvjax.simulate(vehicle, rotor, y0, T, max_steps=2_000_000).v1[-1]

fwd = jax.jit(final_v1)
fwd(coef).block_until_ready()
t = time.perf_counter(); fwd(coef).block_until_ready(); t_fwd = time.perf_counter() - t
rss_fwd = rss_mb()
steps = int(mlvjax.simulate(vehicle, mlvjax.FourierRotor(2 * np.pi, cos=coef[:16], sin=coef[16:]),
                            y0, T, max_steps=2_000_000).num_steps)
grad = jax.jit(jax.grad(final_v1))
grad(coef).block_until_ready()
t = time.perf_counter(); g = grad(coef).block_until_ready(); t_grad = time.perf_counter() - t
print(json.dumps({"T": T, "steps": steps, "rss_forward_mb": rss_fwd, "rss_gradient_mb": rss_mb(),
                  "grad_over_forward": t_grad / t_fwd, "forward_s": t_fwd,
                  "all_steps_mb": steps * 7 * 4 * 8 / 2**20, "grad_finite": bool(np.all(np.isfinite(g)))}))
"""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--T", type=float, nargs="+", default=[1e2, 1e3, 1e4])
    args = p.parse_args(argv)
    import jax

    print(
        f"jax {jax.__version__}, {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}"
    )
    print(
        f"{'T':>8s} {'steps':>8s} {'RSS fwd MB':>11s} {'RSS grad MB':>12s} "
        f"{'grad/fwd':>9s} {'all steps MB':>13s}"
    )
    for T in args.T:
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(T)], capture_output=True, text=True, check=True
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"{r['T']:8.0f} {r['steps']:8d} {r['rss_forward_mb']:11.0f} {r['rss_gradient_mb']:12.0f} "
            f"{r['grad_over_forward']:9.2f} {r['all_steps_mb']:13.1f}"
        )


if __name__ == "__main__":
    main()
