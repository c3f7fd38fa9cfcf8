"""Per-trajectory classes of a scan: fates, U-turns, jackknifes, speeds and rates."""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._batching import broadcast_batch
from ..model import ZeroRotor
from ..theory import asymptotics, fixed_point_label, platform_speeds, wrap_angle


def platform_names(N: int) -> list[str]:
    """The platforms' names, in the order of ``u_turns``.

    Parameters
    ----------
    N
        the number of trailers.

    Returns
    -------
    list[str]
        "sleigh", "trailer1", .., "trailerN".
    """
    return ["sleigh"] + [f"trailer{i}" for i in range(1, N + 1)]


class TangentOutputs(eqx.Module):
    """Optional per-point outputs from tangent vectors (``mlvjax.theory``), part of a scan's
    definition.

    Parameters
    ----------
    sensitivity
        d v1(T) / d y(0), the variable "d_v1_d_y0" over a "component" dimension (v1, omega,
        phi1..phiN), by one reverse pass over the plain scan's own solve
        (``solve_with_final_speed_gradients``: the classification is the plain scan's, and
        one reverse pass costs less than the variational solve's n forward tangents).
    lyapunov
        the finite-time Lyapunov spectrum over [0, T], "lyapunov" over an "exponent"
        dimension (descending), and "divergence_mean" (their sum, by the phase-volume law),
        re-orthonormalised every ``interval`` (``lyapunov_spectrum``).
    interval
        the re-orthonormalisation interval of ``lyapunov`` (> 0).
    parameters
        d v1(T) / d (each scanned vehicle or rotor coordinate), "d_v1_d_param" over a
        "parameter" dimension (the coordinates' names), by the same reverse pass (with
        ``sensitivity`` too, one pass gives both); the sample must scan at least one such
        coordinate.
    """

    sensitivity: bool = False
    lyapunov: bool = False
    interval: float = 1.0
    parameters: bool = False

    def __check_init__(self):
        for name in ("sensitivity", "lyapunov", "parameters"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"TangentOutputs: {name} must be True or False, got {getattr(self, name)!r}"
                )
        if not (np.isfinite(self.interval) and self.interval > 0):
            raise ValueError(f"TangentOutputs: interval must be > 0, got {self.interval!r}")


# the outputs with a dimension of their own after the points'
TRAILING_DIMS = {"d_v1_d_y0": "component", "lyapunov": "exponent", "d_v1_d_param": "parameter"}


def parameter_coordinates(names) -> list[str]:
    """The coordinates of a sample that are vehicle or rotor parameters."""
    return [n for n in names if n.startswith(("vehicle.", "rotor."))]


def output_spec(
    N: int, labels: list[str], tangents: TangentOutputs = TangentOutputs(), names=()
) -> dict[str, tuple]:
    """Every per-point output of a scan. One variable per platform for the U-turns
    (no extra dimension, so a scan's Dataset turns into a flat table by
    ``to_dataframe()``).

    Parameters
    ----------
    N
        the number of trailers.
    labels
        the fate labels (``labels_for``).
    tangents
        the ``TangentOutputs`` asked for.
    names
        the sample's coordinates, which "d_v1_d_param" runs over.

    Returns
    -------
    dict[str, tuple]
        {name: (dtype, fill value, attributes, trailing)}, trailing None or (dimension,
        its coordinate values) for the outputs of ``TangentOutputs``.
    """
    spec: dict[str, tuple[Any, ...]] = {
        "point_index": (np.int64, -1, {"long_name": "index of the point in the sample"}),
        "result": (np.int32, -1, {"long_name": "diffrax result code (0: reached T)"}),
        "num_steps": (np.int64, -1, {"long_name": "integrator steps, rejected ones included"}),
        "fate": (
            np.int32,
            -1,
            {
                "long_name": "fate",
                "flag_values": list(range(len(labels))),
                "flag_meanings": " ".join(s.replace(" ", "_") for s in labels),
            },
        ),
    }
    for name in platform_names(N):
        spec[f"u_turns_{name}"] = (
            np.int32,
            -1,
            {"long_name": f"U-turns of the {name} on the save grid"},
        )
    spec.update(
        {
            "jackknife": (
                np.int8,
                -1,
                {
                    "long_name": "some neighbouring platforms folded",
                    "flag_values": [-1, 0, 1],
                    "flag_meanings": "not_computed_or_failed not_folded folded",
                },
            ),
            "v1_final": (np.float64, np.nan, {"long_name": "v1(T)", "units": "length / time"}),
            "rate": (
                np.float64,
                np.nan,
                {"long_name": "growth rate of v1^3 over the window (with a rotor: over Delta)"},
            ),
            "entry_time": (
                np.float64,
                np.nan,
                {"long_name": "first save with b v1 / J >= entry_bv_over_J", "units": "time"},
            ),
            "omega_max": (
                np.float64,
                np.nan,
                {"long_name": "max |omega| over the saves", "units": "1 / time"},
            ),
        }
    )
    spec = {k: v + (None,) for k, v in spec.items()}
    components = ["v1", "omega"] + [f"phi{i}" for i in range(1, N + 1)]
    if tangents.sensitivity:
        spec["d_v1_d_y0"] = (
            np.float64,
            np.nan,
            {"long_name": "d v1(T) / d y(0)"},
            ("component", components),
        )
    if tangents.lyapunov:
        spec["lyapunov"] = (
            np.float64,
            np.nan,
            {
                "long_name": "finite-time Lyapunov exponents over [0, T], descending",
                "units": "1 / time",
            },
            ("exponent", list(range(1, N + 3))),
        )
        spec["divergence_mean"] = (
            np.float64,
            np.nan,
            {"long_name": "time average of the vector field's divergence", "units": "1 / time"},
            None,
        )
    if tangents.parameters:
        spec["d_v1_d_param"] = (
            np.float64,
            np.nan,
            {"long_name": "d v1(T) / d (scanned parameter)"},
            ("parameter", parameter_coordinates(names)),
        )
    for name, (_, _, attrs, *_) in spec.items():  # counts, codes and flags: dimensionless
        attrs.setdefault("units", OUTPUT_UNITS.get(name, "1"))
    return spec


