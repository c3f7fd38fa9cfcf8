"""The paper's figures, each a function that computes and writes it (``mlvjax figures``).

Every function takes an output folder, writes a PNG and an NPZ of what it plotted, and
returns the paths. ``FIGURES`` maps names to them.
"""

import json
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
from matplotlib.figure import Figure

from .. import theory
from .._io import versions
from ..model import FourierRotor, Vehicle, ZeroRotor, hinges, tangents, wheel_points
from ..model.energy_level import from_energy_level, manifold_vector_field
from ..model.presets import fig7_initial, fig7_rotor, fig7_vehicle
from ..scan import platform_names
from ..solve import REFERENCE, EnergyForm, SolveFailedWarning, SolverSettings, simulate
from ..theory import asymptotics
from .plotting import (
    PLATFORM_COLOURS,
    has_speedup_laws,
    path_colours,
    plot_scaled_speed,
    plot_wheel_paths,
    save_demo_figure,
    speedup_series,
    subplots,
    wheel_paths,
)
from .schematic import draw_schematic

KIND_STYLE = {  # marker, colour
    "stable node": ("o", "green"),
    "unstable node": ("o", "red"),
}
# the kinds of a fixed point of the flow on M_+^2 (Fig. 3), by its unstable directions there
PORTRAIT_KINDS = {0: "sink (stable node)", 1: "saddle", 2: "source (unstable node)"}
PORTRAIT_STYLE = {0: ("o", "green"), 1: ("s", "orange"), 2: ("D", "red")}
PI_TICKS = ([0, np.pi / 2, np.pi, 3 * np.pi / 2, 2 * np.pi], ["0", "π/2", "π", "3π/2", "2π"])

# Fig. 4: b = 0.5, m = 3, J = 1, c = (1, 1.5), from (vartheta, phi1, phi2) near Sigma_-^(pi,pi).
# Each panel has its own mu and initial condition: (a) the case eq_mu (mu = 0), as the paper's
# text says; (b) "different mu_1 and mu_2", which the paper does not give: ours is (0.5, 1).
FIG4_PANELS = {
    "a": ("mu = 0 (eq. (15))", (0.0, 0.0), np.array([3.143592654, 3.143902055, 3.147201199])),
    "b": (
        "mu = (0.5, 1) (not given in the paper)",
        (0.5, 1.0),
        np.array([3.141602654, 3.141604201, 3.141620697]),
    ),
}
FIG4_H = 0.5  # the energy level: it sets the time unit only (eq_vartheta has no h)
FIG4_TAU = 60.0


def fig4_vehicle(mu=(0.0, 0.0)) -> Vehicle:
    return Vehicle.from_reduced(b=0.5, m=3.0, J=1.0, mu=list(mu), c=[1.0, 1.5])


def _tex_label(state) -> str:
    """Sigma_+^(0,pi) as mathtext, for [vartheta, phi...] (multiples of pi)."""
    sign = "+" if np.cos(state[0]) > 0 else "-"
    angles = ",".join("0" if np.cos(p) > 0 else r"\pi" for p in state[1:])
    return rf"$\Sigma_{sign}^{{({angles})}}$"


def _style(kind: str):
    return KIND_STYLE.get(kind, ("s", "orange" if "(1 " in kind else "purple"))


def _plot_wrapped(ax, x, y, **kw):
    """A path on the torus [0, 2 pi)^2, broken where it wraps."""
    x, y = np.mod(x, 2 * np.pi), np.mod(y, 2 * np.pi)
    jump = (np.abs(np.diff(x)) > np.pi) | (np.abs(np.diff(y)) > np.pi)
    x, y = x.astype(float).copy(), y.astype(float).copy()
    x[1:][jump], y[1:][jump] = np.nan, np.nan
    ax.plot(x, y, **kw)


