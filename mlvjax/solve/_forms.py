"""Formulations of the equations of motion that ``simulate`` can integrate.

Each form is one final class of ``AbstractForm`` (equinox's abstract/final pattern) that says
what its state is, which vehicles it takes, its vector field, and how its state maps to the
canonical phi-form state [v1, omega, phi_1..phi_N]:

- ``PhiForm()``: [v1, omega, phi] (eq_dvdw, eq_dphi), the default;
- ``ThetaForm()``: [v1, omega, theta] (eq_dvdwk);
- ``GeneralForm()``: [v1, omega, phi] for a ``GeneralVehicle`` (beyond B1 and C1), the vector
  field from the Lagrange-d'Alembert model on the constraint manifold;
- ``FullForm(alpha)``: [q, qdot] with q = (x, y, psi, phi), the Lagrange-d'Alembert equations
  solved as an index-1 DAE, with Baumgarte stabilisation alpha >= 0 of the skate constraints;
- ``EnergyForm()``: [vartheta, phi, t, h] on an energy level in the time tau (eq_vartheta,
  eq_vartheta2), k = 0 only (``mlvjax.model.energy_level``).

A new formulation (the (p, q, theta) system in the time tau) is one more final class.
"""

import abc
import enum
import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .._hold import hold
from ..model import (
    GeneralVehicle,
    ReducedVehicle,
    Vehicle,
    energy_level,
    kinematics_row_rates,
    lagrange,
    phi_from_theta,
    reduced_divergence,
    reduced_rates,
    reduced_vector_field,
    theta_divergence,
    theta_rates,
    theta_vector_field,
    with_kinematics,
)
from ._settings import usual_error_scale


class AbstractForm(eqx.Module):
    """A formulation of the equations of motion.

    ``vector_field(t, y, params, rotor)`` is dy/dt of the core state (no kinematics), with
    params = ``vehicle.reduced()``; ``state_size(N)`` its length; ``to_phi(ys, params)``
    maps core states (leading time axis, one unbatched params) to [v1, omega, phi].
    ``pose(ys)`` gives (x, y, psi) for a form whose state holds them (``holds_pose``; for
    the others ``kinematics=True`` appends them, eq_kin); ``physical_time(ts, ys, params)``
    the time t of each save (ts itself unless the form runs in a rescaled time).
    ``rates(y, params, kdot)``, where a form defines it, is the same vector field on rows (y
    a list of the state's entries over any lanes, kdot = k'(t) over the same lanes): the
    ensemble engine then evaluates a chunk as one fused kernel instead of ``vmap``.
    ``divergence(y, params)``, where a form defines it, is trace(d rates / d y) on rows (the
    variational equations integrate it for the phase-volume law).
    ``renormalise``, where a form defines it, is (interval, fn): the ensemble engine applies
    ``fn(y, f, params)`` (the state's rows and their rates, lists) to a lane at the end of
    its first accepted step past each multiple of interval, on a loop iteration that is a
    multiple of 8 (``TangentForm(qr_interval=)``).
    ``held_stages``: whether the ensemble engine materialises each Runge-Kutta stage's
    state and rate once (``hold``) in its forward steps: worth it where each entry of a
    stage feeds many rows of the rates, which XLA's CPU runtime would otherwise recompute
    it in (``TangentForm(frame=True)``: its solve 15 % faster); a cost elsewhere (the plain
    solve about 20 % slower held).
    """

    vehicle_types: ClassVar[tuple[type, ...]]
    layout: ClassVar[str]
    inertial: ClassVar[bool] = False  # holds for k = 0 only
    rescaled_time: ClassVar[bool] = False  # the independent variable is not t
    holds_pose: ClassVar[bool] = False  # the state holds (x, y, psi)

    @property
    def held_stages(self) -> bool:
        """Whether the ensemble engine holds each stage (see above): not by default."""
        return False

    @abc.abstractmethod
    def vector_field(self, t, y, params, rotor) -> jax.Array: ...

    rates = None
    divergence = None
    renormalise = None

    def state_size(self, N: int) -> int:
        return N + 2

    def error_scale(self, N: int):
        """None, or ``scale(y0, y1, rtol, atol)``: the scale the step-size control measures
        each entry's error against (the state on axis 0, any lanes after it), in place of
        atol + rtol max(|y0|, |y1|)."""
        return None

    def to_phi(self, ys, params) -> jax.Array:
        return ys

    def pose(self, ys) -> tuple[jax.Array, jax.Array, jax.Array]:
        raise ValueError(f"form {self.name} does not hold x, y, psi in its state")

    def physical_time(self, ts, ys, params) -> jax.Array:
        return ts

    @property
    def name(self) -> str:
        return type(self).__name__


