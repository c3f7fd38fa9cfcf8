"""Rotor and vehicle design: motor limits, closed-form optima, gradients against finite
differences (reverse and forward mode), the optax loop (resume, early stop, failures)."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from helpers import random_vehicle

import mlvjax
from mlvjax import design as motor
from mlvjax.design import (
    CubeRate,
    SoftMin,
    VehicleDesign,
    adam_cosine,
    family_optimum,
    maximize,
    optimize_design,
    speed_objective,
    value_and_grad,
)
from mlvjax.model.presets import fig7_vehicle

P = 2 * math.pi
TIGHT = mlvjax.SolverSettings(rtol=1e-12, atol=1e-14)
ADJOINTS = {"reverse": diffrax.RecursiveCheckpointAdjoint(), "forward": diffrax.ForwardMode()}


@pytest.mark.parametrize("family", ["fourier", "piecewise_linear"])
@pytest.mark.parametrize("k_max", [None, 0.3])
def test_waveforms_meet_the_limits_on_a_fine_grid(family, k_max):
    limits = motor.MotorLimits(tau_max=1.7, k_max=k_max)
    waveform = (
        motor.FourierWaveform(P, limits, 5)
        if family == "fourier"
        else motor.PiecewiseLinearWaveform(P, limits, 9)
    )
    rng = np.random.default_rng(3)
    for _ in range(5):
        usage = motor.limit_usage(waveform.rotor(rng.normal(size=waveform.n_params)), limits)
        assert max(usage.values()) <= 1 + 1e-12  # feasible between the nodes too
        assert max(usage.values()) >= 0.999  # and the binding limit is used


def test_closed_form_optima():
    torque = motor.MotorLimits(tau_max=2.0)
    tri = motor.bang_bang_rotor(P, torque)
    assert float(tri.mean_kdot_sq()) == pytest.approx(4.0, rel=1e-12)  # bang-bang: tau^2
    assert float(motor.sinusoid_rotor(P, torque).mean_kdot_sq()) == pytest.approx(2.0, rel=1e-12)
    both = motor.MotorLimits(tau_max=2.0, k_max=P / 7)  # n = ceil(2 P / (4 P / 7)) = 4 turns
    tri = motor.bang_bang_rotor(P, both)
    assert tri.values.shape == (8,)
    assert max(motor.limit_usage(tri, both).values()) <= 1 + 1e-12
    assert float(tri.mean_kdot_sq()) == pytest.approx(4.0, rel=1e-12)
    sin = motor.sinusoid_rotor(P, both)  # best under both: period P / ceil(7 / pi) = P / 3
    assert sin.sin.shape == (3,) and max(motor.limit_usage(sin, both).values()) <= 1 + 1e-12
    assert float(sin.mean_kdot_sq()) == pytest.approx(2.0, rel=1e-12)


@pytest.mark.parametrize(
    "nodes, k_max, expected",
    [
        (8, None, 1.0),  # even M: bang-bang
        (7, None, 6 / 7),  # odd M: one segment idle
        (8, 0.2, (2 * 0.2 * 8 / P) ** 2),  # k_max caps every slope at 2 k_max / h
    ],
)
def test_piecewise_linear_family_optimum_is_the_closed_form(nodes, k_max, expected):
    waveform = motor.PiecewiseLinearWaveform(P, motor.MotorLimits(1.0, k_max), nodes)
    assert motor.optimum_mean_kdot_sq(waveform) == pytest.approx(expected, rel=1e-12)
    value, _ = family_optimum(waveform, restarts=2, steps=2000)
    assert value == pytest.approx(expected, rel=1e-4)
    assert value <= expected * (1 + 1e-12)  # never above the bound


def test_fourier_family_optimum():
    # one harmonic: only the sinusoid, <kdot^2> = tau^2 / 2 (less the 0.03 % peak bound)
    value, _ = family_optimum(
        motor.FourierWaveform(P, motor.MotorLimits(1.0), 1), restarts=1, steps=200
    )
    assert value == pytest.approx(0.5, rel=1e-3)
    assert value <= 0.5
    c2, _ = family_optimum(
        motor.FourierWaveform(P, motor.MotorLimits(1.0), 3), restarts=2, steps=2000
    )
    assert 0.5 < c2 < 1.0  # more harmonics flatten the torque, never to bang-bang


def _objective(N, T, family):
    vehicle = random_vehicle(N, seed=11 + N)
    y0 = jnp.asarray(np.concatenate([[1.5, 0.2], np.full(N, 0.2)]))
    limits = motor.MotorLimits(tau_max=1.0, k_max=2.0)
    waveform = (
        motor.FourierWaveform(P, limits, 3)
        if family == "fourier"
        else motor.PiecewiseLinearWaveform(P, limits, 6)
    )

    def fn(raw, adjoint=None):
        return speed_objective(
            vehicle, waveform.rotor(raw), y0, T, settings=TIGHT.replace(adjoint=adjoint)
        )

    rng = np.random.default_rng(N)
    raw = jnp.asarray(waveform.sinusoid() + 0.2 * rng.normal(size=waveform.n_params))
    return fn, raw, rng.normal(size=waveform.n_params)


@pytest.mark.parametrize(
    "N, T, mode",
    [
        pytest.param(0, 500.0, "reverse", marks=pytest.mark.slow),
        pytest.param(0, 500.0, "forward", marks=pytest.mark.slow),
        (2, 200.0, "reverse"),
        (2, 200.0, "forward"),
        pytest.param(5, 60.0, "reverse", marks=pytest.mark.slow),  # the default run's time
        pytest.param(5, 60.0, "forward", marks=pytest.mark.slow),
    ],
)
def test_gradient_matches_central_differences(N, T, mode):
    fn, raw, direction = _objective(N, T, "fourier")
    (value, aux), grad = value_and_grad(fn, raw, ADJOINTS[mode])
    assert np.all(np.asarray(aux.result) == 0)
    h = 1e-4
    fd = (float(fn(raw + h * direction)[0]) - float(fn(raw - h * direction)[0])) / (2 * h)
    assert float(jnp.dot(grad, direction)) == pytest.approx(fd, rel=1e-5)
    assert float(value) == pytest.approx(float(fn(raw)[0]), rel=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("N", [2, 5])
@pytest.mark.parametrize("family", ["fourier", "piecewise_linear"])
def test_gradient_matches_central_differences_to_t500(N, family):
    fn, raw, direction = _objective(N, 500.0, family)
    (_, _), g_rev = value_and_grad(fn, raw, ADJOINTS["reverse"])
    (_, _), g_fwd = value_and_grad(fn, raw, ADJOINTS["forward"])
    h = 1e-4
    fd = (float(fn(raw + h * direction)[0]) - float(fn(raw - h * direction)[0])) / (2 * h)
    assert float(jnp.dot(g_rev, direction)) == pytest.approx(fd, rel=1e-5)
    assert float(jnp.dot(g_fwd, direction)) == pytest.approx(fd, rel=1e-5)


def test_batch_objectives_mean_and_softmin():
    vehicle = fig7_vehicle()
    rotor = mlvjax.FourierRotor(P, sin=[1.0])
    y0 = jnp.array([[1.0, 0.0, 0.1, 0.1], [3.0, 0.5, -0.2, 0.3], [2.0, -1.0, 0.0, 0.0]])
    singles = [float(speed_objective(vehicle, rotor, y, 20.0)[0]) for y in y0]
    mean, aux = speed_objective(vehicle, rotor, y0, 20.0)
    np.testing.assert_allclose(np.asarray(aux.per_trajectory), singles, rtol=1e-10)
    assert float(mean) == pytest.approx(np.mean(singles), rel=1e-10)
    soft = float(speed_objective(vehicle, rotor, y0, 20.0, aggregate=SoftMin(1e-3))[0])
    assert soft == pytest.approx(min(singles), abs=2e-3)
    warm = float(speed_objective(vehicle, rotor, y0, 20.0, aggregate=SoftMin(1.0))[0])
    assert min(singles) < warm < np.mean(singles)
    rate, _ = speed_objective(vehicle, rotor, y0[0], 20.0, measure=CubeRate((5.0, 20.0)))
    sol = mlvjax.simulate(vehicle, rotor, y0[0], 20.0, saveat=[5.0, 20.0])
    assert float(rate) == pytest.approx(
        float(jnp.diff(sol.v1**3)[0] / 15.0), rel=1e-6
    )  # restarted at t_a


def _small_problem():
    """Growth rate of v1^3 at large v1 over one rotor period, for 8-node waveforms."""
    vehicle = fig7_vehicle()
    waveform = motor.PiecewiseLinearWaveform(P, motor.MotorLimits(1.0), 8)
    y0 = jnp.array([100.0, 0.0, 0.0, 0.0])
    window = CubeRate((P, 2 * P))
    return (
        lambda raw: speed_objective(vehicle, waveform.rotor(raw), y0, 2 * P, measure=window)
    ), waveform.sinusoid()


@pytest.mark.slow
def test_interrupted_run_resumes_to_the_same_result(tmp_path):
    fn, raw0 = _small_problem()
    full = maximize(fn, raw0, steps=6, checkpoint=tmp_path / "full.npz", progress=False)
    assert full.stopped == "budget_spent" and full.steps == 6

    def interrupt(step, value, params):
        if step == 3:
            raise KeyboardInterrupt

    path = tmp_path / "cut.npz"
    cut = maximize(fn, raw0, steps=6, checkpoint=path, progress=False, callback=interrupt)
    assert cut.stopped == "interrupted" and cut.steps == 3
    resumed = maximize(fn, raw0, steps=6, checkpoint=path, progress=False)
    assert resumed.resumed_from == 3 and resumed.steps == 6
    np.testing.assert_array_equal(resumed.history, full.history)
    np.testing.assert_array_equal(np.asarray(resumed.params), np.asarray(full.params))
    with pytest.raises(ValueError, match="another problem"):
        maximize(fn, raw0, steps=6, checkpoint=path, progress=False, fingerprint="other")


def test_maximize_compiles_its_gradient_once_from_a_weakly_typed_start():
    """A start of Python floats or jnp.full(n, 0.0) (weakly typed) is traced, and so
    compiled, once, not again for the updated parameters of the second step."""
    traces = []

    def fn(p):
        traces.append(None)
        return -jnp.sum((p["a"] - 1.0) ** 2) - (p["b"] - 2.0) ** 2, {}

    start = {"a": jnp.full(3, 0.0), "b": 0.5}
    result = maximize(fn, start, steps=3, progress=False, optimizer=optax.adam(0.1))
    assert result.steps == 3 and result.history[-1] > result.history[0]
    assert len(traces) == 1


@pytest.mark.slow
def test_maximize_improves_stops_early_and_reports_failures():
    fn, raw0 = _small_problem()
    result = maximize(fn, raw0, steps=20, progress=False)
    assert result.history[-1] > 1.1 * result.history[0]  # towards bang-bang torque

    flat = maximize(lambda x: (jnp.sum(0.0 * x), {}), raw0, steps=50, patience=5, progress=False)
    assert flat.stopped == "converged" and flat.steps == 6

    vehicle = fig7_vehicle()
    waveform = motor.PiecewiseLinearWaveform(P, motor.MotorLimits(1.0), 8)
    y0 = jnp.array([2.0, 0.0, 0.0, 0.0])
    failing = lambda raw: speed_objective(
        vehicle, waveform.rotor(raw), y0, 50.0, settings=mlvjax.SolverSettings(max_steps=20)
    )  # noqa: E731
    with pytest.warns(mlvjax.SolveFailedWarning):
        failed = maximize(failing, raw0, steps=5, progress=False)
    assert failed.stopped == "solve_failed" and "max_steps_reached" in failed.message


def test_maximize_takes_any_optax_transformation_lbfgs_included():
    """The optimiser is an optax object: L-BFGS (with its line search reusing the state's
    value and gradient) and a chained transformation both find the maximum of a concave
    quadratic."""
    target = jnp.array([3.0, -1.0])

    def fn(x):
        return -jnp.sum((x - target) ** 2), {}

    lbfgs = maximize(fn, jnp.zeros(2), optimizer=optax.lbfgs(), steps=10, tol=0.0, progress=False)
    np.testing.assert_allclose(np.asarray(lbfgs.params), np.asarray(target), atol=1e-8)
    chained = maximize(
        fn,
        jnp.zeros(2),
        optimizer=optax.chain(optax.clip(1.0), optax.sgd(0.2)),
        steps=200,
        tol=0.0,
        patience=200,
        progress=False,
    )
    np.testing.assert_allclose(np.asarray(chained.params), np.asarray(target), atol=1e-6)


def test_an_lbfgs_step_compiles_once():
    """optax's L-BFGS starts from a state with weakly typed scalars and returns strongly
    typed ones: maximize's step is traced for the first step only, not again at the second."""
    traces = []

    def fn(x):
        traces.append(None)  # runs while JAX traces the objective
        return -jnp.sum((x - 2.0) ** 2), {}

    counts = []
    for steps in (1, 5):
        traces.clear()
        maximize(fn, jnp.zeros(2), optimizer=optax.lbfgs(), steps=steps, tol=0.0, progress=False)
        counts.append(len(traces))
    assert counts[0] > 0 and counts[1] == counts[0]