def fig3(out: Path) -> list[Path]:
    """Fig. 3: the phase portrait on M_+^2 (eqInvariant), c1 = 1, c2 = 1.5, with the fixed
    points marked by kind and the separatrices (unstable manifolds of the saddles)."""
    import jax
    import jax.numpy as jnp

    vehicle = fig4_vehicle()
    red = vehicle.reduced()
    g = np.linspace(0, 2 * np.pi, 41)
    P1, P2 = np.meshgrid(g, g, indexing="xy")
    field = jax.vmap(lambda p: manifold_vector_field(0.0, p, red))
    F = np.asarray(field(jnp.asarray(np.stack([P1.ravel(), P2.ravel()], -1)))).reshape(
        P1.shape + (2,)
    )
    seps = theory.separatrices(vehicle)
    jacobian = jax.jacfwd(lambda p: manifold_vector_field(0.0, p, red))

    fig, ax = subplots(figsize=(6.5, 6), layout="constrained")
    ax.streamplot(g, g, F[..., 0], F[..., 1], color="0.7", density=1.4, linewidth=0.6)
    for s in seps:
        _plot_wrapped(ax, s.phi[:, 0], s.phi[:, 1], color="k", lw=1.3)
    shown = set()
    pts, labels = theory.manifold_fixed_points(vehicle)
    portrait_kinds = []
    for p in pts:
        # its kind in this portrait: the unstable directions of the flow on M_+^2 there
        unstable = int(np.sum(np.linalg.eigvals(np.asarray(jacobian(jnp.asarray(p)))).real > 0))
        kind = PORTRAIT_KINDS[unstable]
        portrait_kinds.append(kind)
        # a point on the edge phi = 0 shows on the opposite edge 2 pi too
        for dx in (0, 2 * np.pi) if p[0] < 1e-9 else (0,):
            for dy in (0, 2 * np.pi) if p[1] < 1e-9 else (0,):
                marker, colour = PORTRAIT_STYLE[unstable]
                ax.plot(
                    p[0] + dx,
                    p[1] + dy,
                    marker,
                    color=colour,
                    ms=10,
                    mec="k",
                    clip_on=False,
                    zorder=3,
                    label=kind if kind not in shown else None,
                )
                shown.add(kind)
    ax.set(
        xlim=(0, 2 * np.pi),
        ylim=(0, 2 * np.pi),
        xlabel=r"$\varphi_1$",
        ylabel=r"$\varphi_2$",
        title=r"Fig. 3: phase portrait on $\mathcal{M}_+^2$, $c_1 = 1$, $c_2 = 1.5$",
    )
    ax.set_xticks(*PI_TICKS)
    ax.set_yticks(*PI_TICKS)
    ax.legend(loc="upper right", fontsize="small", framealpha=0.9)
    out.mkdir(parents=True, exist_ok=True)
    png, npz = out / "fig3_phase_portrait.png", out / "fig3_phase_portrait.npz"
    fig.savefig(png, dpi=130)
    np.savez(
        npz,
        grid=g,
        field=F,
        fixed_points=pts,
        labels=np.array(labels),
        kinds=np.array(portrait_kinds),  # in the portrait's own flow on M_+^2
        separatrices=np.stack([s.phi for s in seps]),
        separatrix_from=np.array([s.saddle for s in seps]),
        separatrix_to=np.array([str(s.target) for s in seps]),
    )
    return [png, npz]


def _turns_wheel_paths(turns, vehicle) -> np.ndarray:
    """Wheel-point paths of the trajectory the U-turn search itself solved."""
    N = vehicle.N
    y = turns.ys
    return np.asarray(wheel_points(y[:, -3], y[:, -2], y[:, -1], y[:, 2 : 2 + N], vehicle.c))


