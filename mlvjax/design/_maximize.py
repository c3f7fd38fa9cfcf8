"""The optimiser loop: an optax transformation, early stopping, and a checkpoint that an
interrupted run resumes from; ``optimize_design`` for vehicles and rotor waveforms."""

import dataclasses
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from .._checks import as_count, as_float_array, check_bound
from .._io import fingerprint, write_atomic
from ..solve import count_failures
from ._objectives import speed_objective


@dataclasses.dataclass
class OptimizeResult:
    """What ``maximize`` returns.

    Attributes
    ----------
    params
        the best parameters found.
    value
        their objective.
    history
        the objective at each step's parameters (before the update).
    grad_norm
        the gradient's norm there.
    steps
        the steps taken in all (resumed runs included).
    stopped
        "converged" (no relative improvement > tol for ``patience`` steps), "budget_spent"
        (``steps`` taken), "solve_failed" (with ``message``) or "interrupted".
    resumed_from
        the step a checkpoint resumed from (0 for a fresh run).
    message
        what stopped a failed run (the diffrax result codes), else empty.
    """

    params: Any
    value: float
    history: np.ndarray
    grad_norm: np.ndarray
    steps: int
    stopped: str
    resumed_from: int = 0
    message: str = ""


@dataclasses.dataclass
class DesignResult(OptimizeResult):
    """What ``optimize_design`` returns: an ``OptimizeResult`` and the best design it
    builds.

    Attributes
    ----------
    params, value, history, grad_norm, steps, stopped, resumed_from, message
        as ``OptimizeResult``'s.
    vehicle, rotor
        the design the best parameters build.
    """

    vehicle: Any = None
    rotor: Any = None


def adam_cosine(learning_rate: float = 0.01, steps: int = 200) -> optax.GradientTransformation:
    """The default optimiser: adam with its rate decayed to 0 over ``steps`` by a
    cosine schedule (a decaying rate is what settles adam on the corners that motor limits
    make, |kdot| = tau_max).

    Parameters
    ----------
    learning_rate
        the initial rate (> 0).
    steps
        the steps over which it decays.

    Returns
    -------
    optax.GradientTransformation
    """
    check_bound("learning_rate", as_float_array("learning_rate", learning_rate), gt=0)
    return optax.adam(optax.cosine_decay_schedule(learning_rate, steps))


@dataclasses.dataclass
class _LoopState:
    """Everything the loop carries from step to step (and the checkpoint holds)."""

    step: int
    params: Any
    opt_state: Any
    best: Any
    best_value: float
    history: list
    grad_norm: list


class _Checkpoint:
    """The loop's state in one .npz, written atomically after every step; tied to its
    problem by ``fingerprint``."""

    def __init__(self, path, fingerprint: str):
        self.path = None if path is None else Path(path)
        self.fingerprint = fingerprint

    def save(self, s: _LoopState) -> None:
        if self.path is None:
            return
        arrays = {
            "fingerprint": np.array(self.fingerprint),
            "step": np.array(s.step),
            "best_value": np.array(s.best_value),
            "history": np.asarray(s.history),
            "grad_norm": np.asarray(s.grad_norm),
        }
        for prefix, tree in (("params", s.params), ("state", s.opt_state), ("best", s.best)):
            for i, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
                arrays[f"{prefix}/{i}"] = np.asarray(leaf)
        write_atomic(self.path, lambda f: np.savez(f, allow_pickle=False, **arrays))

    def load(self, fresh: _LoopState) -> _LoopState:
        """The saved state, or ``fresh`` when there is no checkpoint. A checkpoint of another
        problem, or one that cannot be read back whole, is a ValueError naming the file."""
        if self.path is None or not self.path.exists():
            return fresh
        try:
            with np.load(self.path) as z:
                if str(z["fingerprint"]) != self.fingerprint:
                    raise _OtherProblem
                state = _LoopState(
                    step=int(z["step"]),
                    params=_restore(z, "params", fresh.params),
                    opt_state=_restore(z, "state", fresh.opt_state),
                    best=_restore(z, "best", fresh.params),
                    best_value=float(z["best_value"]),
                    history=[float(v) for v in z["history"]],
                    grad_norm=[float(v) for v in z["grad_norm"]],
                )
        except _OtherProblem:
            raise ValueError(
                f"checkpoint {self.path} belongs to another problem (its fingerprint differs: "
                "another objective, parameter shape or optimiser): remove it "
                "(mlvjax optimize --fresh) or choose another checkpoint path"
            ) from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            raise ValueError(
                f"checkpoint {self.path} is damaged and cannot be resumed from "
                f"({type(e).__name__}: {e}); remove it (mlvjax optimize --fresh) "
                "to start over"
            ) from None
        if not (
            len(state.history) == len(state.grad_norm) == state.step
            and np.all(np.isfinite(state.history))
            and np.all(np.isfinite(state.grad_norm))
            and (state.step == 0 or np.isfinite(state.best_value))
        ):
            raise ValueError(
                f"checkpoint {self.path} is inconsistent (step {state.step}, "
                f"{len(state.history)} values); remove it (mlvjax optimize --fresh)"
            )
        return state


