"""Sensitivities and Lyapunov spectra by the variational equations (TangentForm), against
independent references: central differences of the solve, Liouville's phase-volume law,
the eigenvalues of the Jacobian at a fixed point, and differences of nearby trajectories."""

import jax
import numpy as np
import pytest
from helpers import random_states

import mlvjax
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
from mlvjax.solve import TangentForm, split_tangent_state, tangent_state

VEHICLE, ROTOR = fig7_vehicle(), fig7_rotor()


def test_sensitivities_equal_central_differences():
    y0, T, h = random_states(6, 0), 30.0, 1e-6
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
@pytest.mark.parametrize(
    "k, frame, formula",
    [(None, False, True), (None, False, False), (2, False, True), (None, True, True)],
)
def test_variational_field_on_rows_equals_the_flat_one(base, k, frame, formula, monkeypatch):
    """TangentForm's two definitions of the variational equations (and of the continuous
    QR frame's) agree: ``rates`` on rows (the ensemble engine's, J V by JVPs of the fused
    field, div f by the base's formula or, for a base without one, by JVPs) and
    ``vector_field`` on one flat state (diffrax's, J by jacfwd, the frame's Q S by matrix
    products), lane by lane, per-lane vehicles included."""
    import equinox as eqx
    import jax.numpy as jnp

    if not formula:
        monkeypatch.setattr(type(base), "divergence", None)
    form = TangentForm(base, k, frame=frame)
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


@pytest.mark.slow
def test_parameter_sensitivities_equal_central_differences_and_the_tangent_solve():
    """Reverse mode per trajectory (the discrete adjoint): d v1(T) / d c_1, d sin_1, d y(0)
    against central differences of independent solves and the variational equations; a
    trajectory that fails has NaN derivatives, the others are untouched by it."""
    import equinox as eqx

    y0, T, h = random_states(3, 4), 20.0, 1e-6
    ps = mlvjax.parameter_sensitivities(VEHICLE, ROTOR, y0, T)
    assert np.all(ps.result == 0) and ps.vehicle.c.shape == (3, 2) and ps.rotor.sin.shape == (3, 1)

    def v1(vehicle, rotor):
        return np.asarray(mlvjax.simulate(vehicle, rotor, y0, T).v1[:, -1])

    dc = np.array([h, 0.0])
    fd_c = (
        v1(eqx.tree_at(lambda v: v.c, VEHICLE, VEHICLE.c + dc), ROTOR)
        - v1(eqx.tree_at(lambda v: v.c, VEHICLE, VEHICLE.c - dc), ROTOR)
    ) / (2 * h)
    fd_s = (
        v1(VEHICLE, eqx.tree_at(lambda r: r.sin, ROTOR, ROTOR.sin + h))
        - v1(VEHICLE, eqx.tree_at(lambda r: r.sin, ROTOR, ROTOR.sin - h))
    ) / (2 * h)
    np.testing.assert_allclose(ps.vehicle.c[:, 0], fd_c, rtol=1e-6)
    np.testing.assert_allclose(ps.rotor.sin[:, 0], fd_s, rtol=1e-6)
    np.testing.assert_allclose(
        ps.d_v1_d_y0, mlvjax.sensitivities(VEHICLE, ROTOR, y0, T).d_v1, rtol=1e-5, atol=1e-7
    )
    np.testing.assert_allclose(ps.v1, v1(VEHICLE, ROTOR), rtol=1e-12)
    short = mlvjax.parameter_sensitivities(
        VEHICLE, ROTOR, y0, T, settings=mlvjax.SolverSettings(max_steps=400)
    )
    failed = short.result != 0
    assert failed.any() and not failed.all()
    assert np.all(np.isnan(short.vehicle.c[failed])) and np.all(
        np.isfinite(short.vehicle.c[~failed])
    )


@pytest.mark.slow
def test_few_tangents_equal_the_full_jacobian_applied():
    """k tangent vectors by Jacobian-vector products == the full variational solve times V0."""
    y0 = random_states(4, 1)
    V0 = np.linalg.qr(np.random.default_rng(2).normal(size=(4, 2)))[0]
    full = mlvjax.sensitivities(VEHICLE, ROTOR, y0, 20.0)
    sol = mlvjax.simulate(
        VEHICLE,
        ROTOR,
        tangent_state(y0, np.broadcast_to(V0, (4, 4, 2))),
        20.0,
        form=TangentForm(n_tangents=2),
    )
    _, V, D = split_tangent_state(np.asarray(sol.ys[:, -1]), 4, 2)
    assert D is None
    np.testing.assert_allclose(V, full.jacobian @ V0, rtol=1e-6, atol=1e-8)