def _wheel_paths_with_turns(ax, wheels, positions) -> None:
    """The wheel-pair paths, each platform's U-turns (x) and the start (o)."""
    plot_wheel_paths(ax, wheels)
    ax.get_legend().remove()
    for i, pos in enumerate(positions):
        if len(pos):
            ax.plot(pos[:, 0], pos[:, 1], "x", color=PLATFORM_COLOURS[i % 6], ms=7, mew=1.2)
    ax.plot(*wheels[0, 0], "o", mfc="white", mec="k", ms=7, zorder=4, label="start")


def _turn_clusters(positions, wheels, at_most: int = 2) -> list[tuple[np.ndarray, float]]:
    """(centre, half width) of square views around the largest groups of U-turns, from
    the top down: points within a tenth of the path's extent of each other form one group."""
    points = [np.asarray(p) for p in positions if len(p)]
    if not points:
        return []
    pts = np.concatenate(points)
    extent = float(np.max(np.ptp(wheels.reshape(-1, 2), axis=0)))
    groups: list[list[np.ndarray]] = []
    for p in pts:
        for g in groups:
            if np.min(np.linalg.norm(np.asarray(g) - p, axis=1)) < 0.1 * extent:
                g.append(p)
                break
        else:
            groups.append([p])
    groups.sort(key=len, reverse=True)
    views = []
    for group in groups[:at_most]:
        lo, hi = np.min(group, axis=0), np.max(group, axis=0)
        views.append(((lo + hi) / 2, max(0.6 * float(np.max(hi - lo)), 0.04 * extent)))
    return sorted(views, key=lambda v: -v[0][1])  # top to bottom, as the panels stack


def fig4_runs():
    """The Fig. 4 runs, one a panel (``FIG4_PANELS``): the energy-level solve in tau
    (vartheta, phi) and, over the same physical time, the U-turn search (with its
    trajectory and kinematics)."""
    runs = {}
    taus = np.linspace(0.0, FIG4_TAU, 3001)
    for case, (_, mu, x0) in FIG4_PANELS.items():
        vehicle = fig4_vehicle(mu)
        y0 = np.concatenate([x0, [0.0, FIG4_H]])
        el = simulate(
            vehicle, ZeroRotor(), y0, FIG4_TAU, saveat=taus, form=EnergyForm(), settings=REFERENCE
        )
        t1 = float(el.t[-1])
        y0_t = np.asarray(from_energy_level(y0, vehicle.reduced()))
        turns = theory.u_turns(vehicle, ZeroRotor(), y0_t, t1, settings=REFERENCE)
        runs[case] = (vehicle, el, turns)
    return runs


