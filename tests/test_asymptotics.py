"""Proposition 2 (the rotor-driven speedup) and the tools that measure it."""

import jax.numpy as jnp
import numpy as np
import pytest

import mlvjax
from mlvjax import asymptotics
from mlvjax.model.presets import fig7_rotor, fig7_vehicle, waveforms


def test_delta_and_coefficients():
    v, r = fig7_vehicle(), fig7_rotor()
    assert float(asymptotics.Delta(v, r)) == pytest.approx(3 * 0.5 / (0.7 * 3.4))
    alpha, beta = asymptotics.coefficients(jnp.array(0.3), v, r)
    assert float(alpha) == pytest.approx(-np.cos(0.3) / 0.7)
    np.testing.assert_allclose(beta, [-1.05 * float(alpha), 1.10 * float(alpha)])
    # the laws are the coefficients times p^2 = v1^-2 (theta) and times p (omega = q v1)
    t = jnp.array(123.0)
    v1 = asymptotics.v1_law(t, v, r)
    np.testing.assert_allclose(
        asymptotics.theta_law(t, v, r), beta * 0 + asymptotics.coefficients(t, v, r)[1] / v1**2
    )
    assert float(asymptotics.omega_law(t, v, r)) == pytest.approx(
        float(asymptotics.coefficients(t, v, r)[0] / v1)
    )


def test_fits_recover_known_laws():
    ts = np.geomspace(10, 1e5, 400)
    v1 = (27.0 + 0.8 * ts) ** (1 / 3) * (1 + 1e-3 * np.sin(ts))
    rate, err = asymptotics.cube_growth_rate(ts, v1, 1e4, with_error=True)
    assert float(rate) == pytest.approx(0.8, rel=2e-3) and float(err) < 0.01
    fit = asymptotics.fit_power_law(ts, 2.0 * ts**0.3, 100.0)
    assert float(fit["exponent"]) == pytest.approx(0.3, abs=1e-12)
    assert float(fit["prefactor"]) == pytest.approx(2.0, rel=1e-10)
    np.testing.assert_allclose(asymptotics.local_exponent(ts, 5 * ts ** (1 / 3)), 1 / 3, atol=1e-12)


def test_rate_does_not_depend_on_mu():
    mus = np.array([[0.0, 0.0], [1.0, -0.5], [-0.5, 2.0]])
    vehicles = mlvjax.Vehicle.from_reduced(
        b=np.full(3, 0.7),
        m=np.full(3, 3.4),
        J=np.full(3, 2.0),
        mu=mus,
        c=np.tile([1.05, 1.10], (3, 1)),
    )
    ts = np.linspace(0, 3000, 301)
    sol = mlvjax.simulate(vehicles, fig7_rotor(), [10.0, 0.0, 0.0, 0.0], 3000.0, saveat=ts)
    rates = np.asarray(asymptotics.cube_growth_rate(ts, sol.v1, 1500.0))
    np.testing.assert_allclose(rates, rates[0], rtol=2e-3)


def test_finite_speed_factor():
    """Limits of the finite-speed correction: 1 as v1 -> infinity; for k = sin t exactly
    (b v1)^2 / ((b v1)^2 + J^2)."""
    v, waves = fig7_vehicle(), waveforms()
    b, J = 0.7, float(v.J)
    for v1 in (5.0, 40.0):
        assert float(asymptotics.finite_speed_factor(v1, v, waves["sin t"])) == pytest.approx(
            (b * v1) ** 2 / ((b * v1) ** 2 + J**2), rel=1e-10
        )
    for r in waves.values():
        assert float(asymptotics.finite_speed_factor(1e6, v, r)) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(waveforms()))
@pytest.mark.parametrize("N", [0, 2])
def test_proposition_2_rate_over_the_last_decade(N, name):
    """v1(0) = 10 to t = 1e5: the slope of v1^3 over [1e4, 1e5] approaches Delta, closer than
    over [1e3, 1e4], and the local exponent nears 1/3. Within 2 % of Delta for the smooth
    waveforms; the piecewise-linear one (kdot jumps, strong high harmonics) is still 4 %
    short at v1 ~ 40, as the finite-speed correction derived in
    ``asymptotics.finite_speed_factor`` says: against Delta times that factor every waveform
    is within 1 % (the derivation wins over the leading-order law)."""
    vehicle = fig7_vehicle() if N == 2 else mlvjax.Vehicle(m0=1.0, I0=1.5, a0=0.7)
    out = asymptotics.check_proposition2(
        vehicle,
        waveforms()[name],
        np.r_[10.0, 0.0, np.zeros(N)],
        1e5,
        settings=mlvjax.PRECISE.replace(rtol=1e-8, atol=1e-10),
    )
    assert out["success"]
    assert abs(out["rate_finite_speed"] - 1) < 0.01
    if name != "piecewise linear":
        assert abs(out["rate_last"] - 1) < 0.02
    assert abs(out["rate_last"] - 1) < abs(out["rate_prev"] - 1)
    assert abs(out["exponent_end"] - 1 / 3) < 0.02


@pytest.mark.slow
@pytest.mark.parametrize("name", list(waveforms()))
def test_proposition_2_laws_for_omega_and_theta(name):
    """v1(0) = 300 (the regime of Proposition 2) to t = 1e4: the rate is Delta within 2 %,
    and omega and theta_i follow eq.appr within 5 % of their amplitude (laws in the measured
    v1) for the smooth waveforms. Where kdot jumps, omega and theta (continuous) cannot
    follow the law's jump: there the RMS error is the measure, and it must shrink as v1
    grows (measured at v1 ~ 300: about 5 % for omega, 12 % for theta)."""
    out = asymptotics.check_proposition2(
        fig7_vehicle(),
        waveforms()[name],
        [300.0, 0.0, 0.0, 0.0],
        1e4,
        settings=mlvjax.PRECISE.replace(rtol=1e-8, atol=1e-10),
    )
    assert out["success"] and abs(out["rate_last"] - 1) < 0.02
    if name == "piecewise linear":
        slower = asymptotics.check_proposition2(
            fig7_vehicle(),
            waveforms()[name],
            [100.0, 0.0, 0.0, 0.0],
            1e4,
            settings=mlvjax.PRECISE.replace(rtol=1e-8, atol=1e-10),
        )
        assert out["omega_rms_err"] < 0.10
        assert out["omega_rms_err"] < 0.8 * slower["omega_rms_err"]
        assert out["theta_rms_err"] < 0.8 * slower["theta_rms_err"]
    else:
        assert out["omega_err"] < 0.05 and out["theta_err"] < 0.05
