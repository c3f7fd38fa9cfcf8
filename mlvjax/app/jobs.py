"""The jobs the command line runs, each writing a folder, all through one runner.

``run_job(job, out)`` creates the folder, runs the job, and writes beside its files the
resolved configuration (``config.toml``, where the job has one) and its summary (the job's
numbers, the files it wrote, the package versions and the wall time) as JSON. A job is an
object with ``summary_name`` and ``run(out) -> dict``: ``SimulateJob``, ``AnimateJob``, ``FiguresJob``,
``OptimizeJob``, ``BasinJob``.
"""

import dataclasses
import json
import logging
import time
from pathlib import Path

import numpy as np

from .._io import describe, fingerprint, versions
from .._version import __version__
from ..design import (
    bang_bang_rotor,
    family_optimum,
    limit_usage,
    optimize_design,
    optimum_mean_kdot_sq,
    steer_report,
)
from ..scan import ZARR, chunk_seconds, fate_counts, local_client, open_scan, scan
from .animation import animate
from .config import OptimizeConfig, RunConfig, ScanConfig, SteerObjectiveSection, to_toml
from .figures import FIGURES, _finite_or_none, describe_rotor, trajectory_figure, write_dataset
from .plotting import plot_basin, plot_rotor_designs, plot_scan_histograms, plot_steering


def run_job(job, out) -> dict:
    """Run ``job`` into the folder ``out`` (created); return its summary, also written to
    ``out / job.summary_name`` with the versions and wall time; the job's configuration,
    resolved, goes to ``out / "config.toml"`` once the job has accepted the folder. A job
    that refuses its input or its folder (a ValueError) leaves the folder as it was: a
    folder this call created is removed again, and a config.toml there is not replaced."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    config = getattr(job, "config", None)
    start = time.perf_counter()
    try:
        summary = job.run(out)
    except ValueError:
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
    except BaseException:  # interrupted after acceptance: say what the partial output is
        if config is not None:
            (out / "config.toml").write_text(to_toml(config))
        raise
    if config is not None:
        (out / "config.toml").write_text(to_toml(config))
    # every file the job wrote: its own, the resolved config, this summary
    written = [*summary.get("files", []), *(["config.toml"] if config is not None else [])]
    summary = {
        **summary,
        "files": list(dict.fromkeys([*written, job.summary_name])),
        "wall_seconds": time.perf_counter() - start,
        "versions": versions(),
    }
    (out / job.summary_name).write_text(json.dumps(summary, indent=1))
    return summary


@dataclasses.dataclass
class SimulateJob:
    """One trajectory with kinematics (``mlvjax simulate``, ``mlvjax demo``): the Fig. 7
    panels and the wheel-pair paths as <stem>.png (its "Description" text entry holds the
    resolved configuration, as config.toml does), the labelled states as <stem>.zarr."""

    config: RunConfig
    stem: str = "simulate"
    titles: tuple[str, str] | None = None  # default: the run described

    @property
    def summary_name(self) -> str:
        return f"{self.stem}.json"

    def run(self, out: Path) -> dict:
        cfg = self.config
        vehicle = cfg.vehicle.build()
        return trajectory_figure(
            vehicle,
            cfg.rotor.build(),
            cfg.build_initial(vehicle.N),
            cfg.solve.saveat(),
            out,
            self.stem,
            settings=cfg.solve.settings(),
            titles=self.titles,
            metadata={"Description": to_toml(cfg)},
        )


@dataclasses.dataclass
class AnimateJob:
    """The vehicle moving (``mlvjax animate``): <stem>.gif (or .mp4), one frame per save of
    the configuration's [solve] grid (t0 = 0 to t1, n_save frames)."""

    config: RunConfig
    fps: int = 20
    fmt: str = "gif"
    stem: str = "animate"

    @property
    def summary_name(self) -> str:
        return f"{self.stem}.json"

    def run(self, out: Path) -> dict:
        cfg = self.config
        if cfg.solve.t0 != 0.0:
            raise ValueError(f"[solve] t0 = {cfg.solve.t0}: an animation starts at t0 = 0")
        vehicle, rotor = cfg.vehicle.build(), cfg.rotor.build()
        return animate(
            vehicle,
            rotor,
            cfg.build_initial(vehicle.N),
            cfg.solve.t1,
            out / f"{self.stem}.{self.fmt}",
            duration=cfg.solve.n_save / self.fps,
            fps=self.fps,
            fmt=self.fmt,
            settings=cfg.solve.settings(),
            title=f"N = {vehicle.N}, {describe_rotor(rotor)}",
        )