def fig4_to_6(out: Path) -> list[Path]:
    """Fig. 4: the separatrix of Sigma_-^(pi,pi) in (vartheta, phi1, phi2), panel (a) mu = 0
    from the paper's initial condition (a), panel (b) mu = (0.5, 1) (ours: the paper gives
    none) from (b); Figs. 5 and 6: the wheel-pair paths of runs (a) and (b)
    (psi = x = y = 0 at t = 0), U-turns marked."""
    runs = fig4_runs()
    out.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(12, 5.5), layout="constrained")
    for k, (case, (mu_name, _, _)) in enumerate(FIG4_PANELS.items()):
        # a 3-D Axes, whose scatter and text take z: some matplotlib stubs type it as 2-D
        ax: Any = fig.add_subplot(1, 2, k + 1, projection="3d")
        _, el, _ = runs[case]
        ys = np.asarray(el.ys)[:, :3]
        ax.plot(ys[:, 0], ys[:, 1], ys[:, 2], color="tab:blue", lw=1.4)
        # fixed points the run passes (its start, and lattice points it comes near)
        near = np.round(ys / np.pi) * np.pi
        close = np.max(np.abs(ys - near), axis=-1) < 0.05
        for p in sorted({tuple(p) for p in near[close]}):
            ax.scatter(*p, s=40, color="k")
            ax.text(*p, "  " + _tex_label(p), fontsize=12)
        ax.set(
            xlabel=r"$\vartheta$",
            ylabel=r"$\varphi_1$",
            zlabel=r"$\varphi_2$",
            title=f"({case}) {mu_name}",
        )
    fig.suptitle(
        r"Fig. 4: separatrix of $\Sigma_-^{(\pi,\pi)}$, $b = 0.5$, $m = 3$, $J = 1$, "
        r"$c = (1, 1.5)$"
        "\n"
        r"angles unwrapped: a fixed point's label holds its angles mod $2\pi$"
    )
    paths = [out / "fig4_separatrix.png"]
    fig.savefig(paths[0], dpi=130)

    for fig_no, case in ((5, "a"), (6, "b")):
        vehicle, _, turns = runs[case]
        wheels = _turns_wheel_paths(turns, vehicle)
        clusters = _turn_clusters(turns.positions, wheels)
        fig = Figure(figsize=(10, 5.5), layout="constrained")
        grid = fig.add_gridspec(max(len(clusters), 1), 2, width_ratios=[1, 1])
        ax = fig.add_subplot(grid[:, 0])
        zooms = [fig.add_subplot(grid[j, 1]) for j in range(len(clusters))]
        for panel in [ax, *zooms]:
            _wheel_paths_with_turns(panel, wheels, turns.positions)
        ax.legend(loc="best", fontsize="small")
        for panel, (centre, half) in zip(zooms, clusters):  # the cusps, close up
            panel.set(
                xlim=(centre[0] - half, centre[0] + half),
                ylim=(centre[1] - half, centre[1] + half),
                xlabel="x",
                ylabel="y",
            )
            panel.set_title("close up: the cusps at the U-turns", fontsize=9)
            ax.indicate_inset_zoom(panel, edgecolor="0.4")
        n_turns = ", ".join(str(len(t)) for t in turns.times)
        ax.set_title(f"{FIG4_PANELS[case][0]}: U-turns (x) per platform: {n_turns}", fontsize=9)
        fig.suptitle(f"Fig. {fig_no}: wheel-pair paths for the trajectory of Fig. 4{case}")
        paths.append(out / f"fig{fig_no}_wheel_paths.png")
        fig.savefig(paths[-1], dpi=130)

    data = {}
    for case, (vehicle, el, turns) in runs.items():
        data[f"{case}_tau"] = np.asarray(el.ts)
        data[f"{case}_energy_level"] = np.asarray(el.ys)
        data[f"{case}_t"] = turns.ts
        data[f"{case}_wheel_points"] = _turns_wheel_paths(turns, vehicle)
        for i, t in enumerate(turns.times):
            data[f"{case}_uturn_times_{i}"] = t
            data[f"{case}_uturn_positions_{i}"] = turns.positions[i]
    paths.append(out / "fig4_6.npz")
    np.savez(paths[-1], allow_pickle=False, **data)
    return paths


def write_dataset(sol, vehicle, path: Path, rotor=None) -> None:
    """Trajectories with kinematics as a labelled zarr store (``Solution.to_xarray`` and
    the wheel-pair paths over (time, platform), platform "sleigh", "trailer1", ..; a
    batch keeps its leading dimensions); with ``rotor``, k and kdot over time too. Opens
    with ``xarray.open_zarr(path)``."""
    ds = sol.to_xarray()
    lead = ds["x"].dims  # (*batch, time)
    paths = np.asarray(wheel_paths(sol, vehicle))  # (*batch, time, platform, 2)
    ds = ds.assign_coords(
        platform=(
            "platform",
            np.array(platform_names(vehicle.N), dtype=object),
            {"long_name": "platform (sleigh, trailer1, ...)", "units": "1"},
        )
    )
    for axis, name in enumerate(("wheel_x", "wheel_y")):
        ds[name] = (
            (*lead, "platform"),
            paths[..., axis],
            {"long_name": f"{name[-1]} of the platform's wheel pair", "units": "length"},
        )
    if rotor is not None:
        t = np.asarray(ds["time"].values, dtype=float)
        ds["k"] = (
            "time",
            np.asarray(jax.vmap(rotor.k)(t)),
            {"long_name": "rotor angular momentum k", "units": "mass length^2 / time"},
        )
        ds["kdot"] = (
            "time",
            np.asarray(jax.vmap(rotor.kdot)(t)),
            {"long_name": "rotor torque dk/dt", "units": "mass length^2 / time^2"},
        )
    ds.attrs["units"] = "the paper's: any consistent set of length, mass and time"
    ds.attrs["versions"] = json.dumps(versions())
    # zarr format 2 with consolidated metadata: opens in one line, without warnings, in any
    # zarr reader (format 3 has no consolidated metadata in its specification yet)
    ds.to_zarr(path, mode="w", zarr_format=2, consolidated=True)


