"""Shared test helpers: random vehicles and states (the fixtures are in conftest.py)."""

from pathlib import Path

import numpy as np

import mlvjax


def lowest_pins() -> dict[str, str]:
    """{package: version} of .ci/lowest.txt, the lowest versions CI's first leg installs."""
    path = Path(__file__).resolve().parents[1] / ".ci" / "lowest.txt"
    lines = [x.strip() for x in path.read_text().splitlines()]
    return dict(line.split("==") for line in lines if line and not line.startswith("#"))


def random_vehicle(N: int, seed: int) -> mlvjax.Vehicle:
    """A random physical vehicle: every mass, inertia and length positive, a_i in (0, 2 c_i)."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.5, 1.5, N)
    return mlvjax.Vehicle(
        m0=rng.uniform(0.5, 2),
        I0=rng.uniform(0.3, 2),
        a0=rng.uniform(0.2, 1.0),
        m=rng.uniform(0.5, 2, N),
        I=rng.uniform(0.2, 2, N),
        a=rng.uniform(0.1, 1.9) * c,
        c=c,
    )


def random_state(N: int, seed: int, v_scale: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(seed + 1000)
    return np.concatenate([[rng.normal() * v_scale, rng.normal()], rng.uniform(-3, 3, N)])


def random_states(n: int, seed: int = 0, v_max: float = 6.0) -> np.ndarray:
    """n states [v1, omega, phi_1, phi_2] of an N = 2 vehicle: v1 in [0.5, v_max], omega and
    each phi in [-1, 1]."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(0.5, v_max, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, 2))]
    )
