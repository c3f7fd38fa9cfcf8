"""Solves: conservation laws, analytic limits, two formulations, batching, failures, gradients."""

import logging
import re
import warnings

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_state, random_vehicle

import mlvjax

TIGHT = mlvjax.SolverSettings(rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("N", [0, 1, 2, 3, 4, 5])
def test_energy_conserved_without_rotor(N):
    v = random_vehicle(N, seed=100 + N)
    y0 = random_state(N, seed=N)
    ts = np.linspace(0, 1000, 101)
    sol = mlvjax.simulate(v, mlvjax.ZeroRotor(), y0, 1000.0, saveat=ts, settings=TIGHT)
    assert bool(sol.success)
    E = np.asarray(mlvjax.energy(sol.ys, v))
    assert np.max(np.abs(E / E[0] - 1)) < 1e-9


def test_chaplygin_sleigh_closed_form():
    """N = 0, k = 0: v1 = V tanh(bVt/J + c0), omega = sqrt(m/J) V sech(bVt/J + c0)."""
    v = mlvjax.Vehicle(m0=1.3, I0=0.8, a0=0.6)
    b, m, J = float(v.b), float(v.mass), float(v.J)
    y0 = np.array([-0.7, 1.1])
    h = 0.5 * m * y0[0] ** 2 + 0.5 * J * y0[1] ** 2
    V = np.sqrt(2 * h / m)
    c0 = np.arctanh(y0[0] / V)
    ts = np.linspace(0, 30, 301)
    sol = mlvjax.simulate(v, mlvjax.ZeroRotor(), y0, 30.0, saveat=ts, settings=TIGHT)
    arg = b * V * ts / J + c0
    np.testing.assert_allclose(sol.v1, V * np.tanh(arg), atol=1e-10)
    np.testing.assert_allclose(
        sol.omega, np.sign(y0[1]) * np.sqrt(m / J) * V / np.cosh(arg), atol=1e-10
    )


@pytest.mark.parametrize("N", [2, pytest.param(4, marks=pytest.mark.slow)])  # N = 4: ~10 s
def test_phi_and_theta_forms_agree_along_trajectories(N):
    v = random_vehicle(N, seed=N)
    rotor = mlvjax.FourierRotor(period=2 * np.pi, cos=[0.3], sin=[1.0])
    y0 = random_state(N, seed=7)
    ts = np.linspace(0, 50, 51)
    a = mlvjax.simulate(v, rotor, y0, 50.0, saveat=ts, settings=TIGHT)
    B = mlvjax.model.B_matrix(N)
    b = mlvjax.simulate(
        v,
        rotor,
        np.concatenate([y0[:2], B @ y0[2:]]),
        50.0,
        saveat=ts,
        form=mlvjax.ThetaForm(),
        settings=TIGHT,
    )
    np.testing.assert_allclose(a.v1, b.v1, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(a.omega, b.omega, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(a.phi, b.phi, atol=1e-8)
    np.testing.assert_allclose(a.theta, b.theta, atol=1e-8)


def test_mu_zero_trailers_leave_the_sleigh_motion_unchanged():
    """With mu = 0 (eq_mu) (v1, omega) solve the bare sleigh's equations, whatever phi does."""
    rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=[1.0])
    towing = mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, c=[1.0, 1.5])
    sleigh = mlvjax.Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, c=[])
    ts = np.linspace(0, 100, 11)
    a = mlvjax.simulate(towing, rotor, [2.0, 0.3, 2.5, -1.0], 100.0, saveat=ts, settings=TIGHT)
    b = mlvjax.simulate(sleigh, rotor, [2.0, 0.3], 100.0, saveat=ts, settings=TIGHT)
    np.testing.assert_allclose(a.ys[:, :2], b.ys, rtol=1e-9, atol=1e-10)


