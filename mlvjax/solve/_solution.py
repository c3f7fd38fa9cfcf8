"""What a solve returns: states, per-trajectory diffrax result codes and step counts."""

from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._batching import on_host
from .._checks import is_concrete
from ..model import theta_from_phi
from ._forms import AbstractForm, WithPose

# diffrax's documented result names (diffrax.RESULTS); codes by public pytree flattening
_DIFFRAX_RESULTS = (
    "successful",
    "max_steps_reached",
    "singular",
    "breakdown",
    "stagnation",
    "conlim",
    "nonfinite_input",
    "nonlinear_max_steps_reached",
    "nonlinear_divergence",
    "nonfinite",
    "dt_min_reached",
    "event_occurred",
    "max_steps_rejected",
    "internal_error",
)


@jax.custom_jvp
def mark_unreached(x: jax.Array, unreached: jax.Array) -> jax.Array:
    """x with inf where ``unreached`` (states a failed solve never reached), and a NaN
    derivative there: a gradient through a failed solve is never a finite number."""
    return jnp.where(unreached, jnp.inf, x)


@mark_unreached.defjvp
def _mark_unreached_jvp(primals, tangents):
    x, unreached = primals
    return mark_unreached(x, unreached), tangents[0] * jnp.where(unreached, jnp.nan, 1.0)


def result_code(item) -> jax.Array:
    """The integer code of a diffrax result.

    Parameters
    ----------
    item
        a diffrax result (``diffrax.RESULTS.max_steps_reached``, a solution's
        ``result``).

    Returns
    -------
    jax.Array
        the code, as an integer array (traced under jit).
    """
    return jax.tree_util.tree_leaves(item)[0]


RESULT_NAMES: dict[int, str] = {
    int(result_code(getattr(diffrax.RESULTS, name))): name
    for name in _DIFFRAX_RESULTS
    if hasattr(diffrax.RESULTS, name)
}


def count_failures(result) -> dict[str, int]:
    """Failed trajectories by diffrax result name.

    Parameters
    ----------
    result
        an array of result codes (``Solution.result``).

    Returns
    -------
    dict[str, int]
        the number of trajectories with each failing result (success is not counted).
    """
    codes, counts = np.unique(np.asarray(result), return_counts=True)
    return {
        RESULT_NAMES.get(int(c), f"code {int(c)}"): int(n) for c, n in zip(codes, counts) if c != 0
    }


class Outcome(eqx.Module):
    """What an engine returns for a chunk of lanes (leading lane axis) or one trajectory:
    the save times (inf where unreached, the t1 save's where the solve stopped), the states
    (inf where unreached), the diffrax result codes and the step counts."""

    ts: jax.Array
    ys: jax.Array
    result: jax.Array
    num_steps: jax.Array
    num_accepted_steps: jax.Array
    num_rejected_steps: jax.Array


class SolveFailedWarning(UserWarning):
    """Some trajectories of a solve did not reach t1 (see ``Solution.result``)."""


