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

It serves solves of explicit FSAL Runge-Kutta methods (Tsit5, Dopri5, ...) saved at given
times (``SaveAt(t0=, ts=, t1=)``, ``EnsembleEngine.supports``): ``solve_lanes`` is an
ordinary while loop (forward mode passes through it), ``solve_final`` the same solve with
its final and saved states differentiable in reverse mode by a discrete adjoint.
"""

import math
import typing

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import CustomVJPPrimal, SymbolicZero

from .._batching import map_chunks
from .._hold import hold
from ._settings import SolverSettings, usual_error_scale
from ._solution import Outcome, mark_unreached, result_code

_SUCCESS = int(result_code(diffrax.RESULTS.successful))
_MAX_STEPS = int(result_code(diffrax.RESULTS.max_steps_reached))
_RENORMALISE_EVERY = 8  # loop iterations between renormalisations (see _Lockstep)
# the most loop iterations whose steps a chunk's tape keeps (the segments that cover them):
# the tape is allocated and zeroed whole before the steps are known, so a chunk takes no
# more than solves like the standard batch's to T = 200 need (up to ~4400 iterations);
# longer ones solve their earlier segments again
_TAPE_ITERATIONS = 6000


class TracedOnce:
    """``rows(t, y, *args)`` traced once per structure of its arguments, as one ``jax.jit``
    call over their arrays (the other leaves closed over). A solve evaluates its vector field
    in every stage of the forward steps, the backward pass's replays and every step's VJP:
    called, not inlined, it is one equation in the solve's jaxpr, which JAX differentiates
    and batches as one call (its JVP and batched jaxprs cached) instead of each inlined
    copy's equations (a vector field built by autodiff, such as GeneralForm's, has over a
    thousand); XLA inlines the calls, so the program it runs is the same."""

    def __init__(self, rows):
        self.rows, self.cache = rows, {}

    def __call__(self, t, y, *args):
        dyn, static = eqx.partition(args, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(static)
        key = (treedef, tuple(leaves))
        try:
            fn = self.cache.get(key)
        except TypeError:  # an unhashable leaf: traced as it comes
            return self.rows(t, y, *args)
        if fn is None:
            rows = self.rows
            fn = self.cache[key] = jax.jit(lambda t, y, dyn: rows(t, y, *eqx.combine(dyn, static)))
        return fn(t, y, dyn)


class Driven(typing.NamedTuple):
    """A vector field on rows whose last argument enters through a function of time alone,
    ``rows(t, y, *args) = rates(drive(t, args[-1]), y, *args[:-1])`` (a rotor through its
    k'(t)). ``drive(t, last)`` takes t of any shape with the lanes along its last axis and
    returns that shape; ``rates(d, y (n, C), *rest)`` -> (n, C). The lockstep loop then
    evaluates the drive at a step's stage times in one operation (``_Lockstep.drives``)
    instead of inside each stage's kernel: the same values, and a forward step's program
    two fifths smaller with a 16-harmonic Fourier rotor."""

    drive: typing.Callable
    rates: typing.Callable

    def __call__(self, t, y, *args):
        return self.rates(self.drive(t, args[-1]), y, *args[:-1])


def _lane_and_rows(vf, rows_vf, lane_axes):
    """(vf, rows): one lane's vector field and all lanes' at once (``rows_vf``, a function or
    a ``Driven`` field, or vf mapped over the lanes), each traced once (``TracedOnce``, a
    ``Driven`` field's rates; a function already so is kept, so that the engines of one
    solve share its traces)."""

    def once(fn):
        return fn if isinstance(fn, TracedOnce) else TracedOnce(fn)

    vf = once(vf)
    if isinstance(rows_vf, Driven):
        return vf, Driven(rows_vf.drive, once(rows_vf.rates))
    return vf, once(rows_vf or eqx.filter_vmap(vf, in_axes=(0, 1) + tuple(lane_axes), out_axes=1))


def _stages(tableau):
    """The tableau as Python floats: a (list of rows), b_sol, b_error, c (without c1 = 0)."""
    a = [np.asarray(row, dtype=np.float64).tolist() for row in tableau.a_lower]
    return (
        a,
        np.asarray(tableau.b_sol).tolist(),
        np.asarray(tableau.b_error).tolist(),
        np.asarray(tableau.c).tolist(),
    )


def _weighted(fs, weights):
    """sum_i w_i f_i over the stages with a non-zero weight."""
    terms = [w * f for w, f in zip(weights, fs) if w != 0.0]
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


_CLIP_ULPS = 100  # diffrax rounds a step's end to t1 above t1 less this many ulp
_TINY_BITS = int(np.float64(np.finfo(np.float64).tiny).view(np.int64))
_INF_BITS = int(np.float64(np.inf).view(np.int64))


def _prevbefore_chain(t1):
    """equinox's ``prevbefore`` applied _CLIP_ULPS times, as diffrax computes the floor."""
    return jax.lax.fori_loop(0, _CLIP_ULPS, lambda _, x: eqxi.prevbefore(x), t1)


def _t1_clip_floor(t1):
    """t1 less 100 ulp, where diffrax rounds a step's end to t1: diffrax's chain of 100
    ``prevbefore`` calls, in closed form. Where every float on the way is normal and finite
    (|t1| at least 100 floats above the smallest normal and below infinity) each call steps
    the bits of t1 by one, so the floor is 100 steps toward -inf at once; elsewhere (zero,
    subnormals, which prevbefore flushes, and the ends of the range) the chain itself.
    Unrolled, the chain would be some 1,500 operations of every solve program, a third of
    a small one's compile time."""
    t1 = jax.lax.stop_gradient(t1)  # the floor is only compared against
    bits = jax.lax.bitcast_convert_type(t1, jnp.int64)
    mag = bits & np.int64(2**63 - 1)
    normal = (mag >= _TINY_BITS + _CLIP_ULPS) & (mag <= _INF_BITS - _CLIP_ULPS)

    def stepped(t1):  # toward -inf: a positive t1's bits down, a negative one's up
        step = jnp.where(bits < 0, _CLIP_ULPS, -_CLIP_ULPS).astype(jnp.int64)
        return jax.lax.bitcast_convert_type(bits + step, t1.dtype)

    return jax.lax.cond(normal, stepped, _prevbefore_chain, t1)


class _Lockstep:
    """The pieces of a lockstep solve of C lanes: the vector field on rows, the first
    step, and one loop iteration (an RK step per lane, accepted or rejected by diffrax's
    controller rule). The lane state is a dict: tprev, tnext (C,), y, f (n, C: the state
    and its rate, first same as last), n_steps, n_acc (C,), and for a ``Driven`` field
    drives (stages - 1, C: its drive at the next step's stage times). ``rows_vf(t (C,), y
    (n, C), *args)``, when given, is the vector field of all lanes at once (the form's
    ``rates``, a function or ``Driven``); otherwise ``vf`` is mapped over the lanes.
    ``renormalise`` = (interval, fn), when given: ``fn(y rows, f rows, *args)`` -> (y
    rows, f rows) replaces a lane's state and rate at the end of its first accepted step
    past each multiple of interval after t0 (next due time in the lane state's t_renorm)
    that falls on a loop iteration which is a multiple of _RENORMALISE_EVERY (the chunk's
    count in the lane state's iteration).
    ``error_scale(y0, y1, rtol, atol)``: each entry's error scale (None: atol + rtol
    max(|y0|, |y1|)), as ``SolverSettings.controller``. ``held_stages``: the forward
    steps' stages held (the form's ``held_stages``)."""

    def __init__(
        self,
        vf,
        settings: SolverSettings,
        lane_axes,
        t0,
        t1,
        dtype,
        rows_vf=None,
        renormalise=None,
        error_scale=None,
        held_stages=False,
    ):
        solver = typing.cast(diffrax.AbstractERK, settings.solver)  # supports() checked it
        # one lane's vector field, for the first step (diffrax's controller calls it four
        # times), and the rows
        self.vf, self.rows = _lane_and_rows(vf, rows_vf, lane_axes)
        self.settings, self.lane_axes = settings, tuple(lane_axes)
        self.a, self.b_sol, self.b_err, self.c = _stages(solver.tableau)
        self.error_order = solver.error_order(diffrax.ODETerm(lambda t, y, args: y))
        self.t0 = jnp.asarray(t0, dtype)
        self.t1 = jnp.asarray(t1, dtype)
        self.clip_floor = _t1_clip_floor(self.t1)
        self.renormalise = renormalise
        self.error_scale = error_scale
        self.held_stages = held_stages

    def f(self, t, y, args):
        return self.rows(t, y, *args)

    def init(self, y0, args) -> dict:
        settings, solver = self.settings, self.settings.solver
        n_lanes = y0.shape[0]
        t0, t1 = self.t0, self.t1
        if settings.dt0 is None:  # diffrax's own initial step, lane by lane
            term = diffrax.ODETerm(lambda t, y, args: self.vf(t, y, *args))
            controller = settings.controller(self.error_scale)

            def first_step(y0_lane, *lane_args):
                return controller.init(
                    term, t0, t1, y0_lane, None, lane_args, solver.func, self.error_order
                )[0]

            tnext = eqx.filter_vmap(first_step, in_axes=(0,) + self.lane_axes)(y0, *args)
        else:
            tnext = jnp.full((n_lanes,), t0 + settings.dt0)
        tprev = jnp.full((n_lanes,), t0)
        zeros = jnp.zeros((n_lanes,), jnp.int32)
        y = y0.T
        s = dict(
            tprev=tprev,
            tnext=jnp.minimum(tnext, t1),
            y=y,
            f=self.f(tprev, y, args),
            n_steps=zeros,
            n_acc=zeros,
        )
        if isinstance(self.rows, Driven):
            s["drives"] = self.drives(s["tprev"], s["tnext"], args)
        if self.renormalise:
            s["t_renorm"] = tprev + self.renormalise[0]
            s["iteration"] = jnp.asarray(0, jnp.int32)
        return s

    def drives(self, tp, tn, args):
        """A ``Driven`` field's drive at the stage times after the first of a step from tp to
        tn, (stages - 1, C). The lane state carries those of its next step: the loop's
        boundary keeps them one operation, which XLA would otherwise split into each
        stage's kernel (the same work, and every stage's copy of the drive's code)."""
        dt = tn - tp
        return self.rows.drive(jnp.stack([tp + ci * dt for ci in self.c]), args[-1])

    def active(self, s):
        return (s["tprev"] < self.t1) & (s["n_steps"] < self.settings.max_steps)

    def stages(self, tp, dt, y, f1, args, held=False, drives=None):
        """The RK stages of a step from (tp, y) of size dt, f1 = f(tp, y) given; ``held``:
        each stage's state and rate materialised once (``hold``); ``drives``: a ``Driven``
        field's drive at the times of the stages after the first (``drives``), where the
        caller has them. The step's VJP evaluates the drive in each stage instead: there
        its transpose, a small matrix product a stage for a Fourier rotor, is faster than
        one larger product for the whole step."""
        keep = hold if held else (lambda x: x)
        if drives is None:
            rate = lambda i, y: self.f(tp + self.c[i] * dt, y, args)  # noqa: E731
        else:
            rate = lambda i, y: self.rows.rates(drives[i], y, *args[:-1])  # noqa: E731
        fs = [keep(f1)]
        for i, row in enumerate(self.a):
            fs.append(keep(rate(i, keep(y + dt * _weighted(fs, row)))))
        return fs

    def step_state(self, tp, dt, y, args):
        """y after an RK step from (tp, y): the map the discrete adjoint differentiates.
        Its stages are held: each stage's state and rate feed the later stages, and in the
        step's VJP XLA's CPU runtime would otherwise recompute them and their cotangents in
        every kernel that uses them (the backward pass about 2x faster; the forward pass,
        which computes each once anyway, is slower held)."""
        return self.step_and_stages(tp, dt, y, args)[0]

    def step_and_stages(self, tp, dt, y, args):
        """(y after the step, its stages times dt (stages, n, C)): the step and what its
        dense interpolation reads, with the stages held (see ``step_state``)."""
        fs = self.stages(tp, dt, y, self.f(tp, y, args), args, held=True)
        return y + dt * _weighted(fs, self.b_sol), jnp.stack(fs) * dt

    def advance(self, s, args):
        """One loop iteration; returns the new lane state, the accepted lanes, the step's
        (tp, tn) and its stages."""
        rtol, atol, t1 = self.settings.rtol, self.settings.atol, self.t1
        active = self.active(s)
        tp, tn, y, f1 = s["tprev"], s["tnext"], s["y"], s["f"]
        dt = tn - tp
        fs = self.stages(tp, dt, y, f1, args, held=self.held_stages, drives=s.get("drives"))
        y_new = y + dt * _weighted(fs, self.b_sol)  # the last stage is f(tn, y_new): FSAL
        y_err = dt * _weighted(fs, self.b_err)
        # diffrax's PIDController (icoeff 1, pcoeff = dcoeff = 0) and _integrate's clip
        y_err = jnp.where(jnp.isnan(y_err), jnp.inf, y_err)
        y_scale = jnp.where(jnp.any(jnp.isnan(y_new), axis=0), y, y_new)
        scale = (self.error_scale or usual_error_scale)(y, y_scale, rtol, atol)
        scaled_error = jnp.sqrt(jnp.mean((y_err / scale) ** 2, axis=0))
        keep = scaled_error < 1
        # the step factor without derivatives, as diffrax's controller: forward mode then
        # differentiates the computed map with its steps held, as the discrete adjoint does
        factor = jax.lax.stop_gradient(
            jnp.clip(
                0.9 * (1 / scaled_error) ** (1 / self.error_order),
                jnp.where(keep, 1.0, 0.2),
                jnp.where(keep, 10.0, 0.9),
            )
        )
        next_t0 = jnp.where(keep, tn, tp)
        new_tprev = jnp.minimum(next_t0, t1)
        new_tnext = next_t0 + dt * factor
        new_tnext = jnp.where(
            new_tnext > self.clip_floor,
            jnp.where(keep, t1, new_tprev + 0.5 * (t1 - new_tprev)),
            new_tnext,
        )
        accept = active & keep
        y_next, f_next = y_new, fs[-1]
        out = {}
        if self.renormalise:
            interval, fn = self.renormalise
            # due lanes wait for the next iteration that is a multiple of _RENORMALISE_EVERY:
            # one renormalisation of the chunk every few iterations instead of one each
            # (some lane of a chunk is due in nearly every iteration)
            past = accept & (tn >= s["t_renorm"])
            now = (s["iteration"] % _RENORMALISE_EVERY == 0) & jnp.any(past)
            due = now & past

            def renormalised():
                y_r, f_r = fn(list(y_new), list(f_next), *args)
                return jnp.where(due, jnp.stack(y_r), y_new), jnp.where(due, jnp.stack(f_r), f_next)

            y_next, f_next = jax.lax.cond(now, renormalised, lambda: (y_new, f_next))
            out["iteration"] = s["iteration"] + 1
            passed = jnp.floor((tn - s["t_renorm"]) / interval) + 1  # the next due time > tn
            out["t_renorm"] = jnp.where(due, s["t_renorm"] + passed * interval, s["t_renorm"])
        out.update(
            tprev=jnp.where(active, new_tprev, tp),
            tnext=jnp.where(active, new_tnext, tn),
            y=jnp.where(accept, y_next, y),
            f=jnp.where(accept, f_next, f1),
            n_steps=s["n_steps"] + active,
            n_acc=s["n_acc"] + accept,
        )
        if "drives" in s:  # those of the next step
            out["drives"] = self.drives(out["tprev"], out["tnext"], args)
        return out, accept, (tp, tn, y, y_new, fs)

    def outcome(self, s):
        """(result code, num_steps, num_accepted, num_rejected) per lane."""
        result = jnp.where(s["tprev"] >= self.t1, _SUCCESS, _MAX_STEPS).astype(jnp.int32)
        return result, s["n_steps"], s["n_acc"], s["n_steps"] - s["n_acc"]


class _Saves:
    """The saves of a lockstep solve at the requested times ``saveat.subs.ts``: a (C, n_ts,
    n) buffer, filled as each accepted step passes save times, by the solver's dense
    interpolation of that step; then the outputs with the t0 and t1 saves, as diffrax's."""

    def __init__(self, settings: SolverSettings, saveat, t0, n_lanes, n, dtype):
        self.ts = saveat.subs.ts
        self.n_ts = 0 if self.ts is None else self.ts.shape[0]
        self.subs, self.t0, self.n_lanes, self.n, self.dtype = saveat.subs, t0, n_lanes, n, dtype
        self.interp_cls = settings.solver.interpolation_cls

    def init(self):
        """(saved (C, n_ts, n), index (C,): each lane's next save)."""
        return (
            jnp.full((self.n_lanes, max(self.n_ts, 1), self.n), jnp.inf, self.dtype),
            jnp.zeros((self.n_lanes,), jnp.int32),
        )

    def interpolate(self, tp, tn, y, y_new, ks, t):
        """The step from (tp, y) to (tn, y_new) with stages ks (stages, n, C) at the times t
        (C,), by the solver's dense interpolation (linear in y, y_new and ks): (n, C)."""

        def lane(tl, tr, yl, yr, k, tq):
            return self.interp_cls(t0=tl, t1=tr, y0=yl, y1=yr, k=k).evaluate(tq)

        return jax.vmap(lane, in_axes=(0, 0, 1, 1, 2, 0), out_axes=1)(tp, tn, y, y_new, ks, t)

    def _at(self, index):
        return self.ts[jnp.clip(index, 0, self.n_ts - 1)]

    def update(self, carry, accept, tp, tn, y, y_new, fs):
        """The saves at the times in (tp, tn] of the lanes that accepted the step."""
        if not self.n_ts:
            return carry
        n_ts, lanes = self.n_ts, jnp.arange(self.n_lanes)
        ks = jnp.stack(fs) * (tn - tp)

        def pending(state):
            return accept & (state[1] < n_ts) & (self._at(state[1]) <= tn)

        def save_one(state):
            saved, index = state
            todo = pending(state)
            y_q = self.interpolate(tp, tn, y, y_new, ks, self._at(index))
            where = jnp.where(todo, index, n_ts)  # out of bounds: dropped
            saved = saved.at[lanes, where].set(y_q.T, mode="drop")  # contiguous rows of n
            return saved, index + todo

        return jax.lax.while_loop(lambda st: jnp.any(pending(st)), save_one, carry)

    def cotangents(self, g_saved, index, accept, tp, tn, y, y_new, ks):
        """The cotangents on (y, y_new, ks) of the saves one accepted step made, walked back
        from each lane's ``index`` (its last save + 1) to its first save in the step (a
        time > tp, or >= t0 for a lane's first step); returns them and the new index."""
        lanes = jnp.arange(self.n_lanes)
        first = tp <= self.t0

        def pending(state):
            i = state[0] - 1
            return accept & (i >= 0) & ((self._at(i) > tp) | first)

        def back_one(state):
            index, g_y, g_yn, g_k = state
            todo = pending(state)
            i = index - 1
            cot = jnp.where(todo, g_saved[lanes, jnp.maximum(i, 0)].T, 0.0)  # (n, C)
            _, vjp = jax.vjp(
                lambda a, b, k: self.interpolate(tp, tn, a, b, k, self._at(i)), y, y_new, ks
            )
            # masked: a lane not saving may have a step of size 0 (0/0 in its coefficients)
            dy, dyn, dk = (jnp.where(todo, d, 0.0) for d in vjp(cot))
            return index - todo, g_y + dy, g_yn + dyn, g_k + dk

        zeros = (jnp.zeros_like(y), jnp.zeros_like(y_new), jnp.zeros_like(ks))
        index, *gs = jax.lax.while_loop(lambda st: jnp.any(pending(st)), back_one, (index, *zeros))
        return index, gs

    def outputs(self, carry, y0, t_end, y_end, reached):
        """(ts (C, n_save), ys (C, n_save, n)) from the saves, y0 (C, n) and where each lane
        ended (t_end (C,), y_end (C, n)); unreached saves inf."""
        saved, index = carry
        n_lanes, subs = self.n_lanes, self.subs
        parts_t, parts_y, parts_reached = [], [], []
        if subs.t0:
            parts_t.append(jnp.full((n_lanes, 1), self.t0))
            parts_y.append(y0[:, None, :])
            parts_reached.append(jnp.ones((n_lanes, 1), bool))
        if self.n_ts:
            done = jnp.arange(self.n_ts) < index[:, None]
            parts_t.append(jnp.where(done, self.ts, jnp.inf))
            parts_y.append(saved)  # (C, n_ts, n)
            parts_reached.append(done)
        if subs.t1:
            parts_t.append(t_end[:, None])  # where a failed lane stopped, as diffrax
            parts_y.append(y_end[:, None, :])
            parts_reached.append(reached[:, None])
        ts = jnp.concatenate(parts_t, axis=1)
        ys = jnp.concatenate(parts_y, axis=1)
        return ts, mark_unreached(ys, ~jnp.concatenate(parts_reached, axis=1)[..., None])


def solve_lanes(
    vf,
    settings: SolverSettings,
    args,
    lane_axes,
    y0,
    t0,
    t1,
    saveat,
    rows_vf=None,
    renormalise=None,
    error_scale=None,
    held_stages=False,
) -> Outcome:
    """Solve a chunk of lanes in lockstep, as an ordinary while loop (forward mode passes
    through it; ``solve_final`` is the same solve differentiable in reverse mode).

    vf(t, y, *args): the vector field of one trajectory; args: its arguments, batched along
    a leading lane axis as ``lane_axes`` says (one ``eqx.filter_vmap`` in_axes entry per
    arg); y0: (C, n); rows_vf: the vector field of all lanes at once (see ``_Lockstep``).
    Returns the ``Outcome`` (ts (C, n_save), ys (C, n_save, n), per-lane result and step
    counts), like ``vmap`` of one diffrax solve, unreached saves inf. renormalise,
    error_scale, held_stages: see ``_Lockstep`` (the saves interpolate each step as it was
    taken, before the renormalisation).
    """
    n_lanes, n = y0.shape
    engine = _Lockstep(
        vf, settings, lane_axes, t0, t1, y0.dtype, rows_vf, renormalise, error_scale, held_stages
    )
    saves = _Saves(settings, saveat, engine.t0, n_lanes, n, y0.dtype)

    def body(carry):
        s, sv = carry
        s_new, accept, (tp, tn, y, y_new, fs) = engine.advance(s, args)
        return s_new, saves.update(sv, accept, tp, tn, y, y_new, fs)

    s, sv = jax.lax.while_loop(
        lambda c: jnp.any(engine.active(c[0])), body, (engine.init(y0, args), saves.init())
    )
    result, n_steps, n_acc, n_rej = engine.outcome(s)
    ts, ys = saves.outputs(sv, y0, s["tprev"], s["y"].T, result == _SUCCESS)
    return Outcome(ts, ys, result, n_steps, n_acc, n_rej)


class _DiscreteAdjoint:
    """The reverse-mode solve of ``solve_final``: its forward pass (the lockstep loop, with
    checkpoints and a tape of its steps when recording) and its backward pass (the steps
    walked back with the VJP of one Runge-Kutta step of the accepted lanes).

    The forward pass keeps the lane state every K iterations (K ~ sqrt(max_steps)) and, in a
    ring of as many K-iteration segments as ``tape_bytes`` holds (at most those covering
    _TAPE_ITERATIONS), its steps (tp, dt, y, accepted); the backward pass takes each
    segment's steps, last first, from that tape or else by replaying the segment from its
    checkpoint. equinox's checkpointed while loop (``eqxi.while_loop(kind="checkpointed")``)
    is not used: it transposes the whole loop body, controller and saves included, where
    this one differentiates only each accepted lane's step, reads a tape and replays the
    steps in lockstep.
    """

    def __init__(
        self,
        vf,
        settings,
        args,
        lane_axes,
        y0,
        t0,
        t1,
        rows_vf,
        error_scale,
        tape_bytes,
        saveat,
        held_stages,
    ):
        self.settings, self.lane_axes = settings, lane_axes
        # one lane function, and the rows function mapped from it, for the forward and
        # backward passes' engines: the vector field traced once
        self.vf, self.rows_vf = _lane_and_rows(vf, rows_vf, lane_axes)
        self.error_scale, self.held_stages, self.saveat = error_scale, held_stages, saveat
        self.dyn, self.static = eqx.partition(args, eqx.is_inexact_array)
        consts = (settings, jnp.asarray(t0, y0.dtype), jnp.asarray(t1, y0.dtype), saveat)
        self.cdyn, self.cstatic = eqx.partition(consts, eqx.is_inexact_array)
        self.K = max(16, math.isqrt(settings.max_steps) + 1)
        self.n_ck = -(-settings.max_steps // self.K) + 1
        self.n_lanes, self.n = y0.shape
        self.dtype = y0.dtype
        self.n_tape = min(
            self.n_ck,
            -(-_TAPE_ITERATIONS // self.K),
            tape_bytes // (self.K * self.n_lanes * ((self.n + 2) * y0.dtype.itemsize + 1)),
        )

    def engine(self, cdyn):
        settings, t0, t1, _ = eqx.combine(cdyn, self.cstatic)
        return _Lockstep(
            self.vf,
            settings,
            self.lane_axes,
            t0,
            t1,
            self.dtype,
            self.rows_vf,
            error_scale=self.error_scale,
            held_stages=self.held_stages,
        )

    def saves(self, cdyn):
        _, t0, _, saveat = eqx.combine(cdyn, self.cstatic)
        return _Saves(self.settings, saveat, t0, self.n_lanes, self.n, self.dtype)

    def steps_buffer(self, shape):
        """(tp, dt, y, accept) of shape + (K, ...) iterations: a segment's steps."""
        K, n, C, dtype = self.K, self.n, self.n_lanes, self.dtype
        return (
            jnp.zeros(shape + (K, C), dtype),
            jnp.zeros(shape + (K, C), dtype),
            jnp.zeros(shape + (K, n, C), dtype),
            jnp.zeros(shape + (K, C), bool),
        )

    def forward(self, dyn, static, y0, cdyn, record):
        """(y1 (C, n), t_end, result, n_steps, n_acc, n_rej, saved, index), and with
        ``record`` the checkpoints, the tape and the iteration count; the chunk's args are
        eqx.combine(dyn, static)."""
        K, n_ck, n_tape = self.K, self.n_ck, self.n_tape
        eng, args = self.engine(cdyn), eqx.combine(dyn, static)
        saves = self.saves(cdyn)
        s0 = eng.init(y0, args)
        ck = jax.tree.map(lambda x: jnp.zeros((n_ck,) + x.shape, x.dtype), s0) if record else None
        tape = self.steps_buffer((n_tape,)) if record and n_tape else None

        def body(c):
            s, it, ck, tape, sv = c
            if record:
                ck = jax.lax.cond(
                    it % K == 0,
                    lambda: jax.tree.map(lambda b, x: b.at[it // K].set(x), ck, s),
                    lambda: ck,
                )
            s_new, accept, (tp, tn, y, y_new, fs) = eng.advance(s, args)
            if tape is not None:  # the last n_tape segments' steps, slot (it // K) % n_tape
                slot, j = (it // K) % n_tape, it % K
                tape = jax.tree.map(
                    lambda b, x: b.at[slot, j].set(x), tape, (tp, tn - tp, y, accept)
                )
            return s_new, it + 1, ck, tape, saves.update(sv, accept, tp, tn, y, y_new, fs)

        s, n_it, ck, tape, sv = jax.lax.while_loop(
            lambda c: jnp.any(eng.active(c[0])),
            body,
            (s0, jnp.asarray(0, jnp.int32), ck, tape, saves.init()),
        )
        return (s["y"].T, s["tprev"], *eng.outcome(s), *sv), (ck, tape, n_it)

    def backward(
        self, dyn_all, static, y0, cdyn, ck, tape, n_it, y1, index, perturbed, g_y1, g_saved
    ):
        """The cotangents of (dyn, y0, cdyn) from those of the final states g_y1 (C, n) and
        of the saves g_saved (C, n_ts, n; None: no cotangent on them)."""
        K, n_tape, n_lanes = self.K, self.n_tape, self.n_lanes
        eng, args = self.engine(cdyn), eqx.combine(dyn_all, static)
        saves = self.saves(cdyn)
        # cotangents for the differentiated leaves only (the others' cost nothing: a
        # Fourier rotor's period, say, or a vehicle not differentiated)
        dyn, fixed = eqx.partition(dyn_all, perturbed)
        static = eqx.combine(fixed, static)
        lam_dyn = jax.tree.map(jnp.zeros_like, dyn)
        n_seg = (n_it + K - 1) // K

        def segment(c):
            k, lam, lam_dyn, index = c
            m = jnp.minimum(K, n_it - k * K)

            def replay():  # the segment's steps again, from its checkpoint
                def one(j, c):
                    s, (tps, dts, ys, accs) = c
                    s_new, accept, (tp, tn, y, _, _) = eng.advance(s, args)
                    return s_new, (
                        tps.at[j].set(tp),
                        dts.at[j].set(tn - tp),
                        ys.at[j].set(y),
                        accs.at[j].set(accept),
                    )

                return jax.lax.fori_loop(
                    0, m, one, (jax.tree.map(lambda b: b[k], ck), self.steps_buffer(()))
                )[1]

            if tape is None:
                tps, dts, ys, accs = replay()
            else:  # the forward pass's own record of the last n_tape segments
                tps, dts, ys, accs = jax.lax.cond(
                    k >= n_seg - n_tape, lambda: jax.tree.map(lambda b: b[k % n_tape], tape), replay
                )

            def back(i, c):
                lam, lam_dyn, index = c
                j = m - 1 - i
                acc = accs[j]
                # the step's entries of the tape, materialised once: XLA's CPU runtime would
                # otherwise fuse their dynamic slices into each of the step VJP's kernels
                tp, dt, y = hold(tps[j], dts[j], ys[j])
                lam_acc = jnp.where(acc, lam, 0.0)
                if g_saved is None:
                    _, vjp = jax.vjp(
                        lambda y, d: eng.step_state(tp, dt, y, eqx.combine(d, static)), y, dyn
                    )
                    dy, dd = vjp(lam_acc)
                else:  # the saves this step made enter through its dense interpolation
                    (y_new, ks), vjp = jax.vjp(
                        lambda y, d: eng.step_and_stages(tp, dt, y, eqx.combine(d, static)), y, dyn
                    )
                    index, (g_y, g_yn, g_k) = saves.cotangents(
                        g_saved, index, acc, tp, tp + dt, y, y_new, ks
                    )
                    dy, dd = vjp((lam_acc + g_yn, g_k))
                    dy = dy + g_y
                return jnp.where(acc, dy, lam), jax.tree.map(jnp.add, lam_dyn, dd), index

            lam, lam_dyn, index = jax.lax.fori_loop(0, m, back, (lam, lam_dyn, index))
            return k - 1, lam, lam_dyn, index

        _, lam, lam_dyn, _ = jax.lax.while_loop(
            lambda c: c[0] >= 0, segment, (n_seg - 1, g_y1.T, lam_dyn, index)
        )
        # t0, t1: the continuous cotangents; the tolerances, dt0 and the save times: none
        g_t0 = -jnp.sum(lam * eng.f(jnp.full((n_lanes,), eng.t0), y0.T, args))
        g_t1 = jnp.sum(g_y1.T * eng.f(jnp.full((n_lanes,), eng.t1), y1.T, args))
        g_settings, g_saveat = jax.tree.map(jnp.zeros_like, (cdyn[0], cdyn[3]))
        return lam_dyn, lam.T, (g_settings, g_t0, g_t1, g_saveat)


def solve_final(
    vf,
    settings: SolverSettings,
    args,
    lane_axes,
    y0,
    t0,
    t1,
    rows_vf=None,
    error_scale=None,
    tape_bytes=0,
    saveat=None,
    held_stages=False,
    n_chunks=1,
) -> Outcome:
    """Lanes solved as ``solve_lanes`` (same steps, same numbers; saveat: default
    ``SaveAt(t1=True)``), in ``n_chunks`` chunks of equal size one after the other, their
    final and saved states differentiable in reverse mode by a discrete adjoint
    (``_DiscreteAdjoint``, chunk by chunk): a cotangent on a save at ``saveat``'s ts enters
    the backward pass at the step that made it, through the VJP of its dense interpolation.
    ``tape_bytes``: each chunk's.

    Step sizes and accept decisions are held fixed, as diffrax's controller does (its step
    factor is under ``stop_gradient``), so the gradient is that of the computed map, the
    one diffrax's ``RecursiveCheckpointAdjoint`` gives. Only the leaves of args that the
    caller differentiates get cotangents (JAX's symbolic zeros tell the others, which the
    step VJPs then treat as constants). Cotangents for t0 and t1 are the continuous ones
    (-lambda(t0) . f(t0, y0), g . f(t1, y1)); none for the tolerances or the save times.
    Forward mode (``jax.jvp``) is JAX's error for a custom VJP (``simulate`` names the
    setting, ``SolverSettings(adjoint=diffrax.ForwardMode())``, under which the engine
    solves by ``solve_lanes``). The chunks' loop (``lax.map``) is inside the custom VJP:
    JAX's linearisation of a map around it would partially evaluate the forward pass's
    while loop again, several times over (about as long as tracing the solve).
    """
    saveat = diffrax.SaveAt(t1=True) if saveat is None else saveat
    n_total, n = y0.shape
    n_lanes = n_total // n_chunks
    adj = _DiscreteAdjoint(
        vf,
        settings,
        args,
        lane_axes,
        y0[:n_lanes],
        t0,
        t1,
        rows_vf,
        error_scale,
        tape_bytes,
        saveat,
        held_stages,
    )

    # the args' arrays that are not differentiated (integer ones): split into chunks too
    static_arrays, static_rest = eqx.partition(adj.static, eqx.is_array)

    def over_chunks(fn, dyn, lanes, stacked=None):
        """fn(dyn, static, lanes, stacked) of each chunk, the outputs stacked (n_chunks,
        ...): the lane-batched parts of the args and ``lanes`` (chunk-major, (n_chunks * C,
        ...)) split into the chunks, ``stacked`` ((n_chunks, ...)) sliced alike, the rest
        shared."""
        k = len(lane_axes)

        def one(parts, stacked):
            static = eqx.combine(parts[k : 2 * k], static_rest)
            return fn(parts[:k], static, parts[2 * k], stacked)

        parts, axes = (*dyn, *static_arrays, lanes), (*lane_axes, *lane_axes, 0)
        return map_chunks(one, parts, axes, n_chunks, stacked)

    def lanes_of(x):  # (n_chunks, C, ...) -> (n_chunks * C, ...)
        return x.reshape((n_total,) + x.shape[2:])

    def forward(dyn, y0, cdyn, record):
        out, res = over_chunks(
            lambda d, static, y, _: adj.forward(d, static, y, cdyn, record), dyn, y0
        )
        return jax.tree.map(lanes_of, out), res

    @jax.custom_vjp
    def run(dyn, y0, cdyn):
        return forward(dyn, y0, cdyn, record=False)[0]

    def run_fwd(dyn, y0, cdyn):
        # symbolic zeros: which leaves of the arguments are differentiated (perturbed)
        is_primal = lambda x: isinstance(x, CustomVJPPrimal)  # noqa: E731
        perturbed = jax.tree.map(lambda p: p.perturbed, dyn, is_leaf=is_primal)
        dyn, y0, cdyn = jax.tree.map(lambda p: p.value, (dyn, y0, cdyn), is_leaf=is_primal)
        out, res = forward(dyn, y0, cdyn, record=True)
        return out, (dyn, y0, cdyn, res, out[0], out[7], perturbed)

    def run_bwd(res, g):
        dyn, y0, cdyn, per_chunk, y1, index, perturbed = res
        g_y1, g_saved = g[0], g[6]
        if isinstance(g_y1, SymbolicZero):
            g_y1 = jnp.zeros(g_y1.shape, g_y1.aval.dtype)
        g_saved = None if isinstance(g_saved, SymbolicZero) or not adj.saves(cdyn).n_ts else g_saved

        def chunk(dyn, static, lanes, per_chunk):
            y0, y1, index, g_y1, g_saved = lanes
            ck, tape, n_it = per_chunk
            return adj.backward(
                dyn, static, y0, cdyn, ck, tape, n_it, y1, index, perturbed, g_y1, g_saved
            )

        lam_dyn, lam_y0, g_consts = over_chunks(
            chunk, dyn, (y0, y1, index, g_y1, g_saved), per_chunk
        )
        # the chunks' cotangents: of lane-batched leaves joined, of shared ones summed
        lam_dyn = tuple(
            jax.tree.map(lambda x: jnp.sum(x, axis=0) if ax is None else lanes_of(x), part)
            for ax, part in zip(lane_axes, lam_dyn)
        )
        return lam_dyn, lanes_of(lam_y0), jax.tree.map(lambda x: jnp.sum(x, axis=0), g_consts)

    run.defvjp(run_fwd, run_bwd, symbolic_zeros=True)
    y1, t_end, result, n_steps, n_acc, n_rej, *sv = run(adj.dyn, y0, adj.cdyn)
    ts, ys = _Saves(settings, saveat, jnp.asarray(t0, y0.dtype), n_total, n, y0.dtype).outputs(
        sv, y0, jax.lax.stop_gradient(t_end), y1, result == _SUCCESS
    )
    return Outcome(jax.lax.stop_gradient(ts), ys, result, n_steps, n_acc, n_rej)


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
