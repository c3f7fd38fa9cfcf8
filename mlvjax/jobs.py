"""Jobs the command line runs that write results to a folder."""

import json
from pathlib import Path

import numpy as np

from . import motor
from .config import OptimizeConfig
from ._io import describe, fingerprint
from .optimize import family_optimum, optimize_design
from .plotting import plot_rotor_designs


def optimize_job(cfg: OptimizeConfig, out: Path, progress: bool = True) -> dict:
    """Optimise the rotor waveform of ``cfg``; write waveform.json (raw parameters, rotor,
    <kdot^2> against the family's optimum, use of the limits), history.csv and
    optimize.png into ``out``. A checkpoint (checkpoint.npz) makes a rerun of the same
    configuration continue where an interrupted one stopped."""
    out.mkdir(parents=True, exist_ok=True)
    waveform = cfg.waveform()
    w, o, opt = cfg.sections["waveform"], cfg.sections["objective"], cfg.sections["optimizer"]
    raw0 = waveform.sinusoid(int(w["start_harmonic"]))
    result = optimize_design(
        lambda raw: (cfg.vehicle, waveform.rotor(raw)), raw0, cfg.y0, o["T"],
        objective=cfg.objective_kwargs(), optimizer=opt["name"],
        learning_rate=opt["learning_rate"], schedule=opt["schedule"], steps=int(opt["steps"]),
        patience=int(opt["patience"]), tol=opt["tol"], checkpoint=out / "checkpoint.npz",
        fingerprint=fingerprint(cfg.sections, cfg.source.get("vehicle"), cfg.y0), progress=progress,
    )
    rotor = result.extra["rotor"]
    closed = motor.optimum_mean_kdot_sq(waveform)
    optimum = closed if closed is not None else family_optimum(waveform)[0]
    kd2 = float(rotor.mean_kdot_sq())
    summary = {
        "family": w["family"], "stopped": result.stopped, "message": result.message,
        "steps": result.steps, "resumed_from": result.resumed_from,
        "objective_start": float(result.history[0]) if result.steps else None,
        "objective_best": result.value, "raw": np.asarray(result.params).tolist(),
        "rotor": describe(rotor),
        "mean_kdot_sq": kd2, "family_optimum_mean_kdot_sq": optimum,
        "kdot_sq_over_optimum": kd2 / optimum,
        "limit_usage": motor.limit_usage(rotor, waveform.limits),
        "files": ["waveform.json", "history.csv", "optimize.png"],
    }
    (out / "waveform.json").write_text(json.dumps(summary, indent=1))
    np.savetxt(out / "history.csv", np.column_stack([result.history, result.grad_norm]),
               delimiter=",", header="objective,grad_norm", comments="")
    plot_rotor_designs([{"title": f"{w['family']}: <kdot^2> = {kd2:.4g}", "rotor": rotor,
                         "history": result.history, "start": waveform.rotor(raw0),
                         "reference": motor.bang_bang_rotor(waveform.period, waveform.limits)}],
                       out / "optimize.png")
    return summary