def trajectory_figure(
    vehicle,
    rotor,
    y0,
    saveat,
    out_dir: Path,
    stem: str,
    *,
    settings: SolverSettings = SolverSettings(),
    titles: tuple[str, str] | None = None,
    metadata: dict[str, str] | None = None,
) -> dict:
    """Solve one trajectory with kinematics over the save times ``saveat`` (from saveat[0]
    to saveat[-1]) and write <stem>.png (the Fig. 7 panels with Proposition 2's amplitudes
    where they apply, and the Fig. 9 wheel-pair paths) and <stem>.zarr (the labelled states
    and paths, ``write_dataset``); returns the headline numbers. titles: the two panels' titles (default: the run
    described: N, the rotor, v1(0), the time span). A failed solve (``summary["failed"]``, its
    diffrax result name) writes what it reached: the saves up to the failure (the rest are
    inf in the dataset, and the figure shows the reached part). metadata: text entries of
    the PNG (``save_demo_figure``)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    saveat = np.asarray(saveat, dtype=float)
    t0, t1 = float(saveat[0]), float(saveat[-1])
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolveFailedWarning)  # reported in the summary
        sol = simulate(
            vehicle, rotor, y0, t1, t0=t0, saveat=saveat, settings=settings, kinematics=True
        )
    elapsed = time.perf_counter() - start
    reached = np.flatnonzero(np.all(np.isfinite(np.asarray(sol.ys)), axis=-1))
    shown = sol.select_saves(reached)
    series = speedup_series(shown, vehicle, rotor, v1_0=np.asarray(sol.v1)[0])
    paths = wheel_paths(shown, vehicle)
    write_dataset(sol, vehicle, out_dir / f"{stem}.zarr")
    files = [f"{stem}.zarr"]
    if titles is None:
        y = np.asarray(y0, dtype=float)
        run = f"N = {vehicle.N}, {describe_rotor(rotor)}, v1(0) = {y[0]:g}, t in [{t0:g}, {t1:g}]"
        titles = (
            run + ("; red: Proposition 2" if "env_omega" in series else ""),
            f"wheel-pair paths ({path_colours(vehicle.N)})",
        )
    failed = sol.failures()
    t_reached = float(np.asarray(sol.ts)[reached[-1]]) if len(reached) else t0
    if failed:  # never titled as if it reached t1
        note = f"; FAILED ({next(iter(failed))}): saves up to t = {t_reached:g}"
        titles = (titles[0] + note, titles[1])
    if len(series["t"]) >= 2:
        window = (
            np.asarray(hinges(shown.x, shown.y, shown.psi, shown.phi, vehicle.c)),
            np.asarray(tangents(shown.psi, shown.phi))[:, 0],
        )
        save_demo_figure(
            out_dir / f"{stem}.png", series, paths, titles, window=window, metadata=metadata
        )
        files.append(f"{stem}.png")
    red = vehicle.reduced()
    summary: dict[str, Any] = {
        "t1": t1,
        "failed": next(iter(failed), None),
        "t_reached": t_reached,
        "v1_final": _finite_or_none(sol.v1[-1]),
        "v1_scaled_final": _finite_or_none(series["v1_scaled"][-1]) if not failed else None,
        "Delta": float(asymptotics.Delta(red, rotor)) if has_speedup_laws(red, rotor) else None,
        "num_steps": int(sol.num_steps),
        "solve_seconds": elapsed,
        "files": files,
    }
    if summary["Delta"]:
        summary["Delta_cbrt"] = summary["Delta"] ** (1 / 3)
    return summary


FIG7_9_TITLES = ("Fig. 7: speedup, k = sin t; red: Proposition 2", "Fig. 9: wheel-pair paths")


def describe_rotor(rotor) -> str:
    """A short name of a rotor for titles: "k = 0", "k = sin t", "k: Fourier (3 harmonics,
    P = 6.28)", ..."""
    if isinstance(rotor, ZeroRotor):
        return "k = 0"
    if isinstance(rotor, FourierRotor) and rotor.batch_shape == ():
        cos, sin = np.asarray(rotor.cos), np.asarray(rotor.sin)
        if len(sin) == 1 and cos[0] == 0 and float(rotor.period) == 2 * np.pi:
            return "k = sin t" if sin[0] == 1 else f"k = {sin[0]:g} sin t"
        return f"k: Fourier, {len(sin)} harmonics, P = {float(rotor.period):.3g}"
    period = getattr(rotor, "period", None)
    return f"k: {type(rotor).__name__}" + (
        f", P = {float(period):.3g}" if period is not None and np.ndim(period) == 0 else ""
    )


