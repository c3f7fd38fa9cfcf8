"""The ``mlvjax`` command line.

mlvjax demo [--out DIR]                   Fig. 7 setup to t = 2000: figure and numbers
mlvjax simulate [--config FILE.toml] ...  one trajectory to a labelled .zarr and a figure
mlvjax animate [--config FILE.toml] ...   the vehicle moving, as a GIF (or MP4)
mlvjax figures [--only NAME ...]          the paper's figures built so far
mlvjax optimize [--config FILE.toml]      rotor waveform under motor limits: speed or steering
mlvjax basin [--config FILE.toml]         basin-of-attraction scan (resumable, multi-process)

Exit codes: 0 done; 1 a solve failed (what it reached is written); 2 a bad config, flag,
file or input (nothing run); 3 the Dask cluster went away; 4 no space left mid-run; 130
interrupted (Ctrl-C). From 3 on, the finished work is kept and a rerun continues.
"""

import argparse
import errno
import math
import sys
from pathlib import Path

from .._version import __version__

# The parser imports nothing heavy: JAX, matplotlib and the jobs are imported when a command
# runs, so --help answers at once. FIGURE_NAMES are mlvjax.app.figures.FIGURES' (tested).
FIGURE_NAMES = ("fig1", "fig3", "fig4-6", "fig7-9")


def _print_trajectory(s: dict, out_dir: Path) -> int:
    """Report a trajectory job; exit code 1 when its solve failed (what it reached is
    written)."""
    if s["failed"]:
        print(
            f"mlvjax: error: the solve failed ({s['failed']}) after {s['num_steps']} steps, "
            f"past its last save reached, at t = {s['t_reached']:.6g} (t1 = {s['t1']:.6g}); "
            f"the saves it reached are in {out_dir / s['files'][0]}"
            + (
                "; allow more steps ([solve] max_steps, or --max-steps for simulate)"
                if s["failed"] == "max_steps_reached"
                else ""
            ),
            file=sys.stderr,
        )
        return EXIT_SOLVE_FAILED
    print(
        f"v1(t1) = {s['v1_final']:.6g}, t1^(-1/3) v1(t1) = {s['v1_scaled_final']:.6g}"
        + (
            f" (Proposition 2 limit Delta^(1/3) = {s['Delta_cbrt']:.6g})"
            if s.get("Delta_cbrt")
            else ""
        )
    )
    print(f"{s['num_steps']} solver steps; {s['wall_seconds']:.1f} s in all (compile included)")
    print(f"wrote {', '.join(str(out_dir / f) for f in s['files'])}")
    return 0


def demo_job(args):
    """The job ``mlvjax demo`` runs: the paper's Fig. 7 setup over the flags' time span."""
    from . import config, jobs
    from .figures import FIG7_9_TITLES

    cfg = config.parse(config.RunConfig, {"solve": {"t1": args.t1, "n_save": args.n_save}}, "demo")
    return jobs.SimulateJob(cfg, stem="fig7", titles=FIG7_9_TITLES)


def cmd_demo(args) -> int:
    from . import jobs

    out = Path(args.out)
    return _print_trajectory(jobs.run_job(demo_job(args), out), out)


def cmd_simulate(args) -> int:
    from . import config, jobs

    data = (
        config.load(config.RunConfig, args.config).model_dump(exclude_unset=True)
        if args.config
        else {}
    )
    flags = {
        k: getattr(args, k)
        for k in ("t1", "n_save", "rtol", "atol", "solver", "max_steps")
        if getattr(args, k) is not None
    }
    if flags:
        data["solve"] = {**data.get("solve", {}), **flags}
    cfg = config.parse(config.RunConfig, data, args.config or "simulate")
    out = Path(args.out)
    return _print_trajectory(jobs.run_job(jobs.SimulateJob(cfg), out), out)


ANIMATE_T1 = 60.0  # the default time span of a clip: about ten periods of k = sin t


def cmd_animate(args) -> int:
    from . import config, jobs
    from .animation import check_clip

    check_clip(args.duration, args.fps, args.format)  # a bad flag: one line, nothing solved
    data = (
        config.load(config.RunConfig, args.config).model_dump(exclude_unset=True)
        if args.config
        else {}
    )
    solve = data.get("solve", {})
    t1 = args.t1 if args.t1 is not None else solve.get("t1", ANIMATE_T1)
    data["solve"] = {**solve, "t1": t1, "n_save": max(2, round(args.duration * args.fps))}
    cfg = config.parse(config.RunConfig, data, args.config or "animate")
    out = Path(args.out)
    s = jobs.run_job(jobs.AnimateJob(cfg, fps=args.fps, fmt=args.format), out)
    if s["failed"]:
        print(
            f"mlvjax: error: the solve failed ({s['failed']}) at t = {s['t1']:.6g}; the clip "
            f"shows the part reached",
            file=sys.stderr,
        )
    print(
        f"{s['frames']} frames, t in [0, {s['t1']:.6g}], in {s['wall_seconds']:.1f} s: wrote "
        f"{', '.join(str(out / f) for f in s['files'])}"
    )
    return EXIT_SOLVE_FAILED if s["failed"] else 0