@dataclasses.dataclass
class FiguresJob:
    """The paper's figures (``mlvjax figures``), by name (``FIGURES``; None: all)."""

    names: list[str] | None = None
    summary_name: str = "figures.json"
    report: bool = True

    def __post_init__(self):
        self.names = list(FIGURES) if self.names is None else list(self.names)
        unknown = sorted(set(self.names) - set(FIGURES))
        if unknown:
            raise ValueError(f"--only: unknown figures {unknown}; known: {list(FIGURES)}")

    def run(self, out: Path) -> dict:
        files, seconds = {}, {}
        assert self.names is not None  # filled in by __post_init__
        for name in self.names:
            start = time.perf_counter()
            files[name] = [str(Path(p).relative_to(out)) for p in FIGURES[name](out)]
            seconds[name] = time.perf_counter() - start
            if self.report:
                print(
                    f"{name}: {', '.join(str(out / p) for p in files[name])} ({seconds[name]:.1f} s)"
                )
        return {
            "figures": files,
            "seconds": seconds,
            "files": [f for fs in files.values() for f in fs],
        }


@dataclasses.dataclass
class OptimizeJob:
    """The rotor waveform under motor limits (``mlvjax optimize``). For the speedup:
    waveform.json (raw parameters, rotor, <kdot^2> against the family's optimum, use of the
    limits), history.csv and optimize.png. For a steering objective: waveform.json (the
    miss per initial state, the distance travelled, whether the goal is reached within the
    tolerance), history.csv, steer.png (the path with the target or waypoints, k(t) and
    kdot(t) against the limits, the history) and steer.zarr (the path, k and kdot,
    labelled). A checkpoint (checkpoint.npz) makes a rerun of the same configuration
    continue where an interrupted one stopped; ``fresh`` removes it first."""

    config: OptimizeConfig
    progress: bool = True
    fresh: bool = False
    summary_name: str = "waveform.json"

    def identity(self, y0) -> str:
        """The problem its checkpoint belongs to: the configuration without the stopping
        rules (steps, patience, tol), the initial states and the package version. A rerun
        with a larger ``--steps`` continues the run; a cosine schedule then follows the new
        budget from the step reached (the rate rises again), so an extended run is not the
        run a fresh start with that budget makes (``--fresh``)."""
        problem = self.config.model_dump()
        problem["optimizer"] = {
            k: v for k, v in problem["optimizer"].items() if k not in ("steps", "patience", "tol")
        }
        return fingerprint(problem, y0, __version__)

    def run(self, out: Path) -> dict:
        cfg = self.config
        vehicle, waveform = cfg.vehicle.build(), cfg.build_waveform()
        y0 = cfg.initial.build(vehicle.N, batch=True)
        checkpoint = out / "checkpoint.npz"
        if self.fresh:
            checkpoint.unlink(missing_ok=True)
        raw0 = waveform.sinusoid(cfg.waveform.start_harmonic)
        opt = cfg.optimizer
        result = optimize_design(
            lambda raw: (vehicle, waveform.rotor(raw)),
            raw0,
            y0,
            cfg.objective.T,
            objective=cfg.objective.build(),
            optimizer=opt.build(),
            steps=opt.steps,
            patience=opt.patience,
            tol=opt.tol,
            checkpoint=checkpoint,
            fingerprint=self.identity(y0),
            progress=self.progress,
        )
        np.savetxt(
            out / "history.csv",
            np.column_stack([result.history, result.grad_norm]),
            delimiter=",",
            header="objective,grad_norm",
            comments="",
        )
        summary = {
            "family": cfg.waveform.family,
            "stopped": result.stopped,
            "message": result.message,
            "steps": result.steps,
            "resumed_from": result.resumed_from,
            "objective_start": float(result.history[0]) if result.steps else None,
            "objective_best": result.value if result.steps else None,
            "raw": np.asarray(result.params).tolist(),
            "rotor": describe(result.rotor),
            "mean_kdot_sq": float(result.rotor.mean_kdot_sq()),
            "limit_usage": limit_usage(result.rotor, waveform.limits),
        }
        files = ["waveform.json", "history.csv", "config.toml"]
        if cfg.steering:
            return {**summary, **self._steering(vehicle, waveform, y0, result, out, files)}
        rotor = result.rotor
        closed = optimum_mean_kdot_sq(waveform)
        optimum = closed if closed is not None else family_optimum(waveform)[0]
        kd2 = summary["mean_kdot_sq"]
        if result.steps:  # a solve that fails at the start leaves no history to draw
            plot_rotor_designs(
                [
                    {
                        "title": f"{cfg.waveform.family}: <kdot^2> = {kd2:.4g}",
                        "rotor": rotor,
                        "history": result.history,
                        "start": waveform.rotor(raw0),
                        "reference": bang_bang_rotor(waveform.period, waveform.limits),
                    }
                ],
                out / "optimize.png",
            )
            files.append("optimize.png")
        return {
            **summary,
            "family_optimum_mean_kdot_sq": optimum,
            "kdot_sq_over_optimum": kd2 / optimum,
            "files": files,
        }

    def _steering(self, vehicle, waveform, y0, result, out: Path, files: list) -> dict:
        """The best waveform re-solved on dense saves: the miss, the figure, the dataset."""
        objective = self.config.objective
        assert isinstance(objective, SteerObjectiveSection)  # cfg.steering
        measure = objective.measure()
        report = steer_report(
            measure,
            vehicle,
            result.rotor,
            y0,
            objective.T,
            tolerance=objective.tolerance,
            settings=objective.settings(),
        )
        unit = "rad" if objective.kind == "heading" else "length"
        if result.steps:
            plot_steering(
                report,
                result.rotor,
                waveform.limits,
                result.history,
                out / "steer.png",
                target=objective.target,
                points=objective.points,
                title=f"{objective.kind}: miss {np.max(report.miss):.3g} ({unit})",
            )
            files.append("steer.png")
        path = out / "steer.zarr"
        write_dataset(report.path, vehicle, path, rotor=result.rotor)
        files.append("steer.zarr")
        return {
            "goal": objective.kind,
            "miss": _finite_list(report.miss),
            "miss_unit": unit,
            "tolerance": _finite_list(report.tolerance),
            "reached": np.atleast_1d(report.reached).tolist(),
            "path_length": _finite_list(report.path_length),
            "solve_steps": np.atleast_1d(report.num_steps).tolist(),
            "files": files,
        }