class PhiForm(AbstractForm):
    """[v1, omega, phi_1..phi_N] (eq_dvdw, eq_dphi)."""

    vehicle_types: ClassVar[tuple[type, ...]] = (Vehicle, ReducedVehicle)
    layout: ClassVar[str] = "v1, omega, phi_1..phi_N"

    def vector_field(self, t, y, params, rotor):
        return reduced_vector_field(t, y, params, rotor)

    def rates(self, y, params, kdot):
        return reduced_rates(y, params, kdot)

    def divergence(self, y, params):
        return reduced_divergence(y, params)


class ThetaForm(AbstractForm):
    """[v1, omega, theta_1..theta_N] (eq_dvdwk)."""

    vehicle_types: ClassVar[tuple[type, ...]] = (Vehicle, ReducedVehicle)
    layout: ClassVar[str] = "v1, omega, theta_1..theta_N"

    def vector_field(self, t, y, params, rotor):
        return theta_vector_field(t, y, params, rotor)

    def rates(self, y, params, kdot):
        return theta_rates(y, params, kdot)

    def divergence(self, y, params):
        return theta_divergence(y, params)

    def to_phi(self, ys, params):
        return jnp.concatenate([ys[..., :2], phi_from_theta(ys[..., 2:])], axis=-1)  # eq_theta_i


class GeneralForm(AbstractForm):
    """[v1, omega, phi_1..phi_N] of a ``GeneralVehicle``, by the Lagrange-d'Alembert model."""

    vehicle_types: ClassVar[tuple[type, ...]] = (GeneralVehicle,)
    layout: ClassVar[str] = "v1, omega, phi_1..phi_N"

    def vector_field(self, t, y, params, rotor):
        return lagrange.general_vector_field(t, y, params, rotor)


class FullForm(AbstractForm):
    """[q, qdot], q = (x, y, psi, phi_1..phi_N): the full-coordinate DAE.

    Parameters
    ----------
    alpha
        Baumgarte stabilisation of the skate constraints (>= 0; 0 is the plain index-reduced
        DAE).
    """

    alpha: float = eqx.field(static=True, default=0.0)
    vehicle_types: ClassVar[tuple[type, ...]] = (GeneralVehicle,)
    layout: ClassVar[str] = "x, y, psi, phi_1..phi_N and their rates"
    holds_pose: ClassVar[bool] = True

    def __check_init__(self):
        if not (isinstance(self.alpha, (int, float)) and self.alpha >= 0):
            raise ValueError(f"FullForm: alpha must be a number >= 0, got {self.alpha!r}")

    def vector_field(self, t, y, params, rotor):
        return lagrange.full_vector_field(t, y, params, rotor, alpha=float(self.alpha))

    def state_size(self, N):
        return 2 * (N + 3)

    def to_phi(self, ys, params):
        return lagrange.reduced_from_full(ys, params.N)

    def pose(self, ys):
        return ys[..., 0], ys[..., 1], ys[..., 2]


class EnergyForm(AbstractForm):
    """[vartheta, phi_1..phi_N, t, h] on an energy level, in the time tau (k = 0)."""

    vehicle_types: ClassVar[tuple[type, ...]] = (Vehicle, ReducedVehicle)
    layout: ClassVar[str] = "vartheta, phi_1..phi_N, t, h"
    inertial: ClassVar[bool] = True
    rescaled_time: ClassVar[bool] = True

    def vector_field(self, t, y, params, rotor):
        return energy_level.energy_level_vector_field(t, y, params, rotor)

    def state_size(self, N):
        return N + 3

    def to_phi(self, ys, params):
        return energy_level.from_energy_level(ys, params)

    def physical_time(self, ts, ys, params):
        return ys[..., params.N + 1]


