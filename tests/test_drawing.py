"""What a researcher sees: the vehicle drawn where the model puts it, the animation and the
schematic written, the moving frame of Fig. 9."""

import json

import numpy as np
import pytest
from PIL import Image

import mlvjax
from mlvjax.app import cli
from mlvjax.app.drawing import vehicle_shapes
from mlvjax.app.plotting import moving_frame
from mlvjax.app.schematic import ILLUSTRATION, draw_schematic
from mlvjax.model.presets import fig7_vehicle


def _inside(polygon, point) -> bool:
    """Point in a convex polygon (vertices in order)."""
    edges = np.roll(polygon, -1, axis=0) - polygon
    rel = point - polygon
    cross = edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]
    return bool(np.all(cross >= 0) or np.all(cross <= 0))


@pytest.mark.parametrize(
    "vehicle", [fig7_vehicle(), ILLUSTRATION, mlvjax.Vehicle(m0=1.0, I0=1.0, a0=0.5)]
)
def test_drawn_bodies_sit_on_the_model_geometry(vehicle):
    rng = np.random.default_rng(1)
    n, N = 5, vehicle.N
    x, y, psi = rng.normal(size=n), rng.normal(size=n), rng.uniform(-3, 3, n)
    phi = rng.uniform(-1.2, 1.2, (n, N))
    s = vehicle_shapes(x, y, psi, phi, vehicle)  # all configurations at once
    hinges = np.asarray(mlvjax.hinges(x, y, psi, phi, vehicle.c))
    wheels = np.asarray(mlvjax.wheel_points(x, y, psi, phi, vehicle.c))
    centres = np.asarray(mlvjax.centres_of_mass(x, y, psi, phi, vehicle))
    np.testing.assert_allclose(s.wheels, wheels, atol=1e-12)
    np.testing.assert_allclose(s.centres, centres, atol=1e-12)
    for j in range(n):
        one = s[j]
        np.testing.assert_allclose(
            one.bodies, vehicle_shapes(x[j], y[j], psi[j], phi[j], vehicle).bodies, atol=1e-12
        )  # batched == one by one
        assert _inside(one.bodies[0], wheels[j, 0]) and _inside(one.bodies[0], centres[j, 0])
        for i in range(N):  # trailer i's body: centred between its hinges, along its axis
            np.testing.assert_allclose(
                one.bodies[i + 1].mean(axis=0), 0.5 * (hinges[j, i] + hinges[j, i + 1]), atol=1e-12
            )
            assert _inside(one.bodies[i + 1], wheels[j, i + 1])
        # each wheel pair's axle is centred on its wheel point, across its platform's axis
        axles = one.segments[0::3]
        np.testing.assert_allclose(axles.mean(axis=1), wheels[j], atol=1e-12)
        np.testing.assert_allclose(
            np.einsum("kd,kd->k", axles[:, 1] - axles[:, 0], one.tangents), 0.0, atol=1e-12
        )


def test_moving_frame_is_a_rotation_about_the_origin():
    rng = np.random.default_rng(2)
    points, origin = rng.normal(size=(7, 2)), rng.normal(size=2)
    angle = 0.7
    direction = np.array([np.cos(angle), np.sin(angle)])
    local = moving_frame(points, origin, direction)
    np.testing.assert_allclose(
        np.linalg.norm(local, axis=-1), np.linalg.norm(points - origin, axis=-1)
    )
    np.testing.assert_allclose(
        moving_frame(origin + 3 * direction, origin, direction), [3.0, 0.0], atol=1e-15
    )