class Solution(eqx.Module):
    """What ``simulate`` returns. With ``EnergyForm()`` ts is the rescaled time tau; the
    physical time is then ``sol.t``.

    Attributes
    ----------
    ts
        shape (*batch, n_save), the save times.
    ys
        shape (*batch, n_save, n_state), the states in the solve's form (``WithPose(base)``
        with ``kinematics=True``: the base's state, then x, y, psi).
    params
        the parameters solved with (``vehicle.reduced()``, broadcast to the batch shape).
    result
        shape (*batch,), the diffrax result code of each trajectory (0 = success; see
        ``RESULT_NAMES`` and ``failures()``).
    num_steps
        shape (*batch,), the steps each trajectory took, rejected ones included.
    num_accepted_steps
        shape (*batch,), the accepted steps.
    num_rejected_steps
        shape (*batch,), the rejected steps.
    N
        the number of trailers.
    form
        the ``AbstractForm`` solved.
    """

    ts: jax.Array
    ys: jax.Array
    params: Any
    result: jax.Array
    num_steps: jax.Array
    num_accepted_steps: jax.Array
    num_rejected_steps: jax.Array
    N: int = eqx.field(static=True)
    form: AbstractForm = eqx.field(static=True)

    @property
    def kinematics(self) -> bool:
        """Whether (x, y, psi) were appended to the state (``WithPose``)."""
        return isinstance(self.form, WithPose)

    @property
    def canonical(self) -> jax.Array:
        """The states as [v1, omega, phi_1..phi_N], shape (*batch, n_save, N+2); inf where the
        solve did not reach a save (as in ``ys``)."""
        return _canonical(self.form, self.N, self.ys, self.params)

    @property
    def v1(self) -> jax.Array:
        """Speed of the sleigh's wheel pair along its axis, shape (*batch, n_save)."""
        return on_host(lambda xp, c: c[..., 0], self.canonical)

    @property
    def omega(self) -> jax.Array:
        """Angular velocity of the sleigh, shape (*batch, n_save)."""
        return on_host(lambda xp, c: c[..., 1], self.canonical)

    @property
    def phi(self) -> jax.Array:
        """Trailer angles relative to the sleigh, shape (*batch, n_save, N)."""
        return on_host(lambda xp, c: c[..., 2:], self.canonical)

    @property
    def theta(self) -> jax.Array:
        """theta_i of eq_theta_i, shape (*batch, n_save, N) (inf where unreached)."""
        return _theta(self.phi)

    def _pose(self, i: int) -> jax.Array:
        if not self.form.holds_pose:
            raise ValueError("x, y, psi were not solved: call simulate(..., kinematics=True)")
        return self.form.pose(self.ys)[i]

    @property
    def x(self) -> jax.Array:
        """x of point C (the sleigh's wheel pair) in the fixed frame."""
        return self._pose(0)

    @property
    def y(self) -> jax.Array:
        """y of point C in the fixed frame."""
        return self._pose(1)

    @property
    def psi(self) -> jax.Array:
        """Heading of the sleigh in the fixed frame."""
        return self._pose(2)

    @property
    def t(self) -> jax.Array:
        """Physical time of each save: ts, or the t carried in the state by a form in a
        rescaled time (the energy-level form)."""
        return self.form.physical_time(self.ts, self.ys, self.params)

    @property
    def success(self) -> jax.Array:
        """Boolean array: which trajectories reached t1."""
        return on_host(lambda xp, r: r == 0, self.result)

    def failures(self) -> dict[str, int]:
        """Number of failed trajectories by diffrax result name (empty when all succeeded)."""
        return count_failures(self.result)

    def select_saves(self, index) -> "Solution":
        """The same solution with only the saves ``index`` (an index along the save axis)."""
        k = self.ts.ndim - 1  # batch axes come first
        if isinstance(index, jax.Array) and is_concrete(index):
            index = np.asarray(index)
        pick = (slice(None),) * k + (index,)
        if is_concrete(index):
            saves = on_host(lambda xp, ts, ys: (ts[pick], ys[pick]), self.ts, self.ys)
        else:  # a traced index (under jit): the saves picked in the traced program
            saves = (self.ts[pick], self.ys[pick])
        return eqx.tree_at(lambda s: (s.ts, s.ys), self, saves)

    def to_xarray(self):
        """The solution as a labelled ``xarray.Dataset``.

        Dimensions: the batch axes (``trajectory`` for one batch axis, ``batch_0``, ... for
        several), ``time`` (the saves; its coordinate the save times, the rescaled time tau
        for ``EnergyForm``) and ``trailer`` (1..N). Variables: ``t`` (physical time), ``v1``,
        ``omega``, ``phi``, ``theta`` and, when solved, ``x``, ``y``, ``psi`` (inf where a
        failed solve did not reach a save), ``result``, ``num_steps``. Units: the paper's
        (dimensionless; any consistent set of length, mass and time).
        """
        import xarray as xr

        batch = self.ts.shape[:-1]
        bdims = (
            ("trajectory",) if len(batch) == 1 else tuple(f"batch_{i}" for i in range(len(batch)))
        )
        ts = np.asarray(self.ts, dtype=float)
        finite = np.where(np.isfinite(ts), ts, np.nan).reshape(-1, ts.shape[-1])
        with np.errstate(all="ignore"):
            time = np.nanmax(finite, axis=0) if np.isfinite(finite).any(axis=0).all() else finite[0]
        per_save, per_trailer = bdims + ("time",), bdims + ("time", "trailer")
        data = {
            "t": (per_save, np.asarray(self.t), _attrs("physical time t", "time")),
            "v1": (
                per_save,
                np.asarray(self.v1),
                _attrs("speed of the sleigh's wheel pair along its axis", "length / time"),
            ),
            "omega": (
                per_save,
                np.asarray(self.omega),
                _attrs("angular velocity of the sleigh", "rad / time"),
            ),
            "phi": (
                per_trailer,
                np.asarray(self.phi),
                _attrs("angle of trailer i relative to the sleigh", "rad"),
            ),
            "theta": (per_trailer, np.asarray(self.theta), _attrs("theta_i of eq_theta_i", "rad")),
            "result": (
                bdims,
                np.asarray(self.result),
                _attrs("diffrax result code (0: reached t1)", "1"),
            ),
            "num_steps": (bdims, np.asarray(self.num_steps), _attrs("integrator steps", "1")),
        }
        if self.form.holds_pose:
            for name, text, unit in (
                ("x", "x of the sleigh's wheel pair", "length"),
                ("y", "y of the sleigh's wheel pair", "length"),
                ("psi", "heading of the sleigh", "rad"),
            ):
                data[name] = (per_save, np.asarray(getattr(self, name)), _attrs(text, unit))
        time_attrs = (
            _attrs("rescaled time tau (dt = sqrt(Phi0 / 2h) dtau)", "length")
            if self.form.rescaled_time
            else _attrs("time", "time")
        )
        coords = {
            "time": ("time", time, time_attrs),
            "trailer": ("trailer", np.arange(1, self.N + 1), _attrs("trailer index i", "1")),
        }
        return xr.Dataset(
            data,
            coords=coords,
            attrs={
                "form": self.form.name,
                "N": self.N,
                "units": "the paper's: dimensionless (any consistent set of length, mass, time)",
            },
        )

    def raise_if_failed(self) -> "Solution":
        """Raise RuntimeError listing the failures, if any; else return self."""
        failed = self.failures()
        if failed:
            raise RuntimeError(f"{sum(failed.values())} trajectories failed: {failed}")
        return self


def _attrs(long_name: str, units: str) -> dict:
    """A variable's CF attributes; units in the paper's (any consistent length, mass and
    time), "1" for counts and codes."""
    return {"long_name": long_name, "units": units}


def _per_trajectory(fn, ys, params):
    """fn(ys of one trajectory, its params), mapped over the batch axes of ys."""
    for _ in range(ys.ndim - 2):
        fn = jax.vmap(fn)
    return fn(ys, params)


@jax.jit
def _theta(phi):
    """``Solution.theta`` in one program."""
    return mark_unreached(theta_from_phi(phi), jnp.isinf(phi))


@eqx.filter_jit
def _canonical(form, N, ys, params):
    """``Solution.canonical``, in one program (eagerly, its half-dozen operations would each
    compile their own, and again in a gradient's backward pass)."""
    core = ys[..., : form.state_size(N)]
    phi = _per_trajectory(form.to_phi, core, params)
    return mark_unreached(phi, jnp.any(jnp.isinf(core), axis=-1, keepdims=True))
