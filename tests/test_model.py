"""Parameters, rotors and vector fields, against independent references."""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_state, random_vehicle

import mlvjax


def naive_reduced_rhs(t, y, vehicle, kdot):
    """eq_dvdw and eq_dphi typed in from the paper with explicit double loops (O(N^2))."""
    red = vehicle.reduced()
    b, m, J = float(red.b), float(red.mass), float(red.J)
    mu, c = np.asarray(red.mu), np.asarray(red.c)
    N = len(c)
    v1, om, phi = y[0], y[1], y[2:]
    theta = [
        (-1) ** (i + 1) * phi[i - 1] + 2 * sum((-1) ** (j + 1) * phi[j - 1] for j in range(1, i))
        for i in range(1, N + 1)
    ]
    Phi0 = m + sum(mu[i] * np.sin(theta[i]) ** 2 for i in range(N))
    Phi1 = sum(
        mu[i]
        * np.sin(2 * theta[i])
        * (np.sin(theta[i]) / (2 * c[i]) + sum(np.sin(theta[j]) / c[j] for j in range(i)))
        for i in range(N)
    )
    Phi2 = 0.5 * sum(mu[i] * np.sin(2 * theta[i]) for i in range(N))
    v1d = (b * om**2 + Phi1 * v1**2 + Phi2 * om * v1) / Phi0
    omd = (-b * om * v1 - kdot(t)) / J
    phid = [(-1) ** i * v1 / c[i - 1] * np.sin(theta[i - 1]) - om for i in range(1, N + 1)]
    return np.array([v1d, omd, *phid])


def test_derived_parameters():
    v = mlvjax.Vehicle(
        m0=2.0, I0=0.5, a0=0.3, m=[1.0, 3.0], I=[0.7, 0.2], a=[0.4, 0.1], c=[1.0, 0.5]
    )
    assert float(v.J) == pytest.approx(0.5 + 2.0 * 0.09)
    assert float(v.mass) == pytest.approx(6.0)
    assert float(v.b) == pytest.approx(0.6)
    np.testing.assert_allclose(
        v.mu, [(0.7 + 0.4 * (0.4 - 2)) / 1.0, (0.2 + 3 * 0.1 * (0.1 - 1)) / 0.25]
    )
    assert v.N == 2 and v.batch_shape == ()


def test_derived_parameters_on_the_host_equal_jax_arithmetic():
    """A concrete vehicle's J, mass, b and mu are computed on the host (numpy, compiling
    nothing): bit for bit JAX's eager arithmetic, and a traced vehicle's to rounding (XLA
    may fuse the operations), for single and batched vehicles."""
    single = random_vehicle(5, seed=4)
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *(random_vehicle(3, s) for s in range(6)))
    for v in (single, batch):
        eager = {
            "J": v.I0 + v.m0 * v.a0**2,
            "mass": v.m0 + jnp.sum(v.m, axis=-1),
            "b": v.m0 * v.a0,
            "mu": (v.I + v.m * v.a * (v.a - 2 * v.c)) / v.c**2,
        }
        traced = jax.jit(lambda v: {name: getattr(v, name) for name in eager})(v)
        for name, value in eager.items():
            assert isinstance(getattr(v, name), jax.Array)
            np.testing.assert_array_equal(getattr(v, name), value)
            np.testing.assert_allclose(getattr(v, name), traced[name], rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("N", [0, 1, 3])
def test_from_reduced_round_trip(N):
    rng = np.random.default_rng(N)
    mu = rng.uniform(-0.4, 1.0, N)
    c = rng.uniform(0.5, 1.5, N)
    v = mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, mu=mu, c=c)
    np.testing.assert_allclose([v.b, v.mass, v.J], [0.5, 3.0, 1.0], rtol=1e-14)
    np.testing.assert_allclose(v.mu, mu, atol=1e-14)
    assert np.all(np.asarray(v.m) > 0) and np.all(np.asarray(v.I) > 0) and float(v.I0) > 0


def test_B_is_an_involution_and_maps_agree():
    for N in range(0, 9):
        B = mlvjax.model.B_matrix(N)
        np.testing.assert_array_equal(B @ B, np.eye(N, dtype=int))
        if N:
            np.testing.assert_allclose(np.linalg.inv(B), mlvjax.model.B_inverse(N), atol=1e-12)
            assert round(abs(np.linalg.det(B))) == 1  # unimodular
        phi = np.random.default_rng(N).uniform(-3, 3, N)
        np.testing.assert_allclose(mlvjax.theta_from_phi(jnp.asarray(phi)), B @ phi, atol=1e-14)
        np.testing.assert_allclose(
            mlvjax.model.phi_from_theta(mlvjax.theta_from_phi(phi)), phi, atol=1e-13
        )


