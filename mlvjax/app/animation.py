"""The vehicle moving (``mlvjax animate``): the sleigh and its trailers as bodies with their
wheel pairs and hinges (``drawing``), the wheel-pair paths trailing behind, a view that
follows the vehicle, and the rotor's k(t) with the speed v1(t) beside it.

Written as a GIF with matplotlib's Pillow writer, or as MP4 where imageio-ffmpeg is
installed (``pip install imageio-ffmpeg``). One solve with kinematics saves a state per
frame; drawing a frame moves the artists (nothing is re-created), so a 20 s clip at 20
frames a second renders in about half a minute on 2 cores.
"""

import warnings
from pathlib import Path

import numpy as np
from matplotlib.animation import AbstractMovieWriter, FFMpegWriter, FuncAnimation, PillowWriter
from matplotlib.figure import Figure

from ..solve import SolveFailedWarning, SolverSettings, simulate
from .drawing import EDGE_COLOURS, VehicleArtist, scale_of, vehicle_shapes

FORMATS = ("gif", "mp4")


def check_clip(duration: float, fps: int, fmt: str) -> None:
    """Reject a bad clip before any solve: duration > 0 and at most 600 s, 1 <= fps <= 60,
    a known format (and imageio-ffmpeg installed for mp4)."""
    if not 0 < duration <= 600:
        raise ValueError(f"duration must be in (0, 600] seconds, got {duration}")
    if not (isinstance(fps, int) and 1 <= fps <= 60):
        raise ValueError(f"fps must be an integer in [1, 60], got {fps!r}")
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    if fmt == "mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise ValueError(
                "format 'mp4' needs imageio-ffmpeg (pip install imageio-ffmpeg); "
                "or use format 'gif'"
            ) from None


