"""Figures in the paper's style. Built on ``matplotlib.figure.Figure`` directly (not
pyplot), so nothing here selects a backend or needs a display, and importing it changes no
global state."""

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ..model import ZeroRotor, wheel_points
from ..theory import asymptotics


def subplots(nrows: int = 1, ncols: int = 1, *, squeeze: bool = True, **figure_kwargs):
    """(figure, axes) like ``pyplot.subplots``, without pyplot: the figure is saved with
    ``fig.savefig`` and freed with its last reference."""
    fig = Figure(**figure_kwargs)
    return fig, fig.subplots(nrows, ncols, squeeze=squeeze)


# Sleigh red, first trailer blue, second black (the paper's Figs. 3, 4, 11); then a cycle.
PLATFORM_COLOURS = ["red", "blue", "black", "tab:green", "tab:purple", "tab:orange"]


def speedup_series(sol, vehicle, rotor, v1_0=None) -> dict[str, np.ndarray]:
    """The curves of Fig. 9 for one trajectory: t, t^(-1/3) v1, omega, phi and the
    amplitudes predicted by Proposition 2 (eq.appr, ap_phi) at t > 0, in the effective time
    t + v1(0)^3 / Delta of the trajectory (see ``mlvjax.asymptotics``); v1_0 defaults to the
    first saved v1, which must then be at t = 0."""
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
    """Fig. 9: t^(-1/3) v1 and omega above, phi_1 and phi_2 (or more) below, with the
    asymptotic amplitudes in red (when Proposition 2 applies; else v1, omega, phi alone)."""
    N = series["phi"].shape[-1]
    laws = "env_omega" in series
    n_rows = 1 + (N + 1) // 2
    axes = fig.subplots(n_rows, 2, squeeze=False)
    t = series["t"]
    ax = axes[0, 0]
    if laws:
        ax.plot(t, series["v1_scaled"], "k", lw=0.8, label="numerical solution")
        ax.plot(t, series["env_v1_scaled"], "r", lw=1,
                label=r"$t^{-1/3}(v_1(0)^3 + \Delta t)^{1/3}$ (averaged law, effective time)")
        ax.plot(t, series["env_v1_limit"], "r--", lw=1, label=r"$\Delta^{1/3}$ (the paper's limit)")
        ax.set_ylim(0, 2 * series["env_v1_limit"][0])
        ax.legend(fontsize="small")
        ax.set(xlabel="t", ylabel=r"$t^{-1/3} v_1$")
    else:
        ax.plot(t, series["v1"], "k", lw=0.8)
        ax.set(xlabel="t", ylabel=r"$v_1$")
    ax = axes[0, 1]
    ax.plot(t, series["omega"], "k", lw=0.4)
    if laws:
        ax.plot(t, series["env_omega"], "r", t, -series["env_omega"], "r", lw=1)
    ax.set(xlabel="t", ylabel=r"$\omega$")
    for i in range(N):
        ax = axes[1 + i // 2, i % 2]
        ax.plot(t, series["phi"][:, i], "k", lw=0.4)
        ax.set(xlabel="t", ylabel=rf"$\varphi_{i + 1}$")
        if laws:
            ax.plot(t, series["env_phi"][:, i], "r", t, -series["env_phi"][:, i], "r", lw=1)
            scale = 1.5 * series["env_phi"][len(t) // 10, i]  # past the initial transient
            ax.set_ylim(-scale, scale)
    if N % 2:
        axes[-1, -1].set_visible(False)


def wheel_paths(sol, vehicle) -> np.ndarray:
    """Wheel-pair attachment points along the solve, shape (n_save, N+1, 2) (needs
    kinematics)."""
    return np.asarray(wheel_points(sol.x, sol.y, sol.psi, sol.phi, vehicle.c))


def plot_wheel_paths(ax, paths: np.ndarray) -> None:
    """Figs. 3, 4, 11: the paths of the wheel-pair attachment points (sleigh red, trailers
    blue and black)."""
    for i in range(paths.shape[1]):
        label = "sleigh" if i == 0 else f"trailer {i}"
        ax.plot(paths[:, i, 0], paths[:, i, 1], color=PLATFORM_COLOURS[i % 6], lw=0.8, label=label)
    ax.set(xlabel="x", ylabel="y", aspect="equal")
    ax.legend(loc="best", fontsize="small")


def plot_vehicle_window(ax, paths: np.ndarray, hinge_points: np.ndarray, heading: np.ndarray,
                        n_instants: int = 4, lengths: float = 10.0) -> None:
    """Fig. 11's close view: the first stretch of the motion (``lengths`` vehicle lengths of
    the sleigh's path: there the angles are largest and the wheel-pair paths distinct; later
    they decay and the paths merge at the scale of the whole run), with the vehicle drawn at
    ``n_instants`` instants: trailers as bars between their hinges (hinge_points: (n_save,
    N+1, 2), ``mlvjax.hinges``), wheel pairs as dots, the sleigh as an arrow from C along
    its axis (heading: (n_save, 2), its unit tangent)."""
    n_platforms = paths.shape[1]
    length = float(np.max(np.linalg.norm(hinge_points[:, -1] - hinge_points[:, 0], axis=-1)))
    length = length if length > 0 else 1.0
    step = np.linalg.norm(np.diff(paths[:, 0], axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    window = np.flatnonzero(arc <= lengths * length)
    for i in range(n_platforms):
        ax.plot(paths[window, i, 0], paths[window, i, 1], color=PLATFORM_COLOURS[i % 6], lw=1.0,
                label="sleigh" if i == 0 else f"trailer {i}")
    for idx in np.linspace(window[0], window[-1], n_instants).astype(int):
        chain = hinge_points[idx]
        ax.plot(chain[:, 0], chain[:, 1], color="0.35", lw=3, solid_capstyle="round", zorder=3)
        for i in range(n_platforms):
            ax.plot(*paths[idx, i], "o", color=PLATFORM_COLOURS[i % 6], ms=5, zorder=4)
        tip = paths[idx, 0] + 0.5 * length / max(1, n_platforms - 1) * heading[idx]
        ax.annotate("", xy=tip, xytext=paths[idx, 0], zorder=4,
                    arrowprops={"arrowstyle": "-|>", "color": "red", "lw": 2})
    ax.set(xlabel="x", ylabel="y")
    ax.legend(loc="best", fontsize="small")


def save_demo_figure(path, series, paths, titles: tuple[str, str] | None = None,
                     window: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """The speedup panels (Fig. 9's layout) and the wheel-pair paths (Fig. 11's) side by
    side; with ``window`` = (hinge points, sleigh heading) the paths get a second panel, the
    close view of ``plot_vehicle_window``. titles: (left, right); default: what the panels
    show, without figure numbers (those belong to the paper's setups only)."""
    laws = "env_omega" in series
    if titles is None:
        titles = ("velocities and angles" + ("; red: the amplitudes of Proposition 2" if laws else ""),
                  "wheel-pair paths")
    fig = Figure(figsize=(14, 6.5), layout="constrained")
    left, right = fig.subfigures(1, 2, width_ratios=[1.6, 1])
    plot_speedup(left, series)
    left.suptitle(titles[0])
    if window is None:
        plot_wheel_paths(right.subplots(), paths)
    else:
        whole, close = right.subplots(2, 1, height_ratios=[1, 1.4])
        plot_wheel_paths(whole, paths)
        whole.set_title("the whole path", fontsize=9)
        plot_vehicle_window(close, paths, *window)
        close.set_title("the start, the vehicle drawn at four instants (y stretched)", fontsize=9)
    right.suptitle(titles[1])
    fig.savefig(path, dpi=130)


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


def _fate_colours(labels):
    from matplotlib.colors import ListedColormap

    palette = ["0.15", "0.8"] + list(matplotlib.colormaps["tab10"].colors) + list(matplotlib.colormaps["Set3"].colors)
    return ListedColormap(palette[: len(labels)])


def _basin_panels(ds) -> tuple[list, list[str]]:
    """The maps worth drawing: (title, values, kind) with kind "classes" (categorical,
    with the labels), "counts" (integers, a discrete colour bar), "binary" or "field";
    and the names of the outputs left out because they are the same at every point."""
    u_turns = [k for k in ds.data_vars if k.startswith("u_turns_")]
    trailers = sum(np.asarray(ds[k].values) for k in u_turns[1:]) if len(u_turns) > 1 else None
    v1 = np.asarray(ds["v1_final"].values)
    candidates = [("fate", np.asarray(ds["fate"].values), "classes"),
                  ("U-turns of the sleigh", np.asarray(ds[u_turns[0]].values), "counts")]
    if trailers is not None:
        candidates.append(("U-turns of the trailers (sum)", trailers, "counts"))
    candidates += [("jackknifed", np.asarray(ds["jackknife"].values).astype(int), "binary"),
                   ("v1(T)", np.where(np.isfinite(v1), v1, np.nan), "field")]
    shown, constant = [], []
    for title, values, kind in candidates:
        finite = values[np.isfinite(values)] if kind == "field" else values
        if finite.size and np.all(finite == finite.reshape(-1)[0]):
            constant.append(f"{title} = {finite.reshape(-1)[0]:g}")
        else:
            shown.append((title, values, kind))
    return shown, constant


def plot_basin(ds, path) -> None:
    """Basin maps of a scan (its Dataset, ``mlvjax.scan.open_scan``) over its first two
    coordinates: the fate (categorical, a legend of the classes present), the U-turns of the
    sleigh and of the trailers (discrete colour bars), jackknifes (two classes) and the final
    speed v1(T); a map that would show one value everywhere is left out and named in the
    figure's note. A 2-D grid is drawn as images, a sample as scatter plots."""
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    labels = list(ds.attrs["labels"])
    grid = "point" not in ds.dims
    names = list(ds["fate"].dims) if grid else [k for k in ds.coords if k != "point"]
    panels, constant = _basin_panels(ds)
    fig, axes = subplots(1, max(1, len(panels)), figsize=(5 * max(1, len(panels)), 4.6),
                         squeeze=False)
    for ax, (title, values, kind) in zip(axes[0], panels):
        if kind == "classes":
            kw = {"cmap": _fate_colours(labels), "norm": BoundaryNorm(np.arange(len(labels) + 1) - 0.5, len(labels))}
        elif kind == "counts":
            top = int(values.max())
            bounds = np.arange(min(0, int(values.min())), top + 2) - 0.5
            cmap = matplotlib.colormaps["viridis"].resampled(len(bounds) - 1)
            kw = {"cmap": cmap, "norm": BoundaryNorm(bounds, len(bounds) - 1)}
        elif kind == "binary":
            kw = {"cmap": ListedColormap(["0.85", "tab:red"]), "norm": BoundaryNorm([-0.5, 0.5, 1.5], 2)}
        else:
            kw = {"cmap": "magma"}
        if grid and len(names) == 2:
            x, y = (np.asarray(ds[n].values) for n in names)
            im = ax.imshow(values.T, origin="lower", aspect="auto", interpolation="nearest",
                           extent=(x[0], x[-1], y[0], y[-1]), **kw)
        else:  # a sample, or a grid of another dimension: its points over two coordinates
            coords = [np.asarray(ds[n].values) for n in names]
            if grid:
                coords = np.meshgrid(*coords, indexing="ij")
            x = coords[0].reshape(-1)
            y = coords[1].reshape(-1) if len(coords) > 1 else np.zeros_like(x)
            im = ax.scatter(x, y, c=values.reshape(-1), s=4, **kw)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1] if len(names) > 1 else "")
        ax.set_title(title)
        if kind in ("classes", "binary"):
            names_of = labels if kind == "classes" else ["no", "yes"]
            present = sorted(set(np.unique(values).tolist()))
            ax.legend(handles=[Patch(color=kw["cmap"](kw["norm"](c)), label=names_of[c]) for c in present],
                      fontsize=7, loc="upper right", framealpha=0.85)
        elif kind == "counts":
            fig.colorbar(im, ax=ax, ticks=np.arange(int(values.min()), int(values.max()) + 1))
        else:
            fig.colorbar(im, ax=ax)
    if constant:
        fig.text(0.01, 0.01, "the same at every point (not drawn): " + "; ".join(constant),
                 fontsize=8, color="0.3")
    fig.tight_layout(rect=(0, 0.04 if constant else 0, 1, 1))
    fig.savefig(path, dpi=130)


def plot_scan_histograms(ds, path) -> None:
    """Histograms of a scan's scalar outputs (finite values; failures left out); an output
    with no finite value is named instead of drawn empty."""
    keys = [("v1_final", "v1(T)"), ("rate", "rate of v1^3 / Delta"),
            ("entry_time", "entry time (b v1 / J >= threshold)"), ("omega_max", "max |omega|")]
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
        axes[-1].hist(np.asarray(ds[k].values).reshape(-1), bins=np.arange(top + 2) - 0.5,
                      histtype="step", color=PLATFORM_COLOURS[i % len(PLATFORM_COLOURS)],
                      label=k.removeprefix("u_turns_"))
    axes[-1].set_title("U-turns per platform", fontsize=9)
    axes[-1].legend(fontsize=7)
    if empty:
        fig.text(0.01, 0.01, "no finite value at any point (not drawn): " + "; ".join(empty),
                 fontsize=8, color="0.3")
    fig.tight_layout(rect=(0, 0.05 if empty else 0, 1, 1))
    fig.savefig(path, dpi=120)