@pytest.mark.parametrize("N", [0, 1, 2, 5, 8, 40])  # 40: past the unrolled sums, jnp.cumsum
def test_vector_field_matches_naive_double_sums(N):
    v = random_vehicle(N, seed=N)
    rotor = mlvjax.FourierRotor(period=3.0, cos=[0.3, -0.2], sin=[1.0, 0.5])
    for s in range(3):
        y = random_state(N, seed=10 * N + s)
        t = 0.37 * s
        got = mlvjax.reduced_vector_field(t, jnp.asarray(y), v, rotor)
        want = naive_reduced_rhs(t, y, v, lambda t: float(rotor.kdot(t)))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("N", [1, 3, 6])
def test_theta_form_is_the_phi_form_in_other_coordinates(N):
    """theta = B phi is linear, so theta' must equal B phi' at every state (eq_dvdwk)."""
    v = random_vehicle(N, seed=N)
    rotor = mlvjax.FourierRotor(period=2.0, sin=[0.7])
    B = mlvjax.model.B_matrix(N)
    for s in range(3):
        y = random_state(N, seed=s)
        f_phi = np.asarray(mlvjax.reduced_vector_field(0.3, jnp.asarray(y), v, rotor))
        y_theta = np.concatenate([y[:2], B @ y[2:]])
        f_theta = np.asarray(mlvjax.model.theta_vector_field(0.3, jnp.asarray(y_theta), v, rotor))
        np.testing.assert_allclose(f_theta[:2], f_phi[:2], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(f_theta[2:], B @ f_phi[2:], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("N", [0, 2, 5])
def test_energy_rate_is_zero_without_rotor_and_kdot_omega_with(N):
    """dE/dt = 0 at k = 0 (eqE); with a rotor, dE/dt = -kdot omega (the rotor's work)."""
    v = random_vehicle(N, seed=N + 3)
    rotor = mlvjax.FourierRotor(period=2.5, cos=[0.4], sin=[0.9])
    for s in range(4):
        y = jnp.asarray(random_state(N, seed=s))
        for r, expected in (
            (mlvjax.ZeroRotor(), 0.0),
            (rotor, -float(rotor.kdot(0.2)) * float(y[1])),
        ):
            f = mlvjax.reduced_vector_field(0.2, y, v, r)
            _, dE = jax.jvp(lambda y: mlvjax.energy(y, v), (y,), (f,))
            assert float(dE) == pytest.approx(
                expected, abs=1e-12 * (1 + float(mlvjax.energy(y, v)))
            )


def test_mu_zero_decouples_velocities_from_angles():
    v = mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, c=[1.0, 1.5])
    rotor = mlvjax.FourierRotor(period=6.0, sin=[1.0])
    f = [
        mlvjax.reduced_vector_field(0.1, jnp.array([1.3, -0.4, p1, p2]), v, rotor)[:2]
        for p1, p2 in [(0.0, 0.0), (2.0, -1.0), (-2.5, 3.0)]
    ]
    np.testing.assert_allclose(f[0], f[1], atol=1e-14)
    np.testing.assert_allclose(f[0], f[2], atol=1e-14)


def test_rotors_kdot_and_mean():
    P = 2.7
    four = mlvjax.FourierRotor(period=P, cos=[0.5, -0.3], sin=[1.0, 0.2])
    pl = mlvjax.PiecewiseLinearRotor(period=P, values=[0.0, 1.0, 0.5, -1.0])
    fn = mlvjax.FunctionRotor(lambda t: jnp.sin(2 * jnp.pi * t / P) ** 3, period=P)
    ts = np.linspace(0.01, 2 * P, 37) + 1e-3
    for r in (four, fn):
        h = 1e-6
        fd = (np.asarray(r.k(ts + h)) - np.asarray(r.k(ts - h))) / (2 * h)
        np.testing.assert_allclose(r.kdot(ts), fd, rtol=1e-7, atol=1e-7)
    # periodicity and node values
    np.testing.assert_allclose(
        pl.k(np.array([0.0, P / 4, P / 2, 3 * P / 4, P])), [0, 1, 0.5, -1, 0], atol=1e-14
    )
    np.testing.assert_allclose(four.k(ts), four.k(ts + P), atol=1e-12)
    # <kdot^2> against an independent quadrature (scipy)
    from scipy.integrate import quad

    for r in (four, pl, fn):
        points = np.arange(1, 4) * P / 4 if r is pl else None
        ref = quad(lambda t: float(r.kdot(t)) ** 2, 0, P, points=points, limit=200)[0] / P
        assert float(r.mean_kdot_sq()) == pytest.approx(ref, rel=1e-9)
    assert float(mlvjax.ZeroRotor().mean_kdot_sq()) == 0.0


@pytest.mark.parametrize("M", [pytest.param(1, marks=pytest.mark.slow), 3, 16])
def test_fourier_rotor_harmonics_and_derivatives_match_direct_sums(M):
    """FourierRotor sums its harmonics by a rotation recurrence (one sincos) and
    differentiates through harmonics factored as e^{inx} = e^{i(l+1)x} e^{iphx} (a custom
    JVP): k, kdot and their derivatives in the period and the coefficients must equal the
    direct sums of M sines and cosines (numpy values, jnp autodiff), at rotor times up to
    1e7 and for a batch under vmap; M = 1 and 3 are the factorisation's edge cases (one
    base; a last block of one harmonic)."""
    rng = np.random.default_rng(5)
    P = 2.3
    a, b = rng.normal(size=M), rng.normal(size=M)
    rotor = mlvjax.FourierRotor(P, cos=a, sin=b)
    ts = np.concatenate([np.linspace(-40.0, 40.0, 401), rng.uniform(1e5, 1e7, 200)])
    n = np.arange(1, M + 1)
    # the rotor's own reduction of t, t - P floor(t / P) rounded once (a fused multiply-add,
    # as XLA compiles it); its rounding, ulp(t), is the precision of t itself
    reduced = [float(Fraction(t) - Fraction(P) * int(m)) for t, m in zip(ts, np.floor(ts / P))]
    x = 2 * np.pi * n * np.asarray(reduced)[:, None] / P
    k = (a * np.cos(x) + b * np.sin(x)).sum(-1)
    kdot = (2 * np.pi * n / P * (b * np.cos(x) - a * np.sin(x))).sum(-1)
    np.testing.assert_allclose(rotor.k(ts), k, rtol=0, atol=1e-13 * np.abs(k).max())
    np.testing.assert_allclose(rotor.kdot(ts), kdot, rtol=0, atol=1e-13 * np.abs(kdot).max())

    def direct_kdot(period, cos, sin, t):
        w = 2 * jnp.pi * jnp.arange(1, M + 1) / period
        phase = w * (t - period * jnp.floor(t / period))[..., None]
        return jnp.sum(w * (sin * jnp.cos(phase) - cos * jnp.sin(phase)), -1)

    ts_short = jnp.asarray(ts[::7])
    loss = lambda fn: lambda p, c, s: jnp.sum(jnp.sin(fn(p, c, s, ts_short)))  # noqa: E731
    ours = loss(lambda p, c, s, t: mlvjax.FourierRotor(p, cos=c, sin=s).kdot(t))
    args = (jnp.asarray(P), jnp.asarray(a), jnp.asarray(b))
    # jitted: each a program of its own, not one eager program per operation
    for got, want in zip(
        jax.jit(jax.grad(ours, argnums=(0, 1, 2)))(*args),
        jax.jit(jax.grad(loss(direct_kdot), argnums=(0, 1, 2)))(*args),
    ):
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11 * np.abs(want).max())
    tangent = (jnp.asarray(0.3), jnp.asarray(rng.normal(size=M)), jnp.asarray(rng.normal(size=M)))
    np.testing.assert_allclose(
        jax.jit(lambda *x: jax.jvp(ours, x, tangent)[1])(*args),
        jax.jit(lambda *x: jax.jvp(loss(direct_kdot), x, tangent)[1])(*args),
        rtol=1e-11,
    )
    batch = mlvjax.FourierRotor([P, 1.7], cos=np.stack([a, b]), sin=np.stack([b, -a]))
    one_by_one = [
        mlvjax.FourierRotor(p, cos=c, sin=s).k(ts_short) for p, c, s in ((P, a, b), (1.7, b, -a))
    ]
    np.testing.assert_allclose(
        jax.vmap(lambda r: r.k(ts_short))(batch), np.stack(one_by_one), rtol=1e-14, atol=1e-14
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(m0=0.0), "m0 must be > 0"),
        (dict(I0=-1.0), "I0 must be > 0"),
        (dict(a0=-0.1), "a0 must be >= 0"),
        (dict(m=[1.0, -1.0]), "m must be > 0"),
        (dict(I=[1.0, 0.0]), "I must be > 0"),
        (dict(c=[1.0, 0.0]), "c must be > 0"),
        (dict(a=[1.0]), "same length|length N"),
        (dict(a=[np.nan, 0.1]), "a must be finite"),
    ],
)
def test_bad_vehicle_raises(kwargs, match):
    base = dict(m0=1.0, I0=1.5, a0=0.7, m=[1.2, 1.2], I=[2.0, 2.0], a=[0.1, 0.2], c=[1.05, 1.1])
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        mlvjax.Vehicle(**base)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(b=-0.1), "b must be >= 0"),
        (dict(J=0.0), "J must be > 0"),
        (dict(m=0.0), "m must be > 0"),
        (dict(mu=[-2.0, -1.5]), "Phi0 > 0"),
        (dict(mu=[0.1]), "same length"),
        (dict(b=2.0), "no physical vehicle"),
    ],
)
def test_bad_reduced_parameters_raise(kwargs, match):
    base = dict(b=0.5, m=3.0, J=1.0, mu=[0.0, 0.0], c=[1.0, 1.5])
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        mlvjax.Vehicle.from_reduced(**base)