class _OtherProblem(Exception):
    pass


def _restore(z, prefix: str, like):
    """The pytree ``like`` with its leaves read from z[prefix/i] (shapes must match)."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    out = []
    for i, leaf in enumerate(leaves):
        saved = z[f"{prefix}/{i}"]
        if saved.shape != np.shape(leaf):
            raise ValueError(f"{prefix}/{i} has shape {saved.shape}, expected {np.shape(leaf)}")
        out.append(jnp.asarray(saved, dtype=jnp.asarray(leaf).dtype))
    if f"{prefix}/{len(leaves)}" in z.files:
        raise ValueError(f"{prefix} has more leaves than the problem's {len(leaves)}")
    return jax.tree_util.tree_unflatten(treedef, out)


def problem_fingerprint(objective, optimizer, params0, opt_state0) -> str:
    """What identifies an optimisation problem, for its checkpoint: the jaxprs of the
    objective and of the optimiser's update (their constants included: the initial states,
    tolerances, horizons the objective closes over), and the parameters' shapes and dtypes.
    It costs one trace of the objective, no solve."""

    def traced(fn, *args):
        closed = jax.make_jaxpr(fn)(*args)
        return str(closed.jaxpr), [np.asarray(c).tolist() for c in closed.consts]

    zeros = jax.tree_util.tree_map(jnp.zeros_like, params0)
    loss = lambda p: -objective(p)[0]  # noqa: E731
    if _uses_line_search(opt_state0):
        update = lambda p, s: optimizer.update(
            zeros,
            s,
            p,
            value=jnp.zeros(()),
            grad=zeros,  # noqa: E731
            value_fn=loss,
        )
    else:
        update = lambda p, s: optimizer.update(zeros, s, p)  # noqa: E731
    shapes = [(np.shape(x), str(jnp.asarray(x).dtype)) for x in jax.tree_util.tree_leaves(params0)]
    return fingerprint(traced(loss, params0), traced(update, params0, opt_state0), shapes)


def _uses_line_search(opt_state) -> bool:
    """Whether the optimiser keeps the objective's value and gradient in its state (optax's
    L-BFGS with its zoom line search): then each step reuses them."""
    return optax.tree.get(opt_state, "value", None) is not None


def _step_function(objective, optimizer, opt_state, gradient) -> Callable:
    """params, state -> (new params, new state, objective at params, gradient norm)."""
    loss = lambda p: -objective(p)[0]  # noqa: E731  (maximise: descend on -objective)
    if _uses_line_search(opt_state):
        if gradient is not None:
            raise ValueError(
                "gradient= needs an optimiser without a line search (the line "
                "search evaluates the objective itself)"
            )
        value_and_grad = optax.value_and_grad_from_state(loss)

        @eqx.filter_jit
        def step(params, state):
            l, g = value_and_grad(params, state=state)
            updates, state = optimizer.update(g, state, params, value=l, grad=g, value_fn=loss)
            return optax.apply_updates(params, updates), state, -l, optax.tree.norm(g)

        return step

    @eqx.filter_jit
    def update(params, state, value, g):
        g = jax.tree_util.tree_map(jnp.negative, g)
        updates, state = optimizer.update(g, state, params)
        return optax.apply_updates(params, updates), state, value, optax.tree.norm(g)

    def step_and_update(params, state):
        (value, _), g = (
            _value_and_grad_jit(objective, params) if gradient is None else gradient(params)
        )
        return update(params, state, value, g)

    return step_and_update


@eqx.filter_jit
def _value_and_grad_jit(objective, params):
    return jax.value_and_grad(objective, has_aux=True)(params)


def _on_host(tree):
    """The tree with its arrays as numpy arrays."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x) if eqx.is_array(x) else x, tree)