def _finite_or_none(x) -> float | None:
    """A JSON-safe number: None for inf or NaN (which JSON cannot hold)."""
    x = float(x)
    return x if np.isfinite(x) else None


FIG8_T1 = 1e5  # "large times" for Fig. 8
FIG8_WINDOW = 30.0


def fig7_9(out: Path) -> list[Path]:
    """Figs. 7 and 9: the speedup with k = sin t for the Fig. 7 vehicle to t = 2000; Fig. 8:
    phi_1 over the last 30 time units of a run to t = 1e5, with the amplitude of ap_phi; the
    same run gives the long view of Fig. 7 (t^(-1/3) v1 from t = 1 to 1e5 against both
    forms of the law, fig7_long_run.png) and the fitted exponent and prefactor of
    v1 ~ A t^gamma over [1e4, 1e5] (written to fig8_phi1_late.json)."""
    vehicle, rotor = fig7_vehicle(), fig7_rotor()
    summary = trajectory_figure(
        vehicle,
        rotor,
        fig7_initial(),
        np.linspace(0.0, 2000.0, 20001),
        out,
        "fig7_9",
        titles=FIG7_9_TITLES,
    )  # the Fig. 7 setup to 2000
    (out / "fig7_9.json").write_text(json.dumps(summary, indent=2))
    dataset, png = (out / f for f in summary["files"])

    late = np.linspace(FIG8_T1 - FIG8_WINDOW, FIG8_T1, 3001)
    log = np.geomspace(1.0, FIG8_T1 - FIG8_WINDOW, 1000, endpoint=False)
    sol_all = simulate(
        vehicle,
        rotor,
        fig7_initial(),
        FIG8_T1,
        saveat=np.concatenate([log, late]),
        settings=SolverSettings(max_steps=10**7),
    )
    sol_all.raise_if_failed()
    fit = asymptotics.fit_power_law(sol_all.ts, sol_all.v1, FIG8_T1 / 10)
    rate = asymptotics.cube_growth_rate(sol_all.ts, sol_all.v1, FIG8_T1 / 10)
    D = float(asymptotics.Delta(vehicle, rotor))
    numbers = {
        "t_window": [FIG8_T1 / 10, FIG8_T1],
        "exponent": float(fit["exponent"]),
        "exponent_err": float(fit["exponent_err"]),
        "prefactor": float(fit["prefactor"]),
        "prefactor_err": float(fit["prefactor_err"]),
        "Delta": D,
        "Delta_cbrt": D ** (1 / 3),
        "rate_of_v1_cubed_over_Delta": float(rate) / D,
        # over the last 40 log-spaced saves, t in [6.3e4, 1e5] (the dense window resolves the
        # rotor's ripple)
        "local_exponent_end": float(
            np.mean(
                asymptotics.local_exponent(
                    sol_all.ts[len(log) - 40 : len(log)], sol_all.v1[len(log) - 40 : len(log)]
                )
            )
        ),
    }
    sol8 = sol_all.select_saves(slice(len(log), None))
    s8 = speedup_series(sol8, vehicle, rotor, v1_0=fig7_initial()[0])
    law = np.asarray(asymptotics.phi_law(late, vehicle.reduced(), rotor, v1_0=fig7_initial()[0]))
    fig, ax = subplots(figsize=(9, 4), layout="constrained")
    ax.plot(late, s8["phi"][:, 0], "k", lw=1, label=r"$\varphi_1(t)$")
    ax.plot(late, law[:, 0], "r--", lw=1, label="eq. (33) with $\\dot k(t)$, effective time")
    ax.plot(late, s8["env_phi"][:, 0], "r", late, -s8["env_phi"][:, 0], "r", lw=1)
    ax.set(xlabel="t", ylabel=r"$\varphi_1$")
    fig.suptitle(f"Fig. 8: $\\varphi_1$ at large times (t near {FIG8_T1:.0f})")
    ax.ticklabel_format(useOffset=False, style="plain")  # t itself on the axis, no "+1e5"
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize="small", ncols=2, frameon=False)
    png8, npz8 = out / "fig8_phi1_late.png", out / "fig8_phi1_late.npz"
    fig.savefig(png8, dpi=130)
    np.savez(npz8, t=late, phi=s8["phi"], law=law, envelope=s8["env_phi"])
    json8 = out / "fig8_phi1_late.json"
    json8.write_text(json.dumps(numbers, indent=2))
    long_run = _long_run_figure(
        sol_all.select_saves(slice(0, len(log))), vehicle, rotor, numbers, out / "fig7_long_run.png"
    )
    return [png, dataset, out / "fig7_9.json", png8, npz8, json8, long_run]


