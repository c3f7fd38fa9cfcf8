"""Sensitivities and Lyapunov spectra by the variational equations (TangentForm), against
independent references: central differences of the solve, Liouville's phase-volume law,
the eigenvalues of the Jacobian at a fixed point, and differences of nearby trajectories."""

import jax
import numpy as np
import pytest

import mlvjax
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
from mlvjax.solve import TangentForm, split_tangent_state, tangent_state

VEHICLE, ROTOR = fig7_vehicle(), fig7_rotor()


def _states(n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.5, 6, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, (n, 2))])


def test_sensitivities_equal_central_differences():
    y0, T, h = _states(6, 0), 30.0, 1e-6
    s = mlvjax.sensitivities(VEHICLE, ROTOR, y0, T)
    assert np.all(s.result == 0)
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        up = np.asarray(mlvjax.simulate(VEHICLE, ROTOR, y0 + e, T).ys[:, -1])
        down = np.asarray(mlvjax.simulate(VEHICLE, ROTOR, y0 - e, T).ys[:, -1])
        fd = (up - down) / (2 * h)
        np.testing.assert_allclose(s.jacobian[..., j], fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(s.d_v1, s.jacobian[:, 0, :])
    # the tangent solve's own trajectory is the plain one
    plain = np.asarray(mlvjax.simulate(VEHICLE, ROTOR, y0, T).ys[:, -1])
    np.testing.assert_allclose(s.final, plain, rtol=1e-7)


@pytest.mark.parametrize("base", [mlvjax.PhiForm(), mlvjax.ThetaForm()])
@pytest.mark.parametrize("k", [None, 2])
def test_variational_field_on_rows_equals_the_flat_one(base, k):
    """TangentForm's two definitions of the variational equations agree: ``rates`` on rows
    (the ensemble engine's, J's columns by JVPs of the fused field) and ``vector_field`` on
    one flat state (diffrax's, J by jacfwd), lane by lane, per-lane vehicles included."""
    import equinox as eqx
    import jax.numpy as jnp

    form = TangentForm(base, k)
    rng = np.random.default_rng(7)
    lanes = 6
    size = form.state_size(2)
    y = rng.normal(size=(lanes, size)) + np.r_[3.0, np.zeros(size - 1)]
    t = rng.uniform(0, 10, lanes)
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (lanes,) + x.shape), VEHICLE.reduced())
    params = eqx.tree_at(lambda p: p.c, params, params.c * rng.uniform(0.8, 1.2, (lanes, 2)))
    flat = jax.vmap(lambda t, y, p: form.vector_field(t, y, p, ROTOR))(t, y, params)
    rows = jnp.stack(form.rates(list(y.T), params, jax.vmap(ROTOR.kdot)(t))).T
    np.testing.assert_allclose(rows, flat, rtol=1e-12, atol=1e-12)


def test_parameter_sensitivities_equal_central_differences_and_the_tangent_solve():
    """Reverse mode per trajectory (the discrete adjoint): d v1(T) / d c_1, d sin_1, d y(0)
    against central differences of independent solves and the variational equations; a
    trajectory that fails has NaN derivatives, the others are untouched by it."""
    import equinox as eqx

    y0, T, h = _states(3, 4), 20.0, 1e-6
    ps = mlvjax.parameter_sensitivities(VEHICLE, ROTOR, y0, T)
    assert np.all(ps.result == 0) and ps.vehicle.c.shape == (3, 2) and ps.rotor.sin.shape == (3, 1)

    def v1(vehicle, rotor):
        return np.asarray(mlvjax.simulate(vehicle, rotor, y0, T).v1[:, -1])

    dc = np.array([h, 0.0])
    fd_c = (v1(eqx.tree_at(lambda v: v.c, VEHICLE, VEHICLE.c + dc), ROTOR)
            - v1(eqx.tree_at(lambda v: v.c, VEHICLE, VEHICLE.c - dc), ROTOR)) / (2 * h)
    fd_s = (v1(VEHICLE, eqx.tree_at(lambda r: r.sin, ROTOR, ROTOR.sin + h))
            - v1(VEHICLE, eqx.tree_at(lambda r: r.sin, ROTOR, ROTOR.sin - h))) / (2 * h)
    np.testing.assert_allclose(ps.vehicle.c[:, 0], fd_c, rtol=1e-6)
    np.testing.assert_allclose(ps.rotor.sin[:, 0], fd_s, rtol=1e-6)
    np.testing.assert_allclose(ps.d_v1_d_y0, mlvjax.sensitivities(VEHICLE, ROTOR, y0, T).d_v1, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ps.v1, v1(VEHICLE, ROTOR), rtol=1e-12)
    short = mlvjax.parameter_sensitivities(VEHICLE, ROTOR, y0, T, settings=mlvjax.SolverSettings(max_steps=400))
    failed = short.result != 0
    assert failed.any() and not failed.all()
    assert np.all(np.isnan(short.vehicle.c[failed])) and np.all(np.isfinite(short.vehicle.c[~failed]))


