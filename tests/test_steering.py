"""Steering by the rotor: the pose measures' gradients against central differences, the
ordered-waypoint dynamic program against brute force, the motor limits of the schedule
family, a reachable target reached (and confirmed by another solver at tight tolerance),
an unreachable one reported, and ``mlvjax optimize`` with the shipped steering config."""

import itertools
import json
import types
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import mlvjax
from mlvjax.app import cli
from mlvjax.design import (
    Heading,
    LinearSplineWaveform,
    Mean,
    MotorLimits,
    PassNear,
    Reach,
    SoftMin,
    Waypoints,
    adam_cosine,
    limit_usage,
    reachability,
    speed_objective,
    steer_report,
)
from mlvjax.model.presets import fig7_vehicle

STEER_TOML = Path(__file__).parents[1] / "experiments" / "configs" / "steer.toml"
TIGHT = mlvjax.SolverSettings(rtol=1e-12, atol=1e-12)
T = 8.0
WAVEFORM = LinearSplineWaveform(T, MotorLimits(tau_max=1.0, k_max=2.0), 7)
Y0 = jnp.array([[1.0, 0.0, 0.0, 0.0], [1.5, 0.2, 0.1, -0.1]])  # two starts: one aggregate

MEASURES = {
    "reach": (Reach([6.0, 1.0]), Mean()),
    "heading": (Heading(0.4, speed_weight=0.5), SoftMin(0.1)),
    "pass": (PassNear([3.0, 1.0], radius=0.2, temperature=1e-2, n_save=101), Mean()),
    "waypoints": (
        Waypoints([[2.0, 0.5], [4.0, 0.0], [6.0, 1.0]], radius=0.1, n_save=101),
        Mean(),
    ),
}


# ~50 s for the four goals (two gradient programs): the default run checks the discrete adjoint
# through saved states against central differences in test_ensemble::test_gradient_through_saves
@pytest.mark.slow
@pytest.mark.parametrize("name", list(MEASURES))
def test_pose_gradients_match_central_differences(name):
    """Each goal's gradient (the ensemble engine's discrete adjoint, through the saved
    poses for "pass" and "waypoints") against central differences of the value."""
    measure, aggregate = MEASURES[name]
    vehicle = fig7_vehicle()

    def fn(raw):
        return speed_objective(
            vehicle,
            WAVEFORM.rotor(raw),
            Y0,
            T,
            measure=measure,
            aggregate=aggregate,
            settings=TIGHT,
        )

    rng = np.random.default_rng(3)
    raw = jnp.asarray(rng.normal(size=WAVEFORM.n_params))
    direction = rng.normal(size=WAVEFORM.n_params)
    (value, aux), grad = jax.value_and_grad(fn, has_aux=True)(raw)
    assert np.all(np.asarray(aux.result) == 0) and np.isfinite(float(value))
    # the five-point central difference: its truncation error (h^4) and the adaptive
    # solver's noise in the value (~1e-10 at rtol 1e-12, over h) both well under 1e-6
    h = 2e-3

    def f(s):
        return float(fn(raw + s * direction)[0])

    fd = (8 * (f(h) - f(-h)) - (f(2 * h) - f(-2 * h))) / (12 * h)
    assert float(jnp.dot(grad, direction)) == pytest.approx(fd, rel=1e-6, abs=1e-9)


def test_waypoints_program_is_the_brute_force_over_ordered_assignments():
    """The dynamic program over saves equals the enumeration of every strictly increasing
    assignment of saves to the points: the miss the min over them of the max gap, the
    score minus their exact soft minimum of the summed squared gaps."""
    rng = np.random.default_rng(0)
    n, K, radius, temp = 7, 3, 0.3, 0.05
    xy = rng.normal(size=(2, n))
    sol = types.SimpleNamespace(x=jnp.asarray(xy[0]), y=jnp.asarray(xy[1]))
    points = rng.normal(size=(K, 2))
    goal = Waypoints(points, radius=radius, temperature=temp, n_save=n)
    gap = np.maximum(0.0, np.hypot(xy[0] - points[:, :1], xy[1] - points[:, 1:]) - radius)
    orders = list(itertools.combinations(range(n), K))
    worst = [max(gap[j, t] for j, t in enumerate(c)) for c in orders]
    cost = np.array([sum(gap[j, t] ** 2 for j, t in enumerate(c)) for c in orders])
    soft = -temp * np.log(np.sum(np.exp(-(cost - cost.min()) / temp))) + cost.min()
    assert float(goal.miss(sol)) == pytest.approx(min(worst), rel=1e-14)
    assert float(goal.score(sol)) == pytest.approx(-soft, rel=1e-12)


