"""Reliability: generated bad inputs name the parameter they break (hypothesis), failed solves
are loud everywhere (inf states, non-finite gradients), checkpoints and stores refuse other
problems and damaged files, and every CLI user error is one line with its exit code."""

import functools
import json
import os
import re
import subprocess
import sys
import warnings

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mlvjax
from mlvjax.app import cli, config
from mlvjax.design import FourierWaveform, MotorLimits, maximize, speed_objective
from mlvjax.model.presets import fig7_initial, fig7_rotor, fig7_vehicle
from mlvjax.scan import Grid, open_scan, scan

FAST = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
BAD_NUMBERS = st.sampled_from([-1.0, 0.0, np.nan, np.inf, -np.inf, "x", None, 1j, [[1.0]]])
VEHICLE = dict(m0=1.0, I0=1.5, a0=0.7, m=[1.2, 1.2], I=[2.0, 2.0], a=[0.1, 0.2], c=[1.05, 1.10])


# ------------------------------------------------------------------------------------------
# generated bad inputs


@FAST
@given(field=st.sampled_from(["m0", "I0", "m", "I", "c"]), bad=BAD_NUMBERS)
def test_bad_vehicle_fields_name_the_field(field, bad):
    value = [1.0, bad]  # a batch (m0, I0) or a per-trailer array with one bad entry
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        mlvjax.Vehicle(**{**VEHICLE, field: value})


@FAST
@given(
    field=st.sampled_from(["b", "J", "m", "c"]),
    bad=st.sampled_from([-1.0, np.nan, np.inf, "x"]) | st.floats(max_value=-1e-9),
)
def test_bad_reduced_vehicle_names_the_field(field, bad):
    kw = dict(b=0.5, mass=3.0, J=1.0, mu=[0.0, 0.0], c=[1.0, 1.5])
    key = "mass" if field == "m" else field
    kw[key] = [1.0, bad] if field == "c" else bad
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        mlvjax.ReducedVehicle(**kw)


@FAST
@given(field=st.sampled_from(["rtol", "atol", "dt0", "max_steps"]), bad=BAD_NUMBERS)
def test_bad_solver_settings_name_the_field(field, bad):
    if field == "dt0" and bad is None:
        return  # dt0 = None is diffrax's heuristic
    with pytest.raises(ValueError, match=field):
        mlvjax.SolverSettings(**{field: bad})


@FAST
@given(
    length=st.integers(0, 7).filter(lambda n: n != 4),
    bad_entry=st.sampled_from([np.nan, np.inf]),
    where=st.integers(0, 3),
    t1=st.sampled_from([0.0, -1.0, np.nan, np.inf]),
)
def test_bad_simulate_input_names_the_argument(fig7, length, bad_entry, where, t1):
    vehicle, rotor, y0 = fig7
    with pytest.raises(ValueError, match="y0 must have 4 entries"):
        mlvjax.simulate(vehicle, rotor, np.ones(length), 1.0)
    y = y0.copy()
    y[where] = bad_entry
    with pytest.raises(ValueError, match="y0 must be finite"):
        mlvjax.simulate(vehicle, rotor, y, 1.0)
    with pytest.raises(ValueError, match="t1"):
        mlvjax.simulate(vehicle, rotor, y0, t1)


SOLVE_KEYS = {
    "t0": float,
    "t1": float,
    "n_save": int,
    "rtol": float,
    "atol": float,
    "solver": str,
    "max_steps": int,
}


@FAST
@given(
    key=st.sampled_from(sorted(SOLVE_KEYS)),
    bad=st.sampled_from(["5", [1.0], {"a": 1}, True, 2.5, -3]),
)
def test_mistyped_config_values_name_the_key(key, bad):
    expected = SOLVE_KEYS[key]
    ok = (isinstance(bad, expected) and not isinstance(bad, bool)) or (
        expected is float and type(bad) is int
    )
    if ok and not (key in ("n_save", "max_steps") and bad < 1):
        return  # a valid value of the right type
    with pytest.raises(ValueError, match=rf"\[solve\] {key}"):
        config.parse(config.RunConfig, {"solve": {key: bad}}, "run.toml")


@FAST
@given(
    section=st.sampled_from(["solve", "rotor", "initial", "vehicle"]),
    key=st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8),
)
def test_unknown_config_keys_name_the_key(section, key):
    known = {
        "solve": SOLVE_KEYS,
        "rotor": {"kind", "period", "cos", "sin"},
        "initial": {"v1", "omega", "phi"},
        "vehicle": set(VEHICLE) | {"reduced"},
    }[section]
    if key in known:
        return
    with pytest.raises(ValueError, match=rf"\[{section}\] {key}"):
        config.parse(config.RunConfig, {section: {key: 1.0}}, "run.toml")


@FAST
@given(
    ts=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=6).map(sorted),
    fault=st.sampled_from(["decreasing", "before t0", "after t1", "nan", "inf", "empty"]),
    where=st.integers(0, 5),
    wrapped=st.booleans(),
)
def test_generated_bad_saveat_is_refused_before_any_solve(fig7, ts, fault, where, wrapped):
    """Save times that are not finite, not non-decreasing or outside [t0, t1], given as an
    array or inside a diffrax.SaveAt, are a ValueError naming saveat before anything is
    traced (the ensemble engine would otherwise return wrong values marked successful)."""
    vehicle, rotor, y0 = fig7
    t = list(ts)
    i = where % len(t)
    if fault == "decreasing":
        t = t + [t[-1] - 0.5]
    elif fault == "before t0":
        t[i] = -1e-3 - t[i]
        t = sorted(t)
    elif fault == "after t1":
        t[i] = 1.0 + 1e-3 + t[i]
        t = sorted(t)
    elif fault == "empty":
        t, wrapped = [], False  # diffrax.SaveAt(ts=[]) is diffrax's own error
    else:
        t[i] = np.nan if fault == "nan" else np.inf
    saveat = diffrax.SaveAt(ts=np.asarray(t)) if wrapped else np.asarray(t)
    with pytest.raises(ValueError, match="saveat"):
        mlvjax.simulate(vehicle, rotor, y0, 1.0, saveat=saveat)


