"""A tour of the API, runnable: one solve, a batch of 4096, a gradient.

python experiments/api_tour.py
"""

import time

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import mlvjax
from mlvjax.design import CubeRate, speed_objective

# The paper's Fig. 7 vehicle (eq. param) and rotor k(t) = sin t.
vehicle = mlvjax.Vehicle(
    m0=1.0, I0=1.5, a0=0.7, m=[1.2, 1.2], I=[2.0, 2.0], a=[0.1, 0.2], c=[1.05, 1.10]
)
rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=[1.0])

# One solve: y = [v1, omega, phi_1, phi_2], saved at 5 times.
sol = mlvjax.simulate(vehicle, rotor, [10.0, 1.0, 0.5, 0.5], 2000.0, saveat=np.linspace(0, 2000, 5))
print("v1(t):", np.asarray(sol.v1), " steps:", int(sol.num_steps))

# A batch of 4096 initial conditions, spread over every CPU core.
rng = np.random.default_rng(0)
y0 = np.column_stack(
    [rng.uniform(0.5, 10, 4096), rng.uniform(-1, 1, 4096), rng.uniform(-1, 1, (4096, 2))]
)
start = time.perf_counter()
batch = mlvjax.simulate(vehicle, rotor, y0, 200.0)
print(
    f"batch: {batch.ys.shape}, all succeeded: {bool(np.all(batch.success))}, "
    f"{time.perf_counter() - start:.1f} s (compile included), devices: {len(jax.devices())}"
)


# How to solve is one object (the defaults are defined once), how to batch another.
reference = mlvjax.SolverSettings(solver=diffrax.Dopri8(), rtol=1e-12, atol=1e-14)
ref = mlvjax.simulate(
    vehicle,
    rotor,
    y0[:8],
    200.0,
    settings=reference,
    batch=mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(chunk_size=4)),
)
print(
    "max rel. difference to Dopri8 at rtol 1e-12:",
    float(np.max(np.abs(batch.v1[:8, -1] / ref.v1[:, -1] - 1))),
)

# The theory: the 2^(N+1) fixed points of the inertial motion and their kinds (Proposition 1).
fp = mlvjax.fixed_points(vehicle)
print(dict(zip(fp.labels, fp.kinds)))

# A figure of merit: the growth rate of v1^3 over [20, 200] (its limit is Delta, eq.appr).
rate, aux = speed_objective(vehicle, rotor, y0[:4], 200.0, measure=CubeRate((20.0, 200.0)))
print("rate of v1^3 / Delta:", float(rate / mlvjax.asymptotics.Delta(vehicle, rotor)))


# A gradient: d v1(T) / d (Fourier coefficients of k), by the ensemble engine's discrete
# adjoint (jax.grad and jax.jit take the same engine as a plain call).
def final_speed(sin_coefficients):
    r = mlvjax.FourierRotor(period=2 * np.pi, sin=sin_coefficients)
    return mlvjax.simulate(vehicle, r, [10.0, 1.0, 0.5, 0.5], 200.0).v1[-1]


print("d v1(200) / d sin:", np.asarray(jax.grad(final_speed)(jnp.array([1.0, 0.0]))))