def test_schedule_meets_the_limits_exactly():
    """Whatever the raw parameters, |kdot| <= tau_max on every segment and |k| <= k_max
    (the tanh and the scaling make it so, not a penalty); small torques stay reachable."""
    rng = np.random.default_rng(1)
    limits = MotorLimits(tau_max=0.7, k_max=1.5)
    waveform = LinearSplineWaveform(20.0, limits, 11)
    for scale in (1e-3, 1.0, 50.0):
        rotor = waveform.rotor(jnp.asarray(scale * rng.normal(size=waveform.n_params)))
        assert np.all(np.abs(np.asarray(rotor.slopes())) <= 0.7)
        assert np.all(np.abs(np.asarray(rotor.values)) <= 1.5 * (1 + 1e-15))
        assert max(limit_usage(rotor, limits).values()) <= 1 + 1e-12
    small = waveform.rotor(jnp.full(waveform.n_params, 1e-3))
    assert float(jnp.max(jnp.abs(small.slopes()))) == pytest.approx(0.7e-3, rel=1e-6)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Reach([1.0, 2.0, 3.0]), "target"),
        (lambda: Reach([np.nan, 0.0]), "target"),
        (lambda: PassNear([0.0, 0.0], radius=-1.0), "radius"),
        (lambda: PassNear([0.0, 0.0], temperature=0.0), "temperature"),
        (lambda: Waypoints([[0.0, 0.0], [1.0, 1.0]], n_save=1), "n_save"),
        (lambda: Waypoints([0.0, 1.0]), "points"),
        (lambda: Heading(np.inf), "psi"),
        (lambda: Heading(0.0, speed_weight=-1.0), "speed_weight"),
        (lambda: LinearSplineWaveform(0.0, MotorLimits(1.0), 5), "duration"),
        (lambda: LinearSplineWaveform(5.0, MotorLimits(1.0), 1), "nodes"),
    ],
)
def test_bad_goal_input_names_the_parameter(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.fixture(scope="module")
def reach_two():
    """One batch of two optimisations from rest: a target the vehicle reaches under a
    random admissible schedule, and one beyond any path of length ~10 in T = 10."""
    vehicle, y0, horizon = fig7_vehicle(), jnp.array([1.0, 0.0, 0.0, 0.0]), 10.0
    waveform = LinearSplineWaveform(horizon, MotorLimits(tau_max=1.0, k_max=3.0), 9)
    raw = jnp.asarray(np.random.default_rng(0).normal(size=waveform.n_params))
    sol = mlvjax.simulate(vehicle, waveform.rotor(raw), y0, horizon, kinematics=True)
    targets = jnp.array([[float(sol.x[-1]), float(sol.y[-1])], [40.0, 0.0]])
    steps = 200
    found = reachability(
        vehicle, waveform, y0, horizon, targets, steps=steps, optimizer=adam_cosine(0.1, steps)
    )
    return vehicle, waveform, y0, horizon, targets, found


@pytest.mark.slow  # 200 optimiser steps and a Dopri8 solve (~45 s with its fixture)
def test_reachable_target_is_reached_and_confirmed_by_another_solver(reach_two):
    vehicle, waveform, y0, horizon, targets, found = reach_two
    report = found.report
    assert report.reached[0] and report.miss[0] < 1e-3 * report.path_length[0]
    slopes = np.asarray(found.rotor.slopes())
    assert np.all(np.abs(slopes) <= 1.0) and np.all(np.abs(np.asarray(found.rotor.values)) <= 3.0)
    tight = mlvjax.SolverSettings(solver=diffrax.Dopri8(), rtol=1e-12, atol=1e-12)
    again = steer_report(Reach(targets), vehicle, found.rotor, y0, horizon, settings=tight)
    # the default solve (rtol 1e-8) places the end to a few 1e-7 of the distance travelled
    assert abs(again.miss[0] - report.miss[0]) < 1e-6 * report.path_length[0]
    assert again.reached[0] and again.path_length[0] == pytest.approx(
        report.path_length[0], rel=1e-6
    )


@pytest.mark.slow  # reach_two's optimisation
def test_unreachable_target_is_reported_with_its_miss(reach_two):
    """40 lengths away with a path of ~10: never a claim of success, and the miss is at
    least the distance the path cannot cover."""
    *_, targets, found = reach_two
    report = found.report
    assert not report.reached[1]
    assert report.miss[1] >= float(jnp.hypot(*targets[1])) - report.path_length[1] - 1e-9


@pytest.mark.parametrize(
    "text, key",
    [
        ("[objective]\nkind = 'reach'\n", "needs target"),
        ("[objective]\nkind = 'reach'\ntarget = [1.0, 2.0]\nradius = 0.5\n", "radius"),
        ("[objective]\nkind = 'waypoints'\npoints = [[1.0]]\n", "[objective] points"),
        ("[objective]\nkind = 'heading'\npsi = 1.0\nT = -1.0\n", "[objective] T"),
        ("[waveform]\nfamily = 'linear_spline'\n", "steering objectives"),
        ("[objective]\nkind = 'reach'\ntarget = [1.0, 2.0]\nwindow = [1.0, 2.0]\n", "window"),
    ],
)
def test_bad_steering_configs_are_one_line(tmp_path, capsys, text, key):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert cli.main(["optimize", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert key in err and len(err.strip().splitlines()) == 1


def _run_shipped(tmp_path, capsys, extra):
    out = tmp_path / "steer"
    args = ["optimize", "--config", str(STEER_TOML), "--out", str(out), "--quiet", *extra]
    assert cli.main(args) == 0
    return out, json.loads((out / "waveform.json").read_text()), capsys.readouterr().out


# ~30 s (its gradient and two solves compiled): the default run checks the optimiser's CLI
# in test_reliability (Ctrl-C and its exit code)
@pytest.mark.slow
def test_shipped_steering_config_runs_and_reports_its_miss(tmp_path, monkeypatch, capsys):
    """Two optimiser steps of the shipped example: the miss, the tolerance and the
    distance travelled in the JSON, consistent with the path in the dataset."""
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    out, s, printed = _run_shipped(tmp_path, capsys, ["--steps", "2"])
    assert s["goal"] == "reach" and s["steps"] == 2
    assert s["reached"] == [s["miss"][0] <= s["tolerance"][0]]
    assert "miss" in printed and ("NOT reached" in printed) != s["reached"][0]
    assert max(s["limit_usage"].values()) <= 1 + 1e-12
    assert (out / "steer.png").stat().st_size > 10_000
    ds = xr.open_zarr(out / "steer.zarr")
    end = np.array([float(ds["x"][-1]), float(ds["y"][-1])])
    # the path is a second solve, on other saves: equal to the solver's tolerance, not to
    # the bit (a rounding difference can move one step-size decision)
    assert np.hypot(*(end - np.array([350.0, 350.0]))) == pytest.approx(s["miss"][0], rel=1e-6)
    assert {"k", "kdot", "wheel_x"} <= set(ds.data_vars)
    assert float(np.max(np.abs(ds["kdot"].values))) <= 1.0


@pytest.mark.slow  # ~40 s: the whole optimisation of the shipped example
def test_shipped_steering_config_reaches_its_target(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    _, s, printed = _run_shipped(tmp_path, capsys, [])
    assert s["reached"] == [True] and s["miss"][0] < 1e-3 * s["path_length"][0]
    assert ": reached" in printed


@pytest.mark.slow  # two batches of optimisations compiled (~35 s); reach_two runs one
def test_restarts_keep_each_targets_best_start():
    """More starts never miss by more: each target keeps its best start, and the first
    start (k = 0) runs as it does alone (adam's steps are per parameter)."""
    vehicle, y0, horizon = fig7_vehicle(), jnp.array([1.0, 0.0, 0.0, 0.0]), 5.0
    waveform = LinearSplineWaveform(horizon, MotorLimits(tau_max=1.0), 5)
    targets = [[4.0, 0.5], [3.0, -1.0]]
    one = reachability(vehicle, waveform, y0, horizon, targets, steps=20)
    three = reachability(vehicle, waveform, y0, horizon, targets, steps=20, restarts=3)
    assert three.start.shape == (2,) and set(three.start) <= {0, 1, 2}
    assert np.all(three.report.miss <= one.report.miss * (1 + 1e-6))