def test_exponents_sum_to_the_mean_divergence():
    """Phase-volume law: sum_i lambda_i = <div f>, the divergence integrated on its own."""
    L = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, random_states(4, 3), 200.0, interval=2.0)
    assert np.all(L.result == 0) and L.exponents.shape == (4, 4)
    np.testing.assert_allclose(L.exponents.sum(axis=-1), L.divergence_mean, rtol=1e-6)
    assert np.all(np.diff(L.exponents, axis=-1) <= 0)  # descending


@pytest.mark.slow
def test_tangents_at_unstable_fixed_points_equal_the_matrix_exponential():
    """k = 0 at three unstable fixed points (trailers folded back, phi_i = +-pi, one with
    eigenvalues up to 1.8): the state stays put, so V(T) = expm(J T) exactly, here 1e16 to
    1e31 by T = 40. The default normwise error control (each tangent column against rtol
    times its length) gets it to 1e-7 relative; the componentwise one (atol + rtol |V_ij|)
    chases the entries that stay near 0 while their column grows and runs into max_steps.
    Off the fixed points, the same motions' sensitivities equal central differences."""
    zero, T = mlvjax.ZeroRotor(), 40.0
    y0 = np.array([[1.0, 0.0, -np.pi, -np.pi], [1.0, 0.0, np.pi, 0.0], [2.0, 0.0, 0.0, np.pi]])
    s = mlvjax.sensitivities(VEHICLE, zero, y0, T)
    assert np.all(s.result == 0)
    for i in range(len(y0)):
        J = jax.jacfwd(lambda y: mlvjax.reduced_vector_field(0.0, y, VEHICLE.reduced(), zero))(
            y0[i]
        )
        expected = np.asarray(jax.scipy.linalg.expm(np.asarray(J) * T))
        assert np.abs(expected).max() > 1e16
        np.testing.assert_allclose(
            s.jacobian[i], expected, rtol=1e-7, atol=1e-7 * np.abs(expected).max()
        )
    capped = mlvjax.SolverSettings(max_steps=5000)
    with pytest.warns(mlvjax.SolveFailedWarning, match="max_steps_reached"):
        componentwise = mlvjax.sensitivities(
            VEHICLE, zero, y0, T, settings=capped, control=mlvjax.solve.TangentControl.COMPONENTWISE
        )
    assert np.any(componentwise.result != 0)
    mild, h = np.array([[2.0, 0.1, 0.3, -0.2], [3.0, -0.2, 1.0, 0.5]]), 1e-6
    s = mlvjax.sensitivities(VEHICLE, zero, mild, 20.0)
    for j in range(4):
        e = np.eye(4)[j] * h
        fd = (
            np.asarray(mlvjax.simulate(VEHICLE, zero, mild + e, 20.0).ys[:, -1])
            - np.asarray(mlvjax.simulate(VEHICLE, zero, mild - e, 20.0).ys[:, -1])
        ) / (2 * h)
        np.testing.assert_allclose(s.jacobian[..., j], fd, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_normwise_and_componentwise_control_agree():
    """The two error controls of the tangents give the same sensitivities and spectra of
    ordinary motions to the tolerance (the default normwise one on fewer steps)."""
    from mlvjax.solve import TangentControl

    y0 = random_states(4, 8)
    a = mlvjax.sensitivities(VEHICLE, ROTOR, y0, 30.0)
    b = mlvjax.sensitivities(VEHICLE, ROTOR, y0, 30.0, control=TangentControl.COMPONENTWISE)
    np.testing.assert_allclose(
        a.jacobian, b.jacobian, rtol=1e-6, atol=1e-7 * np.abs(b.jacobian).max()
    )
    assert np.all(a.num_steps <= b.num_steps)
    La = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, 40.0, interval=2.0)
    Lb = mlvjax.lyapunov_spectrum(
        VEHICLE, ROTOR, y0, 40.0, interval=2.0, control=TangentControl.COMPONENTWISE
    )
    np.testing.assert_allclose(La.exponents, Lb.exponents, atol=1e-6)


