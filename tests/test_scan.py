"""Basin scans: indexable samples, classification against independent references, resume
after SIGKILL, independence of chunk size and device count, two processes into one store."""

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
from mlvjax.model.presets import fig9_rotor, fig9_vehicle
from mlvjax.scan import Classifier, Sample, load_scan, scan
from mlvjax.theory import fixed_point_label

Y0 = [1.0, 0.0, 0.5, 0.5]
EXACT = ("result", "num_steps", "fate", "u_turns", "jackknife", "v1_final", "rate", "entry_time",
         "omega_max", "points")


@pytest.mark.parametrize("kind, extra", [("grid", {"shape": (7, 5)}), ("random", {"n": 9000}),
                                         ("lowdiscrepancy", {"n": 300})])
def test_sample_points_do_not_depend_on_chunking(kind, extra):
    s = Sample(names=("v1", "phi2"), kind=kind, lo=(-1.0, 0.0), hi=(2.0, 3.0), seed=4, **extra)
    whole = s.points(0, s.n_points)
    pieces = np.concatenate([s.points(a, min(a + 13, s.n_points)) for a in range(0, s.n_points, 13)])
    np.testing.assert_array_equal(whole, pieces)
    assert whole.shape == (s.n_points, 2)
    assert np.all((whole >= [-1, 0]) & (whole <= [2, 3]))
    if kind == "grid":  # the last name runs fastest
        np.testing.assert_allclose(whole[:5, 1], np.linspace(0, 3, 5))
        np.testing.assert_allclose(whole[::5, 0], np.linspace(-1, 2, 7))
    if kind == "lowdiscrepancy":  # R_2: the plastic number's powers, and an even fill
        g = 1.324717957244746
        np.testing.assert_allclose(whole[0], [-1, 0] + 3 * np.mod(0.5 + 5 * np.array([1 / g, 1 / g**2]), 1))
        counts = np.histogram2d(whole[:, 0], whole[:, 1], bins=5)[0]
        assert counts.min() >= 0.8 * 300 / 25


def test_scan_equals_one_by_one_and_classifies(tmp_path):
    vehicle, rotor = fig9_vehicle(), fig9_rotor()
    s = Sample(names=("v1", "omega"), kind="grid", lo=(-3.0, -1.0), hi=(3.0, 1.0), shape=(4, 3))
    res = scan(vehicle, rotor, Y0, 40.0, s, tmp_path / "s", points_per_chunk=5, progress=False,
               classifier=Classifier(n_save=401))
    assert res.complete and len(res.index) == 12 and np.all(res.outputs["result"] == 0)
    ts = np.linspace(0, 40, 401)
    for i in (0, 5, 11):
        v1, om = res.outputs["points"][i]
        sol = mlvjax.simulate(vehicle, rotor, [v1, om, 0.5, 0.5], 40.0, saveat=ts)
        assert res.outputs["v1_final"][i] == pytest.approx(float(sol.v1[-1]), rel=1e-9)
        # U-turns of the sleigh: sign changes of v1; the trailers: of v1 cos theta_i
        speeds = np.asarray(mlvjax.theory.platform_speeds(sol.ys, vehicle))
        turns = np.sum(np.sign(speeds[1:]) != np.sign(speeds[:-1]), axis=0)
        np.testing.assert_array_equal(res.outputs["u_turns"][i], turns)
    # starting backwards the sleigh turns around once before it accelerates
    v1_0 = res.outputs["points"][:, 0]
    assert np.all(res.outputs["u_turns"][v1_0 < 0, 0] >= 1)
    assert res.grid("u_turns").shape == (4, 3, 3)


def test_inertial_scan_labels_the_fixed_points(tmp_path):
    vehicle = fig9_vehicle()
    s = Sample(names=("phi1", "phi2"), kind="lowdiscrepancy", lo=(-3.0, -3.0), hi=(3.0, 3.0), n=64)
    res = scan(vehicle, mlvjax.ZeroRotor(), Y0, 300.0, s, tmp_path / "k0", progress=False)
    assert res.labels[:2] == ["failed", "unsettled"] and len(res.labels) == 2 + 2**3
    for i in range(0, 64, 9):
        phi0 = res.outputs["points"][i]
        sol = mlvjax.simulate(vehicle, mlvjax.ZeroRotor(), [1.0, 0.0, *phi0], 300.0)
        y = np.asarray(sol.ys[-1])
        # an independent labelling (analysis.fixed_point_label, vartheta = 0 for v1 > 0)
        expected = fixed_point_label(0.0 if y[0] > 0 else np.pi, y[2:])
        assert res.labels[res.outputs["fate"][i]] == expected
    assert res.counts() == {"Sigma_+^(0,0)": 64}  # the stable node (open question: no other)


def _same(a, b, exact=True):
    for k in EXACT:
        if exact or k in ("result", "fate", "u_turns", "jackknife", "points"):
            np.testing.assert_array_equal(a.outputs[k], b.outputs[k], err_msg=k)
        else:  # vmap widths may change the last bits of a step
            np.testing.assert_allclose(a.outputs[k], b.outputs[k], rtol=1e-9, err_msg=k)


@pytest.mark.slow
def test_results_do_not_depend_on_chunk_size(tmp_path):
    vehicle, rotor = fig9_vehicle(), fig9_rotor()
    s = Sample(names=("v1", "phi1"), kind="random", lo=(0.5, -2.0), hi=(4.0, 2.0), n=90, seed=1)
    a = scan(vehicle, rotor, Y0, 30.0, s, tmp_path / "a", points_per_chunk=90, progress=False)
    b = scan(vehicle, rotor, Y0, 30.0, s, tmp_path / "b", points_per_chunk=16, batch=mlvjax.BatchSettings(chunk_size=3),
             progress=False)
    _same(a, b, exact=False)


