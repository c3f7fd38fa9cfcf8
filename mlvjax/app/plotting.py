"""Figures in the paper's style. Built on ``matplotlib.figure.Figure`` directly (not
pyplot), so nothing here selects a backend or needs a display, and importing it changes no
global state."""

from typing import Any

import jax
import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ..model import ZeroRotor, wheel_points
from ..theory import asymptotics, wrap_angle


def subplots(nrows: int = 1, ncols: int = 1, *, squeeze: bool = True, **figure_kwargs):
    """(figure, axes) like ``pyplot.subplots``, without pyplot: the figure is saved with
    ``fig.savefig`` and freed with its last reference."""
    fig = Figure(**figure_kwargs)
    return fig, fig.subplots(nrows, ncols, squeeze=squeeze)


# Sleigh red, first trailer blue, second black (the paper's Figs. 5, 6, 9); then a cycle.
PLATFORM_COLOURS = ["red", "blue", "black", "tab:green", "tab:purple", "tab:orange"]


def path_colours(N: int) -> str:
    """The colours of the N + 1 platforms' paths, in words: "sleigh red, trailers blue,
    black" for N = 2."""
    names = [c.removeprefix("tab:") for c in PLATFORM_COLOURS]
    trailers = ", ".join(names[i % 6] for i in range(1, N + 1))
    return "sleigh red" + (f", trailer{'s' if N > 1 else ''} {trailers}" if N else "")


def speedup_series(sol, vehicle, rotor, v1_0=None) -> dict[str, np.ndarray]:
    """The curves of Fig. 7 for one trajectory: t, t^(-1/3) v1, omega, phi and the
    amplitudes predicted by Proposition 2 (eq.appr, ap_phi) at t > 0, both as the paper
    prints them (keys "paper_*": the leading terms in t) and in the effective time
    t + v1(0)^3 / Delta of the trajectory ("env_*", see ``mlvjax.asymptotics``); v1_0
    defaults to the first saved v1, which must then be at t = 0."""
    t = np.asarray(sol.ts)
    mask = t > 0
    t = t[mask]
    series = {
        "t": t,
        "v1": np.asarray(sol.v1)[mask],
        "v1_scaled": np.asarray(sol.v1)[mask] * t ** (-1 / 3),
        "omega": np.asarray(sol.omega)[mask],
        "phi": np.asarray(sol.phi)[mask],
    }
    red = vehicle.reduced()
    if has_speedup_laws(red, rotor):
        if v1_0 is None:
            if float(np.asarray(sol.ts)[0]) != 0.0:
                raise ValueError("speedup_series: pass v1_0 when the first save is not at t = 0")
            v1_0 = np.asarray(sol.v1)[0]
        env = asymptotics.envelopes(t, red, rotor, v1_0=v1_0)
        series.update({f"env_{k}": np.asarray(v) for k, v in env.items()})
        paper = asymptotics.envelopes(t, red, rotor)
        series.update({f"paper_{k}": np.asarray(paper[k]) for k in ("omega", "phi")})
    return series


def has_speedup_laws(vehicle, rotor) -> bool:
    """Proposition 2 applies: b > 0 and a periodic rotor with <kdot^2> > 0."""
    return (
        not isinstance(rotor, ZeroRotor)
        and getattr(rotor, "period", None) is not None
        and float(vehicle.b) > 0
        and float(rotor.mean_kdot_sq()) > 0
    )