class TangentControl(enum.Enum):
    """How the step-size control of a ``TangentForm`` solve measures the tangents V.

    NORMWISE (default): each column V_j's error against rtol times its length,
    max(|V_j(t)|, |V_j(t + h)|), so the steps do not depend on the tangents' scale (however
    far they grow or shrink) nor on which of a column's entries pass near 0.
    COMPONENTWISE: each entry as any state entry, atol + rtol max(|V_ij(t)|, |V_ij(t + h)|),
    diffrax's own norm: entries that pass near 0 while their column is large are held to
    atol, which can force ever smaller steps (tangents of unstable motions run into
    max_steps).
    The base state and the divergence integral D keep the usual scale in both. (Leaving the
    tangents out of the control is no option: the steps are then the base's alone, which
    at and near a fixed point grow without bound while its linearisation does not rest.)
    """

    NORMWISE = "normwise"
    COMPONENTWISE = "componentwise"


class TangentForm(AbstractForm):
    """A base form with its variational equations: [y, V, D], V the (n, k) tangent vectors
    carried by the Jacobian J = d f / d y of the base's vector field f (dV/dt = J V, so
    V(t) = (d y(t) / d y(t0)) V(t0)) and, when k = n, D = the integral of div f = trace J
    along the trajectory (Liouville: log |det V(t)| - log |det V(t0)| = D(t) - D(t0)).

    The state is y (n), then V column by column (n k), then D: ``tangent_state(y0, V0)``
    builds it, ``split_tangent_state`` takes it apart. J comes from ``jax.jacfwd`` (k = n)
    or k Jacobian-vector products (``jax.linearize``); on rows, div f is the base's
    ``divergence`` formula where it has one, so that the phase-volume law checks the
    Jacobian-vector products against an independent derivation.

    Parameters
    ----------
    base
        any form with a physical time (default ``PhiForm()``).
    n_tangents
        k, 1..n (None: n, every direction, which adds D).
    qr_interval
        None, or the Benettin re-orthonormalisation inside the solve (the ensemble engine
        only): at the end of a lane's first accepted step past each multiple of qr_interval
        (on a loop iteration that is a multiple of 8: the engine renormalises the due lanes
        of a chunk together), V is replaced by Q of V = Q R (Gram-Schmidt, R's diagonal > 0)
        and log R_jj is added to k accumulators that end the state (their rate is 0). The
        rate carried to the next step (first same as last) is transformed alike, J Q = (J V)
        R^-1, so the step is the one the engine would take from the new state. Then V(t) =
        Q_t R_t and the accumulators give the exponents' sums (``tangent_state(...,
        logs=True)`` starts them at 0).
    frame
        carry the orthonormal factor Q of V = Q R instead of V, and log R_jj in the k
        accumulators (k = n only; the continuous QR method of Dieci, Russell and Van Vleck,
        SIAM J. Numer. Anal. 34 (1997)): dQ/dt = Q S, S skew with S_ij = (Q^T J Q)_ij below
        the diagonal, d log R_jj / dt = (Q^T J Q)_jj. Q turns with the linearisation instead
        of shrinking and growing along it, so the steps stay the base's where V's
        fastest-shrinking column would otherwise need its own (2.6x fewer steps in the
        standard batch); the orthonormality, kept by the flow and lost only to the step
        errors, is restored by ``qr_interval``'s Gram-Schmidt (R there ~ I, within those
        errors).
    control
        what the step-size control measures of V (a ``TangentControl``; default NORMWISE,
        scale-invariant).
    """

    base: AbstractForm = PhiForm()
    n_tangents: int | None = eqx.field(static=True, default=None)
    qr_interval: float | None = eqx.field(static=True, default=None)
    frame: bool = eqx.field(static=True, default=False)
    control: TangentControl = eqx.field(static=True, default=TangentControl.NORMWISE)

    def __check_init__(self):
        if not isinstance(self.base, AbstractForm) or isinstance(self.base, TangentForm):
            raise ValueError(
                f"TangentForm: base must be a form other than TangentForm, got {self.base!r}"
            )
        if self.base.rescaled_time:
            raise ValueError(
                f"TangentForm: base {self.base.name} runs in a rescaled time; "
                "Lyapunov exponents and sensitivities need the physical time"
            )
        if not isinstance(self.frame, bool):
            raise ValueError(f"TangentForm: frame must be True or False, got {self.frame!r}")
        if self.n_tangents is not None and not (
            isinstance(self.n_tangents, int) and self.n_tangents >= 1
        ):
            raise ValueError(
                f"TangentForm: n_tangents must be an integer >= 1 or None, got {self.n_tangents!r}"
            )
        if self.qr_interval is not None and not (
            isinstance(self.qr_interval, (int, float))
            and math.isfinite(self.qr_interval)
            and self.qr_interval > 0
        ):
            raise ValueError(
                f"TangentForm: qr_interval must be a number > 0 or None, got {self.qr_interval!r}"
            )
        if not isinstance(self.control, TangentControl):
            raise ValueError(
                f"TangentForm: control must be a TangentControl (NORMWISE or "
                f"COMPONENTWISE), got {self.control!r}"
            )

    @property
    def vehicle_types(self):
        return self.base.vehicle_types

    @property
    def layout(self):
        return f"{self.base.layout}, then V (n x k, by columns) and, for k = n, div integral"

    @property
    def inertial(self):
        return self.base.inertial

    def tangents(self, N: int) -> int:
        n = self.base.state_size(N)
        k = n if self.n_tangents is None else self.n_tangents
        if k > n:
            raise ValueError(f"TangentForm: n_tangents = {k} exceeds the state size {n}")
        if self.frame and k != n:
            raise ValueError(
                f"TangentForm: frame=True needs every direction (n_tangents = {n} "
                f"or None), got n_tangents = {k}"
            )
        return k

    def state_size(self, N: int) -> int:
        n, k = self.base.state_size(N), self.tangents(N)
        return n + n * k + (k == n) + (k if self.has_logs else 0)

    @property
    def held_stages(self) -> bool:
        """The frame's stages held (each entry of Q feeds 2k - 1 rows of its rates)."""
        return self.frame

    @property
    def has_logs(self) -> bool:
        """Whether the state ends with k log accumulators (``qr_interval`` or ``frame``)."""
        return bool(self.qr_interval) or self.frame

    def error_scale(self, N: int):
        """NORMWISE: rtol times the length of each tangent column for its entries, the
        usual scale for the others (see ``TangentControl``); otherwise None."""
        if self.control is not TangentControl.NORMWISE:
            return None
        n, k = self.base.state_size(N), self.tangents(N)
        tiny = jnp.finfo(jnp.float64).tiny  # a zero column with zero error: ratio 0

        def length(y):  # of each column, (k, lanes...)
            return jnp.sqrt(jnp.sum(y[n : n + n * k].reshape((k, n) + y.shape[1:]) ** 2, axis=1))

        def scale(y0, y1, rtol, atol):
            usual = usual_error_scale(y0, y1, rtol, atol)
            cols = rtol * jnp.maximum(length(y0), length(y1)) + tiny
            lanes = cols.shape[1:]
            cols = jnp.broadcast_to(cols[:, None], (k, n) + lanes).reshape((n * k,) + lanes)
            return jnp.concatenate([usual[:n], cols, usual[n + n * k :]])

        return scale

    def vector_field(self, t, y, params, rotor):
        N = params.N
        n, k = self.base.state_size(N), self.tangents(N)
        x, V = y[:n], y[n : n + n * k].reshape(k, n).T

        def f(z):
            return self.base.vector_field(t, z, params, rotor)

        if k == n:
            J = jax.jacfwd(f)(x)
            JV, trace = J @ V, jnp.trace(J)[None]
            if self.frame:  # continuous QR: dQ/dt = Q S, d log R_jj / dt = M_jj, M = Q^T J Q
                M = V.T @ JV
                S = jnp.tril(M, -1) - jnp.tril(M, -1).T
                return jnp.concatenate([f(x), (V @ S).T.reshape(-1), trace, jnp.diag(M)])
            parts = [f(x), JV.T.reshape(-1), trace]
        else:
            fx, lin = jax.linearize(f, x)
            parts = [fx, jax.vmap(lin, in_axes=1, out_axes=1)(V).T.reshape(-1)]
        if self.qr_interval:
            parts.append(jnp.zeros(k, x.dtype))
        return jnp.concatenate(parts)

    def to_phi(self, ys, params):
        return self.base.to_phi(ys[..., : self.base.state_size(params.N)], params)

    @property
    def rates(self):
        """The variational equations on rows, where the base form has ``rates``: J V by k
        Jacobian-vector products of the base's rates and, for k = n, trace J by the base's
        ``divergence`` (or n more JVPs, J e_j, where it has none), elementwise over the
        lanes."""
        base_rates = self.base.rates
        if base_rates is None:
            return None

        def rates(y, params, kdot):
            n, k = self.base.state_size(params.N), self.tangents(params.N)
            x = y[:n]
            V = [y[n + j * n : n + (j + 1) * n] for j in range(k)]  # columns, each n rows
            fx, lin = jax.linearize(lambda *z: tuple(base_rates(list(z), params, kdot)), *x)
            JV = [lin(*col) for col in V]
            zero = jnp.zeros_like(x[0])
            logs = [zero] * (k if self.qr_interval else 0)
            if self.frame:  # continuous QR (see vector_field): column j of Q S, and M_jj
                # J Q and M's lower triangle (all that S and the logs use) held: each feeds
                # many rows, which XLA's CPU runtime would otherwise recompute them in (the
                # frame's solve about a quarter faster)
                JV = [list(hold(*col)) for col in JV]
                low = [(i, j) for i in range(k) for j in range(i + 1)]
                M = dict(zip(low, hold(*[sum(q * g for q, g in zip(V[i], JV[j])) for i, j in low])))
                S = lambda i, j: M[i, j] if i > j else -M[j, i]  # noqa: E731
                JV = [
                    [sum(V[i][m] * S(i, j) for i in range(k) if i != j) for m in range(n)]
                    for j in range(k)
                ]
                logs = [M[j, j] for j in range(k)]
            JV = [row for col in JV for row in col]
            if k < n:
                return [*fx, *JV, *logs]
            if self.base.divergence is not None:  # the base's own formula
                trace = self.base.divergence(x, params)
            else:  # trace J = sum_j (J e_j)_j: n more JVPs (1.4x faster on XLA's CPU
                # runtime than J's columns followed by the n^3 products J V)
                one = jnp.ones_like(x[0])
                trace = sum(lin(*(one if i == j else zero for i in range(n)))[j] for j in range(n))
            return [*fx, *JV, trace, *logs]

        return rates

    @property
    def renormalise(self):
        """(qr_interval, fn) for the ensemble engine, or None (see the class doc)."""
        if not self.qr_interval:
            return None

        def fn(y, f, params):
            n, k = self.base.state_size(params.N), self.tangents(params.N)
            cols = lambda z: [z[n + j * n : n + (j + 1) * n] for j in range(k)]  # noqa: E731
            Q, JQ, log_r = [], [], []
            # modified Gram-Schmidt; the rate by the same R (J Q = (J V) R^-1; for the frame,
            # whose R is I within the step errors, the rate is kept to that order)
            for v, g in zip(cols(y), cols(f)):
                for q, jq in zip(Q, JQ):
                    r = sum(qm * vm for qm, vm in zip(q, v))
                    v = [vm - r * qm for vm, qm in zip(v, q)]
                    g = [gm - r * jqm for gm, jqm in zip(g, jq)]
                norm = jnp.sqrt(sum(vm * vm for vm in v))
                Q.append([vm / norm for vm in v])
                JQ.append([gm / norm for gm in g])
                log_r.append(jnp.log(norm))
            end = n + n * k + (k == n)
            y_new = [
                *y[:n],
                *(e for q in Q for e in q),
                *y[n + n * k : end],
                *(acc + lr for acc, lr in zip(y[end:], log_r)),
            ]
            f_new = [*f[:n], *(e for jq in JQ for e in jq), *f[n + n * k :]]
            return y_new, f_new

        return self.qr_interval, fn