def _finite_list(a) -> list:
    """Per-trajectory numbers for JSON: None where not finite (a failed solve)."""
    return [_finite_or_none(x) for x in np.atleast_1d(a)]


@dataclasses.dataclass
class BasinJob:
    """A basin scan (``mlvjax basin``) into its store ``out`` (``out/scan.zarr``, opened by
    ``mlvjax.scan.open_scan(out)``), then its maps (basin.png, histograms.png) once every
    chunk is there; ``maps_only`` draws the maps of a finished scan. ``workers``: run the
    chunks on a Dask LocalCluster of that many processes; ``scheduler``: on the Dask
    cluster at that address (None, None: in this process)."""

    config: ScanConfig
    workers: int | None = None
    scheduler: str | None = None
    maps_only: bool = False
    progress: bool = True
    summary_name: str = "summary.json"

    def run(self, out: Path) -> dict:
        if self.maps_only:
            ds = open_scan(out)
        elif self.workers is None and self.scheduler is None:
            ds = self._scan(out, None)
        else:
            with self._client() as client:
                ds = self._scan(out, client)
        n_points = int(np.prod([ds.sizes[d] for d in ds["fate"].dims]))
        done = int((np.asarray(ds["point_index"].values) >= 0).sum())
        summary = {
            "points": done,
            "of": n_points,
            "complete": bool(ds.attrs["complete"]),
            "chunks_to_go": ds.attrs["chunks_total"] - ds.attrs["chunks_done"],
        }
        if not ds.attrs["complete"]:
            return {**summary, "files": [ZARR]}
        plot_basin(ds, out / "basin.png")
        plot_scan_histograms(ds, out / "histograms.png")
        return {
            **summary,
            "fates": fate_counts(ds),
            "failed": int((np.asarray(ds["result"].values) != 0).sum()),
            "solve_seconds": float(np.nansum(chunk_seconds(out))),
            "files": [ZARR, "basin.png", "histograms.png"],
        }

    def _scan(self, out: Path, client):
        cfg = self.config
        vehicle = cfg.vehicle.build()
        return scan(
            vehicle,
            cfg.rotor.build(),
            cfg.build_initial(vehicle.N),
            cfg.scan.T,
            cfg.scan.sample(),
            out,
            classifier=cfg.classify.build(),
            tangents=cfg.tangents.build(),
            points_per_chunk=cfg.scan.points_per_chunk,
            client=client,
            progress=self.progress,
            settings=cfg.scan.settings(),
        )

    def _client(self):
        # the command line reports a lost cluster or a failed chunk in one line of its own:
        # distributed's logged tracebacks would come before it
        logging.getLogger("distributed").setLevel(logging.CRITICAL)
        if self.scheduler is not None:
            from distributed import Client

            return Client(self.scheduler)
        return local_client(self.workers)