SCRIPT = textwrap.dedent(
    """
    import sys
    import mlvjax
    from mlvjax.model.presets import fig9_rotor, fig9_vehicle
    from mlvjax.scan import Sample, scan
    store, index, count, T = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    s = Sample(names=("v1", "omega"), kind="grid", lo=(-3.0, -1.0), hi=(3.0, 1.0), shape=(16, 12))
    scan(fig9_vehicle(), fig9_rotor(), [1.0, 0.0, 0.5, 0.5], T, s, store, points_per_chunk=8,
         process_index=index, process_count=count, progress=False)
    """
)


def _run(store, index=0, count=1, T=30.0, devices=2, wait=True):
    env = dict(os.environ, MLVJAX_CPU_DEVICES=str(devices))
    cmd = [sys.executable, "-c", SCRIPT, str(store), str(index), str(count), str(T)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if wait:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    return proc


def test_resume_after_sigkill_ends_identical(tmp_path):
    whole = tmp_path / "whole"
    _run(whole, T=60.0)
    cut = tmp_path / "cut"
    proc = _run(cut, T=60.0, wait=False)
    deadline = time.time() + 300
    while len(list((cut / "chunks").glob("chunk_*.npz"))) < 3 and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = {p.name: p.stat().st_mtime_ns for p in (cut / "chunks").glob("chunk_*.npz")}
    partial = load_scan(cut)
    assert not partial.complete and len(done) >= 3, "the scan finished before it was killed"
    _run(cut, T=60.0)
    for name, mtime in done.items():  # finished chunks were kept, not computed again
        assert (cut / "chunks" / name).stat().st_mtime_ns == mtime
    a, b = load_scan(whole), load_scan(cut)
    assert b.complete and np.array_equal(a.index, b.index)
    _same(a, b, exact=True)


@pytest.mark.slow
def test_two_processes_with_other_device_counts_merge_to_one_run(tmp_path):
    one = tmp_path / "one"
    _run(one, devices=2)
    shared = tmp_path / "shared"
    procs = [_run(shared, index=i, count=2, devices=d, wait=False) for i, d in ((0, 1), (1, 3))]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    a, b = load_scan(one), load_scan(shared)
    assert b.complete
    _same(a, b, exact=False)


def test_bad_scan_input_is_a_clear_error(tmp_path):
    vehicle, rotor = fig9_vehicle(), fig9_rotor()
    with pytest.raises(ValueError, match="cannot read coordinate"):
        Sample(names=("speed",), kind="grid", lo=(0,), hi=(1,), shape=(3,))
    with pytest.raises(ValueError, match="lo <= hi"):
        Sample(names=("v1",), kind="random", lo=(1,), hi=(0,), n=3)
    with pytest.raises(ValueError, match="n >= 1"):
        Sample(names=("v1",), kind="random", lo=(0,), hi=(1,))
    bad_c = Sample(names=("vehicle.c[1]",), kind="grid", lo=(-0.5,), hi=(1.0,), shape=(4,))
    with pytest.raises(ValueError, match="c must be > 0"):
        scan(vehicle, rotor, Y0, 10.0, bad_c, tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match="phi1..phi2"):
        scan(vehicle, rotor, Y0, 10.0, Sample(names=("phi3",), kind="grid", lo=(0,), hi=(1,), shape=(2,)),
             tmp_path / "p", progress=False)
    with pytest.raises(ValueError, match="accel_threshold"):
        Classifier(accel_threshold=0.0)
    s = Sample(names=("v1",), kind="grid", lo=(1.0,), hi=(2.0,), shape=(2,))
    scan(vehicle, rotor, Y0, 5.0, s, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match=r"holds another scan \(differs in \['T'\]\)"):
        scan(vehicle, rotor, Y0, 6.0, s, tmp_path / "x", progress=False)


def test_scan_of_rotor_and_vehicle_parameters(tmp_path):
    vehicle, rotor = fig9_vehicle(), fig9_rotor()
    s = Sample(names=("vehicle.c[0]", "rotor.sin[0]"), kind="grid", lo=(0.6, 0.5), hi=(1.4, 2.0), shape=(3, 2))
    res = scan(vehicle, rotor, Y0, 20.0, s, tmp_path / "vp", progress=False)
    c0, amp = res.outputs["points"][4]
    one = mlvjax.simulate(eqx_c0(vehicle, c0), mlvjax.FourierRotor(2 * np.pi, sin=[amp]), Y0, 20.0)
    assert res.outputs["v1_final"][4] == pytest.approx(float(one.v1[-1]), rel=1e-9)


def eqx_c0(vehicle, c0):
    return mlvjax.Vehicle(m0=vehicle.m0, I0=vehicle.I0, a0=vehicle.a0, m=vehicle.m, I=vehicle.I,
                          a=vehicle.a, c=np.array([c0, float(vehicle.c[1])]))


def test_cli_basin_two_processes_and_maps(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    cfg = tmp_path / "scan.toml"
    cfg.write_text("[scan]\nshape = [6, 5]\nT = 20.0\npoints_per_chunk = 8\n[classify]\nn_save = 101\n")
    base = ["basin", "--config", str(cfg), "--out", str(tmp_path / "store"), "--quiet",
            "--process-count", "2"]
    assert cli.main(base + ["--process-index", "0"]) == 0
    assert "incomplete" in capsys.readouterr().out
    assert cli.main(base + ["--process-index", "1"]) == 0
    assert "fates:" in capsys.readouterr().out
    for f in ("basin.png", "histograms.png", "summary.json"):
        assert (tmp_path / "store" / f).stat().st_size > 100