class WithPose(AbstractForm):
    """A base form with the pose of the sleigh's wheel pair C appended to its state: [y,
    x, y, psi], x' = v1 cos psi, y' = v1 sin psi, psi' = omega (eq_kin), v1 and omega the
    base state's first two entries (``simulate(..., kinematics=True)`` solves
    ``WithPose(form)``). The pose takes the usual error scale; everything else is the
    base's.

    Parameters
    ----------
    base
        a form in the physical time that does not hold the pose itself (default
        ``PhiForm()``).
    """

    base: AbstractForm = PhiForm()
    holds_pose: ClassVar[bool] = True

    def __check_init__(self):
        if not isinstance(self.base, AbstractForm) or isinstance(self.base, WithPose):
            raise ValueError(
                f"WithPose: base must be a form other than WithPose, got {self.base!r}"
            )
        if self.base.holds_pose:
            raise ValueError(
                f"form {self.base.name} holds x, y, psi in its state: leave kinematics off"
            )
        if self.base.rescaled_time:
            raise ValueError(
                f"kinematics=True needs the physical time t; form {self.base.name} uses tau"
            )

    @property
    def vehicle_types(self):
        return self.base.vehicle_types

    @property
    def layout(self):
        return f"{self.base.layout}, x, y, psi"

    @property
    def inertial(self):
        return self.base.inertial

    @property
    def held_stages(self):
        return self.base.held_stages

    @property
    def name(self) -> str:
        return f"WithPose({self.base.name})"

    def state_size(self, N: int) -> int:
        return self.base.state_size(N) + 3

    def vector_field(self, t, y, params, rotor):
        return with_kinematics(self.base.vector_field)(t, y, params, rotor)  # eq_kin

    @property
    def rates(self):
        base_rates = self.base.rates
        if base_rates is None:
            return None

        def rates(y, params, kdot):
            return [*base_rates(y[:-3], params, kdot), *kinematics_row_rates(y[0], y[1], y[-1])]

        return rates

    def error_scale(self, N: int):
        scale = self.base.error_scale(N)
        if scale is None:
            return None

        def with_pose(y0, y1, rtol, atol):
            pose = usual_error_scale(y0[-3:], y1[-3:], rtol, atol)
            return jnp.concatenate([scale(y0[:-3], y1[:-3], rtol, atol), pose])

        return with_pose

    @property
    def renormalise(self):
        if self.base.renormalise is None:
            return None
        interval, fn = self.base.renormalise

        def with_pose(y, f, params):
            y_new, f_new = fn(y[:-3], f[:-3], params)
            return y_new + y[-3:], f_new + f[-3:]

        return interval, with_pose

    def to_phi(self, ys, params):
        return self.base.to_phi(ys[..., :-3], params)

    def pose(self, ys):
        return ys[..., -3], ys[..., -2], ys[..., -1]