@pytest.mark.slow
def test_few_tangents_equal_the_full_jacobian_applied():
    """k tangent vectors by Jacobian-vector products == the full variational solve times V0."""
    y0 = _states(4, 1)
    V0 = np.linalg.qr(np.random.default_rng(2).normal(size=(4, 2)))[0]
    full = mlvjax.sensitivities(VEHICLE, ROTOR, y0, 20.0)
    sol = mlvjax.simulate(VEHICLE, ROTOR, tangent_state(y0, np.broadcast_to(V0, (4, 4, 2))), 20.0,
                          form=TangentForm(n_tangents=2))
    _, V, D = split_tangent_state(np.asarray(sol.ys[:, -1]), 4, 2)
    assert D is None
    np.testing.assert_allclose(V, full.jacobian @ V0, rtol=1e-6, atol=1e-8)


def test_exponents_sum_to_the_mean_divergence():
    """Phase-volume law: sum_i lambda_i = <div f>, the divergence integrated on its own."""
    L = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, _states(4, 3), 200.0, interval=2.0)
    assert np.all(L.result == 0) and L.exponents.shape == (4, 4)
    np.testing.assert_allclose(L.exponents.sum(axis=-1), L.divergence_mean, rtol=1e-6)
    assert np.all(np.diff(L.exponents, axis=-1) <= 0)  # descending


@pytest.mark.slow
def test_exponents_at_a_fixed_point_tend_to_the_jacobian_eigenvalues():
    """k = 0, from the fixed point v1 = 2, omega = 0, phi = 0 (straight motion): the
    exponents tend to the real parts of the eigenvalues of J there, at a rate 1/T."""
    zero, ystar = mlvjax.ZeroRotor(), np.array([2.0, 0.0, 0.0, 0.0])
    J = jax.jacfwd(lambda y: mlvjax.reduced_vector_field(0.0, y, VEHICLE.reduced(), zero))(ystar)
    eig = np.sort(np.linalg.eigvals(np.asarray(J)).real)[::-1]
    errors = []
    for T, interval in ((150.0, 2.0), (1200.0, 4.0)):  # tangents kept well above atol
        L = mlvjax.lyapunov_spectrum(VEHICLE, zero, ystar, T, interval=interval)
        errors.append(np.max(np.abs(L.exponents - eig)))
        np.testing.assert_allclose(L.exponents.sum(), np.trace(np.asarray(J)), rtol=1e-6)
    assert errors[1] < 5e-3 and errors[1] < errors[0] / 4


@pytest.mark.slow
def test_largest_exponent_does_not_depend_on_the_interval_or_basis():
    y0, T = _states(3, 4), 100.0
    a = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=0.5)
    b = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=1.0)
    # the leading j-volumes grow the same whatever the re-orthonormalisation interval (while
    # the fastest-shrinking tangent stays resolved: |lambda_min| interval <~ 8 here)
    np.testing.assert_allclose(a.exponents, b.exponents, atol=1e-5)
    # another initial tangent: the same largest exponent, to the transient's O(1/T)
    # (log |u . e_1| / T for u's component u . e_1 along the leading direction)
    T = 400.0
    first = [mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=5.0, n_exponents=1,
                                      basis=np.random.default_rng(seed).normal(size=(4, 1)))
             for seed in (5, 6)]
    assert first[0].exponents.shape == (3, 1) and first[0].divergence_mean is None
    np.testing.assert_allclose(first[0].exponents, first[1].exponents, atol=4 / T)


def test_largest_exponent_matches_nearby_trajectories():
    """One segment, one tangent u: (1/T) log |V(T) u| against two trajectories 1e-7 apart."""
    y0, T, delta = _states(3, 6), 40.0, 1e-7
    u = np.array([0.3, -0.5, 0.6, 0.55])
    u /= np.linalg.norm(u)
    L = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=T, n_exponents=1, basis=u[:, None])
    a = np.asarray(mlvjax.simulate(VEHICLE, ROTOR, y0, T, settings=mlvjax.PRECISE).ys[:, -1])
    b = np.asarray(mlvjax.simulate(VEHICLE, ROTOR, y0 + delta * u, T, settings=mlvjax.PRECISE).ys[:, -1])
    fd = np.log(np.linalg.norm(b - a, axis=-1) / delta) / T
    np.testing.assert_allclose(L.exponents[:, 0], fd, atol=1e-4)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_exponents": 0}, "n_exponents must be in"),
    ({"n_exponents": 5}, "n_exponents must be in"),
    ({"interval": 0.0}, "interval must be in"),
    ({"interval": 100.0}, "interval must be in"),
    ({"basis": np.eye(3)}, "basis must have shape"),
])
def test_bad_lyapunov_input_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, _states(2, 0), 10.0, **kwargs)