# the units of the outputs that are not counts, codes or flags, where the spec leaves them
OUTPUT_UNITS = {
    "rate": "length^3 / time^4",
    "d_v1_d_y0": "(length / time) / (the unit of the component)",
    "d_v1_d_param": "(length / time) / (the unit of the parameter)",
}


class Classifier(eqx.Module):
    """Thresholds of the per-trajectory classes (all explicit, stored with the scan).

    Parameters
    ----------
    n_save
        saves per trajectory, evenly spaced over [0, T] (U-turns and jackknifes are detected
        on this grid; exact U-turn times: ``analysis.u_turns``).
    accel_from
        the growth rate of v1^3 is fitted over [accel_from T, T].
    accel_threshold
        "accelerating" when that rate >= accel_threshold Delta F, with F the finite-speed
        factor at the window's mean |v1| (``asymptotics.finite_speed_factor``: Proposition
        2's rate Delta, corrected for the speed reached).
    entry_bv_over_J
        the asymptotic regime starts at b v1 / J >= this (omega follows kdot).
    jackknife_tol
        folded when |wrap(phi_i - phi_(i-1))| > pi - jackknife_tol.
    settle_tol
        with k = 0, at a fixed point when |omega| <= settle_tol |v1| and every |sin phi_i|
        <= settle_tol at T.
    """

    n_save: int = 201
    accel_from: float = 0.5
    accel_threshold: float = 0.5
    entry_bv_over_J: float = 3.0
    jackknife_tol: float = 0.1
    settle_tol: float = 1e-3

    def __check_init__(self):
        if not (isinstance(self.n_save, int) and self.n_save >= 3):
            raise ValueError(f"Classifier: n_save must be an integer >= 3, got {self.n_save!r}")
        for name, lo, hi in (("accel_from", 0.0, 1.0), ("jackknife_tol", 0.0, np.pi)):
            v = getattr(self, name)
            if not lo <= v < hi:
                raise ValueError(f"Classifier: {name} must be in [{lo}, {hi}), got {v}")
        for name in ("accel_threshold", "entry_bv_over_J", "settle_tol"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Classifier: {name} must be > 0, got {getattr(self, name)}")


def labels_for(rotor, N: int) -> list[str]:
    """The fate labels of a kind of scan.

    Parameters
    ----------
    rotor
        the scan's rotor (a ``ZeroRotor`` scans the inertial motion's fixed points, any
        other the rotor-driven fates).
    N
        the number of trailers.

    Returns
    -------
    list[str]
        index 0 "failed", then the classes of this kind of scan.
    """
    if isinstance(rotor, ZeroRotor):  # code bit 0: v1 < 0 (vartheta = pi); bit i: phi_i = pi
        return ["failed", "unsettled"] + [
            fixed_point_label(np.pi * (code & 1), [np.pi * (code >> (i + 1) & 1) for i in range(N)])
            for code in range(2 ** (N + 1))
        ]
    return ["failed", "accelerating", "not accelerating"]


def classify(sol, vehicle, rotor, classifier: Classifier) -> dict[str, np.ndarray]:
    """The outputs of a batched solve saved on the classifier's grid (see the module
    doc).

    Parameters
    ----------
    sol
        a ``Solution`` (leading axis: the trajectories) saved on
        ``classifier``'s grid.
    vehicle, rotor
        those solved.
    classifier
        the ``Classifier``.

    Returns
    -------
    dict[str, numpy.ndarray]
        each output of ``output_spec``, per trajectory.
    """
    # a failed trajectory's unreached saves are inf: arithmetic on them is invalid, and
    # every output of such a trajectory is replaced by its "not computed" value below
    with np.errstate(invalid="ignore"):
        return _classify(sol, rotor, classifier)


def _classify(sol, rotor, classifier: Classifier) -> dict[str, np.ndarray]:
    ts = np.asarray(sol.ts)
    ys = np.asarray(sol.canonical)
    ok = np.asarray(sol.success)
    v1, omega, phi = ys[..., 0], ys[..., 1], ys[..., 2:]
    red = sol.params
    T = ts[0, -1]
    speeds = np.asarray(platform_speeds(ys, red))  # (n, n_save, N+1)
    signs = np.sign(speeds)
    u_turns = np.sum(signs[:, 1:] * signs[:, :-1] < 0, axis=1)
    rel = np.diff(np.concatenate([np.zeros_like(phi[..., :1]), phi], axis=-1), axis=-1)  # phi_0 = 0
    folded = np.abs(np.asarray(wrap_angle(rel))) > np.pi - classifier.jackknife_tol
    jackknife = np.any(folded, axis=(1, 2))
    b_over_J = (np.asarray(red.b) / np.asarray(red.J))[:, None]  # params carry the batch axis
    entered = b_over_J * v1 >= classifier.entry_bv_over_J
    entry_time = np.where(entered.any(axis=1), ts[0][np.argmax(entered, axis=1)], np.inf)
    rate = np.asarray(asymptotics.cube_growth_rate(ts, v1, classifier.accel_from * T))
    if isinstance(rotor, ZeroRotor):
        fate = _inertial_fates(v1, omega, phi, classifier)
    else:
        rate = rate / (np.asarray(asymptotics.Delta(red, rotor)) * np.ones(len(ok)))
        fate = _driven_fates(ts[0], v1, rate, red, rotor, classifier)
    fate = np.where(ok, fate, 0)
    out: dict[str, np.ndarray] = {
        "result": np.asarray(sol.result).astype(np.int32),
        "num_steps": np.asarray(sol.num_steps).astype(np.int64),
        "fate": fate.astype(np.int32),
        **{
            f"u_turns_{name}": u_turns[:, i].astype(np.int32)
            for i, name in enumerate(platform_names(u_turns.shape[1] - 1))
        },
        "jackknife": np.where(ok, jackknife, -1).astype(np.int8),
        "v1_final": v1[:, -1],
        "rate": rate,
        "entry_time": entry_time,
        "omega_max": np.max(np.abs(omega), axis=1),
    }
    for key in ("v1_final", "rate", "entry_time", "omega_max"):  # unreached states: inf, not NaN
        out[key] = np.where(ok, out[key], np.inf)
    return out


def _inertial_fates(v1, omega, phi, classifier: Classifier) -> np.ndarray:
    """k = 0: 1 ("unsettled") or 2 + the code of the fixed point reached at T (bit 0:
    v1 < 0, i.e. vartheta = pi; bit i: phi_i = pi)."""
    settled = (np.abs(omega[:, -1]) <= classifier.settle_tol * np.abs(v1[:, -1])) & np.all(
        np.abs(np.sin(phi[:, -1])) <= classifier.settle_tol, axis=-1
    )
    bits = (v1[:, -1] < 0).astype(int)
    for i in range(phi.shape[-1]):
        bits += (np.cos(phi[:, -1, i]) < 0).astype(int) << (i + 1)
    return np.where(settled, 2 + bits, 1)


def _driven_fates(ts, v1, rate_over_Delta, red, rotor, classifier: Classifier) -> np.ndarray:
    """With a rotor: 1 ("accelerating") where the rate of v1^3 over Delta reaches
    accel_threshold times the finite-speed factor at the window's mean |v1|, else 2."""
    window = ts >= classifier.accel_from * ts[-1]
    v1_window = np.mean(np.abs(v1[:, window]), axis=1)
    n = len(v1)
    rotor_b = broadcast_batch(rotor, (n,)) if rotor.batch_shape else rotor
    F = np.asarray(
        jax.vmap(asymptotics.finite_speed_factor, in_axes=(0, 0, 0 if rotor.batch_shape else None))(
            jnp.asarray(v1_window), red, rotor_b
        )
    )
    return np.where(rate_over_Delta >= classifier.accel_threshold * F, 1, 2)
