"""The ensemble engine: a lockstep driver for diffrax's explicit Runge-Kutta methods.

A chunk of C trajectories is one ``(n_state, C)`` array stepped by one ``lax.while_loop``:
every lane has its own time, step size and accept mask (``jnp.where``), and the loop runs
until every lane is done. The vector field is evaluated on rows (``vmap`` with the lane axis
last), so each stage is a handful of wide array operations instead of diffrax's per-step
bookkeeping under ``vmap``, which costs about as much as the vector field itself.

What it reuses from diffrax, so the two engines step alike: the solver's Butcher tableau
(``solver.tableau``), its dense interpolation (``solver.interpolation_cls``, at the save
times only), its error order, and the initial step and I-controller rule of
``diffrax.PIDController`` (``controller.init``; safety 0.9, factors clipped to [0.2, 10],
a rejected step never grows, the RMS norm of the error scaled by atol + rtol max(|y0|, |y1|),
a non-finite error rejects the step, the end clipped within 100 ulp of t1). Result codes are
diffrax's (successful, max_steps_reached) and the step counts count the same steps.

It serves forward solves of explicit FSAL Runge-Kutta methods (Tsit5, Dopri5, ...) saved at
given times (``SaveAt(t0=, ts=, t1=)``); diffrax stays the engine for single solves, implicit
solvers, dense or per-step saves, events, and under JAX transformations (reverse-mode
gradients need diffrax's checkpointed loop).
"""

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np

from ._settings import SolverSettings
from ._solution import mark_unreached, result_code

_SUCCESS = int(result_code(diffrax.RESULTS.successful))
_MAX_STEPS = int(result_code(diffrax.RESULTS.max_steps_reached))


def unsupported_reason(settings: SolverSettings, saveat: diffrax.SaveAt) -> str | None:
    """Why the ensemble engine cannot run a solve with these settings, or None."""
    solver = settings.solver
    if not isinstance(solver, diffrax.AbstractERK) or isinstance(solver.tableau, tuple):
        return f"the solver {type(solver).__name__} is not an explicit Runge-Kutta method"
    if not solver.tableau.fsal:
        return f"the solver {type(solver).__name__} is not first-same-as-last"
    subs = saveat.subs
    if subs.steps or saveat.dense:
        return "it saves at given times only (not steps= or dense=)"
    return None


def _stages(tableau):
    """The tableau as Python floats: a (list of rows), b_sol, b_error, c (without c1 = 0)."""
    a = [np.asarray(row, dtype=np.float64).tolist() for row in tableau.a_lower]
    return (a, np.asarray(tableau.b_sol).tolist(), np.asarray(tableau.b_error).tolist(),
            np.asarray(tableau.c).tolist())


def _weighted(fs, weights):
    """sum_i w_i f_i over the stages with a non-zero weight."""
    terms = [w * f for w, f in zip(weights, fs) if w != 0.0]
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def _t1_clip_floor(t1):
    """t1 less 100 ulp, where diffrax rounds a step's end to t1."""
    floor = t1
    for _ in range(100):
        floor = eqxi.prevbefore(floor)
    return floor


