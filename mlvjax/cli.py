"""The ``mlvjax`` command line.

    mlvjax demo [--out DIR]                   Fig. 9 setup to t = 2000: figure and numbers
    mlvjax simulate [--config FILE.toml] ...  one trajectory to an .npz and a figure
    mlvjax figures [--only NAME ...]          the paper's figures built so far
    mlvjax optimize [--config FILE.toml]      rotor waveform under motor limits (resumable)
    mlvjax basin [--config FILE.toml]         basin-of-attraction scan (resumable, multi-process)
"""

import argparse
import sys
import time
from pathlib import Path


def _print_summary(summary: dict, out_dir: Path) -> None:
    print(f"v1(t1) = {summary['v1_final']:.6g}, t1^(-1/3) v1(t1) = {summary['v1_scaled_final']:.6g}"
          + (f" (Proposition 2 limit Delta^(1/3) = {summary['Delta_cbrt']:.6g})"
             if summary.get("Delta_cbrt") else ""))
    print(f"{summary['num_steps']} solver steps in {summary['wall_time_s']:.1f} s (compile included)")
    print(f"wrote {', '.join(str(out_dir / f) for f in summary['files'])} and "
          f"{summary['files'][0].rsplit('.', 1)[0]}.json")


def cmd_demo(args) -> int:
    from .config import from_dict
    from .figures import trajectory_figure

    cfg = from_dict({"solve": {"t1": args.t1, "n_save": args.n_save}})
    out = Path(args.out)
    _print_summary(trajectory_figure(cfg, out, "fig9"), out)
    return 0


def cmd_simulate(args) -> int:
    from .config import from_dict, load
    from .figures import trajectory_figure

    cfg = load(args.config) if args.config else from_dict({})
    for key in ("t1", "n_save", "rtol", "atol", "solver"):
        value = getattr(args, key)
        if value is not None:
            cfg.solve[key] = value
    out = Path(args.out)
    stem = Path(args.config).stem if args.config else "simulate"
    _print_summary(trajectory_figure(cfg, out, stem), out)
    return 0


def cmd_figures(args) -> int:
    from .figures import FIGURES

    names = args.only or list(FIGURES)
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        raise ValueError(f"--only: unknown figures {unknown}; known: {list(FIGURES)}")
    out = Path(args.out)
    for name in names:
        start = time.perf_counter()
        paths = FIGURES[name](out)
        print(f"{name}: {', '.join(str(p) for p in paths)} ({time.perf_counter() - start:.1f} s)")
    return 0


def cmd_optimize(args) -> int:
    from .config import load_optimize, optimize_from_dict
    from .jobs import optimize_job

    cfg = load_optimize(args.config) if args.config else optimize_from_dict({})
    if args.steps is not None:
        cfg.sections["optimizer"]["steps"] = args.steps
    out = Path(args.out)
    if args.fresh:
        (out / "checkpoint.npz").unlink(missing_ok=True)
    s = optimize_job(cfg, out, progress=not args.quiet)
    print(f"{s['stopped']} after {s['steps']} steps"
          + (f" (resumed from {s['resumed_from']})" if s["resumed_from"] else "")
          + f": objective {s['objective_start']:.6g} -> {s['objective_best']:.6g}; "
          f"<kdot^2> = {s['mean_kdot_sq']:.6g} = {s['kdot_sq_over_optimum']:.4f} of the family's optimum")
    if s["message"]:
        print(s["message"])
    print(f"wrote {', '.join(str(out / f) for f in s['files'])}")
    return 0 if s["stopped"] != "solve_failed" else 1