@pytest.mark.parametrize("k", [None, 2])
def test_in_solve_renormalisation_keeps_the_step_and_the_qr(k):
    """TangentForm(qr_interval)'s renormalisation of a state and of its rate (the first same
    as last stage the next step starts from): Q and the log R_jj added are numpy's QR of V
    (R's diagonal positive), and the transformed rate is the tangent field at the new state
    (J Q = (J V) R^-1), so the engine steps on exactly as from a fresh start there."""
    n = 4
    kk = n if k is None else k
    form = TangentForm(mlvjax.PhiForm(), k, qr_interval=1.0)
    rng = np.random.default_rng(3)
    lanes = 5
    V = rng.normal(size=(lanes, n, kk)) * np.array([1e3, 1.0, 1e-2, 3.0])[:kk]
    state = np.array(tangent_state(random_states(lanes, 4), V, logs=True))
    state[:, -kk:] = rng.normal(size=(lanes, kk))  # accumulators already running
    params = jax.tree.map(lambda x: np.broadcast_to(x, (lanes,) + np.shape(x)), VEHICLE.reduced())
    kdot = np.asarray(jax.vmap(ROTOR.kdot)(np.linspace(0, 3, lanes)))
    rows = list(state.T)
    interval, fn = form.renormalise
    y_new, f_new = fn(rows, form.rates(rows, params, kdot), params)
    y_new = np.stack(y_new).T
    Q, R = np.linalg.qr(V)
    signs = np.sign(np.diagonal(R, axis1=-2, axis2=-1))
    _, V_new, _ = split_tangent_state(y_new[:, :-kk], n, kk)
    np.testing.assert_allclose(V_new, Q * signs[:, None, :], atol=1e-12)
    np.testing.assert_allclose(
        y_new[:, -kk:] - state[:, -kk:],
        np.log(np.abs(np.diagonal(R, axis1=-2, axis2=-1))),
        atol=1e-12,
    )
    np.testing.assert_array_equal(y_new[:, :n], state[:, :n])
    fresh = np.stack(form.rates(list(y_new.T), params, kdot)).T
    np.testing.assert_allclose(np.stack(f_new).T, fresh, rtol=1e-10, atol=1e-10)


@pytest.mark.slow  # the default run keeps the frame against the QR of V(T) and the phase-volume law
@pytest.mark.parametrize("k", [None, 2])
def test_spectrum_in_one_solve_equals_the_segmented_one(k):
    """The running exponents and the divergence from one ensemble solve re-orthonormalised
    inside (what lyapunov_spectrum runs: the continuous QR frame for the whole spectrum,
    Benettin for k < n) equal those of the Benettin method by one simulate call per
    interval (QR between), to the tolerance: V's QR is the product of the QRs along the
    way, whenever taken (early entries are log R_jj / t at small t, hence the looser bound
    on the whole history)."""
    from mlvjax.theory._lyapunov import _spectrum_by_segments, _spectrum_in_one_solve

    y0, T, interval, n = random_states(6, 5), 40.0, 2.0, 4
    kk = n if k is None else k
    ends = np.arange(interval, T + interval / 2, interval)
    args = (VEHICLE, ROTOR, y0, np.broadcast_to(np.eye(n)[:, :kk], (6, n, kk)), ends, interval)
    rest = (mlvjax.SolverSettings(), mlvjax.BatchSettings())
    one, result_one, _, D_one = _spectrum_in_one_solve(
        *args, TangentForm(n_tangents=k, frame=k is None), *rest
    )
    history, result, _, D = _spectrum_by_segments(*args, TangentForm(n_tangents=k), *rest)
    assert np.all(result_one == 0) and np.all(result == 0)
    np.testing.assert_allclose(np.sort(one[-1], -1), np.sort(history[-1], -1), atol=1e-6)
    np.testing.assert_allclose(np.sort(one, -1), np.sort(history, -1), atol=1e-5)
    if k is None:
        np.testing.assert_allclose(D_one, D, rtol=1e-7)
    with pytest.raises(ValueError, match="qr_interval"):
        mlvjax.simulate(
            VEHICLE,
            ROTOR,
            tangent_state(y0, logs=True),
            T,
            form=TangentForm(qr_interval=1.0),
            batch=mlvjax.BatchSettings(engine=mlvjax.DiffraxEngine()),
        )