def animate(
    vehicle,
    rotor,
    y0,
    t1: float,
    path,
    *,
    duration: float = 20.0,
    fps: int = 20,
    fmt: str = "gif",
    dpi: int = 80,
    trail: float = 6.0,
    settings: SolverSettings = SolverSettings(),
    title: str | None = None,
) -> dict:
    """Solve from y0 over [0, t1] and write the clip to ``path``. A failed solve
    animates the part reached.

    Parameters
    ----------
    vehicle, rotor
        one vehicle and one rotor.
    y0
        the initial state [v1, omega, phi_1..phi_N].
    t1
        the final time.
    path
        the file to write.
    duration
        seconds of the clip.
    fps
        frames a second (the solve saves duration * fps states, evenly over [0, t1]).
    fmt
        "gif" or "mp4".
    dpi
        the frames' resolution.
    trail
        how many vehicle lengths of the wheel-pair paths stay drawn behind.
    settings
        the integrator.
    title
        the clip's title (default: the run described).

    Returns
    -------
    dict
        what was written: "frames", "t1", "failed" (the diffrax result name, or None).
    """
    check_clip(duration, fps, fmt)
    n = int(round(duration * fps))
    ts = np.linspace(0.0, float(t1), n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveFailedWarning)  # reported in the result
        sol = simulate(vehicle, rotor, y0, float(t1), saveat=ts, settings=settings, kinematics=True)
    reached = np.all(np.isfinite(np.asarray(sol.ys)), axis=-1)
    n = int(np.argmin(reached)) if not reached.all() else n
    if n < 2:
        raise ValueError("the solve failed before the second frame: nothing to animate")
    x, y, psi = (np.asarray(a)[:n] for a in (sol.x, sol.y, sol.psi))
    phi, v1, t = np.asarray(sol.phi)[:n], np.asarray(sol.v1)[:n], ts[:n]
    shapes = vehicle_shapes(x, y, psi, phi, vehicle)  # every frame's outlines at once
    wheels = shapes.wheels  # (n, N+1, 2)
    k = np.asarray(rotor.k(t)) * np.ones_like(t)

    fig = _figure()
    view, kax, vax = fig.axes
    artist = VehicleArtist(view, vehicle, shapes[0])
    trails = [view.plot([], [], color=EDGE_COLOURS[i % 6], lw=1.0)[0] for i in range(vehicle.N + 1)]
    unit = scale_of(vehicle)
    length = unit * (vehicle.N + 1)
    step = np.linalg.norm(np.diff(wheels[:, 0], axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    # the view is 2 x 0.9 half widths: the whole vehicle fits across it in any heading
    half_width = 1.6 * length
    view.set_aspect("equal")
    view.set_xticks([])  # a view that moves: a scale bar, not tick labels redrawn every frame
    view.set_yticks([])
    (bar,) = view.plot([], [], "k", lw=2)
    bar_text = view.text(0, 0, f"length {unit:.3g}", ha="center", va="bottom", fontsize=8)
    fine = np.linspace(t[0], t[-1], 4000)
    kax.plot(fine, np.asarray(rotor.k(fine)) * np.ones_like(fine), color="purple", lw=1)
    kax.set(ylabel="k(t)", xlim=(t[0], t[-1]))
    kax.tick_params(labelbottom=False)
    vax.plot(t, v1, "k", lw=1)
    vax.set(xlabel="t", ylabel="$v_1$", xlim=(t[0], t[-1]))
    (kdot,) = kax.plot([], [], "o", color="purple")
    (vdot,) = vax.plot([], [], "o", color="k")
    stamp = view.text(0.02, 0.95, "", transform=view.transAxes, va="top", fontsize=9)
    fig.suptitle(title or "", fontsize=10)

    def frame(j):
        artist.update(shapes[j])
        first = int(np.searchsorted(arc, arc[j] - trail * length))
        for i, line in enumerate(trails):
            line.set_data(wheels[first : j + 1, i, 0], wheels[first : j + 1, i, 1])
        centre = view_centre(wheels[j], shapes.tangents[j, 0], half_width)
        view.set_xlim(centre[0] - half_width, centre[0] + half_width)
        view.set_ylim(centre[1] - VIEW_HEIGHT * half_width, centre[1] + VIEW_HEIGHT * half_width)
        corner = centre + np.array([0.75, -0.4]) * half_width
        bar.set_data([corner[0], corner[0] + unit], [corner[1], corner[1]])
        bar_text.set_position((corner[0] + unit / 2, corner[1] + 0.02 * half_width))
        kdot.set_data([t[j]], [k[j]])
        vdot.set_data([t[j]], [v1[j]])
        stamp.set_text(f"t = {t[j]:.2f}   v1 = {v1[j]:.3g}")
        return []

    fig.canvas.draw()  # lay the figure out once, then keep that layout for every frame
    fig.set_layout_engine("none")
    anim = FuncAnimation(fig, frame, frames=n, blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "mp4":
        import imageio_ffmpeg
        import matplotlib

        matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        writer: AbstractMovieWriter = FFMpegWriter(fps=fps)
    else:
        writer = PillowWriter(fps=fps)
    anim.save(path, writer=writer, dpi=dpi)
    failed = next(iter(sol.failures()), None)
    return {"frames": n, "t1": float(t[-1]), "failed": failed, "files": [path.name]}


VIEW_HEIGHT = 0.45  # the moving view's half height, in half widths


def view_centre(wheels, heading, half_width: float) -> np.ndarray:
    """Where the moving view is centred: the vehicle sits ahead of the centre along the
    view's long side (its paths trail behind) and at the centre across the short one, so
    that with a half width of 1.6 vehicle lengths it is whole in the view in any heading."""
    return wheels.mean(axis=0) - 0.35 * half_width * heading * np.array([1.0, 0.0])


def _figure():
    """The layout: the moving view on the left, k(t) and v1(t) stacked on the right."""
    fig = Figure(figsize=(10, 4), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[2.6, 1])
    fig.add_subplot(grid[:, 0])
    fig.add_subplot(grid[0, 1])
    fig.add_subplot(grid[1, 1])
    return fig