def test_bad_rotor_raises():
    with pytest.raises(ValueError, match="period must be > 0"):
        mlvjax.FourierRotor(period=0.0, sin=[1.0])
    with pytest.raises(ValueError, match="same number of harmonics"):
        mlvjax.FourierRotor(period=1.0, cos=[1.0], sin=[1.0, 2.0])
    with pytest.raises(ValueError, match="at least 2 nodes"):
        mlvjax.PiecewiseLinearRotor(period=1.0, values=[1.0])
    with pytest.raises(ValueError, match="no period"):
        mlvjax.FunctionRotor(jnp.sin).mean_kdot_sq()


@pytest.mark.parametrize("N", [0, 1, 3])
def test_geometry_matches_the_paper_formulas(N):
    """r_Ci = r_C - 2 sum_{j<i} c_j tau_j - c_i tau_i (eq_f); centres of mass as in eq.T_0."""
    v = random_vehicle(N, seed=N + 11)
    rng = np.random.default_rng(N)
    x, y, psi = rng.normal(size=3)
    phi = rng.uniform(-3, 3, N)
    c, a = np.asarray(v.c), np.asarray(v.a)
    tau = [np.array([np.cos(psi + p), np.sin(psi + p)]) for p in phi]
    rC = np.array([x, y])
    want_wheels = [rC] + [
        rC - 2 * sum(c[j] * tau[j] for j in range(i)) - c[i] * tau[i] for i in range(N)
    ]
    want_coms = [rC + float(v.a0) * np.array([np.cos(psi), np.sin(psi)])] + [
        rC - 2 * sum(c[j] * tau[j] for j in range(i)) - a[i] * tau[i] for i in range(N)
    ]
    np.testing.assert_allclose(
        mlvjax.wheel_points(x, y, psi, phi, v.c), np.array(want_wheels), atol=1e-13
    )
    np.testing.assert_allclose(
        mlvjax.centres_of_mass(x, y, psi, phi, v), np.array(want_coms), atol=1e-13
    )
    hinges = np.asarray(mlvjax.hinges(x, y, psi, phi, v.c))
    assert hinges.shape == (N + 1, 2)
    np.testing.assert_allclose(np.linalg.norm(np.diff(hinges, axis=0), axis=1), 2 * c, rtol=1e-13)