def cmd_figures(args) -> int:
    from . import jobs

    jobs.run_job(jobs.FiguresJob(args.only), Path(args.out))
    return 0


def cmd_optimize(args) -> int:
    from . import config, jobs

    data = (
        config.load(config.OptimizeConfig, args.config).model_dump(exclude_unset=True)
        if args.config
        else {}
    )
    if args.steps is not None:
        data["optimizer"] = {**data.get("optimizer", {}), "steps": args.steps}
    cfg = config.parse(config.OptimizeConfig, data, args.config or "optimize")
    out = Path(args.out)
    s = jobs.run_job(jobs.OptimizeJob(cfg, progress=not args.quiet, fresh=args.fresh), out)
    if s["stopped"] == "solve_failed" and not s["steps"]:
        print(
            f"mlvjax: error: {s['message']}; nothing to optimise from (wrote "
            f"{out / 'waveform.json'})",
            file=sys.stderr,
        )
        return EXIT_SOLVE_FAILED
    if not s["steps"]:  # interrupted before its first step ended
        print(f"{s['stopped']} before the first step; wrote {out / 'waveform.json'}")
        return EXIT_INTERRUPTED
    if "miss" in s:  # a steering objective (None: a failed solve)
        reached = sum(s["reached"])
        worst = max((m if m is not None else math.inf) for m in s["miss"])
        tol = min((t for t in s["tolerance"] if t is not None), default=math.nan)
        path = min((p for p in s["path_length"] if p is not None), default=math.nan)
        outcome = f"miss {worst:.3g} {s['miss_unit']} (tolerance {tol:.3g}, path {path:.4g}): " + (
            "reached"
            if reached == len(s["reached"])
            else f"NOT reached from {len(s['reached']) - reached} of {len(s['reached'])} states"
        )
    else:
        outcome = (
            f"<kdot^2> = {s['mean_kdot_sq']:.6g} = {s['kdot_sq_over_optimum']:.4f} of the "
            "family's optimum"
        )
    print(
        f"{s['stopped']} after {s['steps']} steps"
        + (f" (resumed from {s['resumed_from']})" if s["resumed_from"] else "")
        + f": objective {s['objective_start']:.6g} -> {s['objective_best']:.6g}; {outcome}"
    )
    if s["message"]:
        print(s["message"])
    print(f"wrote {', '.join(str(out / f) for f in s['files'])}")
    if s["stopped"] == "interrupted":  # Ctrl-C: the steps so far are kept, a rerun continues
        return EXIT_INTERRUPTED
    return 0 if s["stopped"] != "solve_failed" else EXIT_SOLVE_FAILED


