"""The inertial motion (k = 0) made computable: fixed points and their stability
(Proposition 1), separatrices on M_+ and their heteroclinic connections, U-turns (cusps)
of the wheel-pair paths (paper Sec. 3)."""

import itertools
from dataclasses import dataclass

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .dynamics import B_matrix, reduced_vector_field, theta_from_phi, with_kinematics
from .energy_level import energy_level_vector_field, manifold_vector_field
from ._batching import broadcast_batch
from .geometry import wheel_points
from .rotor import ZeroRotor
from .simulate import simulate


def fixed_point_label(vartheta: float, phi) -> str:
    """'Sigma_+^(0,pi)' style label: + for vartheta = 0, - for vartheta = pi."""
    sign = "+" if np.cos(vartheta) > 0 else "-"
    angles = ",".join("0" if np.cos(p) > 0 else "pi" for p in phi)
    return f"Sigma_{sign}^({angles})"


def paper_A_matrix(states, vehicle) -> np.ndarray:
    """The paper's linearisation matrix A (Sec. 3) at fixed points ``states`` = [vartheta,
    phi] (shape (..., N+1)): lower triangular, with sigma_0 = cos vartheta,
    sigma_i = cos theta_i, and m the total mass."""
    red = vehicle.reduced()
    N = red.N
    b, J, m, c = float(red.b), float(red.J), float(red.mass), np.asarray(red.c)
    states = np.asarray(states, dtype=float)
    s0 = np.cos(states[..., 0])
    s = np.cos(states[..., 1:] @ B_matrix(N).T)  # eq_theta_i
    i = np.arange(1, N + 1)
    # row i, column j < i: (-1)^(i+j+1) 2 sigma_0 sigma_i / c_i; diagonal -sigma_0 sigma_i / c_i
    sign = (-1.0) ** (i[:, None] + i[None, :] + 1) * np.tril(np.ones((N, N)), k=-1)
    A = np.zeros(states.shape[:-1] + (N + 1, N + 1))
    A[..., 0, 0] = -b / J * s0
    A[..., 1:, 0] = -np.sqrt(m / J) * s0[..., None]
    scale = (s0[..., None] * s / c)[..., :, None]
    A[..., 1:, 1:] = scale * (2 * sign - np.eye(N))
    return A


@dataclass(frozen=True)
class FixedPoints:
    """The 2^(N+1) fixed points of the energy-level system (eq_vartheta, eq_vartheta2).

    states: (K, N+1) [vartheta, phi]; labels, kinds: K strings; jacobians: (K, N+1, N+1) by
    ``jax.jacfwd`` of the reduced system in (vartheta, phi); A: the paper's matrices;
    eigenvalues: (K, N+1) real parts, ascending; n_unstable: (K,) positive eigenvalues.
    """

    states: np.ndarray
    labels: list[str]
    kinds: list[str]
    jacobians: np.ndarray
    A: np.ndarray
    eigenvalues: np.ndarray
    n_unstable: np.ndarray

    def index(self, label: str) -> int:
        return self.labels.index(label)


def _kind(eigenvalues: np.ndarray, tol: float) -> str:
    n = len(eigenvalues)
    if np.any(np.abs(eigenvalues) <= tol):
        return "non-hyperbolic"
    k = int(np.sum(eigenvalues > 0))
    if k == 0:
        return "stable node"
    if k == n:
        return "unstable node"
    return f"saddle ({k} unstable)"


def _reduced_jacobian(vehicle):
    red = vehicle.reduced()

    def f(x):  # x = [vartheta, phi]; t and h do not enter
        y = jnp.concatenate([x, jnp.array([0.0, 0.5])])
        return energy_level_vector_field(0.0, y, red)[:-2]

    return jax.jit(jax.vmap(jax.jacfwd(f)))