@pytest.mark.parametrize("N", [0, 3])
def test_divergence_formula_equals_the_trace_of_the_jacobian(N):
    """reduced_divergence / theta_divergence (derived by hand from eq_dvdw, eq_dphi and
    eq_dvdwk) equal trace(d f / d y) by jax.jacfwd of the vector fields, on rows over a
    batch of states; the two forms' divergences agree (theta = B phi, B constant)."""
    from mlvjax.model import (
        reduced_divergence,
        reduced_vector_field,
        theta_divergence,
        theta_from_phi,
        theta_vector_field,
    )

    vehicle = random_vehicle(N, seed=N + 11).reduced()
    rotor = mlvjax.FourierRotor(3.0, sin=[0.7, 0.2])
    y = jnp.stack([jnp.asarray(random_state(N, seed=s)) for s in range(6)])  # (6, N + 2)
    theta_y = jnp.concatenate([y[:, :2], theta_from_phi(y[:, 2:])], axis=1)
    for fn, div, states in (
        (reduced_vector_field, reduced_divergence, y),
        (theta_vector_field, theta_divergence, theta_y),
    ):
        want = jax.vmap(lambda z: jnp.trace(jax.jacfwd(lambda w: fn(0.4, w, vehicle, rotor))(z)))(
            states
        )
        got = div(list(states.T), vehicle)
        np.testing.assert_allclose(
            got, want, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(want)))
        )
    np.testing.assert_allclose(
        theta_divergence(list(theta_y.T), vehicle),
        reduced_divergence(list(y.T), vehicle),
        rtol=1e-12,
        atol=1e-13,
    )