def cmd_basin(args) -> int:
    from . import config, jobs

    cfg = (
        config.load(config.ScanConfig, args.config)
        if args.config
        else config.parse(config.ScanConfig, {})
    )
    out = Path(args.out)
    if args.workers is not None and args.scheduler is not None:
        raise ValueError(
            "--workers and --scheduler: give one (a local cluster, or the address of a running one)"
        )
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    s = jobs.run_job(
        jobs.BasinJob(
            cfg,
            workers=args.workers,
            scheduler=args.scheduler,
            maps_only=args.maps_only,
            progress=not args.quiet,
        ),
        out,
    )
    print(f"{s['points']} of {s['of']} points in {out} ({s['wall_seconds']:.1f} s this run)")
    if not s["complete"]:
        print(
            f"incomplete: {s['chunks_to_go']} chunks to go (rerun to continue); maps are "
            "drawn when all chunks are there"
        )
        return 0
    print(f"fates: {s['fates']}; failed solves: {s['failed']}")
    print(f"wrote {', '.join(str(out / f) for f in s['files'])}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mlvjax", description="Multilink nonholonomic vehicle simulator"
    )
    p.add_argument("--version", action="version", version=f"mlvjax {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="the paper's Fig. 7 setup to t = 2000: figure + numbers")
    d.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    d.add_argument("--t1", type=float, default=2000.0, help="final time (default 2000)")
    d.add_argument(
        "--n-save", type=int, default=20001, help="saved times, evenly spaced (default 20001)"
    )
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="simulate one trajectory from a TOML config or flags")
    s.add_argument("--config", help="TOML file (see mlvjax.app.config); default: Fig. 7 setup")
    s.add_argument("--out", default="out/simulate", help="output folder (default: out/simulate)")
    s.add_argument("--t1", type=float, help="final time (overrides [solve] t1; default 2000)")
    s.add_argument(
        "--n-save", type=int, help="saved times, evenly spaced in [t0, t1] (default 20001)"
    )
    s.add_argument("--rtol", type=float, help="relative tolerance (default 1e-8)")
    s.add_argument("--atol", type=float, help="absolute tolerance (default 1e-10)")
    s.add_argument("--solver", help="diffrax solver class name, e.g. Tsit5, Dopri5, Dopri8")
    s.add_argument("--max-steps", type=int, help="solver steps allowed (default 1000000)")
    s.set_defaults(func=cmd_simulate)

    a = sub.add_parser("animate", help="the vehicle moving: a GIF (or MP4) of one run")
    a.add_argument(
        "--config",
        help="TOML file as for simulate (its [solve] t1 and tolerances "
        "are used; n_save is set by the clip); default: the Fig. 7 setup",
    )
    a.add_argument("--out", default="out/animate", help="output folder (default: out/animate)")
    a.add_argument(
        "--t1", type=float, help=f"final time (default: the config's, else {ANIMATE_T1:g})"
    )
    a.add_argument("--duration", type=float, default=20.0, help="seconds of clip (default 20)")
    a.add_argument("--fps", type=int, default=20, help="frames a second (default 20)")
    a.add_argument(
        "--format",
        default="gif",
        help="gif (Pillow) or mp4 (needs imageio-ffmpeg)",
    )
    a.set_defaults(func=cmd_animate)

    f = sub.add_parser("figures", help="make the paper's figures built so far")
    f.add_argument("--out", default="out/figures", help="output folder (default: out/figures)")
    f.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        help=f"some of: {' '.join(FIGURE_NAMES)} (default: all)",
    )
    f.set_defaults(func=cmd_figures)

    o = sub.add_parser("optimize", help="optimise the rotor waveform under motor limits")
    o.add_argument(
        "--config",
        help="TOML file (see mlvjax.app.config.OptimizeConfig); default: "
        "Fig. 7 vehicle from v1 = 300, 16-node piecewise-linear k, tau_max = 1",
    )
    o.add_argument("--out", default="out/optimize", help="output folder (default: out/optimize)")
    o.add_argument("--steps", type=int, help="optimiser steps (overrides the config)")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    o.add_argument(
        "--fresh",
        action="store_true",
        help="ignore (delete) the checkpoint in --out instead of resuming from it",
    )
    o.set_defaults(func=cmd_optimize)

    b = sub.add_parser("basin", help="basin-of-attraction scan: classify many trajectories")
    b.add_argument(
        "--config",
        help="TOML file (see mlvjax.app.config.ScanConfig); default: "
        "Fig. 7 setup over (v1(0), omega(0)) on a 64 x 64 grid to T = 100",
    )
    b.add_argument("--out", default="out/basin", help="the scan's store (default: out/basin)")
    b.add_argument(
        "--workers",
        type=int,
        help="run the chunks on a Dask LocalCluster of this "
        "many worker processes (the cores shared among them)",
    )
    b.add_argument(
        "--scheduler",
        help="run the chunks on the Dask cluster at this address "
        "(e.g. tcp://host:8786; see docs/scans.md for SLURM and GPU clusters)",
    )
    b.add_argument("--maps-only", action="store_true", help="only draw the maps of a finished scan")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=cmd_basin)
    return p


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache, so a second run skips most compilation
    (folder: $MLVJAX_CACHE_DIR, default ~/.cache/mlvjax/jax; MLVJAX_CACHE_DIR="" turns it off)."""
    import os

    import jax

    folder = os.environ.get("MLVJAX_CACHE_DIR", str(Path.home() / ".cache" / "mlvjax" / "jax"))
    if folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


EXIT_SOLVE_FAILED = 1  # a solve failed: what it reached is written, the failure recorded
EXIT_USER_ERROR = 2  # a bad config, flag, file or input: one line on stderr, nothing run
EXIT_CLUSTER_LOST = 3  # the Dask cluster went away: the chunks written are kept
EXIT_WRITE_FAILED = 4  # no space left (or another failed write) mid-run: finished work kept
EXIT_INTERRUPTED = 130  # Ctrl-C: finished work (checkpoints, chunks) is kept


def main(argv=None) -> int:
    """Run a command; returns its exit code (0 success, or one of the EXIT_ codes)."""
    args = build_parser().parse_args(argv)
    from ..scan import ChunkWriteFailed, ClusterLost

    _enable_compilation_cache()
    try:
        return args.func(args)
    except ValueError as e:  # bad input: a clear message naming the key, file or limit
        return _error(str(e), EXIT_USER_ERROR)
    except ClusterLost as e:
        return _error(str(e), EXIT_CLUSTER_LOST)
    except OSError as e:  # a file or folder that cannot be read or written
        where = e.filename or getattr(args, "out", None)
        where = f"{where}: " if where else ""
        if isinstance(e, ChunkWriteFailed) or e.errno in (errno.ENOSPC, errno.EDQUOT):
            remedy = "free space and " if e.errno in (errno.ENOSPC, errno.EDQUOT) else ""
            return _error(
                f"{where}{e.strerror or e}: the work finished so far is kept; {remedy}"
                "rerun to continue",
                EXIT_WRITE_FAILED,
            )
        return _error(f"{where}{e.strerror or e}", EXIT_USER_ERROR)
    except KeyboardInterrupt:
        return _error("interrupted; finished work is kept, rerun to continue", EXIT_INTERRUPTED)


def _error(message: str, code: int) -> int:
    print(f"mlvjax: error: {' '.join(message.split())}", file=sys.stderr)  # one line
    return code


if __name__ == "__main__":
    sys.exit(main())