def fixed_points(vehicle, tol: float = 1e-12) -> FixedPoints:
    """All fixed points vartheta in {0, pi}, phi_i in {0, pi} (Sigma_+ and Sigma_-), with the
    Jacobian by autodiff, the paper's A, the eigenvalues and the kind (Proposition 1)."""
    N = vehicle.N
    states = np.array(
        [[vt, *phi] for vt in (0.0, np.pi) for phi in itertools.product((0.0, np.pi), repeat=N)]
    )
    jac = np.asarray(_reduced_jacobian(vehicle)(jnp.asarray(states)))
    eig = np.sort(np.linalg.eigvals(jac).real, axis=-1)
    A = paper_A_matrix(states, vehicle)
    return FixedPoints(
        states=states,
        labels=[fixed_point_label(s[0], s[1:]) for s in states],
        kinds=[_kind(e, tol) for e in eig],
        jacobians=jac,
        A=A,
        eigenvalues=eig,
        n_unstable=np.sum(eig > tol, axis=-1),
    )


def wrap_angle(x):
    """x mod 2 pi in (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(x), 2 * np.pi)


@dataclass(frozen=True)
class Separatrix:
    """One branch of a saddle's unstable manifold on M_+.

    saddle: the label it leaves; direction: the unstable eigenvector (times +-1) it starts
    along; tau, phi: the branch, saved; target: the label of the first fixed point it comes
    within ``tol`` of (None if none); distance: how close it came to ``target``.
    """

    saddle: str
    eigenvalue: float
    direction: np.ndarray
    tau: np.ndarray
    phi: np.ndarray
    target: str | None
    distance: float


def manifold_fixed_points(vehicle) -> tuple[np.ndarray, list[str]]:
    """The 2^N fixed points on M_+ (phi_i in {0, pi}) and their labels."""
    pts = np.array(list(itertools.product((0.0, np.pi), repeat=vehicle.N)))
    return pts, [fixed_point_label(0.0, p) for p in pts]


def separatrices(vehicle, eps: float = 1e-7, tau_max: float = 60.0, n_save: int = 1201,
                 tol: float = 0.05) -> list[Separatrix]:
    """The unstable manifolds of every saddle on M_+ (the flow eqInvariant; every point of
    Sigma_+ but the stable node, including those that repel in every direction within M_+),
    started at eps along each unstable eigenvector (both signs) and followed to tau_max, all
    in one batched solve. A branch whose first close approach (within tol, after
    leaving its saddle) is another saddle is a heteroclinic connection."""
    red = vehicle.reduced()
    pts, labels = manifold_fixed_points(vehicle)
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda p: manifold_vector_field(0.0, p, red))))
    starts, meta = [], []
    for p, lab, J in zip(pts, labels, np.asarray(jac(jnp.asarray(pts)))):
        vals, vecs = np.linalg.eig(J)
        vals, vecs = vals.real, vecs.real
        if not np.any(vals > 0):
            continue  # the stable node (every other point of M_+ is a saddle of the system)
        for k in np.flatnonzero(vals > 0):
            v = vecs[:, k] / np.linalg.norm(vecs[:, k])
            for sgn in (1.0, -1.0):
                starts.append(p + sgn * eps * v)
                meta.append((lab, float(vals[k]), sgn * v))
    if not starts:
        return []
    N = vehicle.N
    # M_+ in the energy-level form: vartheta = 0 stays exactly 0; h = 1/2 sets the time unit
    y0 = np.column_stack([np.zeros(len(starts)), np.asarray(starts),
                          np.zeros(len(starts)), np.full(len(starts), 0.5)])
    taus = np.linspace(0.0, tau_max, n_save)
    sol = simulate(vehicle, ZeroRotor(), y0, tau_max, saveat=taus, form="energy",
                   rtol=1e-12, atol=1e-14)
    phis = np.asarray(sol.ys[..., 1 : 1 + N])
    out = []
    for (lab, val, v), phi in zip(meta, phis):
        d = np.max(np.abs(wrap_angle(phi[:, None, :] - pts[None])), axis=-1)  # (T, 2^N)
        own = labels.index(lab)
        left = np.argmax(d[:, own] > 10 * tol)  # first save clear of its own saddle
        target, dist = None, float("nan")
        if d[left, own] > 10 * tol:
            close = d[left:] < tol
            close[:, own] = False
            hits = np.argwhere(close)
            if len(hits):
                i, j = hits[0]
                target = labels[j]
                dist = float(np.min(d[left:, j]))
        out.append(Separatrix(lab, val, v, taus, phi, target, dist))
    return out


def heteroclinic_connections(seps: list[Separatrix], kinds: dict[str, str]) -> list[tuple[str, str, float]]:
    """(from, to, closest distance over its branches) for each saddle-to-saddle connection;
    kinds maps labels to kinds (``dict(zip(fp.labels, fp.kinds))``)."""
    best: dict[tuple[str, str], float] = {}
    for s in seps:
        if s.target is not None and kinds.get(s.target, "").startswith("saddle"):
            key = (s.saddle, s.target)
            best[key] = min(best.get(key, np.inf), s.distance)
    return sorted((a, b, d) for (a, b), d in best.items())


def attractor_search(vehicles, n_angles: int, tau_max: float = 200.0, seed: int = 0,
                     tol: float = 1e-6) -> dict[str, float]:
    """The paper's open question on M_+: from n_angles random phi in [0, 2 pi)^N for each
    vehicle of a batch (leading axis), follow the flow eqInvariant to tau_max and measure the
    distance (max over i of |phi_i mod 2 pi|) to the stable node phi = 0. Returns the fraction
    within tol, the largest final distance, and the number of failed solves."""
    N = vehicles.N
    n_veh = vehicles.batch_shape[0]
    rng = np.random.default_rng(seed)
    phi0 = rng.uniform(0, 2 * np.pi, (n_veh, n_angles, N))
    y0 = np.concatenate([np.zeros((n_veh, n_angles, 1)), phi0,
                         np.zeros((n_veh, n_angles, 1)), np.full((n_veh, n_angles, 1), 0.5)], -1)
    expanded = broadcast_batch(vehicles, (n_angles, n_veh))
    expanded = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), expanded)
    sol = simulate(expanded, ZeroRotor(), y0, tau_max, form="energy", rtol=1e-9, atol=1e-11)
    final = np.asarray(sol.ys[..., -1, 1 : 1 + N])
    dist = np.max(np.abs(wrap_angle(final)), axis=-1)
    ok = np.asarray(sol.success)
    return {
        "N": N,
        "trajectories": int(dist.size),
        "fraction_at_node": float(np.mean((dist < tol) & ok)),
        "max_distance": float(np.max(np.where(ok, dist, 0.0))),
        "failed": int(np.sum(~ok)),
    }


# ------------------------------------------------------------------------------------------
# U-turns


def platform_speeds(y, vehicle) -> jax.Array:
    """Speed of each wheel pair along its skate: v1 for the sleigh, v1 cos theta_i for
    trailer i (shape (..., N+1)); a U-turn (cusp of its path) is where it changes sign."""
    N = vehicle.c.shape[-1]
    v1 = y[..., 0]
    theta = theta_from_phi(y[..., 2 : 2 + N])
    return jnp.concatenate([v1[..., None], v1[..., None] * jnp.cos(theta)], axis=-1)


@eqx.filter_jit
def _solve_to_event(params, rotor, y0, t0, t1, armed, rtol, atol, max_steps, n_save=2):
    N = params.c.shape[-1]
    vf = with_kinematics(reduced_vector_field)
    conds = [
        (lambda i: lambda t, y, args, **kw: jnp.where(armed[i], platform_speeds(y, params)[i], 1.0))(i)
        for i in range(N + 1)
    ]
    event = diffrax.Event(conds, root_finder=optx.Newton(rtol=1e-13, atol=1e-13))
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: vf(t, y, *args)), diffrax.Tsit5(), t0, t1, None, y0,
        args=(params, rotor), event=event,
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(t1=True),
                                    diffrax.SubSaveAt(ts=jnp.linspace(t0, t1, n_save))]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps, throw=False,
    )
    (t_end, path_t), (y_end, path_y) = sol.ts, sol.ys
    return t_end[-1], y_end[-1], sol.result._value, path_t, path_y


@dataclass(frozen=True)
class UTurns:
    """U-turns of each platform: times[i] and positions[i] ((k, 2) wheel-point positions)
    for platform i (0 the sleigh); result is the diffrax code of the last solve; complete
    is False when max_events stopped the search before t1. ts, ys: the trajectory of the
    same solves ([v1, omega, phi, x, y, psi]), sampled, for plotting it with its U-turns
    (near a saddle, another solve of the same initial state can part from it by rounding)."""

    times: list[np.ndarray]
    positions: list[np.ndarray]
    result: int
    complete: bool
    ts: np.ndarray
    ys: np.ndarray


def u_turns(vehicle, rotor, y0, t1, *, t0=0.0, rtol=1e-10, atol=1e-12, max_events=1000,
            max_steps=1_000_000, n_save=2000) -> UTurns:
    """U-turns (cusps) of every platform's wheel-pair path between t0 and t1, root-found by
    diffrax events: the solve stops at the first sign change of any platform speed
    (``platform_speeds``), steps past the root with every event disarmed for 1e-9 of the
    time scale, records a U-turn for each platform whose speed changed sign (all of them
    at once when v1 itself vanishes), and goes on. y0: [v1, omega, phi] or with (x, y, psi).
    Each segment also saves n_save states evenly spaced up to t1 (those past its event are
    dropped), returned as the trajectory.
    """
    params = vehicle.reduced()
    N = vehicle.N
    y = jnp.asarray(y0, dtype=jnp.float64)
    if y.shape[-1] == N + 2:
        y = jnp.concatenate([y, jnp.zeros(3)])
    if y.shape != (N + 5,):
        raise ValueError(f"y0 must have N+2 = {N + 2} or N+5 entries, got shape {y.shape}")
    tol = (jnp.asarray(rtol), jnp.asarray(atol))
    armed, disarmed = jnp.ones(N + 1, bool), jnp.zeros(N + 1, bool)
    times = [[] for _ in range(N + 1)]
    positions = [[] for _ in range(N + 1)]
    t, t_end_all = float(t0), float(t1)
    dead = 1e-9 * max(1.0, abs(t_end_all))
    signs = np.sign(np.asarray(platform_speeds(y, params)))
    result, event_code = 0, int(diffrax.RESULTS.event_occurred._value)
    path_t, path_y = [], []
    for _ in range(max_events):
        t_e, y_e, result, seg_t, seg_y = _solve_to_event(
            params, rotor, y, jnp.asarray(t), jnp.asarray(t_end_all), armed, *tol, max_steps, n_save
        )
        keep = np.isfinite(np.asarray(seg_t)) & (np.asarray(seg_t) <= float(t_e))
        path_t.append(np.asarray(seg_t)[keep])
        path_y.append(np.asarray(seg_y)[keep])
        result = int(result)
        if result != event_code:
            t = float(t_e)
            break
        t_d, y, _, _, _ = _solve_to_event(
            params, rotor, y_e, t_e, jnp.asarray(min(float(t_e) + dead, t_end_all)), disarmed,
            *tol, max_steps,
        )
        t = float(t_d)
        new_signs = np.sign(np.asarray(platform_speeds(y, params)))
        turned = np.flatnonzero(new_signs != signs)
        signs = new_signs
        if len(turned):
            pts = np.asarray(wheel_points(y_e[-3], y_e[-2], y_e[-1], y_e[2 : 2 + N], params.c))
            for i in turned:
                times[i].append(float(t_e))
                positions[i].append(pts[i])
        if t >= t_end_all:
            break
    return UTurns(
        times=[np.asarray(x) for x in times],
        positions=[np.asarray(x).reshape(-1, 2) for x in positions],
        result=0 if result == event_code else result,
        complete=t >= t_end_all,
        ts=np.concatenate(path_t),
        ys=np.concatenate(path_y),
    )
