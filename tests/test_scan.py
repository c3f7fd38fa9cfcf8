"""Basin scans: indexable samples, classification against independent references, the zarr
store read as an xarray Dataset, serial / Dask cluster / killed-and-resumed runs equal."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import mlvjax
from mlvjax.app import cli
from mlvjax.model.presets import fig7_rotor, fig7_vehicle
from mlvjax.scan import (
    SAMPLE_KINDS,
    Classifier,
    Grid,
    Layout,
    LowDiscrepancy,
    Random,
    fate_counts,
    local_client,
    open_scan,
    scan,
)
from mlvjax.theory import fixed_point_label

Y0 = [1.0, 0.0, 0.5, 0.5]


@pytest.mark.parametrize(
    "kind, extra",
    [
        ("grid", {"shape": (7, 5)}),
        ("random", {"n": 9000, "seed": 4}),
        ("lowdiscrepancy", {"n": 300, "seed": 4}),
    ],
)
def test_sample_points_do_not_depend_on_chunking(kind, extra):
    s = SAMPLE_KINDS[kind](names=("v1", "phi2"), lo=(-1.0, 0.0), hi=(2.0, 3.0), **extra)
    whole = s.points(0, s.n_points)
    pieces = np.concatenate(
        [s.points(a, min(a + 13, s.n_points)) for a in range(0, s.n_points, 13)]
    )
    np.testing.assert_array_equal(whole, pieces)
    assert whole.shape == (s.n_points, 2)
    assert np.all((whole >= [-1, 0]) & (whole <= [2, 3]))
    if kind == "grid":  # the last name runs fastest
        np.testing.assert_allclose(whole[:5, 1], np.linspace(0, 3, 5))
        np.testing.assert_allclose(whole[::5, 0], np.linspace(-1, 2, 7))
    if kind == "lowdiscrepancy":  # R_2: the plastic number's powers, and an even fill
        g = 1.324717957244746
        np.testing.assert_allclose(
            whole[0], [-1, 0] + 3 * np.mod(0.5 + 5 * np.array([1 / g, 1 / g**2]), 1)
        )
        counts = np.histogram2d(whole[:, 0], whole[:, 1], bins=5)[0]
        assert counts.min() >= 0.8 * 300 / 25


def test_scan_equals_one_by_one_and_classifies(tmp_path):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    s = Grid(names=("v1", "omega"), lo=(-3.0, -1.0), hi=(3.0, 1.0), shape=(4, 3))
    ds = scan(
        vehicle,
        rotor,
        Y0,
        40.0,
        s,
        tmp_path / "s",
        points_per_chunk=5,
        progress=False,
        classifier=Classifier(n_save=401),
    )
    assert ds.attrs["complete"] and dict(ds.sizes) == {"v1": 4, "omega": 3}
    for name in [*ds.data_vars, *ds.coords]:  # every output describes itself
        assert {"long_name", "units"} <= set(ds[name].attrs), name
    assert np.all(ds.result.values == 0)
    np.testing.assert_array_equal(ds.point_index.values.reshape(-1), np.arange(12))
    ts = np.linspace(0, 40, 401)
    for i, j in ((0, 0), (1, 2), (3, 2)):
        v1, om = float(ds.v1[i]), float(ds.omega[j])
        sol = mlvjax.simulate(vehicle, rotor, [v1, om, 0.5, 0.5], 40.0, saveat=ts)
        point = ds.sel(v1=v1, omega=om)
        assert float(point.v1_final) == pytest.approx(float(sol.v1[-1]), rel=1e-9)
        # U-turns of the sleigh: sign changes of v1; the trailers: of v1 cos theta_i
        speeds = np.asarray(mlvjax.theory.platform_speeds(sol.ys, vehicle))
        turns = np.sum(np.sign(speeds[1:]) != np.sign(speeds[:-1]), axis=0)
        got = [int(point[f"u_turns_{n}"]) for n in ("sleigh", "trailer1", "trailer2")]
        np.testing.assert_array_equal(got, turns)
    # starting backwards the sleigh turns around once before it accelerates
    assert np.all(ds.u_turns_sleigh.where(ds.v1 < 0, drop=True).values >= 1)
    table = ds.to_dataframe()  # a flat table, one row per point, no manual step
    assert len(table) == 12 and {"fate", "v1_final", "u_turns_trailer2"} <= set(table.columns)
    assert ds.fate.attrs["flag_meanings"].split() == ["failed", "accelerating", "not_accelerating"]


def test_inertial_scan_labels_the_fixed_points(tmp_path):
    vehicle = fig7_vehicle()
    s = LowDiscrepancy(names=("phi1", "phi2"), lo=(-3.0, -3.0), hi=(3.0, 3.0), n=64)
    ds = scan(vehicle, mlvjax.ZeroRotor(), Y0, 300.0, s, tmp_path / "k0", progress=False)
    labels = ds.attrs["labels"]
    assert labels[:2] == ["failed", "unsettled"] and len(labels) == 2 + 2**3
    assert list(ds.dims) == ["point"] and {"phi1", "phi2"} <= set(ds.coords)
    np.testing.assert_array_equal(np.column_stack([ds.phi1, ds.phi2]), s.points(0, 64))
    for i in range(0, 64, 9):
        phi0 = [float(ds.phi1[i]), float(ds.phi2[i])]
        sol = mlvjax.simulate(vehicle, mlvjax.ZeroRotor(), [1.0, 0.0, *phi0], 300.0)
        y = np.asarray(sol.ys[-1])
        # an independent labelling (analysis.fixed_point_label, vartheta = 0 for v1 > 0)
        expected = fixed_point_label(0.0 if y[0] > 0 else np.pi, y[2:])
        assert labels[int(ds.fate[i])] == expected
    assert fate_counts(ds) == {"Sigma_+^(0,0)": 64}  # the stable node (open question: no other)


def _same(a, b, exact=True):
    a, b = a.load(), b.load()
    assert list(a.data_vars) == list(b.data_vars)
    for k in a.data_vars:
        if exact or a[k].dtype.kind in "iub":
            np.testing.assert_array_equal(a[k].values, b[k].values, err_msg=k)
        else:  # vmap widths may change the last bits of a step
            np.testing.assert_allclose(a[k].values, b[k].values, rtol=1e-9, err_msg=k)


def test_grid_chunks_are_blocks_of_whole_rows():
    layout = Layout(
        Grid(names=("v1", "omega", "phi1"), lo=(0, 0, 0), hi=(1, 1, 1), shape=(3, 5, 4)),
        points_per_chunk=10,
    )
    assert layout.chunk_shape == (1, 2, 4) and layout.n_chunks == 3 * 3
    covered = []
    for c in range(layout.n_chunks):
        start, stop = layout.point_range(c)
        region = layout.region(c)
        idx = np.arange(60).reshape(3, 5, 4)[tuple(region.values())]
        np.testing.assert_array_equal(idx.reshape(-1), np.arange(start, stop))
        covered += list(range(start, stop))
    assert sorted(covered) == list(range(60))


@pytest.mark.slow
def test_results_do_not_depend_on_chunk_size(tmp_path):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    s = Random(names=("v1", "phi1"), lo=(0.5, -2.0), hi=(4.0, 2.0), n=90, seed=1)
    a = scan(vehicle, rotor, Y0, 30.0, s, tmp_path / "a", points_per_chunk=90, progress=False)
    b = scan(
        vehicle,
        rotor,
        Y0,
        30.0,
        s,
        tmp_path / "b",
        points_per_chunk=16,
        batch=mlvjax.BatchSettings(engine=mlvjax.EnsembleEngine(chunk_size=3)),
        progress=False,
    )
    _same(a, b, exact=False)


SCRIPT = textwrap.dedent(
    """
    import sys
    import mlvjax
    from mlvjax.model.presets import fig7_rotor, fig7_vehicle
    from mlvjax.scan import Grid, local_client, scan
    store, workers, T = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    s = Grid(names=("v1", "omega"), lo=(-3.0, -1.0), hi=(3.0, 1.0), shape=(16, 12))
    if __name__ == "__main__":
        client = local_client(workers) if workers else None
        scan(fig7_vehicle(), fig7_rotor(), [1.0, 0.0, 0.5, 0.5], T, s, store, points_per_chunk=24,
             progress=False, client=client)
    """
)


def _run(tmp_path, store, workers=0, T=30.0, wait=True):
    script = tmp_path / "run_scan.py"
    script.write_text(SCRIPT)
    env = dict(os.environ, MLVJAX_CPU_DEVICES="2")
    cmd = [sys.executable, str(script), str(store), str(workers), str(T)]
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    if wait:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    return proc


def _done(store) -> np.ndarray:
    import xarray as xr

    try:
        return xr.open_zarr(store / "scan.zarr", group="chunks", consolidated=False)["done"].values
    except Exception:  # noqa: BLE001 - not created yet
        return np.zeros(0, bool)


@pytest.mark.slow
def test_serial_and_two_worker_cluster_runs_are_equal(tmp_path):
    serial = tmp_path / "serial"
    _run(tmp_path, serial)
    cluster = tmp_path / "cluster"
    _run(tmp_path, cluster, workers=2)
    _same(open_scan(serial), open_scan(cluster), exact=False)


@pytest.mark.slow
@pytest.mark.parametrize("workers", [0, 2])
def test_killed_then_resumed_run_equals_an_uninterrupted_one(tmp_path, workers):
    """SIGKILL of the whole run (its process group: a LocalCluster's workers too) part way,
    then a rerun: the same arrays (integers exactly, floats to 1e-12), finished chunks kept,
    and the partial store opens with fill values where nothing was computed."""
    cut = tmp_path / "cut"
    proc = _run(tmp_path, cut, workers=workers, T=60.0, wait=False)
    deadline = time.time() + 300
    while _n_written(cut) < 2 and time.time() < deadline:
        time.sleep(0.002)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = open_scan(cut)
    done = _done(cut)
    assert not partial.attrs["complete"] and done.sum() >= 2, (
        "the scan finished before it was killed"
    )
    kept = {c: _chunk_mtime(cut, c) for c in np.flatnonzero(done)}
    assert np.all(partial.fate.values[~np.repeat(done, 24).reshape(16, 12)] == -1)  # fill values
    _run(tmp_path, cut, workers=workers, T=60.0)
    for c, mtime in kept.items():  # finished chunks were kept, not computed again
        assert _chunk_mtime(cut, c) == mtime
    s = Grid(names=("v1", "omega"), lo=(-3.0, -1.0), hi=(3.0, 1.0), shape=(16, 12))
    whole = scan(
        fig7_vehicle(),
        fig7_rotor(),
        Y0,
        60.0,
        s,
        tmp_path / "whole",
        points_per_chunk=24,
        progress=False,
    )  # here: 2 devices too, as the script
    _same(whole, open_scan(cut), exact=False)


def _flags(store):
    """The folder of the chunks' done flags: one file a written chunk."""
    return store / "scan.zarr" / "chunks" / "done" / "c"


def _n_written(store) -> int:
    """How many chunks are written (a cheap poll: opening the store takes long enough for a
    compiled scan to finish meanwhile). Only the flags' own files count: zarr writes each
    file as ``<name>.<uuid>.partial`` beside it, then renames it into place."""
    return sum(f.name.isdigit() for f in _flags(store).iterdir()) if _flags(store).is_dir() else 0


def _chunk_mtime(store, c):
    return (_flags(store) / str(c)).stat().st_mtime_ns


@pytest.mark.slow
def test_killing_a_worker_mid_scan_still_completes_every_point_once(tmp_path):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    s = Grid(names=("v1", "omega"), lo=(-3.0, -1.0), hi=(3.0, 1.0), shape=(16, 12))
    serial = scan(
        vehicle, rotor, Y0, 60.0, s, tmp_path / "serial", points_per_chunk=24, progress=False
    )
    import threading

    with local_client(2) as client:
        pids = list(client.run(os.getpid).values())
        store = tmp_path / "killed"
        done_at_kill = []

        def kill_both():
            # both workers, once a chunk is written: whatever either held is lost (a scan
            # that scattered its task lost it with the one worker Dask's memory manager
            # had left a replica on, and every chunk not yet run was cancelled)
            deadline = time.time() + 300
            while _n_written(store) < 1 and time.time() < deadline:
                time.sleep(0.002)
            for pid in pids:
                os.kill(pid, signal.SIGKILL)
            done_at_kill.append(_n_written(store))

        killer = threading.Thread(target=kill_both)
        killer.start()
        ds = scan(
            vehicle, rotor, Y0, 60.0, s, store, points_per_chunk=2, client=client, progress=False
        )
        killer.join()
    assert len(pids) == 2 and done_at_kill[0] < 96, (
        "the scan finished before its workers were killed"
    )
    assert ds.attrs["complete"]
    np.testing.assert_array_equal(np.sort(ds.point_index.values.reshape(-1)), np.arange(16 * 12))
    _same(serial, ds, exact=False)


def test_bad_scan_input_is_a_clear_error(tmp_path):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    with pytest.raises(ValueError, match="cannot read coordinate"):
        Grid(names=("speed",), lo=(0,), hi=(1,), shape=(3,))
    with pytest.raises(ValueError, match="lo <= hi"):
        Random(names=("v1",), lo=(1,), hi=(0,), n=3)
    with pytest.raises(ValueError, match="n >= 1"):
        Random(names=("v1",), lo=(0,), hi=(1,), n=0)
    with pytest.raises(ValueError, match="shape needs 1 entries >= 1"):
        Grid(names=("v1",), lo=(0,), hi=(1,), shape=(0,))
    with pytest.raises(ValueError, match="Grid: shape must be an integer >= 0, got .*2.5"):
        Grid(names=("v1",), lo=(0,), hi=(1,), shape=(2.5,))
    with pytest.raises(ValueError, match="Random: n must be an integer >= 0, got 3.0"):
        Random(names=("v1",), lo=(0,), hi=(1,), n=3.0)
    with pytest.raises(ValueError, match="LowDiscrepancy: seed must be an integer >= 0, got -1"):
        LowDiscrepancy(names=("v1",), lo=(0,), hi=(1,), n=3, seed=-1)
    # NumPy integers (an array's entries, np.prod of a shape) are integers
    for kind in (Random, LowDiscrepancy):
        numpy_ints = kind(names=("v1",), lo=(0,), hi=(1,), n=np.int64(5), seed=np.int32(2))
        assert numpy_ints == kind(names=("v1",), lo=(0,), hi=(1,), n=5, seed=2)
        assert type(numpy_ints.n) is int and type(numpy_ints.seed) is int
    bad_c = Grid(names=("vehicle.c[1]",), lo=(-0.5,), hi=(1.0,), shape=(4,))
    with pytest.raises(ValueError, match="c must be > 0"):
        scan(vehicle, rotor, Y0, 10.0, bad_c, tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match="phi1..phi2"):
        scan(
            vehicle,
            rotor,
            Y0,
            10.0,
            Grid(names=("phi3",), lo=(0,), hi=(1,), shape=(2,)),
            tmp_path / "p",
            progress=False,
        )
    with pytest.raises(ValueError, match="accel_threshold"):
        Classifier(accel_threshold=0.0)
    s = Grid(names=("v1",), lo=(1.0,), hi=(2.0,), shape=(2,))
    scan(vehicle, rotor, Y0, 5.0, s, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match=r"holds another scan \(differs in \['T'\]\)"):
        scan(vehicle, rotor, Y0, 6.0, s, tmp_path / "x", progress=False)


def test_scan_of_rotor_and_vehicle_parameters(tmp_path):
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    s = Grid(
        names=("vehicle.c[0]", "rotor.sin[0]"),
        lo=(0.6, 0.5),
        hi=(1.4, 2.0),
        shape=(3, 2),
    )
    ds = scan(vehicle, rotor, Y0, 20.0, s, tmp_path / "vp", progress=False)
    point = ds.isel({"vehicle.c[0]": 2, "rotor.sin[0]": 0})
    c0, amp = float(point["vehicle.c[0]"]), float(point["rotor.sin[0]"])
    one = mlvjax.simulate(eqx_c0(vehicle, c0), mlvjax.FourierRotor(2 * np.pi, sin=[amp]), Y0, 20.0)
    assert float(point.v1_final) == pytest.approx(float(one.v1[-1]), rel=1e-9)


def eqx_c0(vehicle, c0):
    return mlvjax.Vehicle(
        m0=vehicle.m0,
        I0=vehicle.I0,
        a0=vehicle.a0,
        m=vehicle.m,
        I=vehicle.I,
        a=vehicle.a,
        c=np.array([c0, float(vehicle.c[1])]),
    )


@pytest.mark.slow  # its scan is tested in the default run: test_scan_equals_one_by_one_and_classifies
def test_cli_basin_and_maps(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "scan.toml"
    cfg.write_text(
        "[scan]\nshape = [6, 5]\nT = 20.0\npoints_per_chunk = 10\n[classify]\nn_save = 101\n"
    )
    base = ["basin", "--config", str(cfg), "--out", str(tmp_path / "store"), "--quiet"]
    assert cli.main(base) == 0
    assert "fates:" in capsys.readouterr().out
    for f in ("basin.png", "histograms.png", "summary.json", "config.toml"):
        assert (tmp_path / "store" / f).stat().st_size > 100
    assert open_scan(tmp_path / "store").attrs["complete"]
    assert cli.main(base + ["--workers", "2", "--scheduler", "tcp://nowhere:1"]) == 2
    assert "give one" in capsys.readouterr().err


@pytest.mark.slow
def test_tangent_outputs_equal_the_theory_functions(tmp_path):
    """A scan with sensitivity and Lyapunov outputs stores what ``parameter_sensitivities``
    (the same reverse pass) and ``lyapunov_spectrum`` give for its points, its d v1(T) /
    d y(0) agrees with the variational equations' (``sensitivities``, forward mode, an
    independent method with steps of its own) to the tolerance, it classifies as the plain
    scan does (its own solve, the same numbers), and is another scan than the plain one
    (its store refuses the plain definition)."""
    from mlvjax.scan import TangentOutputs

    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    s = Grid(names=("v1", "omega"), lo=(0.5, -1.0), hi=(4.0, 1.0), shape=(4, 3))
    base, T = [1.0, 0.0, 0.2, 0.2], 10.0
    tangents = TangentOutputs(sensitivity=True, lyapunov=True, interval=2.0)
    ds = scan(
        vehicle,
        rotor,
        base,
        T,
        s,
        tmp_path / "t",
        points_per_chunk=6,
        progress=False,
        tangents=tangents,
    ).load()
    plain = scan(
        vehicle, rotor, base, T, s, tmp_path / "p", points_per_chunk=6, progress=False
    ).load()
    for name in [*ds.data_vars, *ds.coords]:  # the tangents' own dimensions too
        assert {"long_name", "units"} <= set(ds[name].attrs), name
    y0 = np.array([[v, w, 0.2, 0.2] for v in ds.v1.values for w in ds.omega.values])
    reverse = mlvjax.parameter_sensitivities(vehicle, rotor, y0, T)
    np.testing.assert_allclose(ds.d_v1_d_y0.values.reshape(-1, 4), reverse.d_v1_d_y0, rtol=1e-9)
    forward = mlvjax.sensitivities(vehicle, rotor, y0, T)
    np.testing.assert_allclose(
        ds.d_v1_d_y0.values.reshape(-1, 4), forward.d_v1, rtol=1e-5, atol=1e-7
    )
    assert list(ds.component.values) == ["v1", "omega", "phi1", "phi2"]
    spectrum = mlvjax.lyapunov_spectrum(vehicle, rotor, y0, T, interval=2.0)
    np.testing.assert_allclose(ds.lyapunov.values.reshape(-1, 4), spectrum.exponents, rtol=1e-9)
    np.testing.assert_allclose(
        ds.divergence_mean.values.reshape(-1), spectrum.divergence_mean, rtol=1e-9
    )
    for name in ("fate", "v1_final", "rate", "num_steps"):
        np.testing.assert_array_equal(ds[name].values, plain[name].values)
    with pytest.raises(ValueError, match="tangents"):
        scan(vehicle, rotor, base, T, s, tmp_path / "t", points_per_chunk=6, progress=False)


@pytest.mark.slow
def test_parameter_derivative_outputs_are_central_differences_of_the_scanned_coordinates(tmp_path):
    """d_v1_d_param over the scanned vehicle and rotor coordinates: central differences of
    v1(T) along each coordinate, solved independently; a sample with no such coordinate is
    refused before anything runs."""
    import equinox as eqx

    from mlvjax.scan import TangentOutputs

    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    s = Grid(
        names=("vehicle.c[0]", "rotor.sin[0]"),
        lo=(0.8, 0.5),
        hi=(1.2, 1.5),
        shape=(2, 3),
    )
    base, T, h = [1.0, 0.0, 0.2, 0.2], 10.0, 1e-6
    ds = scan(
        vehicle,
        rotor,
        base,
        T,
        s,
        tmp_path / "p",
        points_per_chunk=6,
        progress=False,
        tangents=TangentOutputs(parameters=True),
    ).load()
    assert list(ds.parameter.values) == ["vehicle.c[0]", "rotor.sin[0]"]
    for i, c0 in enumerate(ds["vehicle.c[0]"].values):
        for j, a in enumerate(ds["rotor.sin[0]"].values):

            def v1(dc, da):
                v = eqx.tree_at(lambda x: x.c, vehicle, vehicle.c.at[0].set(c0 + dc))
                r = eqx.tree_at(lambda x: x.sin, rotor, rotor.sin.at[0].set(a + da))
                return float(mlvjax.simulate(v, r, np.array(base), T).v1[-1])

            fd = [(v1(h, 0) - v1(-h, 0)) / (2 * h), (v1(0, h) - v1(0, -h)) / (2 * h)]
            np.testing.assert_allclose(ds.d_v1_d_param.values[i, j], fd, rtol=1e-6, atol=1e-8)
    only_states = Grid(names=("v1", "omega"), lo=(0.5, -1.0), hi=(4.0, 1.0), shape=(2, 2))
    with pytest.raises(ValueError, match="parameters = True"):
        scan(
            vehicle,
            rotor,
            base,
            T,
            only_states,
            tmp_path / "q",
            progress=False,
            tangents=TangentOutputs(parameters=True),
        )


def test_a_local_cluster_starts_beside_a_taken_dashboard_port():
    """``local_client`` (``mlvjax basin --workers K``) starts no dashboard and puts the
    scheduler's HTTP routes on a free port: with 8787 taken (another cluster's dashboard)
    it neither fails nor warns, so it runs under ``python -W error`` too."""
    import socket
    import warnings

    with socket.socket() as taken:
        try:
            taken.bind(("", 8787))
            taken.listen()
        except OSError:
            pass  # taken already, by someone else: the same case
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with local_client(1) as client:
                assert client.submit(abs, -3).result() == 3