def cmd_basin(args) -> int:
    import json

    from .config import load_scan_config, scan_from_dict
    from .plotting import plot_basin, plot_scan_histograms
    from .scan import load_scan, scan

    cfg = load_scan_config(args.config) if args.config else scan_from_dict({})
    out = Path(args.out)
    start = time.perf_counter()
    if not args.maps_only:
        result = scan(cfg.vehicle, cfg.rotor, cfg.y0, cfg.solve["T"], cfg.sample, out,
                      classifier=cfg.classifier, points_per_chunk=cfg.solve["points_per_chunk"],
                      process_index=args.process_index, process_count=args.process_count,
                      progress=not args.quiet, rtol=cfg.solve["rtol"], atol=cfg.solve["atol"],
                      max_steps=cfg.solve["max_steps"])
    else:
        result = load_scan(out)
    wall = time.perf_counter() - start
    n_done = len(result.index)
    print(f"{n_done} of {cfg.sample.n_points} points in {out} ({wall:.1f} s this run)")
    if not result.complete:
        print(f"incomplete: {len(result.missing_chunks)} chunks to go (other processes, or "
              "rerun to continue); maps are drawn when all chunks are there")
        return 0
    failed = int((result.outputs["result"] != 0).sum())
    summary = {"points": n_done, "fates": result.counts(), "failed": failed,
               "solve_seconds": float(result.outputs["seconds"].sum()), "wall_seconds_this_run": wall,
               "files": ["basin.png", "histograms.png"]}
    plot_basin(result, out / "basin.png")
    plot_scan_histograms(result, out / "histograms.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"fates: {summary['fates']}; failed solves: {failed}")
    print(f"wrote {out / 'basin.png'}, {out / 'histograms.png'}, {out / 'summary.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mlvjax", description="Multilink nonholonomic vehicle simulator")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="the paper's Fig. 9 setup to t = 2000: figure + numbers")
    d.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    d.add_argument("--t1", type=float, default=2000.0, help="final time (default 2000)")
    d.add_argument("--n-save", type=int, default=20001, help="saved time points")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="simulate one trajectory from a TOML config or flags")
    s.add_argument("--config", help="TOML file (see mlvjax.config); default: Fig. 9 setup")
    s.add_argument("--out", default="out/simulate", help="output folder (default: out/simulate)")
    s.add_argument("--t1", type=float)
    s.add_argument("--n-save", type=int)
    s.add_argument("--rtol", type=float)
    s.add_argument("--atol", type=float)
    s.add_argument("--solver", help="diffrax solver class name, e.g. Tsit5, Dopri5, Dopri8")
    s.set_defaults(func=cmd_simulate)

    f = sub.add_parser("figures", help="make the paper's figures built so far")
    f.add_argument("--out", default="out/figures", help="output folder (default: out/figures)")
    f.add_argument("--only", nargs="+", metavar="NAME", help="some of: fig1 fig2-4 fig9-11")
    f.set_defaults(func=cmd_figures)

    o = sub.add_parser("optimize", help="optimise the rotor waveform under motor limits")
    o.add_argument("--config", help="TOML file (see mlvjax.config.OptimizeConfig); default: "
                   "Fig. 9 vehicle from v1 = 300, 16-node piecewise-linear k, tau_max = 1")
    o.add_argument("--out", default="out/optimize", help="output folder (default: out/optimize)")
    o.add_argument("--steps", type=int, help="optimiser steps (overrides the config)")
    o.add_argument("--quiet", action="store_true", help="no progress bar")
    o.add_argument("--fresh", action="store_true",
                   help="ignore (delete) the checkpoint in --out instead of resuming from it")
    o.set_defaults(func=cmd_optimize)

    b = sub.add_parser("basin", help="basin-of-attraction scan: classify many trajectories")
    b.add_argument("--config", help="TOML file (see mlvjax.config.ScanConfig); default: "
                   "Fig. 9 setup over (v1(0), omega(0)) on a 64 x 64 grid to T = 100")
    b.add_argument("--out", default="out/basin", help="the scan's store (default: out/basin)")
    b.add_argument("--process-index", type=int, default=0,
                   help="this process's share: chunks c with c %% count == index")
    b.add_argument("--process-count", type=int, default=1, help="processes sharing the scan")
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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _enable_compilation_cache()
    try:
        return args.func(args)
    except ValueError as e:  # bad input: a clear message, no traceback
        print(f"mlvjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
