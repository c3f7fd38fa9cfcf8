"""The command line: the demo writes its figure and numbers; bad configs fail clearly."""

import json

import numpy as np
import pytest
import xarray as xr

import mlvjax
from mlvjax import asymptotics
from mlvjax.app import cli
from mlvjax.model.presets import fig7_rotor, fig7_vehicle


def test_demo_writes_figure_and_numbers(tmp_path, monkeypatch):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    assert cli.main(["demo", "--out", str(tmp_path), "--t1", "100", "--n-save", "1001"]) == 0
    summary = json.loads((tmp_path / "fig7.json").read_text())
    assert (tmp_path / "fig7.png").stat().st_size > 10_000
    ds = xr.open_zarr(tmp_path / "fig7.zarr")  # the labelled run, in one line
    assert dict(ds.sizes) == {"time": 1001, "trailer": 2, "platform": 3}
    assert ds.wheel_x.dims == ("time", "platform") and ds.phi.dims == ("time", "trailer")
    assert summary["v1_final"] == float(ds.v1[-1])
    np.testing.assert_array_equal(ds.wheel_x.sel(platform="sleigh"), ds.x)  # point C
    assert len(ds.to_dataframe()) == 1001 * 2 * 3
    D = float(asymptotics.Delta(fig7_vehicle(), fig7_rotor()))
    assert summary["Delta"] == np.float64(D)
    # v1 grows from 10 (the speedup), at a rate bounded by the averaged law's
    assert 10 < summary["v1_final"] < 1.2 * (10**3 + D * 100) ** (1 / 3)


def test_simulate_with_config(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "sleigh.toml"
    cfg.write_text(
        "[vehicle]\nreduced = { b = 0.5, m = 3.0, J = 1.0, c = [] }\n"
        "[rotor]\nkind = 'zero'\n[initial]\nv1 = 1.0\nomega = 0.5\n"
        "[solve]\nt1 = 10.0\nn_save = 101\n"
    )
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path)]) == 0
    ds = xr.open_zarr(tmp_path / "simulate.zarr")  # named after the command, not the file
    summary = json.loads((tmp_path / "simulate.json").read_text())
    assert sorted(summary["files"]) == sorted(
        ["simulate.zarr", "simulate.png", "config.toml", "simulate.json"]
    )
    assert all((tmp_path / f).exists() for f in summary["files"])
    for name in [*ds.data_vars, *ds.coords]:  # every variable describes itself
        assert {"long_name", "units"} <= set(ds[name].attrs), name
    E = 0.5 * 3.0 * ds.v1.values**2 + 0.5 * 1.0 * ds.omega.values**2
    assert np.max(np.abs(E / E[0] - 1)) < 1e-6


def test_bad_config_is_a_clear_error(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[vehicle]\nm0 = -1.0\nI0 = 1.0\na0 = 0.5\n[initial]\nv1 = 1.0\n")
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path)]) == 2
    assert "m0 must be > 0" in capsys.readouterr().err


def test_figures_command_writes_fig1(tmp_path, monkeypatch):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    assert cli.main(["figures", "--only", "fig3", "--out", str(tmp_path)]) == 0
    data = np.load(tmp_path / "fig3_phase_portrait.npz")
    assert (tmp_path / "fig3_phase_portrait.png").stat().st_size > 10_000
    # each point's kind in the portrait (the flow on M_+^2) has as many unstable directions
    # as the full linearisation's (``fixed_points``) counts: two computations agree
    from mlvjax.app.figures import PORTRAIT_KINDS, fig4_vehicle

    fp = mlvjax.theory.fixed_points(fig4_vehicle())
    full = dict(zip(fp.labels, fp.kinds))
    unstable = {"stable node": 0, "saddle (1 unstable)": 1, "saddle (2 unstable)": 2}
    for label, kind in zip(data["labels"], data["kinds"]):
        assert kind == PORTRAIT_KINDS[unstable[full[str(label)]]], label
    assert sorted(set(data["kinds"])) == sorted(PORTRAIT_KINDS.values())
    assert cli.main(["figures", "--only", "fig99", "--out", str(tmp_path)]) == 2