def test_wheel_points_satisfy_the_skate_constraints(fig7):
    """Every wheel pair moves along its skate (eq_f): velocity of r_Ci (autodiff of the
    geometry, along the solved motion) . n_i = 0, and finite differences of the saved
    wheel-point paths agree with that velocity."""
    vehicle, rotor, y0 = fig7
    ts = np.linspace(0, 20, 4001)
    sol = mlvjax.simulate(vehicle, rotor, y0, 20.0, saveat=ts, kinematics=True, settings=TIGHT)
    N = vehicle.N
    vf = mlvjax.model.with_kinematics(mlvjax.reduced_vector_field)
    f = jax.vmap(lambda t, y: vf(t, y, vehicle, rotor))(sol.ts, sol.ys)

    def points(q):
        return mlvjax.wheel_points(q[0], q[1], q[2], q[3:], vehicle.c)

    q = jnp.concatenate([sol.ys[:, 2 + N :], sol.ys[:, 2 : 2 + N]], axis=1)
    qdot = jnp.concatenate([f[:, 2 + N :], f[:, 2 : 2 + N]], axis=1)
    vel = jax.vmap(lambda q, qd: jax.jvp(points, (q,), (qd,))[1])(q, qdot)
    n = mlvjax.model.normals(sol.psi, sol.phi)
    speed = np.abs(np.asarray(sol.v1))[:, None]
    normal_speed = np.abs(np.sum(np.asarray(vel) * np.asarray(n), axis=-1))
    assert np.max(normal_speed / speed) < 1e-12
    paths = np.asarray(jax.vmap(points)(q))
    h = ts[1] - ts[0]  # fourth-order central differences of the saved paths
    fd = (-paths[4:] + 8 * paths[3:-1] - 8 * paths[1:-3] + paths[:-4]) / (12 * h)
    # truncation error ~ (h / tau)^4 |v| with tau = c / v1(0) ~ 0.1 in the initial transient
    np.testing.assert_allclose(fd, np.asarray(vel)[2:-2], atol=2e-5 * speed.max())


def _batch_inputs():
    rng = np.random.default_rng(3)
    y0 = np.column_stack(
        [rng.uniform(0.5, 5, 6), rng.uniform(-1, 1, 6), rng.uniform(-1, 1, (6, 2))]
    )
    return y0


def test_a_first_solve_compiles_only_its_own_programs(fig7, caplog):
    """The first solve of a new problem compiles its solve (and the sort's predictor), and
    no eager operation of its own: a concrete vehicle's parameters, the batch's placement
    and its unsort are host arithmetic (an eager JAX operation compiles once per shape,
    ~30 ms each, dozens a solve)."""
    _, rotor, _ = fig7
    vehicle = random_vehicle(3, seed=11)
    y0 = np.column_stack([np.linspace(0.5, 3.0, 11), np.zeros(11), np.zeros((11, 3))])
    with jax.log_compiles(), caplog.at_level(logging.WARNING, logger="jax"):
        sol = mlvjax.simulate(vehicle, rotor, y0, 0.5)
    names = [
        re.match(r"Finished XLA compilation of jit\((\w+)\)", r.getMessage())
        for r in caplog.records
    ]
    compiled = {m.group(1) for m in names if m}
    # _multi_slice: JAX's own, reading the shards of a result spread over devices
    assert "_solve_chunked" in compiled and compiled <= {
        "_solve_chunked",
        "_difficulty",
        "_multi_slice",
    }
    assert np.all(np.asarray(sol.success))


def test_batch_of_initial_conditions_equals_loop(fig7):
    vehicle, rotor, _ = fig7
    y0 = _batch_inputs().reshape(2, 3, 4)
    ts = np.linspace(0, 30, 7)
    batch = mlvjax.simulate(
        vehicle,
        rotor,
        y0,
        30.0,
        saveat=ts,
        batch=mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(chunk_size=2)),
    )
    assert batch.ys.shape == (2, 3, 7, 4) and batch.result.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            one = mlvjax.simulate(vehicle, rotor, y0[i, j], 30.0, saveat=ts)
            np.testing.assert_allclose(batch.ys[i, j], one.ys, rtol=1e-9, atol=1e-12)
            assert int(batch.num_steps[i, j]) == int(one.num_steps)