@FAST
@given(name=st.text(max_size=10) | st.sampled_from(config.SOLVERS).map(str.swapcase))
def test_generated_solver_names_are_a_known_solver_or_one_line(name):
    known = {s.lower(): s for s in config.SOLVERS}
    if name.lower() in known:
        cfg = config.parse(config.RunConfig, {"solve": {"solver": name}}, "run.toml")
        assert type(cfg.solve.settings().solver).__name__ == known[name.lower()]
        return
    with pytest.raises(ValueError) as e:
        config.parse(config.RunConfig, {"solve": {"solver": name}}, "run.toml")
    message = str(e.value)
    assert "\n" not in message and "[solve] solver" in message and "Tsit5" in message


STEER_BAD = {
    "T": [0.0, -1.0, np.inf, np.nan, "5"],
    "target": [[1.0], [1.0, 2.0, 3.0], "x", [np.nan, 1.0]],
    "points": [[], [[1.0]], [[1.0, 2.0, 3.0]]],
    "radius": [-1.0, "x"],
    "n_save": [1, 0, 10**9, 2.5],
    "tolerance": [0.0, -1.0],
    "smoothing": [0.0, -1.0],
}


@FAST
@given(
    kind=st.sampled_from(["reach", "pass", "waypoints"]),
    key=st.sampled_from(sorted(STEER_BAD)),
    data=st.data(),
)
def test_generated_bad_steering_values_name_the_key(kind, key, data):
    goal = {"target": [1.0, 2.0]} if kind != "waypoints" else {"points": [[1.0, 2.0]]}
    if key in ("target", "points") and key not in goal:
        return  # the other kind's key: refused as not applying, tested elsewhere
    if key in ("radius", "n_save", "smoothing") and kind == "reach":
        return
    bad = data.draw(st.sampled_from(STEER_BAD[key]))
    objective = {"kind": kind, **goal, key: bad}
    with pytest.raises(ValueError) as e:
        config.parse(
            config.OptimizeConfig,
            {"waveform": {"family": "linear_spline"}, "objective": objective},
            "steer.toml",
        )
    message = str(e.value)
    assert "\n" not in message and re.search(rf"\[objective\]:? {key}\b", message), message


def test_a_rotor_with_batched_fields_it_does_not_declare_is_named():
    """A user's rotor whose field holds a batch but declares no _event_ndim is refused by
    name before compiling (its torque would otherwise be a vector inside the solve)."""

    class Amp(mlvjax.model.AbstractRotor):
        amp: jax.Array
        period = 2 * np.pi

        def k(self, t):
            return self.amp * jnp.sin(t)

    y0 = fig7_initial()
    with pytest.raises(ValueError, match=r"rotor: Amp.kdot\(t\) has shape \(3,\).*_event_ndim"):
        mlvjax.simulate(fig7_vehicle(), Amp(jnp.ones(3)), y0, 1.0)

    class DeclaredAmp(Amp):
        _event_ndim = {"amp": 0}

    sol = mlvjax.simulate(fig7_vehicle(), DeclaredAmp(jnp.array([1.0, 2.0])), y0, 1.0)
    one = mlvjax.simulate(fig7_vehicle(), DeclaredAmp(jnp.array(2.0)), y0, 1.0)
    assert sol.v1.shape[0] == 2 and bool(jnp.all(sol.success))
    np.testing.assert_allclose(sol.v1[1], one.v1, rtol=1e-12)


def test_inputs_accepted_or_refused_rightly():
    assert mlvjax.SolverSettings(max_steps=np.int64(7)).max_steps == 7
    assert (
        maximize(
            lambda x: (-jnp.sum(x**2), {}), jnp.ones(2), steps=np.int64(2), progress=False
        ).steps
        == 2
    )
    with pytest.raises(ValueError, match="saveat times must be a non-empty"):
        mlvjax.simulate(fig7_vehicle(), fig7_rotor(), fig7_initial(), 1.0, saveat=[])
    with pytest.raises(ValueError, match="FunctionRotor: fn must return a scalar"):
        mlvjax.FunctionRotor(lambda t: jnp.stack([t, t]))
    with pytest.raises(ValueError, match="FunctionRotor: fn\\(t\\) fails"):
        mlvjax.FunctionRotor(lambda t: t.undefined_attribute)
    with pytest.raises(ValueError, match="derived parameter J"):
        mlvjax.Vehicle(**{**VEHICLE, "m0": 1e200, "a0": 1e200})
    bad_torque = mlvjax.FunctionRotor(lambda t: jnp.sqrt(t - 5.0))  # nan at t0 = 0
    with pytest.raises(ValueError, match="not finite at t = 0"):
        mlvjax.simulate(fig7_vehicle(), bad_torque, fig7_initial(), 10.0)