def solve_lanes(vf, settings: SolverSettings, args, lane_axes, y0, t0, t1, saveat):
    """Solve a chunk of lanes in lockstep.

    vf(t, y, *args): the vector field of one trajectory; args: its arguments, batched along
    a leading lane axis as ``lane_axes`` says (one ``eqx.filter_vmap`` in_axes entry per
    arg); y0: (C, n).
    Returns (ts (C, n_save), ys (C, n_save, n), result (C,), num_steps, num_accepted,
    num_rejected), like ``vmap`` of one diffrax solve, unreached saves inf.
    """
    solver = settings.solver
    a, b_sol, b_err, c = _stages(solver.tableau)
    error_order = solver.error_order(diffrax.ODETerm(lambda t, y, args: y))
    n_lanes, n = y0.shape
    dtype = y0.dtype
    rows = eqx.filter_vmap(vf, in_axes=(0, 1) + tuple(lane_axes), out_axes=1)

    def f(t, y):
        return rows(t, y, *args)

    t0 = jnp.asarray(t0, dtype)
    t1 = jnp.asarray(t1, dtype)
    clip_floor = _t1_clip_floor(t1)
    rtol, atol = settings.rtol, settings.atol
    y = y0.T
    tprev = jnp.full((n_lanes,), t0)
    if settings.dt0 is None:  # diffrax's own initial step, lane by lane
        term = diffrax.ODETerm(lambda t, y, args: vf(t, y, *args))
        controller = settings.controller()

        def first_step(y0_lane, *lane_args):
            return controller.init(term, t0, t1, y0_lane, None, lane_args, solver.func,
                                   error_order)[0]

        tnext = eqx.filter_vmap(first_step, in_axes=(0,) + tuple(lane_axes))(y0, *args)
    else:
        tnext = jnp.full((n_lanes,), t0 + settings.dt0)
    tnext = jnp.minimum(tnext, t1)
    f0 = f(tprev, y)

    ts_req = saveat.subs.ts
    n_ts = 0 if ts_req is None else ts_req.shape[0]
    interp_cls = solver.interpolation_cls

    def interpolate(t_left, t_right, y_left, y_right, ks, t):
        lane = lambda tl, tr, yl, yr, k, tq: interp_cls(t0=tl, t1=tr, y0=yl, y1=yr, k=k).evaluate(tq)
        return jax.vmap(lane, in_axes=(0, 0, 1, 1, 2, 0), out_axes=1)(
            t_left, t_right, y_left, y_right, ks, t)

    zeros = jnp.zeros((n_lanes,), jnp.int32)
    carry = dict(tprev=tprev, tnext=tnext, y=y, f=f0, n_steps=zeros, n_acc=zeros,
                 saved=jnp.full((max(n_ts, 1), n, n_lanes), jnp.inf, dtype),
                 save_index=zeros)

    def active_lanes(s):
        return (s["tprev"] < t1) & (s["n_steps"] < settings.max_steps)

    def cond(s):
        return jnp.any(active_lanes(s))

    def body(s):
        active = active_lanes(s)
        tp, tn, y, f1 = s["tprev"], s["tnext"], s["y"], s["f"]
        dt = tn - tp
        fs = [f1]
        for row, ci in zip(a, c):
            fs.append(f(tp + ci * dt, y + dt * _weighted(fs, row)))
        y_new = y + dt * _weighted(fs, b_sol)  # the last stage is f(tn, y_new): FSAL
        y_err = dt * _weighted(fs, b_err)
        # diffrax's PIDController (icoeff 1, pcoeff = dcoeff = 0) and _integrate's clip
        y_err = jnp.where(jnp.isnan(y_err), jnp.inf, y_err)
        y_scale = jnp.where(jnp.any(jnp.isnan(y_new), axis=0), y, y_new)
        scale = atol + jnp.maximum(jnp.abs(y), jnp.abs(y_scale)) * rtol
        scaled_error = jnp.sqrt(jnp.mean((y_err / scale) ** 2, axis=0))
        keep = scaled_error < 1
        factor = jnp.clip(0.9 * (1 / scaled_error) ** (1 / error_order),
                          jnp.where(keep, 1.0, 0.2), jnp.where(keep, 10.0, 0.9))
        next_t0 = jnp.where(keep, tn, tp)
        new_tprev = jnp.minimum(next_t0, t1)
        new_tnext = next_t0 + dt * factor
        new_tnext = jnp.where(new_tnext > clip_floor,
                              jnp.where(keep, t1, new_tprev + 0.5 * (t1 - new_tprev)), new_tnext)
        accept = active & keep
        out = dict(s)
        if n_ts:
            out["saved"], out["save_index"] = _save(
                s["saved"], s["save_index"], accept, tp, tn, y, y_new, jnp.stack(fs) * dt)
        out["tprev"] = jnp.where(active, new_tprev, tp)
        out["tnext"] = jnp.where(active, new_tnext, tn)
        out["y"] = jnp.where(accept, y_new, y)
        out["f"] = jnp.where(accept, fs[-1], f1)
        out["n_steps"] = s["n_steps"] + active
        out["n_acc"] = s["n_acc"] + accept
        return out

    def _save(saved, index, accept, tp, tn, y, y_new, ks):
        lanes = jnp.arange(n_lanes)

        def pending(state):
            saved, index = state
            t_next_save = ts_req[jnp.minimum(index, n_ts - 1)]
            return accept & (index < n_ts) & (t_next_save <= tn)

        def save_one(state):
            saved, index = state
            todo = pending(state)
            t_q = ts_req[jnp.minimum(index, n_ts - 1)]
            y_q = interpolate(tp, tn, y, y_new, ks, t_q)
            where = jnp.where(todo, index, n_ts)  # out of bounds: dropped
            saved = saved.at[where, :, lanes].set(y_q.T, mode="drop")
            return saved, index + todo

        return jax.lax.while_loop(lambda st: jnp.any(pending(st)), save_one, (saved, index))

    s = jax.lax.while_loop(cond, body, carry)
    reached = s["tprev"] >= t1
    result = jnp.where(reached, _SUCCESS, _MAX_STEPS).astype(jnp.int32)
    parts_t, parts_y, parts_reached = [], [], []
    subs = saveat.subs
    if subs.t0:
        parts_t.append(jnp.full((n_lanes, 1), t0))
        parts_y.append(y0[:, None, :])
        parts_reached.append(jnp.ones((n_lanes, 1), bool))
    if n_ts:
        saved = jnp.arange(n_ts) < s["save_index"][:, None]
        parts_t.append(jnp.where(saved, ts_req, jnp.inf))
        parts_y.append(jnp.moveaxis(s["saved"], 2, 0))  # (C, n_ts, n)
        parts_reached.append(saved)
    if subs.t1:
        parts_t.append(s["tprev"][:, None])  # where a failed lane stopped, as diffrax
        parts_y.append(s["y"].T[:, None, :])
        parts_reached.append(reached[:, None])
    ts = jnp.concatenate(parts_t, axis=1)
    ys = jnp.concatenate(parts_y, axis=1)
    ys = mark_unreached(ys, ~jnp.concatenate(parts_reached, axis=1)[..., None])
    return ts, ys, result, s["n_steps"], s["n_acc"], s["n_steps"] - s["n_acc"]


def initial_difficulty(form, params, y0, params_axis):
    """A cheap predictor of a trajectory's step count: its initial speed |v1(0)| (in the
    canonical state, any form). The speed sets the time scale of the motion (the trailers
    snake with period ~ c / v1), so the step count grows with it; sorting a batch by it
    before chunking cuts the lockstep waste of the standard batch from 1.27x to 1.07x
    (chunks of 512; the initial rates or the Jacobian's norm predict it worse: 1.14-1.22x).
    """
    n_core = form.state_size(params.N)

    def one(p, y):
        return jnp.abs(form.to_phi(y[None, :n_core], p)[0, 0])

    return eqx.filter_vmap(one, in_axes=(params_axis, 0))(params, y0)
