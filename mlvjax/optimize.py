"""Design by gradient: objectives of the speedup, their gradients through diffrax, and an
optax loop with early stopping and a checkpoint that an interrupted run resumes from.

Objectives (``speed_objective``) take a vehicle, a rotor and initial states (a batch for
robust design) and return a scalar to maximise:

- "final_speed": v1(T);
- "cube_rate": (v1(t_b)^3 - v1(t_a)^3) / (t_b - t_a) over a window, the growth rate of
  v1^3 whose limit is Delta = 3 <kdot^2> / (b m) (eq.appr, Proposition 2).

Over a batch they are averaged ("mean") or softly minimised ("softmin": -T log mean
exp(-x / T), the worst case as the temperature T -> 0). Gradients: reverse mode with
diffrax's checkpointed adjoint (memory O(log steps)), or forward mode (``ForwardMode``)
when the parameters are few.
"""

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from tqdm.auto import tqdm

from ._checks import as_float_array, check_bound
from ._io import write_atomic
from .simulate import count_failures, simulate

OBJECTIVES = ("final_speed", "cube_rate")
AGGREGATES = ("mean", "softmin")
OPTIMIZERS = ("adam", "lbfgs")


def speed_objective(vehicle, rotor, y0, T, *, kind: str = "final_speed", window=None,
                    aggregate: str = "mean", temperature=None, rtol=1e-8, atol=1e-10,
                    max_steps: int = 1_000_000, solver=None, adjoint=None):
    """The figure of merit of a rotor and vehicle, to maximise; returns (value, aux).

    y0: shape (*batch, N+2) initial states (and/or a batch of vehicles or rotors).
    T: final time. kind: "final_speed" (v1(T)) or "cube_rate" (growth rate of v1^3 over
    ``window`` = (t_a, t_b), default (0, T)). aggregate: "mean" or "softmin" (needs
    ``temperature`` > 0, in the units of the objective) over the batch.
    aux: "per_trajectory" (the objective of each trajectory), "result" (diffrax codes),
    "num_steps". A failed solve makes the value non-finite (never a silent number).
    """
    if kind not in OBJECTIVES:
        raise ValueError(f"kind must be one of {OBJECTIVES}, got {kind!r}")
    if aggregate not in AGGREGATES:
        raise ValueError(f"aggregate must be one of {AGGREGATES}, got {aggregate!r}")
    if aggregate == "softmin":
        if temperature is None:
            raise ValueError("aggregate='softmin' needs a temperature > 0")
        check_bound("temperature", as_float_array("temperature", temperature), gt=0)
    T = float(T)
    kw = dict(rtol=rtol, atol=atol, max_steps=max_steps, solver=solver, adjoint=adjoint)
    # final states only (SaveAt(t1=True)): diffrax checks SaveAt(ts=...) with a host
    # callback, which makes every call wait for the device (no parallel dispatch)
    if kind == "cube_rate":
        t_a, t_b = (0.0, T) if window is None else (float(window[0]), float(window[1]))
        if not 0.0 <= t_a < t_b <= T:
            raise ValueError(f"window must satisfy 0 <= t_a < t_b <= T = {T}, got ({t_a}, {t_b})")
        first = simulate(vehicle, rotor, y0, t_a, **kw) if t_a > 0 else None
        start = jnp.asarray(y0) if first is None else first.ys[..., -1, :]
        sol = simulate(vehicle, rotor, start, t_b, t0=t_a, **kw)
        per = (sol.v1[..., -1] ** 3 - start[..., 0] ** 3) / (t_b - t_a)
        result = sol.result if first is None else jnp.where(first.result != 0, first.result, sol.result)
        steps = sol.num_steps if first is None else sol.num_steps + first.num_steps
    else:
        sol = simulate(vehicle, rotor, y0, T, **kw)
        per, result, steps = sol.v1[..., -1], sol.result, sol.num_steps
    # a failed trajectory never reached its save times: make that loud, not a number
    per = jnp.where(result == 0, per, jnp.nan)
    value = aggregate_values(per, aggregate, temperature)
    return value, {"per_trajectory": per, "result": result, "num_steps": steps}