@pytest.mark.slow  # the optimiser's resume itself: test_design
def test_optimize_writes_waveform_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "rotor.toml"
    cfg.write_text(
        "[initial]\nv1 = [100.0, 150.0]\n[motor]\ntau_max = 2.0\nk_max = 1.5\n"
        "[waveform]\nfamily = 'piecewise_linear'\nnodes = 8\n"
        "[objective]\nT = 12.566370614359172\nwindow = [6.283185307179586, 12.566370614359172]\n"
        "[optimizer]\nsteps = 3\n"
    )
    args = ["optimize", "--config", str(cfg), "--out", str(tmp_path), "--quiet"]
    assert cli.main(args) == 0
    summary = json.loads((tmp_path / "waveform.json").read_text())
    assert summary["steps"] == 3 and (tmp_path / "optimize.png").stat().st_size > 10_000
    history = np.loadtxt(tmp_path / "history.csv", delimiter=",", skiprows=1)
    assert history.shape == (3, 2) and summary["objective_best"] == np.max(history[:, 0])
    assert max(summary["limit_usage"].values()) <= 1 + 1e-12
    assert cli.main(args) == 0  # the finished run is resumed, not redone
    assert json.loads((tmp_path / "waveform.json").read_text())["resumed_from"] == 3
    assert cli.main(args + ["--steps", "5"]) == 0  # a larger budget continues the run
    extended = json.loads((tmp_path / "waveform.json").read_text())
    assert extended["resumed_from"] == 3 and extended["steps"] == 5
    assert extended["stopped"] == "budget_spent"
    extended_history = np.loadtxt(tmp_path / "history.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(extended_history[:3], history)
    cfg.write_text(cfg.read_text().replace("steps = 3", "steps = 3\nlearning_rate = 0.02"))
    assert cli.main(args) == 2  # another problem: a clear error
    assert "fingerprint" in capsys.readouterr().err


def test_an_optimisation_is_identified_without_its_step_budget():
    """steps, patience and tol stop a run; they do not change its problem, so a rerun with a
    larger budget continues from the checkpoint. The rest of the configuration does."""
    from mlvjax.app import config, jobs

    def identity(**optimizer):
        cfg = config.parse(config.OptimizeConfig, {"optimizer": optimizer})
        return jobs.OptimizeJob(cfg).identity(cfg.initial.build(2, batch=True))

    base = identity()
    assert identity(steps=1000, patience=5, tol=1e-3) == base
    assert identity(learning_rate=0.02) != base
    assert identity(schedule="constant") != base


def test_written_config_reads_back_to_the_same_run(tmp_path, monkeypatch):
    """The resolved config.toml a job writes is a valid config of the same run."""
    from mlvjax.app import config

    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    src = tmp_path / "run.toml"
    src.write_text(
        "[rotor]\nkind = 'piecewise_linear'\nvalues = [0.0, 1.0, -1.0]\n[solve]\nt1 = 20.0\nn_save = 21\n"
    )
    assert cli.main(["simulate", "--config", str(src), "--out", str(tmp_path / "a")]) == 0
    written = tmp_path / "a" / "config.toml"
    assert config.load(config.RunConfig, written) == config.load(config.RunConfig, src)
    assert cli.main(["simulate", "--config", str(written), "--out", str(tmp_path / "b")]) == 0
    a, b = (xr.open_zarr(tmp_path / d / "simulate.zarr") for d in "ab")
    for k in ("v1", "omega", "phi", "x", "y", "psi", "wheel_x"):
        np.testing.assert_array_equal(a[k].values, b[k].values)


@pytest.mark.parametrize(
    "kind, data",
    [
        ("RunConfig", {}),
        (
            "RunConfig",
            {
                "vehicle": {"reduced": {"b": 0.5, "m": 3.0, "J": 1.0, "c": [1.0]}},
                "initial": {"phi": [0.1]},
            },
        ),
        ("RunConfig", {"rotor": {"kind": "piecewise_linear", "values": [0.0, 1.0, -1.0]}}),
        ("ScanConfig", {}),
        ("ScanConfig", {"scan": {"kind": "random", "n": 100}}),
        (
            "ScanConfig",
            {"scan": {"kind": "lowdiscrepancy", "n": 10, "seed": 3, "points_per_chunk": 4}},
        ),
        ("OptimizeConfig", {}),
        ("OptimizeConfig", {"objective": {"kind": "final_speed"}, "optimizer": {"name": "lbfgs"}}),
        (
            "OptimizeConfig",
            {
                "waveform": {"family": "fourier"},
                "motor": {"k_max": 2.0},
                "objective": {"aggregate": "softmin", "temperature": 0.1},
            },
        ),
    ],
)
def test_every_resolved_config_reads_back(kind, data):
    """The resolved config (every default filled in, as each job writes it to config.toml)
    is a valid config of the same problem for every kind of table: keys that do not
    apply to a table's choice (a grid's n and seed, L-BFGS's learning rate, a final
    speed's window, a reduced vehicle's physical parameters) are left out, since reading
    them back is an error."""
    import tomllib

    from mlvjax.app import config

    cls = getattr(config, kind)
    cfg = config.parse(cls, data)
    text = config.to_toml(cfg)
    assert config.parse(cls, tomllib.loads(text), "config.toml") == cfg
    if kind == "ScanConfig":  # the grid's size is written out, not left to a default
        assert ("shape = [64, 64]" in text) == (data == {})


@pytest.mark.parametrize(
    "text, key",
    [
        ("[solve]\nt1 = '5'\n", "[solve] t1"),  # mistyped
        ("[solve]\nn_save = 11.5\n", "[solve] n_save"),  # no silent coercion
        ("[solve]\ntol = 1e-9\n", "[solve] tol"),  # unknown key
        ("[vehicle]\nm0 = 1.0\n", "missing ['I0', 'a0']"),  # partial section
        ("[rotor]\nkind = 'zero'\nsin = [1.0]\n", "[rotor] sin"),  # key of another kind
        ("[rotor]\nkind = 'square'\n", "[rotor]"),
        ("[solve]\nsolver = 'Euler2'\n", "[solve] solver: must name a diffrax solver"),
        ("[extra]\nx = 1\n", "[extra]"),
        ("[rotor]\nzero = 1.0\n", "[rotor] zero"),  # a key named like a kind
        ("[initial]\nv1 = 'fast'\n", "[initial] v1:"),  # a union: float | list
        ("[vehicle]\nreduced = { b = 'x', m = 3.0, J = 1.0, c = [] }\n", "[vehicle] reduced.b"),
        ("[solve\n", "not valid TOML"),
    ],
)
def test_bad_configs_are_one_line_naming_the_key(tmp_path, capsys, text, key):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert key in err and len(err.strip().splitlines()) == 1 and str(cfg) in err


def test_missing_config_file_is_one_line(tmp_path, capsys):
    assert cli.main(["simulate", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_custom_runs_are_titled_from_what_was_run():
    import mlvjax
    from mlvjax.app.figures import describe_rotor

    assert describe_rotor(mlvjax.ZeroRotor()) == "k = 0"
    assert describe_rotor(fig7_rotor()) == "k = sin t"
    assert (
        describe_rotor(mlvjax.FourierRotor(3.0, sin=[1.0, 0.5])) == "k: Fourier, 2 harmonics, P = 3"
    )
    assert (
        describe_rotor(mlvjax.PiecewiseLinearRotor(2.0, [0.0, 1.0]))
        == "k: PiecewiseLinearRotor, P = 2"
    )


def test_every_flag_has_help_and_figures_lists_every_figure():
    import argparse

    from mlvjax.app.figures import FIGURES

    (commands,) = [
        a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    ]
    for name, parser in commands.choices.items():
        for action in parser._actions:
            assert action.help, (name, action.option_strings)
    only = next(a for a in commands.choices["figures"]._actions if "--only" in a.option_strings)
    assert all(f in only.help.split() for f in FIGURES) and cli.FIGURE_NAMES == tuple(FIGURES)