@pytest.mark.slow
def test_continuous_qr_frame_equals_the_qr_of_the_tangents():
    """TangentForm(frame=True) integrates V's QR factors directly: its Q stays orthonormal
    (the flow keeps Q^T Q = I; without re-orthonormalisation only the step errors move it)
    and Q, exp(log R_jj) equal numpy's QR of the plain variational solve's V(T) (R's
    diagonal made positive), on both engines; T short enough that V(T)'s columns are still
    apart in float64 (they shrink against the first by up to exp(-12 T) here)."""
    from mlvjax.theory._lyapunov import _log_diagonal

    y0, T, n = random_states(4, 9), 1.5, 4
    V = mlvjax.sensitivities(VEHICLE, ROTOR, y0, T, settings=mlvjax.PRECISE).jacobian
    logs, Q = _log_diagonal(V)
    for engine in (mlvjax.EnsembleEngine(), mlvjax.DiffraxEngine()):
        sol = mlvjax.simulate(
            VEHICLE,
            ROTOR,
            tangent_state(y0, logs=True),
            T,
            form=TangentForm(frame=True),
            settings=mlvjax.PRECISE,
            batch=mlvjax.BatchSettings(engine=engine),
        )
        end = np.asarray(sol.ys[:, -1])
        _, Qf, D = split_tangent_state(end[:, :-n], n, n)
        np.testing.assert_allclose(
            np.swapaxes(Qf, -1, -2) @ Qf, np.broadcast_to(np.eye(n), Qf.shape), atol=1e-8
        )
        np.testing.assert_allclose(Qf, Q, atol=1e-6)
        np.testing.assert_allclose(end[:, -n:], logs, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(D, np.log(np.abs(np.linalg.det(V))), rtol=1e-7)
    with pytest.raises(ValueError, match="frame=True needs every direction"):
        TangentForm(n_tangents=2, frame=True).state_size(2)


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
    y0, T = random_states(3, 4), 100.0
    a = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=0.5)
    b = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=1.0)
    # the leading j-volumes grow the same whatever the re-orthonormalisation interval (while
    # the fastest-shrinking tangent stays resolved: |lambda_min| interval <~ 8 here)
    np.testing.assert_allclose(a.exponents, b.exponents, atol=1e-5)
    # another initial tangent: the same largest exponent, to the transient's O(1/T)
    # (log |u . e_1| / T for u's component u . e_1 along the leading direction)
    T = 400.0
    first = [
        mlvjax.lyapunov_spectrum(
            VEHICLE,
            ROTOR,
            y0,
            T,
            interval=5.0,
            n_exponents=1,
            basis=np.random.default_rng(seed).normal(size=(4, 1)),
        )
        for seed in (5, 6)
    ]
    assert first[0].exponents.shape == (3, 1) and first[0].divergence_mean is None
    np.testing.assert_allclose(first[0].exponents, first[1].exponents, atol=4 / T)


def test_largest_exponent_matches_nearby_trajectories():
    """One segment, one tangent u: (1/T) log |V(T) u| against two trajectories 1e-7 apart."""
    y0, T, delta = random_states(3, 6), 40.0, 1e-7
    u = np.array([0.3, -0.5, 0.6, 0.55])
    u /= np.linalg.norm(u)
    L = mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, y0, T, interval=T, n_exponents=1, basis=u[:, None])
    a = np.asarray(mlvjax.simulate(VEHICLE, ROTOR, y0, T, settings=mlvjax.PRECISE).ys[:, -1])
    b = np.asarray(
        mlvjax.simulate(VEHICLE, ROTOR, y0 + delta * u, T, settings=mlvjax.PRECISE).ys[:, -1]
    )
    fd = np.log(np.linalg.norm(b - a, axis=-1) / delta) / T
    np.testing.assert_allclose(L.exponents[:, 0], fd, atol=1e-4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_exponents": 0}, "n_exponents must be in"),
        ({"n_exponents": 5}, "n_exponents must be in"),
        ({"interval": 0.0}, "interval must be in"),
        ({"interval": 100.0}, "interval must be in"),
        ({"basis": np.eye(3)}, "basis must have shape"),
    ],
)
def test_bad_lyapunov_input_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        mlvjax.lyapunov_spectrum(VEHICLE, ROTOR, random_states(2, 0), 10.0, **kwargs)


def test_bad_parameter_sensitivities_input_is_a_clear_error():
    """Checked before the compiled gradient is traced: the state's length, a non-finite
    state, t1 <= 0."""
    with pytest.raises(ValueError, match="y0 must have 4 entries"):
        mlvjax.parameter_sensitivities(VEHICLE, ROTOR, np.ones((2, 3)), 10.0)
    with pytest.raises(ValueError, match="y0"):
        mlvjax.parameter_sensitivities(VEHICLE, ROTOR, np.full((2, 4), np.nan), 10.0)
    with pytest.raises(ValueError, match="t1 must be > t0"):
        mlvjax.parameter_sensitivities(VEHICLE, ROTOR, random_states(2, 0), -1.0)
