"""The README's API tour, runnable: one solve, a batch of 4096, a gradient.

    python experiments/api_tour.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

import mlvjax

# The paper's Fig. 9 vehicle (eq. param) and rotor k(t) = sin t.
vehicle = mlvjax.Vehicle(m0=1.0, I0=1.5, a0=0.7, m=[1.2, 1.2], I=[2.0, 2.0], a=[0.1, 0.2],
                         c=[1.05, 1.10])
rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=[1.0])

# One solve: y = [v1, omega, phi_1, phi_2], saved at 5 times.
sol = mlvjax.simulate(vehicle, rotor, [10.0, 1.0, 0.5, 0.5], 2000.0,
                      saveat=np.linspace(0, 2000, 5))
print("v1(t):", np.asarray(sol.v1), " steps:", int(sol.num_steps))

# A batch of 4096 initial conditions, spread over every CPU core.
rng = np.random.default_rng(0)
y0 = np.column_stack([rng.uniform(0.5, 10, 4096), rng.uniform(-1, 1, 4096),
                      rng.uniform(-1, 1, (4096, 2))])
start = time.perf_counter()
batch = mlvjax.simulate(vehicle, rotor, y0, 200.0)
print(f"batch: {batch.ys.shape}, all succeeded: {bool(np.all(batch.success))}, "
      f"{time.perf_counter() - start:.1f} s (compile included), devices: {len(jax.devices())}")


# A gradient: d v1(T) / d (Fourier coefficients of k).
def final_speed(sin_coefficients):
    r = mlvjax.FourierRotor(period=2 * np.pi, sin=sin_coefficients)
    return mlvjax.simulate(vehicle, r, [10.0, 1.0, 0.5, 0.5], 200.0).v1[-1]


print("d v1(200) / d sin:", np.asarray(jax.grad(final_speed)(jnp.array([1.0, 0.0]))))
