"""The vectorised sin/cos of the vector fields: ulps against numpy over the whole range the
dynamics reaches, exact derivatives, and rotor phases at times far beyond 1e6."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mlvjax
from mlvjax.model._trig import VALID_RANGE, sincos

SINCOS = jax.jit(sincos)


def _ulps(got, want):
    return np.abs(got - want) / np.spacing(np.abs(want))


@pytest.mark.parametrize("hi", [np.pi / 4, 10.0, 1e3, 1e6, VALID_RANGE])
def test_within_2_ulp_of_numpy(hi):
    rng = np.random.default_rng(int(hi) % 1000)
    x = rng.uniform(-hi, hi, 200_000)
    s, c = (np.asarray(a) for a in SINCOS(jnp.asarray(x)))
    assert _ulps(s, np.sin(x)).max() <= 2 and _ulps(c, np.cos(x)).max() <= 2


def test_near_multiples_of_half_pi_and_special_values():
    x = np.arange(-100_000, 100_000) * (np.pi / 2)  # where sin or cos nearly vanishes
    s, c = (np.asarray(a) for a in SINCOS(jnp.asarray(x)))
    assert np.max(np.abs(s - np.sin(x))) < 1e-25 and np.max(np.abs(c - np.cos(x))) < 1e-25
    s, c = (np.asarray(a) for a in SINCOS(jnp.array([0.0, -0.0, 1e-300, np.inf, np.nan])))
    assert s[0] == 0 and c[0] == 1 and s[2] == 1e-300 and c[2] == 1
    assert np.all(np.isnan(s[3:])) and np.all(np.isnan(c[3:]))


def test_beyond_the_range_the_error_is_the_precision_of_x():
    x = np.random.default_rng(1).uniform(VALID_RANGE, 1e12, 100_000)
    s, c = (np.asarray(a) for a in SINCOS(jnp.asarray(x)))
    assert np.all(np.abs(s - np.sin(x)) <= 4 * np.spacing(x) + 4e-16)
    assert np.all(np.abs(c - np.cos(x)) <= 4 * np.spacing(x) + 4e-16)


def test_derivatives():
    x = jnp.linspace(-20, 20, 101)
    ds, dc = jax.jvp(sincos, (x,), (jnp.ones_like(x),))[1]
    np.testing.assert_allclose(ds, np.cos(np.asarray(x)), atol=2e-16)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x)), atol=2e-16)
    g = jax.grad(lambda x: jnp.sum(sincos(x)[0] * sincos(x)[1]))(x)
    np.testing.assert_allclose(g, np.cos(2 * np.asarray(x)), atol=1e-15)


def test_fourier_rotor_at_large_times():
    """kdot at t up to 1e9 equals the unreduced formula to the precision of t."""
    rotor = mlvjax.FourierRotor(period=2 * np.pi, cos=[0.3, 0.1], sin=[1.0, -0.2])
    t = np.array([0.5, 1e3, 1e6 + 0.25, 3e7, 1e9])
    w = np.array([1.0, 2.0])
    want = np.sum(
        w
        * (
            np.array([1.0, -0.2]) * np.cos(np.outer(t, w))
            - np.array([0.3, 0.1]) * np.sin(np.outer(t, w))
        ),
        axis=-1,
    )
    got = np.asarray(jax.vmap(rotor.kdot)(jnp.asarray(t)))
    np.testing.assert_allclose(got, want, atol=8 * 2 * np.spacing(t).max() + 1e-15)
    np.testing.assert_array_less(
        np.abs(got - want)[:2], 1e-14 * np.abs(want[:2]) + np.spacing(t[:2])
    )