def test_animate_writes_a_gif_frame_per_save(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    out = tmp_path / "clip"
    assert (
        cli.main(["animate", "--out", str(out), "--t1", "3", "--duration", "0.5", "--fps", "8"])
        == 0
    )
    with Image.open(out / "animate.gif") as gif:
        assert gif.n_frames == 4 and gif.size[0] > 300
    summary = json.loads((out / "animate.json").read_text())
    assert summary["frames"] == 4 and summary["t1"] == 3.0 and summary["failed"] is None
    assert sorted(summary["files"]) == ["animate.gif", "animate.json", "config.toml"]
    # the resolved configuration replays the same trajectory at the frame times
    assert "t1 = 3.0" in (out / "config.toml").read_text()
    assert "n_save = 4" in (out / "config.toml").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--fps", "0"], "fps must be an integer in [1, 60]"),
        (["--duration", "-1"], "duration must be in (0, 600]"),
        (["--config", "missing.toml"], "missing.toml"),
    ],
)
def test_animate_bad_input_is_one_line(tmp_path, capsys, args, message):
    assert cli.main(["animate", "--out", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_schematic_is_drawn_for_any_N(tmp_path):
    for N in (0, 1, 3):
        vehicle = mlvjax.Vehicle(
            m0=1.0, I0=1.0, a0=0.6, m=[1.0] * N, I=[1.0] * N, a=[0.4] * N, c=[1.0] * N
        )
        path = draw_schematic(tmp_path / f"schematic{N}.png", vehicle)
        with Image.open(path) as im:
            pixels = np.asarray(im.convert("L"), dtype=float)
        assert pixels.std() > 5  # drawn, not blank


@pytest.mark.slow
def test_figures_7_to_9_write_their_files_and_numbers(tmp_path, monkeypatch):
    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    assert cli.main(["figures", "--only", "fig7-9", "--out", str(tmp_path)]) == 0
    for name in ("fig7_9.png", "fig7_long_run.png", "fig8_phi1_late.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    numbers = json.loads((tmp_path / "fig8_phi1_late.json").read_text())
    # Proposition 2 over [1e4, 1e5]: v1^3 grows at Delta (to the finite-speed correction)
    assert abs(numbers["rate_of_v1_cubed_over_Delta"] - 1) < 0.02
    assert 0.31 < numbers["exponent"] < 1 / 3 < numbers["local_exponent_end"] + 0.01


def test_speedup_panels_hold_their_data_and_name_every_path_colour():
    """Fig. 7's limits hold the law's scale and every finite value past it (a run that
    leaves the law's band is never drawn off the axes); the hitch angles are drawn in
    (-pi, pi]; Fig. 9's title names a colour for each platform."""
    from matplotlib.figure import Figure

    from mlvjax.app.plotting import PLATFORM_COLOURS, _limits, path_colours, plot_speedup

    assert _limits(np.array([-0.5, 0.5]), -1.0, 1.0) == (-1.0, 1.0)
    lo, hi = _limits(np.array([-0.5, 3.0, np.nan, np.inf]), -1.0, 1.0)
    assert lo == -1.0 and hi > 3.0
    t = np.linspace(0.1, 10.0, 200)
    phi = np.column_stack([-2 * np.pi + 0.1 * np.sin(t), 0.2 * np.cos(t)])
    fig = Figure()
    plot_speedup(
        fig,
        {"t": t, "v1": 1 + t, "v1_scaled": (1 + t) / np.cbrt(t), "omega": np.sin(t), "phi": phi},
    )
    for ax in fig.axes[2:]:
        (line,) = ax.get_lines()
        assert np.all(np.abs(line.get_ydata()) <= np.pi)
    for N in range(6):
        words = path_colours(N).replace(",", " ").split()
        assert all(c.removeprefix("tab:") in words for c in PLATFORM_COLOURS[: N + 1])


def test_the_moving_view_holds_the_whole_vehicle_in_any_heading():
    """The animation's view, centred by ``view_centre`` with its half width of 1.6 vehicle
    lengths, holds every body of a three-trailer vehicle, straight or folded, whatever its
    heading (a vehicle heading across the view's short side left it before)."""
    from mlvjax.app.animation import VIEW_HEIGHT, view_centre
    from mlvjax.app.drawing import scale_of, vehicle_shapes

    vehicle = mlvjax.Vehicle(
        m0=1.0,
        I0=1.5,
        a0=0.7,
        m=[1.2, 1.0, 0.8],
        I=[2.0, 1.5, 1.0],
        a=[0.1, 0.2, 0.3],
        c=[1.05, 1.1, 0.9],
    )
    half_width = 1.6 * scale_of(vehicle) * (vehicle.N + 1)
    for psi in np.linspace(-np.pi, np.pi, 25):
        for phi in ([0.0, 0.0, 0.0], [0.6, 0.4, 0.2], [-0.5, 0.5, -0.5]):
            s = vehicle_shapes(np.zeros(1), np.zeros(1), np.full(1, psi), np.array([phi]), vehicle)
            centre = view_centre(s.wheels[0], s.tangents[0, 0], half_width)
            offset = np.abs(s.bodies[0].reshape(-1, 2) - centre)
            assert np.all(offset[:, 0] < half_width), (psi, phi)
            assert np.all(offset[:, 1] < VIEW_HEIGHT * half_width), (psi, phi)