def test_cpu_devices_variable_that_is_not_a_number_is_a_warning():
    env = dict(os.environ, MLVJAX_CPU_DEVICES="abc")
    out = subprocess.run(
        [sys.executable, "-W", "always", "-c", "import mlvjax, jax; print(len(jax.devices()))"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    assert "MLVJAX_CPU_DEVICES='abc' ignored" in out.stderr
    assert int(out.stdout) == len(os.sched_getaffinity(0))


def test_cpu_flags_are_added_unless_xla_flags_set_those_options():
    """mlvjax adds its XLA CPU flags (512-bit vectors, the memory-optimized scheduler) to
    XLA_FLAGS at import, each unless XLA_FLAGS already sets that option; other flags stay."""
    from mlvjax._jax_setup import CPU_FLAGS

    ours = [flag for _, flag in CPU_FLAGS]
    code = "import os, mlvjax; print(os.environ['XLA_FLAGS'])"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.split() == ours
    for flags in (
        "--xla_cpu_prefer_vector_width=256",
        "--xla_cpu_enable_fast_min_max=false",
        "--xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_DEFAULT",
    ):
        env["XLA_FLAGS"] = flags
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
        )
        assert out.stdout.split() == [flags] + [f for opt, f in CPU_FLAGS if opt not in flags]


# ------------------------------------------------------------------------------------------
# failed solves are loud


def _failing_batch():
    y0 = np.tile(fig7_initial(), (3, 1))
    y0[1, 0] = 60.0  # needs many more steps than the others
    return y0


@pytest.mark.parametrize("form", [mlvjax.PhiForm(), mlvjax.ThetaForm()])
def test_unreached_states_are_inf_everywhere(form):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    with pytest.warns(mlvjax.SolveFailedWarning):
        final = mlvjax.simulate(
            vehicle,
            rotor,
            _failing_batch(),
            200.0,
            form=form,
            settings=mlvjax.SolverSettings(max_steps=6000),
        )
        kin = mlvjax.simulate(
            vehicle,
            rotor,
            _failing_batch(),
            200.0,
            kinematics=True,
            settings=mlvjax.SolverSettings(max_steps=6000),
        )
    assert list(np.asarray(final.success)) == [True, False, True]
    points = mlvjax.wheel_points(kin.x, kin.y, kin.psi, kin.phi, vehicle.c)
    for arr in (
        final.ys,
        final.canonical,
        final.v1,
        final.phi,
        final.theta,
        kin.x,
        kin.psi,
        points,
    ):
        arr = np.asarray(arr)
        assert np.all(np.isposinf(arr[1])) and np.all(np.isfinite(arr[[0, 2]]))


@pytest.mark.parametrize("engine", [mlvjax.EnsembleEngine(), mlvjax.DiffraxEngine()])
def test_unreached_saves_are_inf_whatever_the_saveat(engine):
    """A failed trajectory's saves past its stop are inf on both engines, with SaveAt(ts=...,
    t1=True) too (diffrax writes the stopping state into the next free slot, with its own
    time); the t1 save's time is where it stopped."""
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    saveat = diffrax.SaveAt(t0=True, ts=np.linspace(0.0, 200.0, 6), t1=True)
    with pytest.warns(mlvjax.SolveFailedWarning):
        sol = mlvjax.simulate(
            vehicle,
            rotor,
            _failing_batch(),
            200.0,
            saveat=saveat,
            settings=mlvjax.SolverSettings(max_steps=6000),
            batch=mlvjax.BatchSettings(engine=engine),
        )
    ys, ts = np.asarray(sol.ys), np.asarray(sol.ts)
    reached = np.all(np.isfinite(ys[1]), axis=-1)
    assert reached[0] and not reached[-1] and 1 <= reached.sum() < 7
    np.testing.assert_array_equal(
        ts[1, :-1][reached[:-1]], np.r_[0.0, np.linspace(0.0, 200.0, 6)][reached[:-1]]
    )
    assert np.all(np.isinf(ts[1, :-1][~reached[:-1]])) and 0 < ts[1, -1] < 200.0
    assert np.all(np.isfinite(ys[[0, 2]]))


def test_gradient_through_a_failed_solve_is_not_finite():
    """The same program (max_steps = 200) differentiated over a horizon it reaches and one it
    does not: a finite gradient, then a non-finite one."""
    vehicle = fig7_vehicle()

    def final_speed(s, t1):
        rotor = mlvjax.FourierRotor(2 * np.pi, sin=jnp.stack([s]))
        return mlvjax.simulate(
            vehicle, rotor, fig7_initial(), t1, settings=mlvjax.SolverSettings(max_steps=200)
        ).v1[-1]

    assert np.isfinite(float(jax.grad(final_speed)(1.0, 1.0)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = jax.grad(final_speed)(1.0, 50.0)
    assert not np.isfinite(float(g))


# ------------------------------------------------------------------------------------------
# checkpoints


@functools.cache
def _objective(v1=50.0, T=4 * np.pi, n=4):
    """(objective, raw parameters) of a small rotor problem (the final speed: one solve to
    differentiate); one function object per problem, so that the tests optimising the same
    one share its compiled gradient."""
    waveform = FourierWaveform(2 * np.pi, MotorLimits(1.0), n)
    y0 = jnp.array([v1, 0.0, 0.0, 0.0])

    def fn(raw):
        return speed_objective(fig7_vehicle(), waveform.rotor(raw), y0, T)

    return fn, waveform.sinusoid()


def test_checkpoint_of_another_problem_is_refused_without_a_fingerprint(tmp_path):
    path = tmp_path / "ck.npz"
    fn, raw = _objective()
    maximize(fn, raw, steps=2, checkpoint=path, progress=False)
    again = maximize(fn, raw, steps=2, checkpoint=path, progress=False)  # the same problem
    assert again.resumed_from == 2 and again.steps == 2
    other_state, _ = _objective(v1=60.0)  # another initial state
    other_shape, raw5 = _objective(n=5)  # another parameter shape
    other_horizon, _ = _objective(T=6 * np.pi)
    import optax

    for f, r, opt in (
        (other_state, raw, None),
        (other_shape, raw5, None),
        (other_horizon, raw, None),
        (fn, raw, optax.sgd(0.1)),
    ):
        with pytest.raises(ValueError, match="belongs to another problem"):
            maximize(f, r, steps=2, checkpoint=path, progress=False, optimizer=opt)


def test_damaged_checkpoint_names_the_file(tmp_path):
    path = tmp_path / "ck.npz"
    fn, raw = _objective()
    maximize(fn, raw, steps=2, checkpoint=path, progress=False)
    data = path.read_bytes()
    for damaged in (data[: len(data) // 2], b"", b"x" * 100):  # truncated, empty, not a .npz
        path.write_bytes(damaged)
        with pytest.raises(ValueError, match=rf"checkpoint {path} is damaged.*--fresh"):
            maximize(fn, raw, steps=2, checkpoint=path, progress=False)


def test_a_checkpoint_with_a_non_finite_best_or_gradient_norm_is_refused(tmp_path):
    """A checkpoint whose best value or a gradient norm was edited to NaN or inf (maximize
    never writes one) is refused as inconsistent, naming the file, not resumed from."""
    path = tmp_path / "ck.npz"
    fn, raw = _objective()
    maximize(fn, raw, steps=2, checkpoint=path, progress=False)
    with np.load(path) as z:
        saved = dict(z)
    for key, bad in (("best_value", np.nan), ("best_value", np.inf), ("grad_norm", np.nan)):
        arrays = dict(saved)
        arrays[key] = np.where(np.ones_like(saved[key], bool), bad, saved[key])
        np.savez(path, **arrays)
        with pytest.raises(ValueError, match=rf"checkpoint {path} is inconsistent.*--fresh"):
            maximize(fn, raw, steps=2, checkpoint=path, progress=False)


def test_ctrl_c_during_optimize_exits_130_and_keeps_the_steps(tmp_path, monkeypatch, capsys):
    """Ctrl-C during `mlvjax optimize` (a KeyboardInterrupt after the first step, here)
    ends with the documented exit code 130 and the finished step written; interrupted
    before any step ended, 130 too, saying so."""
    from mlvjax.app import cli
    from mlvjax.design import _maximize

    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "rotor.toml"
    cfg.write_text(
        "[initial]\nv1 = [100.0]\n[motor]\ntau_max = 2.0\nk_max = 1.5\n"
        "[waveform]\nfamily = 'piecewise_linear'\nnodes = 4\n"
        "[objective]\nkind = 'final_speed'\nT = 12.566370614359172\n"
        "[optimizer]\nsteps = 5\n"
    )
    args = ["optimize", "--config", str(cfg), "--out", str(tmp_path), "--quiet"]

    def interrupt(tree):
        raise KeyboardInterrupt

    monkeypatch.setattr(_maximize, "_on_host", interrupt)  # Ctrl-C as the first step ends
    assert cli.main(args) == 130
    out = capsys.readouterr().out
    assert "interrupted after 1 steps" in out
    assert json.loads((tmp_path / "waveform.json").read_text())["steps"] == 1
    monkeypatch.setattr(
        _maximize, "_step_function", lambda *a: lambda params, state: interrupt(None)
    )
    assert cli.main(args + ["--fresh"]) == 130
    assert "interrupted before the first step" in capsys.readouterr().out


def test_non_finite_gradient_is_never_checkpointed(tmp_path):
    path = tmp_path / "ck.npz"

    def fn(x):  # finite everywhere; the gradient is NaN once x0 < 0.95 (after the first step)
        return -jnp.sum(x**2) - jnp.sqrt(jnp.maximum(x[0] - 0.95, 0.0)), {}

    import optax

    result = maximize(
        fn, jnp.ones(2), steps=5, checkpoint=path, progress=False, optimizer=optax.sgd(0.1)
    )
    assert result.stopped == "solve_failed" and "gradient is not finite" in result.message
    with np.load(path) as z:
        assert int(z["step"]) == result.steps and np.all(np.isfinite(z["grad_norm"]))


# ------------------------------------------------------------------------------------------
# scan stores


def _small_scan(store):
    s = Grid(names=("v1",), lo=(1.0,), hi=(3.0,), shape=(6,))
    return scan(
        fig7_vehicle(),
        fig7_rotor(),
        fig7_initial(),
        5.0,
        s,
        store,
        points_per_chunk=2,
        progress=False,
    )


def _chunk_file(store, var, c):
    """The zarr (format 3) file of chunk c of a 1-D variable (default chunk key encoding)."""
    return store / "scan.zarr" / var / "c" / str(c)


def test_damaged_copied_or_foreign_chunks_are_named_and_recomputed(tmp_path):
    store = tmp_path / "s"
    ref = _small_scan(store).load()
    other = tmp_path / "other"  # another scan: the same shape, another range
    s = Grid(names=("v1",), lo=(1.0,), hi=(4.0,), shape=(6,))
    scan(
        fig7_vehicle(),
        fig7_rotor(),
        fig7_initial(),
        5.0,
        s,
        other,
        points_per_chunk=2,
        progress=False,
    )
    v1 = _chunk_file(store, "v1_final", 0)
    v1.write_bytes(v1.read_bytes()[:10])  # truncated
    index = _chunk_file(store, "point_index", 1)
    index.write_bytes(_chunk_file(store, "point_index", 2).read_bytes())  # copied over another
    rate = _chunk_file(store, "rate", 2)
    rate.write_bytes(_chunk_file(other, "rate", 2).read_bytes())  # from another scan
    with pytest.raises(ValueError, match=r"3 chunk\(s\) of .* chunk 0 unreadable"):
        open_scan(store)
    from mlvjax.scan._store import check_store, read_claim

    damaged = check_store(store, read_claim(store)).damaged
    assert "other points than chunk 1" in damaged[1]
    assert "does not match its checksum" in damaged[2]
    again = _small_scan(store).load()  # recomputes the bad chunks
    for k in ref.data_vars:
        np.testing.assert_array_equal(again[k].values, ref[k].values, err_msg=k)


def test_a_chunk_written_but_not_flagged_done_reads_as_fill_values_and_is_recomputed(tmp_path):
    """A run killed between a chunk's data and its done flag (write_chunk writes the flag
    last): the store opens with that chunk's points as fill values, counted nowhere, and
    the rerun recomputes it."""
    store = tmp_path / "s"
    ref = _small_scan(store).load()
    (store / "scan.zarr" / "chunks" / "done" / "c" / "1").unlink()  # the flag, never written
    lost = slice(2, 4)  # chunk 1's points
    for check in (True, False):
        ds = open_scan(store, check=check)
        assert (ds.attrs["chunks_done"], ds.attrs["complete"]) == (2, False)
        assert np.all(ds.fate.values[lost] == -1) and np.all(np.isnan(ds.v1_final.values[lost]))
        assert np.all(ds.jackknife.values[lost] == -1)  # "not computed", never "no"
        assert set(np.unique(np.delete(ds.jackknife.values, lost))) <= {0, 1}
        assert ds.fate.dtype == ref.fate.dtype and ds.fate.attrs == ref.fate.attrs
        for k in ref.data_vars:  # the finished chunks as they were
            np.testing.assert_array_equal(
                np.delete(ds[k].values, lost, axis=0),
                np.delete(ref[k].values, lost, axis=0),
                err_msg=k,
            )
    again = _small_scan(store).load()
    assert again.attrs["complete"]
    for k in ref.data_vars:
        np.testing.assert_array_equal(again[k].values, ref[k].values, err_msg=k)


def test_damaged_claim_names_the_file(tmp_path):
    store = tmp_path / "s"
    _small_scan(store)
    claim = (store / "mlvjax-scan.json").read_text()
    (store / "mlvjax-scan.json").write_text("{not json")
    with pytest.raises(ValueError, match="mlvjax-scan.json is damaged"):
        open_scan(store)
    # an edited definition (here the chunk size) no longer matches its fingerprint
    edited = json.loads(claim)
    edited["definition"]["points_per_chunk"] = 5
    (store / "mlvjax-scan.json").write_text(json.dumps(edited))
    with pytest.raises(ValueError, match="does not match its fingerprint"):
        open_scan(store)


# ------------------------------------------------------------------------------------------
# the command line


def _run_cli(args, capsys):
    code = cli.main(args)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.mark.parametrize(
    "command, text, key",
    [
        ("simulate", "[vehicle]\nm0 = 1.0\nI0 = 1.0\n", "missing ['a0']"),
        (
            "simulate",
            "[rotor]\nkind = 'fourier'\nperiod = -1.0\nsin = [1.0]\n",
            "period must be > 0",
        ),
        (
            "optimize",
            "[waveform]\nfamily = 'piecewise_linear'\nharmonics = 4\n",
            "[waveform] harmonics",
        ),
        ("optimize", "[objective]\nkind = 'final_speed'\nwindow = [1.0, 2.0]\n", "window applies"),
        ("optimize", "[objective]\naggregate = 'softmin'\n", "needs a temperature"),
        ("optimize", "[optimizer]\nsteps = 0\n", "[optimizer] steps"),
        ("basin", "[scan]\nnames = ['speed']\nlo = [0.0]\nhi = [1.0]\nshape = [2]\n", "speed"),
        ("basin", "[classify]\nn_save = 2\n", "[classify] n_save"),
        ("basin", "[scan]\nT = '100'\n", "[scan] T"),
        ("basin", "[scan]\nkind = 'grid'\nn = 100\n", "n and seed apply to a random"),
        ("basin", "[scan]\nkind = 'random'\nn = 10\nshape = [4, 4]\n", "shape applies to a grid"),
        ("basin", "[scan]\nkind = 'random'\n", "needs n >= 1"),  # at parse time
        (
            "basin",
            "[scan]\nnames = ['v1', 'omega', 'phi1']\nlo = [0.0, 0.0, 0.0]\nhi = [1.0, 1.0, 1.0]\n",
            "a grid of 3 names needs shape",
        ),
        (
            "optimize",
            "[optimizer]\nname = 'lbfgs'\nlearning_rate = 0.1\n",
            "apply to name = 'adam' only",
        ),
        ("simulate", "[solve]\nsolver = 'Euler'\n", "one of Tsit5"),  # no error estimate
        ("simulate", "[solve]\nsolver = 'AbstractSolver'\n", "one of Tsit5"),
        ("simulate", "[solve]\nn_save = 1e10\n", "[solve] n_save"),
        ("simulate", "[initial]\nv1 = []\n", "[initial] v1"),
        ("optimize", "[initial]\nv1 = []\n", "[initial] v1"),
        ("optimize", "[objective]\nkind = 'speed'\n", "kind must be one of"),
        # a value the library refuses: named with the file and the table
        ("simulate", "[vehicle]\nm0 = -1.0\nI0 = 1.0\na0 = 0.5\n", "[vehicle]: m0 must be > 0"),
        ("simulate", "[solve]\nrtol = 0.0\n", "[solve]: rtol must be > 0"),
        ("optimize", "[motor]\ntau_max = -1.0\n", "[motor]: tau_max"),
        # an unknown key or table: the nearest known one
        ("simulate", "[solve]\nt_1 = 1.0\n", "did you mean 't1'?"),
        ("simulate", "[solv]\nt1 = 1.0\n", "did you mean 'solve'?"),
        ("optimize", "[objective]\nkind = 'reach'\ntargets = [1.0, 2.0]\n", "mean 'target'?"),
    ],
)
def test_broken_configs_are_one_line_for_every_command(tmp_path, capsys, command, text, key):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    code, err = _run_cli([command, "--config", str(cfg), "--out", str(tmp_path / "out")], capsys)
    assert code == cli.EXIT_USER_ERROR and key in err and len(err.strip().splitlines()) == 1
    assert str(cfg) in err and not (tmp_path / "out").exists()  # nothing written


def test_solver_names_are_case_insensitive():
    from mlvjax.app import config

    cfg = config.parse(config.RunConfig, {"solve": {"solver": "dopri8"}})
    assert cfg.solve.solver == "Dopri8" and isinstance(cfg.solve.settings().solver, diffrax.Dopri8)


def test_a_config_that_is_not_utf8_is_one_line_naming_it(tmp_path, capsys):
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes("# r\xe9glage\n[solve]\nt1 = 1.0\n".encode("latin-1"))
    code, err = _run_cli(["simulate", "--config", str(cfg)], capsys)
    assert code == cli.EXIT_USER_ERROR and str(cfg) in err and "UTF-8" in err


def test_an_empty_batch_of_states_is_refused(fig7):
    vehicle, rotor, _ = fig7
    with pytest.raises(ValueError, match="y0 must hold at least one state"):
        mlvjax.simulate(vehicle, rotor, np.zeros((0, 4)), 1.0)


def test_bad_paths_are_one_line(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("")
    for args in (
        ["simulate", "--config", str(tmp_path)],  # a folder
        ["simulate", "--out", str(a_file), "--t1", "1"],  # --out is a file
        ["basin", "--maps-only", "--out", str(tmp_path / "none")],  # no store there
        ["simulate", "--out", str(a_file / "sub"), "--t1", "1"],
    ):  # under a file
        code, err = _run_cli(args, capsys)
        assert code == cli.EXIT_USER_ERROR and len(err.strip().splitlines()) == 1, err


def test_failed_solve_writes_what_it_reached(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "short.toml"
    cfg.write_text("[solve]\nt1 = 100.0\nn_save = 101\nmax_steps = 5000\n")
    args = ["simulate", "--config", str(cfg), "--out", str(tmp_path), "--max-steps", "500"]
    code, err = _run_cli(args, capsys)  # the flag overrides the config
    assert code == cli.EXIT_SOLVE_FAILED and "max_steps_reached" in err and "--max-steps" in err
    import xarray as xr

    ds = xr.open_zarr(tmp_path / "simulate.zarr")
    summary = json.loads((tmp_path / "simulate.json").read_text())  # valid JSON: no Infinity
    assert summary["failed"] == "max_steps_reached" and summary["v1_final"] is None
    states = np.column_stack(
        [ds[k].values for k in ("v1", "omega", "x", "y", "psi")] + [ds.phi.values]
    )
    reached = np.all(np.isfinite(states), axis=-1)
    assert 0 < reached.sum() < 101 and np.all(np.isposinf(states[~reached]))
    assert np.all(reached[: reached.sum()])  # reached saves first, then the unreached ones


# ~15 s (a gradient of its own): the default run checks a failed solve's exit code with
# test_failed_solve_writes_what_it_reached and maximize's stop at a non-finite gradient
@pytest.mark.slow
def test_optimize_failing_at_the_first_step(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "rotor.toml"
    cfg.write_text("[objective]\nmax_steps = 10\n[optimizer]\nsteps = 2\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code, err = _run_cli(
            ["optimize", "--config", str(cfg), "--out", str(tmp_path), "--quiet"], capsys
        )
    assert code == cli.EXIT_SOLVE_FAILED and "max_steps_reached" in err
    summary = json.loads((tmp_path / "waveform.json").read_text())
    assert summary["steps"] == 0 and summary["objective_best"] is None


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"mlvjax {mlvjax.__version__}"


def test_solver_names_only_at_the_edge():
    with pytest.raises(ValueError, match="solver must be a diffrax solver instance"):
        mlvjax.SolverSettings(solver="Tsit5")
    assert isinstance(
        config.parse(config.RunConfig, {"solve": {"solver": "Dopri8"}}).solve.settings().solver,
        diffrax.Dopri8,
    )


def test_two_definitions_started_at_the_same_instant_one_is_refused(tmp_path):
    """The claim is created exclusively: of two scans of different definitions started
    into one folder at the same instant, exactly one proceeds, every time."""
    import threading

    from mlvjax.scan._store import claim

    for trial in range(25):
        store = tmp_path / f"s{trial}"
        store.mkdir()
        barrier, outcome = threading.Barrier(2), {}

        def start(T):
            barrier.wait()
            try:
                claim(store, {"sample": {"names": ["v1"]}, "points_per_chunk": 2, "T": T})
                outcome[T] = "ran"
            except ValueError as e:
                outcome[T] = "refused" if "holds another scan" in str(e) else repr(e)

        threads = [threading.Thread(target=start, args=(T,)) for T in (1.0, 2.0)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert sorted(outcome.values()) == ["ran", "refused"], outcome
        assert json.loads((store / "mlvjax-scan.json").read_text())["definition"]["T"] in (1.0, 2.0)
        assert [p.name for p in store.iterdir()] == ["mlvjax-scan.json"]  # no temporary files


def test_a_derived_vehicle_coordinate_is_refused_or_scanned_through_the_reduced_parameters(
    tmp_path,
):
    s = Grid(names=("vehicle.mu[0]",), lo=(0.0,), hi=(2.0,), shape=(2,))
    with pytest.raises(ValueError, match="'mu' of Vehicle is derived"):
        scan(fig7_vehicle(), fig7_rotor(), fig7_initial(), 5.0, s, tmp_path / "a", progress=False)
    res = scan(
        fig7_vehicle().reduced(),
        fig7_rotor(),
        fig7_initial(),
        5.0,
        s,
        tmp_path / "b",
        progress=False,
    )
    v1 = res["v1_final"].values
    assert v1[0] != v1[1]  # the coordinate changes the trajectory
    base = fig7_vehicle().reduced()
    one = mlvjax.simulate(
        mlvjax.ReducedVehicle(
            b=base.b, mass=base.mass, J=base.J, mu=jnp.array([2.0, base.mu[1]]), c=base.c
        ),
        fig7_rotor(),
        fig7_initial(),
        5.0,
    )
    np.testing.assert_allclose(v1[1], float(one.v1[-1]), rtol=1e-12)


def test_a_function_rotor_is_fingerprinted_by_what_it_computes(tmp_path):
    s = Grid(names=("v1",), lo=(1.0,), hi=(2.0,), shape=(2,))
    store = tmp_path / "f"
    scan(
        fig7_vehicle(),
        mlvjax.FunctionRotor(jnp.sin, 2 * np.pi),
        fig7_initial(),
        3.0,
        s,
        store,
        progress=False,
    )
    scan(
        fig7_vehicle(),
        mlvjax.FunctionRotor(jnp.sin, 2 * np.pi),
        fig7_initial(),
        3.0,
        s,
        store,
        progress=False,
    )  # the same function: the same scan, resumed
    with pytest.raises(ValueError, match=r"differs in \['rotor'\]"):
        scan(
            fig7_vehicle(),
            mlvjax.FunctionRotor(lambda t: 0.5 * jnp.sin(t), 2 * np.pi),
            fig7_initial(),
            3.0,
            s,
            store,
            progress=False,
        )


def test_a_refused_job_leaves_the_folder_as_it_was(tmp_path):
    """A job that refuses its input writes nothing: a folder it would have created is not
    left behind, and the config.toml of the run already there is not replaced."""
    from mlvjax.app import jobs

    class Refused:
        summary_name = "summary.json"
        config = config.parse(config.OptimizeConfig, {})

        def run(self, out):
            raise ValueError("refused")

    with pytest.raises(ValueError, match="refused"):
        jobs.run_job(Refused(), tmp_path / "new")
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "config.toml").write_text("# the accepted run\n")
    with pytest.raises(ValueError, match="refused"):
        jobs.run_job(Refused(), tmp_path / "old")
    assert (tmp_path / "old" / "config.toml").read_text() == "# the accepted run\n"


@pytest.mark.parametrize("T", [np.inf, np.nan, -1.0])
def test_a_scan_with_a_bad_horizon_claims_nothing(tmp_path, T):
    s = Grid(names=("v1",), lo=(1.0,), hi=(3.0,), shape=(6,))
    with pytest.raises(ValueError, match="T must be finite and > 0"):
        scan(fig7_vehicle(), fig7_rotor(), fig7_initial(), T, s, tmp_path / "s", progress=False)
    assert not (tmp_path / "s").exists()


def test_a_scan_resumes_on_other_devices_and_refuses_another_engine(tmp_path):
    """The default chunk size follows the devices of the run that starts a scan; a resume
    on fewer devices keeps it (not "another scan"), and a resume with another engine is
    refused by name (the engine decides the last bits of every chunk)."""
    store = tmp_path / "s"
    s = Grid(names=("v1",), lo=(1.0,), hi=(3.0,), shape=(6,))
    base = (fig7_vehicle(), fig7_rotor(), fig7_initial(), 5.0, s, store)
    first = scan(*base, progress=False)
    one = mlvjax.BatchSettings(devices=jax.devices()[:1])
    again = scan(*base, progress=False, batch=one)
    np.testing.assert_array_equal(first["v1_final"].values, again["v1_final"].values)
    with pytest.raises(ValueError, match="engine"):
        scan(*base, progress=False, batch=mlvjax.BatchSettings(engine=mlvjax.DiffraxEngine()))


def _task_for(store, claimed):
    """The chunk task of ``_small_scan`` for the claim of store ``claimed``, pointed at
    ``store`` (what a worker that resolved the path elsewhere would be given)."""
    from mlvjax.scan import Classifier
    from mlvjax.scan._scan import ChunkTask
    from mlvjax.scan._store import Layout, read_claim, store_id

    meta = read_claim(claimed)
    s = Grid(names=("v1",), lo=(1.0,), hi=(3.0,), shape=(6,))
    return ChunkTask(
        fig7_vehicle(),
        fig7_rotor(),
        fig7_initial(),
        5.0,
        Layout(s, 2),
        Classifier(),
        mlvjax.SolverSettings(),
        mlvjax.BatchSettings(),
        str(store),
        meta["fingerprint"],
        store_id=store_id(meta),
    )


def test_a_worker_writes_only_into_the_store_the_client_claimed(tmp_path):
    """Two stores of one scan: a task of the first, given the second's path, refuses to
    write there (a relative --out resolved on a worker, another folder of the same name),
    and the two scans' Dask keys differ (Dask would merge equal keys)."""
    a, b = tmp_path / "a", tmp_path / "b"
    _small_scan(a)
    _small_scan(b)
    before = _chunk_file(b, "v1_final", 0).read_bytes()
    with pytest.raises(ValueError, match="not the store the client claimed"):
        _task_for(b, a)(0)
    with pytest.raises(ValueError, match="cannot open the scan's store"):
        _task_for(tmp_path / "nowhere", a)(0)
    assert _chunk_file(b, "v1_final", 0).read_bytes() == before
    assert _task_for(a, a).key_prefix != _task_for(b, b).key_prefix


def test_a_complete_store_that_lost_its_ready_marker_is_kept(tmp_path):
    """The marker is written after the arrays: a store with all its arrays gets the marker
    back at once, and none of its chunks is computed again."""
    import time as clock

    store = tmp_path / "s"
    ref = _small_scan(store).load()
    (store / "mlvjax-ready").unlink()
    stamps = {c: _chunk_file(store, "v1_final", c).stat().st_mtime_ns for c in range(3)}
    start = clock.monotonic()
    again = _small_scan(store).load()
    assert clock.monotonic() - start < 30 and (store / "mlvjax-ready").exists()
    assert {c: _chunk_file(store, "v1_final", c).stat().st_mtime_ns for c in range(3)} == stamps
    np.testing.assert_array_equal(again.v1_final.values, ref.v1_final.values)


def test_an_edited_coordinate_or_dtype_is_named(tmp_path):
    """The chunks' checksums cover their data; the axes and the variables' types are
    checked against the definition, so an edited one is named, not drawn on."""
    import zarr

    store = tmp_path / "s"
    _small_scan(store)
    axis = zarr.open_array(str(store / "scan.zarr" / "v1"), mode="r+")
    axis[:] = axis[:] * 2
    with pytest.raises(ValueError, match="coordinate 'v1'"):
        open_scan(store)
    with pytest.raises(ValueError, match="coordinate 'v1'"):
        _small_scan(store)  # a rerun never reports the edited store as complete
    other = tmp_path / "t"
    _small_scan(other)
    meta = other / "scan.zarr" / "v1_final" / "zarr.json"
    text = meta.read_text()
    assert '"float64"' in text
    meta.write_text(text.replace('"float64"', '"float32"'))
    with pytest.raises(ValueError, match="'v1_final' of .* is float32, not float64"):
        open_scan(other)
    import shutil

    meta.write_text(text)
    shutil.rmtree(other / "scan.zarr" / "rate")  # a deleted array: named, and the remedy
    with pytest.raises(ValueError, match="'rate' of .* is missing.*remove the folder"):
        open_scan(other)


_TINY_SCAN = (
    "[scan]\nnames = ['v1']\nlo = [1.0]\nhi = [2.0]\nshape = [4]\nT = 2.0\npoints_per_chunk = 2\n"
)


def test_a_cluster_without_workers_is_given_up_on_in_one_line(tmp_path, capsys, monkeypatch):
    """A scheduler with no worker left: the client says so and exits 3 (it waited
    forever), instead of waiting on chunks nobody runs."""
    from distributed import LocalCluster

    import mlvjax.scan._scan as scan_module

    monkeypatch.setattr(scan_module, "NO_WORKERS_S", 1.0)
    monkeypatch.setattr(scan_module, "_POLL_S", 0.2)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_TINY_SCAN)
    with LocalCluster(n_workers=0, processes=False, dashboard_address=None) as cluster:
        args = ["basin", "--config", str(cfg), "--out", str(tmp_path / "s"), "--quiet"]
        code, err = _run_cli([*args, "--scheduler", cluster.scheduler_address], capsys)
    assert code == cli.EXIT_CLUSTER_LOST and "no Dask workers" in err
    assert len(err.strip().splitlines()) == 1


def test_no_space_left_mid_scan_names_the_folder_and_keeps_the_chunks(
    tmp_path, capsys, monkeypatch
):
    import errno

    import mlvjax.scan._scan as scan_module

    real, calls = scan_module.write_chunk, []

    def full_after_one(*args, **kwargs):
        calls.append(1)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(scan_module, "write_chunk", full_after_one)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_TINY_SCAN)
    out = tmp_path / "s"
    code, err = _run_cli(["basin", "--config", str(cfg), "--out", str(out), "--quiet"], capsys)
    assert code == cli.EXIT_WRITE_FAILED and str(out) in err and "No space left" in err
    assert open_scan(out).attrs["chunks_done"] == 1  # the chunk written before is kept


@pytest.mark.slow  # a scheduler and a worker process, ~40 s
def test_a_killed_scheduler_is_one_line_and_exit_3(tmp_path, capsys):
    """The scheduler SIGKILLed mid-scan: one line, exit 3, the chunks written kept."""
    import socket
    import threading
    import time as clock

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    py = sys.executable
    scheduler = subprocess.Popen(
        [py, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
         "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    worker = subprocess.Popen(
        [py, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1", "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    out = tmp_path / "s"
    flags = out / "scan.zarr" / "chunks" / "done" / "c"

    def kill_after_a_chunk():
        deadline = clock.monotonic() + 300
        while clock.monotonic() < deadline and not (flags.exists() and any(flags.iterdir())):
            clock.sleep(0.05)
        scheduler.kill()

    try:
        cfg = tmp_path / "long.toml"
        cfg.write_text(
            "[scan]\nnames = ['v1']\nlo = [1.0]\nhi = [2.0]\nshape = [256]\nT = 2000.0\n"
            "points_per_chunk = 2\n"
        )
        threading.Thread(target=kill_after_a_chunk, daemon=True).start()
        args = ["basin", "--config", str(cfg), "--out", str(out), "--quiet"]
        code, err = _run_cli([*args, "--scheduler", address], capsys)
    finally:
        scheduler.kill()
        worker.kill()
    assert code == cli.EXIT_CLUSTER_LOST and "scheduler went away" in err, err
    assert len(err.strip().splitlines()) == 1
    assert 1 <= open_scan(out).attrs["chunks_done"] < 128


@pytest.mark.slow  # a local cluster's worker process compiles the scan, ~30 s
def test_an_error_on_a_worker_is_one_line_without_distributed_logs(tmp_path, capfd):
    """A chunk that fails on a --workers process (its data file's path taken by a folder,
    which no permission bit of root's can stand in for): the client reports the worker's
    error in one line, naming the store, with none of distributed's logged tracebacks
    (capfd: the worker process writes to the file descriptor, not to sys.stderr)."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(_TINY_SCAN)
    out = tmp_path / "s"
    args = ["basin", "--config", str(cfg), "--out", str(out), "--quiet"]
    assert _run_cli(args, capfd)[0] == 0
    (out / "scan.zarr" / "chunks" / "done" / "c" / "1").unlink()  # chunk 1 to recompute
    _chunk_file(out, "v1_final", 1).unlink()
    _chunk_file(out, "v1_final", 1).mkdir()  # its rewrite then fails on the worker
    code, err = _run_cli([*args, "--workers", "1"], capfd)
    assert code == cli.EXIT_WRITE_FAILED, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("mlvjax: error:")
    assert str(out) in err
    assert open_scan(out).attrs["chunks_done"] == 1  # the other chunk is kept