def aggregate_values(per, aggregate: str = "mean", temperature=None) -> jax.Array:
    """The batch's figure of merit from per-trajectory values: their mean, or the soft
    minimum -T log mean exp(-x / T)."""
    if aggregate == "mean":
        return jnp.mean(per)
    return -temperature * (jax.nn.logsumexp(-per / temperature) - jnp.log(per.size))


def parallel_value_and_grad(objective: Callable, params, y0, *, devices=None,
                            aggregate: str = "mean", temperature=None):
    """Value and gradient of ``aggregate`` over a batch of initial states, the batch split
    over devices.

    objective(params, y0_piece) -> (value, aux) as ``speed_objective`` returns it (with
    ``aggregate="mean"``; aux["per_trajectory"] is used). Each device gets a piece of y0 and
    its own compiled reverse-mode gradient, dispatched asynchronously, so the pieces run at
    once (reverse-mode AD does not pass through ``simulate``'s ``shard_map``). The mean
    needs one pass; the soft minimum a forward pass for its weights first. Returns
    (value, per_trajectory), gradient; a failed trajectory makes the value NaN.
    """
    devices = list(jax.devices() if devices is None else devices)
    y0 = jnp.asarray(y0)
    n = y0.shape[0]
    k = max(1, min(len(devices), n))
    bounds = np.linspace(0, n, k + 1).astype(int)
    pieces = [(devices[i], y0[bounds[i]:bounds[i + 1]]) for i in range(k)]
    per_fn = _parallel_per(objective)
    if aggregate == "mean":
        weights = [jnp.full(b - a, 1.0 / n) for a, b in zip(bounds[:-1], bounds[1:])]
    else:
        per = jnp.concatenate([jax.device_get(per_fn(jax.device_put(params, d), jax.device_put(y, d)))
                               for d, y in pieces])
        w = jax.grad(lambda x: aggregate_values(x, aggregate, temperature))(per)
        weights = [w[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
    grad_fn = _parallel_weighted(objective)
    outs = [grad_fn(jax.device_put(params, d), jax.device_put(y, d), jax.device_put(w, d))
            for (d, y), w in zip(pieces, weights)]  # dispatched asynchronously: runs in parallel
    per = jnp.concatenate([jax.device_get(o[0][1]) for o in outs])
    grad = jax.tree_util.tree_map(lambda *g: sum(jax.device_get(x) for x in g), *[o[1] for o in outs])
    return (aggregate_values(per, aggregate, temperature), per), grad


# jax.jit, not eqx.filter_jit: the latter waited for each call here, which serialised the
# devices (params must then be a pytree of arrays); cached, so an optimiser's steps reuse
# the compiled functions
@functools.lru_cache(maxsize=16)
def _parallel_per(objective):
    return jax.jit(lambda p, y: objective(p, y)[1]["per_trajectory"])


@functools.lru_cache(maxsize=16)
def _parallel_weighted(objective):
    def weighted(p, y, w):
        per = objective(p, y)[1]["per_trajectory"]
        return jnp.sum(w * per), per

    return jax.jit(jax.value_and_grad(weighted, has_aux=True))


def value_and_grad(objective: Callable, params, mode: str = "reverse"):
    """(value, aux), gradient of ``objective(params, adjoint) -> (value, aux)``.

    mode "reverse": reverse mode through diffrax's ``RecursiveCheckpointAdjoint`` (cost a
    few forward solves, memory O(log steps)); "forward": ``jax.jacfwd`` through
    ``ForwardMode`` (one tangent per parameter: for few parameters).
    """
    if mode == "reverse":
        fn = lambda p: objective(p, diffrax.RecursiveCheckpointAdjoint())  # noqa: E731
        return eqx.filter_value_and_grad(fn, has_aux=True)(params)
    if mode == "forward":
        flat, unravel = ravel_pytree(params)

        def fn(x):
            value, aux = objective(unravel(x), diffrax.ForwardMode())
            return value, (value, aux)

        jac, out = jax.jacfwd(fn, has_aux=True)(flat)
        return out, unravel(jac)
    raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")


@dataclass
class OptimizeResult:
    """What ``maximize`` returns.

    params: the best parameters found; value: their objective.
    history: objective at each step's parameters (before the update); grad_norm: the
    gradient's norm there. steps: steps taken in all (resumed runs included).
    stopped: "converged" (no relative improvement > tol for ``patience`` steps),
    "max_steps", "solve_failed" (with ``message``) or "interrupted".
    resumed_from: the step a checkpoint resumed from (0 for a fresh run).
    """

    params: Any
    value: float
    history: np.ndarray
    grad_norm: np.ndarray
    steps: int
    stopped: str
    resumed_from: int = 0
    message: str = ""
    extra: dict = field(default_factory=dict)


def _make_optimizer(name: str, learning_rate: float, schedule: str, steps: int):
    if name == "adam":
        if schedule == "cosine":
            return optax.adam(optax.cosine_decay_schedule(learning_rate, steps))
        return optax.adam(learning_rate)
    if name == "lbfgs":
        return optax.lbfgs()
    raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {name!r}")


def _save_checkpoint(path: Path, fingerprint: str, step: int, params, state, best, best_value,
                     history, grad_norm) -> None:
    """All of the loop's state in one .npz, written atomically."""
    arrays = {
        "fingerprint": np.array(fingerprint), "step": np.array(step),
        "best_value": np.array(best_value), "history": np.asarray(history),
        "grad_norm": np.asarray(grad_norm),
    }
    for prefix, tree in (("params", params), ("state", state), ("best", best)):
        for i, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
            arrays[f"{prefix}/{i}"] = np.asarray(leaf)
    write_atomic(path, lambda f: np.savez(f, **arrays))


def _load_checkpoint(path: Path, fingerprint: str, params0, state0):
    with np.load(path) as z:
        if str(z["fingerprint"]) != fingerprint:
            raise ValueError(
                f"checkpoint {path} belongs to another problem (its fingerprint differs): "
                "remove it (mlvjax optimize --fresh) or choose another checkpoint path"
            )

        def restore(prefix, like):
            leaves, treedef = jax.tree_util.tree_flatten(like)
            return jax.tree_util.tree_unflatten(
                treedef, [jnp.asarray(z[f"{prefix}/{i}"], dtype=jnp.asarray(leaf).dtype)
                          for i, leaf in enumerate(leaves)])

        return (int(z["step"]), restore("params", params0), restore("state", state0),
                restore("best", params0), float(z["best_value"]), list(z["history"]),
                list(z["grad_norm"]))


def maximize(objective: Callable, params0, *, optimizer: str = "adam", learning_rate=0.01,
             schedule: str = "cosine", steps: int = 200, patience: int = 30, tol: float = 1e-6,
             checkpoint=None, fingerprint: str = "", progress: bool = True,
             callback: Callable | None = None, gradient: Callable | None = None) -> OptimizeResult:
    """Maximise ``objective(params) -> (value, aux)`` with optax.

    optimizer: "adam" (with ``learning_rate``, decayed to 0 over ``steps`` by a cosine
    ``schedule``, or "constant": a decaying rate is what settles adam on the corners that
    motor limits make, |kdot| = tau_max) or "lbfgs" (optax's L-BFGS with a zoom line
    search; it needs a smooth objective). steps: at most this many updates; patience, tol:
    stop when the best value has not improved by a relative tol for patience steps.
    checkpoint: a .npz path written after every step (atomically); when it exists (and its
    ``fingerprint`` matches), the run continues from it, so an interrupted run loses at most
    one step and ends where an uninterrupted one would. A failed solve (non-finite value)
    stops the loop with the diffrax result codes in ``message``, the best so far kept.
    callback(step, value, params): called after each step (and its checkpoint); a
    KeyboardInterrupt there or anywhere in the loop ends it as "interrupted".
    gradient: params -> ((value, aux), grad of value), used by adam instead of
    ``jax.value_and_grad`` of the objective: e.g. ``parallel_value_and_grad`` to spread a
    batch over devices.
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    if gradient is not None and optimizer != "adam":
        raise ValueError("gradient= works with optimizer='adam' (L-BFGS's line search needs the objective)")
    if schedule not in ("cosine", "constant"):
        raise ValueError(f"schedule must be 'cosine' or 'constant', got {schedule!r}")
    for name, v in (("steps", steps), ("patience", patience)):
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    check_bound("learning_rate", as_float_array("learning_rate", learning_rate), gt=0)
    check_bound("tol", as_float_array("tol", tol), ge=0)
    opt = _make_optimizer(optimizer, learning_rate, schedule, steps)
    loss = lambda p: -objective(p)[0]  # noqa: E731

    if optimizer == "lbfgs":
        value_and_grad_state = optax.value_and_grad_from_state(loss)

        @eqx.filter_jit
        def step_fn(params, state):
            l, g = value_and_grad_state(params, state=state)
            updates, state = opt.update(g, state, params, value=l, grad=g, value_fn=loss)
            return optax.apply_updates(params, updates), state, -l, optax.tree.norm(g)
    else:
        @eqx.filter_jit
        def update(params, state, value, g):
            g = jax.tree_util.tree_map(jnp.negative, g)  # maximise: descend on -objective
            updates, state = opt.update(g, state, params)
            return optax.apply_updates(params, updates), state, value, optax.tree.norm(g)

        def step_fn(params, state):
            if gradient is None:
                (value, _), g = _value_and_grad_jit(objective, params)
            else:
                (value, _), g = gradient(params)
            return update(params, state, value, g)

    params = params0
    state = opt.init(params0)
    best, best_value, history, grad_norm, start = params0, -np.inf, [], [], 0
    path = None if checkpoint is None else Path(checkpoint)
    if path is not None and path.exists():
        start, params, state, best, best_value, history, grad_norm = _load_checkpoint(
            path, fingerprint, params0, state)
    stopped, message = "max_steps", ""
    since_best = _steps_since_best(history, tol)
    bar = tqdm(total=steps, initial=start, desc=f"optimize ({optimizer})", disable=not progress)
    try:
        for i in range(start, steps):
            if since_best >= patience:
                stopped = "converged"
                break
            new_params, new_state, value, g = step_fn(params, state)  # value at params
            value = float(value)
            if not np.isfinite(value):
                failed = count_failures(objective(params)[1]["result"])
                stopped = "solve_failed"
                message = (f"step {i}: the objective is not finite; failed trajectories by "
                           f"diffrax result: {failed or 'none (non-finite state)'}")
                break
            history.append(value)
            grad_norm.append(float(g))
            if value > best_value:
                best, best_value = params, value
            since_best = _steps_since_best(history, tol)
            params, state = new_params, new_state
            if path is not None:
                _save_checkpoint(path, fingerprint, i + 1, params, state, best, best_value,
                                 history, grad_norm)
            bar.update(1)
            bar.set_postfix(value=f"{value:.6g}", best=f"{best_value:.6g}")
            if callback is not None:
                callback(i + 1, value, params)
        else:
            if since_best >= patience:
                stopped = "converged"
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        bar.close()
    return OptimizeResult(params=best, value=best_value, history=np.asarray(history),
                          grad_norm=np.asarray(grad_norm), steps=len(history), stopped=stopped,
                          resumed_from=start, message=message)


@eqx.filter_jit
def _value_and_grad_jit(objective, params):
    return jax.value_and_grad(objective, has_aux=True)(params)


def _steps_since_best(history, tol) -> int:
    """Steps since the last relative improvement of the running best by more than tol."""
    best, last = -np.inf, 0
    for i, v in enumerate(history):
        if i == 0 or v > best + tol * abs(best):
            best, last = v, i
    return len(history) - 1 - last if history else 0


def family_optimum(waveform, *, restarts: int = 4, steps: int = 4000, learning_rate=0.003,
                   seed: int = 0) -> tuple[float, jax.Array]:
    """The largest <kdot^2> that a waveform family reaches under its limits, found by adam
    (cosine-decayed rate) over raw parameters from the sinusoids of periods P, P/2, P/3,
    P/4 (where the family has them) and ``restarts`` random starts (no ODE: this is
    the asymptotic figure of merit alone, Delta = 3 <kdot^2> / (b m)). Returns (best
    <kdot^2>, its raw parameters). For families with a closed form
    (``motor.optimum_mean_kdot_sq``) it reproduces it; for Fourier families it is the
    reference the speedup optimiser is measured against."""
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps))

    def loss(raw):
        return -waveform.rotor(raw).mean_kdot_sq()

    @jax.jit
    def run(raw):
        def body(carry, _):
            raw, state = carry
            g = jax.grad(loss)(raw)
            updates, state = opt.update(g, state, raw)
            return (optax.apply_updates(raw, updates), state), None

        (raw, _), _ = jax.lax.scan(body, (raw, opt.init(raw)), None, length=steps)
        return -loss(raw), raw

    rng = np.random.default_rng(seed)
    starts = [np.asarray(waveform.sinusoid(n)) for n in range(1, 5) if waveform.has_harmonic(n)]
    starts += [rng.normal(size=waveform.n_params) for _ in range(restarts)]
    starts = jnp.asarray(np.stack([s / np.linalg.norm(s) for s in starts]))
    values, raws = jax.vmap(run)(starts)
    i = int(jnp.argmax(values))
    return float(values[i]), raws[i]


def optimize_design(build: Callable, raw0, y0, T, *, objective: dict | None = None,
                    parallel: bool = False, **maximize_kwargs) -> OptimizeResult:
    """Maximise ``speed_objective`` over raw design parameters.

    build: raw -> (vehicle, rotor), e.g. ``lambda raw: (vehicle, waveform.rotor(raw))`` for
    a rotor waveform (``mlvjax.motor``) or ``lambda raw: (design.vehicle(raw), rotor)`` for
    a vehicle (``mlvjax.design``). raw0: the start (a waveform's ``sinusoid()``, a design's
    ``initial()``). objective: keyword arguments of ``speed_objective``. parallel: for a
    batch of initial states y0 (leading axis), spread each gradient over the devices
    (``parallel_value_and_grad``; adam only). The rest goes to ``maximize``.
    ``result.extra["vehicle"]``, ``["rotor"]``: the best design.
    """
    objective = dict(objective or {})

    def fn(raw, y=y0):
        vehicle, rotor = build(raw)
        return speed_objective(vehicle, rotor, y, T, **objective)

    gradient = _parallel_gradient(fn, y0, objective) if parallel else None
    result = maximize(fn, raw0, gradient=gradient, **maximize_kwargs)
    result.extra["vehicle"], result.extra["rotor"] = build(result.params)
    return result


def _parallel_gradient(fn, y0, objective: dict) -> Callable:
    """``maximize``'s gradient= for ``optimize_design(parallel=True)``: ``fn`` solves a
    piece of y0 on one device (only its per-trajectory values are used), the objective's
    aggregate combines the pieces."""
    agg = {k: objective[k] for k in ("aggregate", "temperature") if k in objective}

    def gradient(raw):
        (value, per), g = parallel_value_and_grad(fn, raw, y0, **agg)
        return (value, {"per_trajectory": per}), g

    return gradient