def _steps_since_best(history, tol) -> int:
    """Steps since the last relative improvement of the running best by more than tol."""
    best, last = -np.inf, 0
    for i, v in enumerate(history):
        if i == 0 or v > best + tol * abs(best):
            best, last = v, i
    return len(history) - 1 - last if history else 0


def maximize(
    objective: Callable,
    params0,
    *,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    patience: int = 30,
    tol: float = 1e-6,
    checkpoint=None,
    fingerprint: str | None = None,
    progress: bool = True,
    callback: Callable | None = None,
    gradient: Callable | None = None,
) -> OptimizeResult:
    """Maximise ``objective(params) -> (value, aux)`` with an optax transformation.

    Parameters
    ----------
    objective
        ``params -> (value, aux)``, value a scalar.
    params0
        the start, a pytree of arrays.
    optimizer
        any optax ``GradientTransformation`` (default ``adam_cosine(0.01, steps)``);
        ``optax.lbfgs()`` works too (its line search needs a smooth objective).
    steps
        at most this many updates.
    patience, tol
        stop when the best value has not improved by a relative tol for patience steps.
    checkpoint
        a .npz path written after every step (atomically); when it exists and holds the
        same problem, the run continues from it, so an interrupted run loses at most one
        step and ends where an uninterrupted one would; a checkpoint of another problem or
        a damaged one is a ValueError naming the file, and a non-finite value or gradient
        is never checkpointed.
    fingerprint
        the caller's own identity of the problem, in place of ``problem_fingerprint`` (the
        objective's and the optimiser's jaxprs with their constants, the parameters'
        shapes): ``mlvjax optimize`` names its configuration without the step budget, so
        that a rerun with a larger budget continues the run (a cosine schedule then follows
        the new budget from the step reached).
    progress
        a progress bar over the steps.
    callback
        ``callback(step, value, params)``, called after each step (and its checkpoint); a
        KeyboardInterrupt there or anywhere in the loop ends it as "interrupted".
    gradient
        ``params -> ((value, aux), grad of value)``, used instead of
        ``jax.value_and_grad`` of the objective.

    Returns
    -------
    OptimizeResult
        the best parameters and value, the history and why it stopped. A failed solve
        (non-finite value) stops the loop with the diffrax result codes in ``message``, the
        best so far kept.
    """
    steps, patience = as_count("steps", steps), as_count("patience", patience)
    check_bound("tol", as_float_array("tol", tol), ge=0)
    optimizer = adam_cosine(steps=steps) if optimizer is None else optimizer
    if not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(f"optimizer must be an optax GradientTransformation, got {optimizer!r}")

    # numpy arrays, as every later step's parameters and state are (see below): a weakly
    # typed start (Python numbers, jnp.full(n, 0.0); optax's L-BFGS state) would compile
    # the step once for itself and again for the updated, strongly typed values
    def as_numpy(tree):
        return jax.tree_util.tree_map(lambda x: np.asarray(x) if eqx.is_array_like(x) else x, tree)

    params0 = as_numpy(params0)
    opt_state0 = as_numpy(optimizer.init(params0))
    step_fn = _step_function(objective, optimizer, opt_state0, gradient)
    store = _Checkpoint(
        checkpoint,
        ""
        if checkpoint is None
        else fingerprint
        if fingerprint is not None
        else problem_fingerprint(objective, optimizer, params0, opt_state0),
    )
    s = store.load(_LoopState(0, params0, opt_state0, params0, -np.inf, [], []))
    start, stopped, message = s.step, "budget_spent", ""
    bar = tqdm(total=steps, initial=start, desc="optimize", disable=not progress)
    try:
        while s.step < steps:
            if _steps_since_best(s.history, tol) >= patience:
                stopped = "converged"
                break
            new_params, new_state, value, g = step_fn(s.params, s.opt_state)  # value at params
            value, g = float(value), float(g)
            if not (np.isfinite(value) and np.isfinite(g)):  # never committed to the checkpoint
                aux = objective(s.params)[1]
                failed = count_failures(aux.result) if hasattr(aux, "result") else {}
                stopped = "solve_failed"
                what = "objective" if not np.isfinite(value) else "gradient"
                message = (
                    f"step {s.step}: the {what} is not finite; failed trajectories by "
                    f"diffrax result: {failed or 'none (non-finite state)'}"
                )
                break
            s.history.append(value)
            s.grad_norm.append(g)
            if value > s.best_value:
                s.best, s.best_value = s.params, value
            # on the host between steps: a solve sharded over several devices returns its
            # gradient replicated over them, and fed back as such it would compile the step
            # again for that placement
            s.params, s.opt_state = _on_host(new_params), _on_host(new_state)
            s.step += 1
            store.save(s)
            bar.update(1)
            bar.set_postfix(value=f"{value:.6g}", best=f"{s.best_value:.6g}")
            if callback is not None:
                callback(s.step, value, s.params)
        else:
            if _steps_since_best(s.history, tol) >= patience:
                stopped = "converged"
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        bar.close()
    return OptimizeResult(
        params=s.best,
        value=s.best_value,
        history=np.asarray(s.history),
        grad_norm=np.asarray(s.grad_norm),
        steps=len(s.history),
        stopped=stopped,
        resumed_from=start,
        message=message,
    )