def _long_run_figure(sol, vehicle, rotor, numbers: dict, png: Path) -> Path:
    """t^(-1/3) v1 over log-spaced saves to t = 1e5: the approach to Delta^(1/3)."""
    s = speedup_series(sol, vehicle, rotor, v1_0=fig7_initial()[0])
    fig, ax = subplots(figsize=(8, 4.6), layout="constrained")
    plot_scaled_speed(ax, s, log_t=True)
    late = s["v1_scaled"][len(s["t"]) // 2 :]  # the approach, past the start's t^(-1/3)
    ax.set_ylim(0, max(3 * numbers["Delta_cbrt"], 1.1 * float(np.max(late))))
    fig.suptitle(
        rf"Fig. 7 continued to t = {FIG8_T1:.0f}: $t^{{-1/3}} v_1$ = {s['v1_scaled'][-1]:.3f} at "
        rf"the end, $\Delta^{{1/3}}$ = {numbers['Delta_cbrt']:.3f}"
        "\n"
        rf"fit $v_1 \sim A t^\gamma$ on [1e4, 1e5]: $\gamma$ = {numbers['exponent']:.4f}, "
        rf"A = {numbers['prefactor']:.3f}"
    )
    fig.savefig(png, dpi=130)
    return png


def fig1(out: Path) -> list[Path]:
    """Fig. 1: the mechanism with its parameters (``schematic.draw_schematic``)."""
    return [draw_schematic(out / "fig1_schematic.png")]


FIGURES = {"fig1": fig1, "fig3": fig3, "fig4-6": fig4_to_6, "fig7-9": fig7_9}