def tangent_state(y0, V0=None, logs: bool = False) -> jax.Array:
    """The initial state [y0, V0 by columns, 0] of a ``TangentForm`` solve.

    Parameters
    ----------
    y0
        shape (..., n), the base's initial states.
    V0
        shape (..., n, k), the initial tangents (default the identity, k = n).
    logs
        append k zero log accumulators (for ``TangentForm(qr_interval=...)``).

    Returns
    -------
    jax.Array
        shape (..., n + n k [+ 1 when k = n] [+ k with logs]): the divergence integral D
        is appended (from 0) when k = n.
    """
    y0 = jnp.asarray(y0, dtype=float)
    n = y0.shape[-1]
    V0 = (
        jnp.broadcast_to(jnp.eye(n), y0.shape[:-1] + (n, n))
        if V0 is None
        else jnp.asarray(V0, float)
    )
    k = V0.shape[-1]
    cols = jnp.swapaxes(V0, -1, -2).reshape(V0.shape[:-2] + (n * k,))
    parts = [y0, jnp.broadcast_to(cols, y0.shape[:-1] + cols.shape[-1:])]
    if k == n:
        parts.append(jnp.zeros(y0.shape[:-1] + (1,)))
    if logs:
        parts.append(jnp.zeros(y0.shape[:-1] + (k,)))
    return jnp.concatenate(parts, axis=-1)


def split_tangent_state(ys, n: int, k: int):
    """The parts of ``TangentForm`` states.

    Parameters
    ----------
    ys
        shape (..., n + n k [+ 1]), states of a ``TangentForm`` solve.
    n, k
        the base state's size and the number of tangents.

    Returns
    -------
    tuple
        (y (..., n), V (..., n, k), D (...) or None when k < n).
    """
    y = ys[..., :n]
    V = jnp.swapaxes(ys[..., n : n + n * k].reshape(ys.shape[:-1] + (k, n)), -1, -2)
    return y, V, (ys[..., n + n * k] if k == n else None)