def minimize(objective: Callable, params0, **kwargs) -> OptimizeResult:
    """Minimise ``objective(params) -> (value, aux)``: ``maximize`` of its negative.

    Parameters
    ----------
    objective
        ``params -> (value, aux)``, value a scalar.
    params0
        the start.
    **kwargs
        as for ``maximize``.

    Returns
    -------
    OptimizeResult
        with ``value`` and ``history`` in the objective's own sign.
    """

    def negated(params):
        value, aux = objective(params)
        return -value, aux

    result = maximize(negated, params0, **kwargs)
    return dataclasses.replace(result, value=-result.value, history=-result.history)


def optimize_design(
    build: Callable, raw0, y0, T, *, objective: dict | None = None, **maximize_kwargs
) -> DesignResult:
    """Maximise ``speed_objective`` over raw design parameters.

    Parameters
    ----------
    build
        raw -> (vehicle, rotor), e.g. ``lambda raw: (vehicle, waveform.rotor(raw))`` for a
        rotor waveform (``mlvjax.design.FourierWaveform``, ...) or
        ``lambda raw: (design.vehicle(raw), rotor)`` for a vehicle (``VehicleDesign``).
    raw0
        the start (a waveform's ``sinusoid()``, a design's ``initial()``).
    y0, T
        the initial state(s) and the horizon, as for ``speed_objective``.
    objective
        keyword arguments of ``speed_objective`` (measure, aggregate, settings, batch; a
        batch of initial states y0 has each gradient spread over the devices by default).
    **maximize_kwargs
        the rest goes to ``maximize``.

    Returns
    -------
    DesignResult
        ``maximize``'s result and the best design.
    """
    objective = dict(objective or {})

    def fn(raw, y=y0):
        vehicle, rotor = build(raw)
        return speed_objective(vehicle, rotor, y, T, **objective)

    result = maximize(fn, raw0, **maximize_kwargs)
    vehicle, rotor = build(result.params)
    fields = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    return DesignResult(**fields, vehicle=vehicle, rotor=rotor)