def test_batch_of_vehicles_and_rotors_equals_loop():
    vehicles = [random_vehicle(3, seed=s) for s in range(4)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *vehicles)
    assert stacked.batch_shape == (4,)
    amps = np.array([0.5, 1.0, 1.5, 2.0])
    rotors = mlvjax.FourierRotor(period=2 * np.pi, sin=amps[:, None])
    y0 = np.array([2.0, 0.1, 0.3, -0.2, 0.1])
    batch = mlvjax.simulate(stacked, rotors, y0, 40.0)
    for i in range(4):
        one = mlvjax.simulate(
            vehicles[i], mlvjax.FourierRotor(period=2 * np.pi, sin=[amps[i]]), y0, 40.0
        )
        np.testing.assert_allclose(batch.ys[i], one.ys, rtol=1e-9, atol=1e-12)


def test_failed_trajectory_is_flagged_not_raised(fig7):
    vehicle, rotor, _ = fig7
    y0 = _batch_inputs()
    y0[2, 0] = 60.0  # much faster: needs many more steps than the others
    with pytest.warns(mlvjax.SolveFailedWarning, match="1 of 6"):
        sol = mlvjax.simulate(
            vehicle, rotor, y0, 200.0, settings=mlvjax.SolverSettings(max_steps=6000)
        )
    assert list(np.asarray(sol.success)) == [True, True, False, True, True, True]
    assert sol.failures() == {"max_steps_reached": 1}
    assert int(sol.result[2]) == int(mlvjax.solve.result_code(diffrax.RESULTS.max_steps_reached))
    assert np.all(np.isfinite(np.asarray(sol.ys)[sol.success]))
    assert not np.any(np.isnan(np.asarray(sol.ys)))  # failed: inf, flagged; never NaN
    with pytest.raises(RuntimeError, match="max_steps_reached"):
        sol.raise_if_failed()


def _central_fd(fn, x, h):
    return (fn(x + h) - fn(x - h)) / (2 * h)


@pytest.mark.slow
@pytest.mark.parametrize("N", [0, 2])
def test_gradients_match_finite_differences(N):
    v = random_vehicle(N, seed=5 + N)
    y0 = jnp.asarray(np.concatenate([[2.0, 0.4], np.full(N, 0.3)]))
    t1 = 15.0

    def final_v1(vehicle, rotor, y0):
        return mlvjax.simulate(vehicle, rotor, y0, t1, settings=TIGHT).v1[-1]

    def rotor_with(s):
        return mlvjax.FourierRotor(period=2 * np.pi, cos=[0.2, 0.1], sin=jnp.stack([s, 0.3]))

    s0 = 1.0
    g_rotor = jax.grad(lambda s: final_v1(v, rotor_with(s), y0))(s0)
    fd_rotor = _central_fd(lambda s: float(final_v1(v, rotor_with(s), y0)), s0, 1e-4)
    assert float(g_rotor) == pytest.approx(fd_rotor, rel=1e-6)

    rotor = rotor_with(s0)
    g_vehicle = jax.grad(lambda a0: final_v1(eqx_replace(v, a0=a0), rotor, y0))(v.a0)
    fd_vehicle = _central_fd(
        lambda a0: float(final_v1(eqx_replace(v, a0=a0), rotor, y0)), float(v.a0), 1e-5
    )
    assert float(g_vehicle) == pytest.approx(fd_vehicle, rel=1e-6)

    g_y0 = jax.grad(lambda y: final_v1(v, rotor, y))(y0)
    for k in range(N + 2):
        e = np.zeros(N + 2)
        e[k] = 1.0
        fd = _central_fd(lambda h: float(final_v1(v, rotor, y0 + h * e)), 0.0, 1e-5)
        assert float(g_y0[k]) == pytest.approx(fd, rel=1e-6, abs=1e-9)