def test_vehicle_design_stays_in_bounds_and_keeps_the_mass():
    base = fig7_vehicle()
    design = VehicleDesign(
        base, {"a0": (0.2, 1.5), "c": (0.5, 1.5), "a_fraction": (0.02, 0.95)}, mass_shares=True
    )
    raw0 = design.initial()
    v0 = design.vehicle(raw0)
    for name in ("m0", "I0", "a0", "m", "I", "a", "c"):
        np.testing.assert_allclose(
            np.asarray(getattr(v0, name)), np.asarray(getattr(base, name)), rtol=1e-9
        )
    rng = np.random.default_rng(0)
    raw = jax.tree_util.tree_map(lambda x: x + 5 * rng.normal(size=np.shape(x)), raw0)
    v = design.vehicle(raw)
    assert 0.2 < float(v.a0) < 1.5 and np.all((0.5 < np.asarray(v.c)) & (np.asarray(v.c) < 1.5))
    assert np.all(np.asarray(v.a) < 2 * np.asarray(v.c)) and np.all(np.asarray(v.a) > 0)
    assert float(v.mass) == pytest.approx(float(base.mass), rel=1e-12)
    rotor = mlvjax.FourierRotor(P, sin=[1.0])
    y0 = jnp.array([2.0, 0.0, 0.0, 0.0])
    result = optimize_design(
        lambda r: (design.vehicle(r), rotor),
        raw0,
        y0,
        15.0,
        steps=8,
        optimizer=adam_cosine(0.1, 8),
        progress=False,
    )
    assert result.value > result.history[0]


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: motor.MotorLimits(tau_max=0.0), "tau_max must be > 0"),
        (lambda: motor.MotorLimits(tau_max=1.0, k_max=-1.0), "k_max must be > 0"),
        (lambda: motor.FourierWaveform(P, motor.MotorLimits(1.0), 0), "harmonics"),
        (lambda: motor.PiecewiseLinearWaveform(P, motor.MotorLimits(1.0), 1), "nodes"),
        (
            lambda: motor.PiecewiseLinearWaveform(-1.0, motor.MotorLimits(1.0), 4),
            "period must be > 0",
        ),
        (lambda: VehicleDesign(fig7_vehicle(), {"a0": (1.0, 0.5)}), r"bounds\['a0'\]"),
        (
            lambda: VehicleDesign(fig7_vehicle(), {"m0": (1.0, 2.0)}, mass_shares=True),
            "mass_shares",
        ),
        (
            lambda: speed_objective(
                fig7_vehicle(), mlvjax.ZeroRotor(), np.zeros(4), 10.0, measure=CubeRate((5.0, 20.0))
            ),
            "window",
        ),
        (lambda: SoftMin(None), "temperature"),
        (lambda: SoftMin(0.0), "temperature must be > 0"),
        (lambda: maximize(lambda x: (x, {}), 1.0, optimizer="adam"), "optimizer must be an optax"),
        (lambda: mlvjax.SolverSettings(solver="Tsit5"), "solver must be a diffrax solver"),
        (lambda: maximize(lambda x: (x, {}), 1.0, steps=0), "steps must be"),
    ],
)
def test_bad_design_input_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.slow
def test_optimiser_reaches_bang_bang_and_doubles_the_rate():
    """From a sinusoid at large v1, adam finds |kdot| = tau_max (<kdot^2> -> tau_max^2) and
    the growth rate of v1^3 doubles against the sinusoid of the same peak torque."""
    vehicle = fig7_vehicle()
    limits = motor.MotorLimits(1.0)
    waveform = motor.PiecewiseLinearWaveform(P, limits, 8)
    y0 = jnp.array([300.0, 0.0, 0.0, 0.0])
    result = optimize_design(
        lambda r: (vehicle, waveform.rotor(r)),
        waveform.sinusoid(),
        y0,
        4 * P,
        objective={"measure": CubeRate((P, 4 * P))},
        steps=80,
        progress=False,
    )
    rotor = result.rotor
    assert float(rotor.mean_kdot_sq()) >= 0.95
    rate = lambda r: float(
        speed_objective(vehicle, r, y0, 12 * P, measure=CubeRate((2 * P, 12 * P)))[0]
    )  # noqa: E731
    assert rate(rotor) / rate(motor.sinusoid_rotor(P, limits)) >= 1.9