def plot_speedup(fig, series: dict[str, np.ndarray]) -> None:
    """Fig. 7: t^(-1/3) v1 and omega above, phi_1 and phi_2 (or more) below, with the
    asymptotic amplitudes in red (when Proposition 2 applies; else v1, omega, phi alone):
    dashed as the paper prints them (in t), solid in the trajectory's effective time."""
    N = series["phi"].shape[-1]
    laws = "env_omega" in series
    n_rows = 1 + (N + 1) // 2
    axes = fig.subplots(n_rows, 2, squeeze=False)
    t = series["t"]
    ax = axes[0, 0]
    late = slice(len(t) // 10, None)  # past the initial transient
    if laws:
        plot_scaled_speed(ax, series)
        ax.set_ylim(*_limits(series["v1_scaled"][late], 0.0, 2 * series["env_v1_limit"][0]))
    else:
        ax.plot(t, series["v1"], "k", lw=0.8)
        ax.set(xlabel="t", ylabel=r"$v_1$")
    ax = axes[0, 1]
    ax.plot(t, series["omega"], "k", lw=0.4, label="numerical solution")
    if laws:
        ax.plot(t, series["env_omega"], "r", lw=1, label="amplitude of eq. (24), effective time")
        ax.plot(t, -series["env_omega"], "r", lw=1)
        ax.plot(t, series["paper_omega"], "r--", t, -series["paper_omega"], "r--", lw=0.8)
        ax.plot([], [], "r--", lw=0.8, label="amplitude of eq. (24) as printed (in t)")
        scale = 1.5 * series["env_omega"][len(t) // 10]
        ax.set_ylim(*_limits(series["omega"][late], -scale, scale))
        _legend_above(ax)
    ax.set(xlabel="t", ylabel=r"$\omega$")
    phi = np.asarray(wrap_angle(series["phi"]))  # a turn of 2 pi is the same hitch angle
    for i in range(N):
        ax = axes[1 + i // 2, i % 2]
        ax.plot(t, phi[:, i], "k", lw=0.4)
        ax.set(xlabel="t", ylabel=rf"$\varphi_{i + 1}$ (in $(-\pi, \pi]$)")
        if laws:
            ax.plot(t, series["env_phi"][:, i], "r", t, -series["env_phi"][:, i], "r", lw=1)
            ax.plot(
                t, series["paper_phi"][:, i], "r--", t, -series["paper_phi"][:, i], "r--", lw=0.8
            )
            scale = 1.5 * series["env_phi"][len(t) // 10, i]
            ax.set_ylim(*_limits(phi[late, i], -scale, scale))
    if N % 2:
        axes[-1, -1].set_visible(False)


def _limits(values, lo: float, hi: float) -> tuple[float, float]:
    """Axis limits that hold [lo, hi] (the laws' scale) and the finite values, with a margin
    of a tenth of the span where the values reach past the law's."""
    finite = np.asarray(values)[np.isfinite(values)]
    if finite.size == 0:
        return lo, hi
    v_lo, v_hi = float(np.min(finite)), float(np.max(finite))
    pad = 0.1 * (max(hi, v_hi) - min(lo, v_lo))
    return (lo if v_lo >= lo else v_lo - pad), (hi if v_hi <= hi else v_hi + pad)


def plot_scaled_speed(ax, series: dict[str, np.ndarray], log_t: bool = False) -> None:
    """t^(-1/3) v1 (black) against Proposition 2's law in the effective time (red) and as the
    paper prints it, Delta^(1/3) (red dashed), labelled; log_t: a logarithmic time axis."""
    plot = ax.semilogx if log_t else ax.plot
    t = series["t"]
    plot(t, series["v1_scaled"], "k", lw=0.8, label="numerical solution")
    plot(
        t,
        series["env_v1_scaled"],
        "r",
        lw=1,
        label=r"$t^{-1/3}(v_1(0)^3 + \Delta t)^{1/3}$ (averaged law, effective time)",
    )
    plot(
        t, series["env_v1_limit"], "r--", lw=1, label=r"$\Delta^{1/3}$ (the paper's law, eq. (24))"
    )
    _legend_above(ax)
    ax.set(xlabel="t", ylabel=r"$t^{-1/3} v_1$")


def _legend_above(ax) -> None:
    """The legend above the axes, where it covers no curve (the layout makes room)."""
    ax.legend(fontsize="small", loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False)


def wheel_paths(sol, vehicle) -> np.ndarray:
    """Wheel-pair attachment points along the solve, shape (n_save, N+1, 2) (needs
    kinematics)."""
    return np.asarray(wheel_points(sol.x, sol.y, sol.psi, sol.phi, vehicle.c))


def plot_wheel_paths(ax, paths: np.ndarray, stagger: bool = False) -> None:
    """Figs. 5, 6, 9: the paths of the wheel-pair attachment points (``path_colours``:
    sleigh red, trailers blue and black, ...); with ``stagger`` each drawn narrower than
    the one before, so that paths which overlap at the panel's scale all show."""
    n = paths.shape[1]
    for i in range(n):
        label = "sleigh" if i == 0 else f"trailer {i}"
        lw = 0.8 + 2.8 * (n - 1 - i) / max(n - 1, 1) if stagger else 0.8
        ax.plot(paths[:, i, 0], paths[:, i, 1], color=PLATFORM_COLOURS[i % 6], lw=lw, label=label)
    ax.set(xlabel="x", ylabel="y", aspect="equal")
    ax.legend(loc="best", fontsize="small")


def moving_frame(points: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Points (..., 2) in the frame with its origin at ``origin`` and its first axis along the
    unit vector ``direction``: (along-track, cross-track) coordinates."""
    along = (points - origin) @ direction
    across = (points - origin) @ np.array([-direction[1], direction[0]])
    return np.stack([along, across], axis=-1)


def plot_vehicle_window(
    ax,
    paths: np.ndarray,
    hinge_points: np.ndarray,
    heading: np.ndarray,
    n_instants: int = 4,
    lengths: float = 40.0,
    offsets_ax=None,
) -> None:
    """Fig. 9's close view: the last ``lengths`` vehicle lengths of the sleigh's path in a
    frame moving with the vehicle's mean motion (its first axis along the chord of that
    stretch, so the straight drift of the whole path is taken out and the snaking of the
    three wheel pairs, a fraction of a vehicle length apart, is seen; the cross-track axis
    is stretched), with the vehicle drawn at ``n_instants`` instants: the platforms as bars
    between their hinges (hinge_points: (n_save, N+1, 2), ``mlvjax.hinges``), the wheel
    pairs as dots, the sleigh's axis as an arrow from C (heading: (n_save, 2), its unit
    tangent). With ``offsets_ax``, that axis shows how far each trailer's wheel pair runs
    off the sleigh's path over the same stretch (cross-track, at equal along-track
    position): the paths' separation, which the snaking hides at any common scale."""
    n_platforms = paths.shape[1]
    length = float(np.max(np.linalg.norm(hinge_points[:, -1] - hinge_points[:, 0], axis=-1)))
    length = length if length > 0 else 1.0
    step = np.linalg.norm(np.diff(paths[:, 0], axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    window = np.flatnonzero(arc >= arc[-1] - lengths * length)
    chord = paths[window[-1], 0] - paths[window[0], 0]
    norm = float(np.linalg.norm(chord))
    direction = chord / norm if norm > 0 else np.array([1.0, 0.0])
    origin = paths[window[0], 0]
    local = moving_frame(paths[window], origin, direction)
    for i in range(n_platforms):
        ax.plot(
            local[:, i, 0],
            local[:, i, 1],
            color=PLATFORM_COLOURS[i % 6],
            lw=1.0,
            label="sleigh" if i == 0 else f"trailer {i}",
        )
    for idx in np.linspace(window[0] + len(window) // 8, window[-1], n_instants).astype(int):
        chain = moving_frame(hinge_points[idx], origin, direction)
        wheels = moving_frame(paths[idx], origin, direction)
        ax.plot(chain[:, 0], chain[:, 1], color="0.35", lw=3, solid_capstyle="round", zorder=3)
        for i in range(n_platforms):
            ax.plot(*wheels[i], "o", color=PLATFORM_COLOURS[i % 6], ms=5, zorder=4)
        tip = moving_frame(paths[idx, 0] + 0.5 * length * heading[idx], origin, direction)
        ax.annotate(
            "",
            xy=tip,
            xytext=wheels[0],
            zorder=4,
            arrowprops={"arrowstyle": "-|>", "color": "red", "lw": 2},
        )
    ax.set(xlabel="along the mean motion", ylabel="across it (stretched)")
    ax.legend(loc="best", fontsize="small")
    if offsets_ax is not None:
        along = local[:, 0, 0]  # where every wheel pair has been (the trailers lag behind)
        along = along[
            (along >= local[:, :, 0].min(axis=0).max())
            & (along <= local[:, :, 0].max(axis=0).min())
        ]
        for i in range(n_platforms):
            order = np.argsort(local[:, i, 0])
            n_i = np.interp(along, local[order, i, 0], local[order, i, 1])
            n_0 = np.interp(along, local[:, 0, 0], local[:, 0, 1])
            offsets_ax.plot(along, n_i - n_0, color=PLATFORM_COLOURS[i % 6], lw=1.0)
        offsets_ax.set(xlabel="along the mean motion", ylabel="off the sleigh's path")


def save_demo_figure(
    path,
    series,
    paths,
    titles: tuple[str, str] | None = None,
    window: tuple[np.ndarray, np.ndarray] | None = None,
    metadata: dict[str, str] | None = None,
) -> None:
    """The speedup panels (Fig. 7's layout) and the wheel-pair paths (Fig. 9's) side by
    side; with ``window`` = (hinge points, sleigh heading) the paths get a second panel, the
    close view of ``plot_vehicle_window``. titles: (left, right); default: what the panels
    show, without figure numbers (those belong to the paper's setups only). metadata: PNG
    text entries (the run's configuration, so that a figure says what drew it)."""
    laws = "env_omega" in series
    if titles is None:
        titles = (
            "velocities and angles" + ("; red: the amplitudes of Proposition 2" if laws else ""),
            "wheel-pair paths",
        )
    fig = Figure(figsize=(14, 6.5), layout="constrained")
    left, right = fig.subfigures(1, 2, width_ratios=[1.6, 1])  # type: ignore[misc]
    plot_speedup(left, series)
    left.suptitle(titles[0])
    if window is None:
        plot_wheel_paths(right.subplots(), paths)
    else:
        whole, close, offsets = right.subplots(3, 1, height_ratios=[1, 1.5, 1])
        plot_wheel_paths(whole, paths, stagger=True)
        whole.set_title("the whole path", fontsize=9)
        plot_vehicle_window(close, paths, *window, offsets_ax=offsets)
        close.set_title(
            "the last 40 vehicle lengths, in a frame moving with the vehicle\n"
            "(the vehicle drawn at four instants)",
            fontsize=9,
        )
        offsets.set_title("each wheel pair off the sleigh's path, same stretch", fontsize=9)
    right.suptitle(titles[1])
    fig.savefig(path, dpi=130, metadata=metadata)


def _aligned(reference, t, k):
    """reference.k shifted in time to match k(t) best (the optimum has a free phase)."""
    period = float(reference.period_of())
    shifts = np.linspace(0, period, 720, endpoint=False)
    ref = np.asarray([np.asarray(reference.k(t + s)) for s in shifts])
    best = int(np.argmax(ref @ k))
    return ref[best]


def plot_rotor_designs(cases: list[dict], path) -> None:
    """The optimised waveforms k(t) over one period, each over its theoretical optimum
    (phase-aligned), and the objective histories. cases: dicts with "title", "rotor",
    "history" and optionally "reference" (a rotor) and "start" (the initial rotor)."""
    n = len(cases)
    fig, axes = subplots(2, n, figsize=(3.6 * n, 6), squeeze=False)
    for ax, hax, case in zip(axes[0], axes[1], cases):
        rotor = case["rotor"]
        period = float(rotor.period_of())
        t = np.linspace(0, period, 721)
        k = np.asarray(rotor.k(t))
        if case.get("start") is not None:
            ax.plot(t, np.asarray(case["start"].k(t)), color="0.6", lw=1, label="start")
        if case.get("reference") is not None:
            ax.plot(t, _aligned(case["reference"], t, k), "k--", lw=1.2, label="theory")
        ax.plot(t, k, color="tab:red", lw=1.6, label="optimised")
        ax.set_title(case["title"], fontsize=9)
        ax.set_xlabel("t")
        ax.set_ylabel("k(t)")
        ax.legend(fontsize=7, loc="lower left")
        history = np.asarray(case["history"])
        hax.plot(np.arange(len(history)), history / history[0], color="tab:blue")
        hax.set_xlabel("optimiser step")
        hax.set_ylabel("objective / start")
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def plot_steering(
    report, rotor, limits, history, path, *, target=None, points=None, title: str = ""
) -> None:
    """A steering run: the sleigh's path (one per initial state) with the target or the
    ordered waypoints, k(t) and kdot(t) over the horizon against the motor's limits, and
    the objective's history. report: a ``mlvjax.design.SteerReport``."""
    sol = report.path
    x = np.asarray(sol.x).reshape(-1, np.shape(sol.x)[-1])
    y = np.asarray(sol.y).reshape(x.shape)
    t = np.asarray(sol.t).reshape(x.shape)[0]
    fig, axes = subplots(2, 2, figsize=(10, 7.5))
    ax = axes[0, 0]
    for i, (xi, yi) in enumerate(zip(x, y)):
        ax.plot(xi, yi, color="red", lw=1, label="sleigh's wheel pair" if i == 0 else None)
        ax.plot(xi[:1], yi[:1], "o", color="red", ms=4)
    if target is not None:
        ax.plot(*target, "*", color="black", ms=12, label="target")
    if points is not None:
        p = np.asarray(points, dtype=float)
        ax.plot(p[:, 0], p[:, 1], "k--", lw=0.6)
        ax.plot(p[:, 0], p[:, 1], "s", color="black", ms=6, label="waypoints")
        for j, (px, py) in enumerate(p, start=1):
            ax.annotate(str(j), (px, py), textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax.set(xlabel="x", ylabel="y", aspect="equal", title=title)
    ax.legend(fontsize="small", loc="best")
    for ax, fn, bound, name in (
        (axes[0, 1], rotor.k, limits.k_max, "k(t)"),
        (axes[1, 0], rotor.kdot, limits.tau_max, "dk/dt"),
    ):
        ax.plot(t, np.asarray(jax.vmap(fn)(t)), "tab:red")
        if bound is not None:
            for sign in (1, -1):
                ax.axhline(sign * float(bound), color="black", ls="--", lw=0.8)
        ax.set(xlabel="t", ylabel=name)
    axes[0, 1].set_title("rotor momentum (dashed: k_max)", fontsize=9)
    axes[1, 0].set_title("rotor torque (dashed: tau_max)", fontsize=9)
    h = np.asarray(history)
    axes[1, 1].semilogy(np.arange(len(h)), np.abs(h), color="tab:blue")
    axes[1, 1].set(xlabel="optimiser step", ylabel="|objective|")
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def plot_reachability(
    grid, coast, sweeps: dict, compare: dict, path, *, shape, target, tau_max
) -> None:
    """The steering study (experiments/steering.py): the miss over a polar grid of targets
    (one optimisation each; ``grid`` a ``mlvjax.design.Reachability``, ``shape`` the
    grid's (distance, bearing) shape) with the coasting path ``coast``; the miss against
    the horizon and the peak torque (``sweeps``: {"T": {T: miss}, "tau_max": {..}}); the
    optimised schedule against the hand-built gait for ``target`` (``compare``:
    {"optimised": Reachability, "gait": (bias, rotor, SteerReport)}), paths and torques."""
    from matplotlib.colors import LogNorm

    report = grid.report
    fig, axes = subplots(2, 3, figsize=(15, 9))
    ax = axes[0, 0]
    tx, ty = (grid.targets[:, i].reshape(shape) for i in (0, 1))
    # close the bearing axis so the map wraps around
    tx, ty = np.concatenate([tx, tx[:, :1]], 1), np.concatenate([ty, ty[:, :1]], 1)
    rel = (report.miss / report.path_length).reshape(shape)
    rel = np.concatenate([rel, rel[:, :1]], 1)
    mesh = ax.contourf(
        tx,
        ty,
        np.clip(rel, 1e-6, 0.99),
        levels=np.logspace(-6, 0, 13),
        norm=LogNorm(),
        cmap="magma",
    )
    fig.colorbar(mesh, ax=ax, label="miss / distance travelled")
    hit = report.reached
    ax.plot(grid.targets[hit, 0], grid.targets[hit, 1], "o", ms=3, color="cyan", label="reached")
    ax.plot(grid.targets[~hit, 0], grid.targets[~hit, 1], ".", ms=2, color="0.6")
    ax.plot(np.asarray(coast.x), np.asarray(coast.y), "k--", lw=1, label="k = 0")
    ax.set(xlabel="x*", ylabel="y*", aspect="equal", title="targets reached in T (one batch)")
    ax.legend(fontsize="small", loc="lower left")
    opt, (bias, gait, gait_report) = compare["optimised"], compare["gait"]
    t = np.asarray(gait_report.path.t)
    ax = axes[0, 1]
    ax.plot(
        np.asarray(opt.report.path.x[0]),
        np.asarray(opt.report.path.y[0]),
        "tab:red",
        label=f"optimised: miss {opt.report.miss[0]:.2g}",
    )
    ax.plot(
        np.asarray(gait_report.path.x),
        np.asarray(gait_report.path.y),
        "tab:blue",
        label=f"gait b = {bias:.3g}: miss {float(gait_report.miss):.3g}",
    )
    ax.plot(*target, "k*", ms=12)
    ax.set(xlabel="x", ylabel="y", aspect="equal", title="to the target")
    ax.legend(fontsize="small")
    ax = axes[0, 2]
    rotor = jax.tree_util.tree_map(lambda a: a[0] if np.ndim(a) else a, opt.rotor)
    ax.plot(t, np.asarray(jax.vmap(rotor.kdot)(t)), "tab:red", label="optimised")
    ax.plot(t, np.asarray(jax.vmap(gait.kdot)(t)), "tab:blue", lw=0.7, label="gait")
    ax.set(xlabel="t", ylabel="dk/dt", title=f"torque (limit +-{float(tau_max):g})")
    ax.legend(fontsize="small")
    for ax, key, label in ((axes[1, 0], "T", "horizon T"), (axes[1, 1], "tau_max", "tau_max")):
        xs = np.array(sorted(sweeps[key]))
        ax.semilogy(xs, [max(sweeps[key][x], 1e-8) for x in xs], "o-", color="tab:red")
        ax.set(xlabel=label, ylabel="miss", title=f"miss to the target against {label}")
    axes[1, 1].set_xscale("log")
    peak = np.max(np.abs(np.asarray(grid.rotor.slopes())), axis=-1) / float(tau_max)
    ax = axes[1, 2]
    ax.hist(
        [peak[hit], peak[~hit]],
        bins=np.linspace(0, 1, 21),
        stacked=True,
        color=["cyan", "0.6"],
        label=["reached", "not reached"],
    )
    ax.set(
        xlabel="peak |dk/dt| / tau_max",
        ylabel="targets",
        title="torque the optimised schedules use",
    )
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _fate_style(labels) -> dict:
    """cmap and norm of a fate map: one colour per class index of ``labels``."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    palette = (
        ["0.15", "0.8"]
        + [matplotlib.colormaps["tab10"](i) for i in range(10)]  # its colours, as RGBA
        + [matplotlib.colormaps["Set3"](i) for i in range(12)]
    )
    return {
        "cmap": ListedColormap(palette[: len(labels)]),
        "norm": BoundaryNorm(np.arange(len(labels) + 1) - 0.5, len(labels)),
    }


def _basin_panels(ds) -> tuple[list, list[str]]:
    """The maps worth drawing: (title, values, kind) with kind "classes" (categorical,
    with the labels), "counts" (integers, a discrete colour bar), "binary" or "field";
    and the names of the outputs left out because they are the same at every point."""
    u_turns = [k for k in ds.data_vars if k.startswith("u_turns_")]
    trailers = sum(np.asarray(ds[k].values) for k in u_turns[1:]) if len(u_turns) > 1 else None
    v1 = np.asarray(ds["v1_final"].values)
    candidates: list[tuple[str, Any, str]] = [
        ("fate", np.asarray(ds["fate"].values), "classes"),
        ("U-turns of the sleigh", np.asarray(ds[u_turns[0]].values), "counts"),
    ]
    if trailers is not None:
        candidates.append(("U-turns of the trailers (sum)", trailers, "counts"))
    candidates += [
        ("jackknifed", np.asarray(ds["jackknife"].values).astype(int), "binary"),  # -1: none
        ("v1(T)", np.where(np.isfinite(v1), v1, np.nan), "field"),
    ]
    if "lyapunov" in ds:  # the scan's tangent outputs (TangentOutputs)
        lam = np.asarray(ds["lyapunov"].isel(exponent=0).values)
        candidates.append(
            ("largest Lyapunov exponent", np.where(np.isfinite(lam), lam, np.nan), "field")
        )
    if "d_v1_d_y0" in ds:
        g = np.linalg.norm(np.asarray(ds["d_v1_d_y0"].values), axis=-1)
        candidates.append(
            (
                "log10 |d v1(T) / d y(0)|",
                np.where(np.isfinite(g) & (g > 0), np.log10(np.where(g > 0, g, 1.0)), np.nan),
                "field",
            )
        )
    if "d_v1_d_param" in ds:
        names = ds["parameter"].values
        for j, name in enumerate(names):
            g = np.asarray(ds["d_v1_d_param"].isel(parameter=j).values)
            candidates.append((f"d v1(T) / d {name}", np.where(np.isfinite(g), g, np.nan), "field"))
    shown, constant = [], []
    for title, values, kind in candidates:
        finite = values[np.isfinite(values)] if kind == "field" else values
        if finite.size and np.all(finite == finite.reshape(-1)[0]):
            value = finite.reshape(-1)[0]
            named = {
                "classes": lambda v: ds.attrs["labels"][int(v)],
                "binary": lambda v: {-1: "not computed", 0: "no", 1: "yes"}[int(v)],
            }.get(kind, lambda v: f"{v:g}")
            constant.append(f"{title}: {named(value)}")
        else:
            shown.append((title, values, kind))
    return shown, constant


def plot_basin(ds, path) -> None:
    """Basin maps of a scan (its Dataset, ``mlvjax.scan.open_scan``) over its first two
    coordinates: the fate (categorical, a legend of the classes present), the U-turns of the
    sleigh and of the trailers (discrete colour bars), jackknifes (two classes) and the final
    speed v1(T), and with tangent outputs the largest Lyapunov exponent and |d v1(T) / d y(0)|;
    a map that would show one value everywhere is left out and named in the
    figure's note. A 2-D grid is drawn as images, a sample as scatter plots."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    labels = list(ds.attrs["labels"])
    grid = "point" not in ds.dims
    names = list(ds["fate"].dims) if grid else [k for k in ds.coords if k != "point"]
    panels, constant = _basin_panels(ds)
    fig, axes = subplots(
        1, max(1, len(panels)), figsize=(5 * max(1, len(panels)), 4.6), squeeze=False
    )
    for ax, (title, values, kind) in zip(axes[0], panels):
        if kind == "classes":
            kw = _fate_style(labels)
        elif kind == "counts":
            top = int(values.max())
            bounds = np.arange(min(0, int(values.min())), top + 2) - 0.5
            cmap = matplotlib.colormaps["viridis"].resampled(len(bounds) - 1)
            kw = {"cmap": cmap, "norm": BoundaryNorm(bounds, len(bounds) - 1)}
        elif kind == "binary":
            kw = {  # white: not computed (or a failed solve)
                "cmap": ListedColormap(["white", "0.85", "tab:red"]),
                "norm": BoundaryNorm([-1.5, -0.5, 0.5, 1.5], 3),
            }
        else:
            kw = {"cmap": "magma"}
        if grid and len(names) == 2:
            x, y = (np.asarray(ds[n].values) for n in names)
            im = ax.imshow(
                values.T,
                origin="lower",
                aspect="auto",
                interpolation="nearest",
                extent=(x[0], x[-1], y[0], y[-1]),
                **kw,
            )
        else:  # a sample, or a grid of another dimension: its points over two coordinates
            coords = [np.asarray(ds[n].values) for n in names]
            if grid:
                coords = list(np.meshgrid(*coords, indexing="ij"))
            x = coords[0].reshape(-1)
            y = coords[1].reshape(-1) if len(coords) > 1 else np.zeros_like(x)
            im = ax.scatter(x, y, c=values.reshape(-1), s=4, **kw)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1] if len(names) > 1 else "")
        ax.set_title(title)
        if kind in ("classes", "binary"):
            names_of = labels if kind == "classes" else ["no", "yes"]
            present = sorted(set(np.unique(values).tolist()))
            ax.legend(
                handles=[
                    Patch(color=kw["cmap"](kw["norm"](c)), label=names_of[c]) for c in present
                ],
                fontsize=7,
                loc="upper right",
                framealpha=0.85,
            )
        elif kind == "counts":
            fig.colorbar(im, ax=ax, ticks=np.arange(int(values.min()), int(values.max()) + 1))
        else:
            fig.colorbar(im, ax=ax)
    if constant:
        fig.text(
            0.01,
            0.01,
            "the same at every point (not drawn): " + "; ".join(constant),
            fontsize=8,
            color="0.3",
        )
    fig.tight_layout(rect=(0, 0.04 if constant else 0, 1, 1))
    fig.savefig(path, dpi=130)


def plot_scan_histograms(ds, path) -> None:
    """Histograms of a scan's scalar outputs (finite values; failures left out); an output
    with no finite value is named instead of drawn empty."""
    keys = [
        ("v1_final", "v1(T)"),
        ("rate", "rate of v1^3 / Delta"),
        ("entry_time", "entry time (b v1 / J >= threshold)"),
        ("omega_max", "max |omega|"),
    ]
    values = {k: np.asarray(ds[k].values).reshape(-1) for k, _ in keys}
    drawn = [(k, t) for k, t in keys if np.isfinite(values[k]).any()]
    empty = [t for k, t in keys if (k, t) not in drawn]
    fig, axes = subplots(1, len(drawn) + 1, figsize=(4 * (len(drawn) + 1), 3.6), squeeze=False)
    axes = axes[0]
    for ax, (k, title) in zip(axes, drawn):
        x = values[k][np.isfinite(values[k])]
        ax.hist(x, bins=60, color="tab:blue")
        ax.set_title(f"{title}\n({len(x)} of {len(values[k])} finite)", fontsize=9)
    u_turns = [k for k in ds.data_vars if k.startswith("u_turns_")]
    top = max(int(np.asarray(ds[k].values).max()) for k in u_turns)
    for i, k in enumerate(u_turns):
        axes[-1].hist(
            np.asarray(ds[k].values).reshape(-1),
            bins=np.arange(top + 2) - 0.5,
            histtype="step",
            color=PLATFORM_COLOURS[i % len(PLATFORM_COLOURS)],
            label=k.removeprefix("u_turns_"),
        )
    axes[-1].set_title("U-turns per platform", fontsize=9)
    axes[-1].legend(fontsize=7)
    if empty:
        fig.text(
            0.01,
            0.01,
            "no finite value at any point (not drawn): " + "; ".join(empty),
            fontsize=8,
            color="0.3",
        )
    fig.tight_layout(rect=(0, 0.05 if empty else 0, 1, 1))
    fig.savefig(path, dpi=120)


def plot_scan_comparison(
    scans: list[tuple[str, Any]], path, variable: str = "v1_final", label: str = "v1(T)"
) -> None:
    """Scans of one grid side by side (e.g. the same basin under several rotors): on top
    ``variable`` of each on one shared colour scale; beneath, the first scan's fate classes
    and, for each other scan, its difference from the scan before it (each on a diverging
    scale symmetric about 0). scans: (title, Dataset of ``mlvjax.scan.open_scan``) pairs over
    the same two grid coordinates."""
    from matplotlib.colors import Normalize
    from matplotlib.patches import Patch

    values = [np.asarray(ds[variable].values, dtype=float) for _, ds in scans]
    values = [np.where(np.isfinite(v), v, np.nan) for v in values]
    norm = Normalize(float(np.nanmin(values)), float(np.nanmax(values)))
    fig, axes = subplots(2, len(scans), figsize=(5 * len(scans), 8.4), squeeze=False)
    for j, ((title, ds), v) in enumerate(zip(scans, values)):
        names = list(ds[variable].dims)
        if len(names) != 2 or v.shape != values[0].shape:
            raise ValueError(
                f"plot_scan_comparison: {title!r} is not a 2-D grid scan like the "
                f"first (dims {names}, shape {v.shape})"
            )
        x, y = (np.asarray(ds[n].values) for n in names)
        image = dict(
            origin="lower",
            aspect="auto",
            interpolation="nearest",
            extent=(x[0], x[-1], y[0], y[-1]),
        )
        im = axes[0, j].imshow(v.T, cmap="magma", norm=norm, **image)
        fig.colorbar(im, ax=axes[0, j], label=label)
        axes[0, j].set_title(f"{title}: {label}", fontsize=10)
        if j == 0:
            labels = list(ds.attrs["labels"])
            fate = np.asarray(ds["fate"].values)
            kw = _fate_style(labels)
            axes[1, 0].imshow(fate.T, **kw, **image)
            axes[1, 0].legend(
                handles=[
                    Patch(
                        color=kw["cmap"](kw["norm"](c)),
                        label=f"{labels[c]} ({np.mean(fate == c):.0%})",
                    )
                    for c in sorted(set(np.unique(fate).tolist()))
                ],
                fontsize=7,
                loc="upper right",
                framealpha=0.85,
            )
            axes[1, 0].set_title(f"{title}: fate", fontsize=10)
        else:
            diff = v - values[j - 1]
            top = max(float(np.nanmax(np.abs(diff))), 1e-300)
            im = axes[1, j].imshow(diff.T, cmap="RdBu_r", norm=Normalize(-top, top), **image)
            fig.colorbar(im, ax=axes[1, j], label=f"difference of {label}")
            axes[1, j].set_title(f"{title} - {scans[j - 1][0]}: {label}", fontsize=10)
        for ax in axes[:, j]:
            ax.set_xlabel(names[0])
            ax.set_ylabel(names[1])
    fig.tight_layout()
    fig.savefig(path, dpi=130)