def eqx_replace(v, **fields):
    import equinox as eqx

    return eqx.tree_at(lambda m: [getattr(m, k) for k in fields], v, list(fields.values()))


# ~25 s (a batch's gradient and a single trajectory's compiled): the default run checks a
# batch against its trajectories one by one forward (test_batch_of_initial_conditions_equals_loop)
@pytest.mark.slow
def test_gradient_through_a_batch_is_the_sum_of_single_gradients(fig7):
    vehicle, _, _ = fig7
    y0 = _batch_inputs()[:3]

    def total(s, y0):
        rotor = mlvjax.FourierRotor(period=2 * np.pi, sin=jnp.stack([s]))
        return jnp.sum(mlvjax.simulate(vehicle, rotor, y0, 10.0, settings=TIGHT).v1[..., -1])

    g_batch = jax.grad(total)(1.0, y0)
    g_loop = sum(jax.grad(total)(1.0, y0[i]) for i in range(3))
    assert float(g_batch) == pytest.approx(float(g_loop), rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(y0=[1.0, 0.0, 0.0]), "y0 must have 4 entries"),
        (dict(y0=[1.0, np.nan, 0.0, 0.0]), "y0 must be finite"),
        (dict(t1=0.0), "t1 must be > t0"),
        (dict(t1=-1.0, t0=0.0), "t1 must be > t0"),
        (dict(saveat=[0.0, 20.0]), "saveat times must lie in"),
        # a diffrax.SaveAt's times are checked as an array's
        (dict(saveat=diffrax.SaveAt(ts=[0.6, 0.1])), "saveat times must be non-decreasing"),
        (dict(saveat=diffrax.SaveAt(ts=[-1.0, 0.5], t1=True)), "saveat times must lie in"),
        (dict(saveat=diffrax.SaveAt(ts=[0.5, 50.0])), "saveat times must lie in"),
        (dict(saveat=diffrax.SaveAt(ts=[0.5, np.inf])), "saveat must be finite"),
        (dict(form="polar"), "form must be a mlvjax form"),
        (dict(rotor="sin"), "rotor must be a mlvjax rotor"),
        (dict(form=mlvjax.GeneralForm()), "takes a vehicle of type GeneralVehicle"),
        (dict(form=mlvjax.FullForm(), kinematics=True), "takes a vehicle of type GeneralVehicle"),
        (dict(settings=diffrax.Tsit5()), "settings must be a mlvjax SolverSettings"),
        (dict(batch={"chunk_size": 4}), "batch must be a mlvjax BatchSettings"),
        (
            dict(
                batch=mlvjax.BatchSettings(engine=mlvjax.DiffraxEngine()),
                form=mlvjax.solve.TangentForm(qr_interval=1.0),
                y0=np.zeros(25),
            ),
            "DiffraxEngine cannot run",
        ),
    ],
)
def test_bad_simulate_input_raises_before_compiling(fig7, kwargs, match):
    vehicle, rotor, y0 = fig7
    args = dict(vehicle=vehicle, rotor=rotor, y0=y0, t1=10.0)
    args.update(kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=match):
            mlvjax.simulate(**args)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: mlvjax.SolverSettings(rtol=0.0), "rtol must be > 0"),
        (lambda: mlvjax.SolverSettings(atol=-1.0), "atol must be > 0"),
        (lambda: mlvjax.SolverSettings(rtol=[1e-8, 1e-9]), "rtol must be a scalar"),
        (lambda: mlvjax.SolverSettings(max_steps=0), "max_steps must be an integer >= 1"),
        (lambda: mlvjax.SolverSettings(max_steps=10.5), "max_steps must be an integer >= 1"),
        (
            lambda: mlvjax.SolverSettings(solver=diffrax.Tsit5),
            "solver must be a diffrax solver instance",
        ),
        (lambda: mlvjax.SolverSettings().replace(rtool=1e-9), "no field"),
        (
            lambda: mlvjax.EnsembleEngine(chunk_size=0),
            "EnsembleEngine: chunk_size must be an integer >= 1",
        ),
        (
            lambda: mlvjax.DiffraxEngine(chunk_size=2.5),
            "DiffraxEngine: chunk_size must be an integer >= 1",
        ),
        (lambda: mlvjax.BatchSettings(devices=[]), "devices must name at least one"),
        (lambda: mlvjax.EnsembleEngine(tape_mib=-1), "tape_mib must be an integer >= 0"),
        (lambda: mlvjax.BatchSettings(engine="ensemble"), "engine must be an mlvjax engine"),
        (lambda: mlvjax.BatchSettings(devices=["cpu0"]), "devices must be JAX devices"),
        (lambda: mlvjax.FullForm(alpha=-1.0), "alpha must be a number >= 0"),
    ],
)
def test_bad_settings_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_settings_accept_numpy_integers_and_keep_tolerances_dynamic(fig7):
    """np.int64 is an integer; changing a tolerance reuses the compiled solve (the
    tolerances are array leaves of the settings, not static values)."""
    vehicle, rotor, y0 = fig7
    assert mlvjax.SolverSettings(max_steps=np.int64(50)).max_steps == 50
    from mlvjax.solve._simulate import _solve_single

    mlvjax.simulate(vehicle, rotor, y0, 1.0, settings=mlvjax.SolverSettings(rtol=1e-7))
    n = _solve_single._cached._cache_size()
    mlvjax.simulate(vehicle, rotor, y0, 1.0, settings=mlvjax.SolverSettings(rtol=1e-9))
    assert _solve_single._cached._cache_size() == n