@pytest.mark.slow
def test_sharded_batch_gradient_equals_the_one_device_gradient():
    """jax.grad of a batch objective by the ensemble engine's discrete adjoint, sharded over
    the devices, equals the gradient on one device and diffrax's (mean and soft minimum);
    optimize_design takes steps with it."""
    vehicle = fig7_vehicle()
    waveform = motor.FourierWaveform(P, motor.MotorLimits(1.0), 2)
    y0 = jnp.asarray(np.column_stack([np.linspace(1, 4, 7), np.zeros(7), np.full((7, 2), 0.3)]))
    raw = waveform.sinusoid() + 0.1
    sharded = mlvjax.BatchSettings()
    one = mlvjax.BatchSettings(devices=jax.devices()[:1])

    def loss(r, batch, agg):
        sol = mlvjax.simulate(vehicle, waveform.rotor(r), y0, 15.0, batch=batch)
        return agg(sol.v1[:, -1])

    for agg in (mlvjax.design.Mean(), SoftMin(0.3)):
        v, g = jax.value_and_grad(loss)(raw, sharded, agg)
        v_one, g_one = jax.value_and_grad(loss)(raw, one, agg)
        v_dfx, g_dfx = jax.value_and_grad(loss)(
            raw, mlvjax.BatchSettings(engine=mlvjax.DiffraxEngine()), agg
        )
        assert float(v) == pytest.approx(float(v_one), rel=1e-12)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_one), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_dfx), rtol=1e-6, atol=1e-10)
    result = optimize_design(
        lambda r: (vehicle, waveform.rotor(r)),
        raw,
        y0,
        15.0,
        steps=3,
        progress=False,
        objective={"batch": sharded},
    )
    assert result.steps == 3 and np.isfinite(result.value)