def test_kinematics_extends_the_state(fig7):
    vehicle, rotor, y0 = fig7
    sol = mlvjax.simulate(vehicle, rotor, y0, 5.0, kinematics=True)
    assert sol.ys.shape == (1, 7)
    plain = mlvjax.simulate(vehicle, rotor, y0, 5.0)
    np.testing.assert_allclose(sol.ys[:, :4], plain.ys, rtol=1e-7)
    with pytest.raises(ValueError, match="kinematics=True"):
        plain.x


@pytest.mark.slow  # ~15 s: Kvaerno5 batched and one by one (the engine choice: test_ensemble)
def test_batch_with_an_implicit_solver_equals_loop(fig7):
    """Implicit solvers run batched too (on one device: see _solve_batch)."""
    vehicle, rotor, _ = fig7
    y0 = _batch_inputs()[:3]
    settings = mlvjax.SolverSettings(solver=diffrax.Kvaerno5(), rtol=1e-9, atol=1e-11)
    batch = mlvjax.simulate(vehicle, rotor, y0, 10.0, settings=settings)
    for i in range(3):
        one = mlvjax.simulate(vehicle, rotor, y0[i], 10.0, settings=settings)
        np.testing.assert_allclose(batch.ys[i], one.ys, rtol=1e-9)


def test_select_saves(fig7):
    vehicle, rotor, y0 = fig7
    ts = np.linspace(0, 5, 11)
    sol = mlvjax.simulate(vehicle, rotor, np.stack([y0, y0]), 5.0, saveat=ts)
    part = sol.select_saves(slice(4, None))
    assert part.ys.shape == (2, 7, 4) and float(part.ts[0, 0]) == ts[4]
    np.testing.assert_array_equal(part.v1, sol.v1[:, 4:])
    # an index array, concrete (on the host) or traced (in the jitted program), alike
    index = jnp.asarray([1, 3])
    np.testing.assert_array_equal(sol.select_saves(index).ys, sol.ys[:, [1, 3]])
    traced = jax.jit(lambda i: sol.select_saves(i).ys)(index)
    np.testing.assert_array_equal(traced, sol.ys[:, [1, 3]])
