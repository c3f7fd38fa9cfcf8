"""The inertial motion (k = 0) made computable: fixed points and their stability
(Proposition 1), separatrices on M_+ and their heteroclinic connections, and the search
for other attractors (paper Sec. 3)."""

import itertools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .._batching import broadcast_batch
from ..model import B_matrix, ZeroRotor
from ..model.energy_level import energy_level_vector_field, manifold_vector_field
from ..solve import PRECISE, REFERENCE, EnergyForm, SolverSettings, simulate


def fixed_point_label(vartheta: float, phi) -> str:
    """The label of a fixed point, 'Sigma_+^(0,pi)' style: + for vartheta = 0, - for
    vartheta = pi.

    Parameters
    ----------
    vartheta
        0 or pi.
    phi
        shape (N,), each 0 or pi.

    Returns
    -------
    str
        the label.
    """
    sign = "+" if np.cos(vartheta) > 0 else "-"
    angles = ",".join("0" if np.cos(p) > 0 else "pi" for p in phi)
    return f"Sigma_{sign}^({angles})"


def paper_A_matrix(states, vehicle) -> np.ndarray:
    """The paper's linearisation matrix A (Sec. 3) at fixed points: lower triangular,
    with sigma_0 = cos vartheta, sigma_i = cos theta_i, and m the total mass.

    Parameters
    ----------
    states
        shape (..., N+1), fixed points [vartheta, phi].
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, unbatched.

    Returns
    -------
    numpy.ndarray
        shape (..., N+1, N+1).
    """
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

    Attributes
    ----------
    states
        shape (K, N+1), the points [vartheta, phi].
    labels
        K labels (``fixed_point_label``).
    kinds
        K kinds (Proposition 1).
    jacobians
        shape (K, N+1, N+1), by ``jax.jacfwd`` of the reduced system in (vartheta, phi).
    A
        shape (K, N+1, N+1), the paper's matrices.
    eigenvalues
        shape (K, N+1), the real parts, ascending.
    n_unstable
        shape (K,), the number of positive eigenvalues.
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

    def __repr__(self) -> str:
        """A compact table: label, kind and the real parts of the eigenvalues (the
        Jacobians and the paper's A are in the fields)."""
        width = max(len(s) for s in self.labels)
        kind_w = max(len(k) for k in self.kinds)
        rows = [
            f"FixedPoints: {len(self.labels)} points, N = {self.states.shape[-1] - 1}",
            f"  {'label':{width}s}  {'kind':{kind_w}s}  eigenvalues (real parts)",
        ]
        for lab, kind, eig in zip(self.labels, self.kinds, self.eigenvalues):
            rows.append(
                f"  {lab:{width}s}  {kind:{kind_w}s}  " + " ".join(f"{e:+.4g}" for e in eig)
            )
        return "\n".join(rows)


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
    Jacobian by autodiff, the paper's A, the eigenvalues and the kind (Proposition 1).

    Parameters
    ----------
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, unbatched.
    tol
        eigenvalues within tol of 0 count as 0 in the kind.

    Returns
    -------
    FixedPoints
        the 2^(N+1) points, their labels, kinds, Jacobians, A matrices and eigenvalues.
    """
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
    """x mod 2 pi in (-pi, pi].

    Parameters
    ----------
    x
        angles, any shape.

    Returns
    -------
    numpy.ndarray or jax.Array
        the wrapped angles.
    """
    return np.pi - np.mod(np.pi - np.asarray(x), 2 * np.pi)


@dataclass(frozen=True)
class Separatrix:
    """One branch of a saddle's unstable manifold on M_+.

    Attributes
    ----------
    saddle
        the label of the saddle it leaves.
    eigenvalue
        the unstable eigenvalue it starts along.
    direction
        the unstable eigenvector (times +-1) it starts along.
    tau, phi
        the branch, saved.
    target
        the label of the first fixed point it comes within ``tol`` of (None if none).
    distance
        how close it came to ``target``.
    """

    saddle: str
    eigenvalue: float
    direction: np.ndarray
    tau: np.ndarray
    phi: np.ndarray
    target: str | None
    distance: float


def manifold_fixed_points(vehicle) -> tuple[np.ndarray, list[str]]:
    """The 2^N fixed points on M_+ (phi_i in {0, pi}) and their labels.

    Parameters
    ----------
    vehicle
        a ``Vehicle`` or ``ReducedVehicle`` (its N).

    Returns
    -------
    tuple
        (points, shape (2^N, N); labels).
    """
    pts = np.array(list(itertools.product((0.0, np.pi), repeat=vehicle.N)))
    return pts, [fixed_point_label(0.0, p) for p in pts]


def separatrices(
    vehicle,
    eps: float = 1e-7,
    tau_max: float = 60.0,
    n_save: int = 1201,
    tol: float = 0.05,
    settings: SolverSettings = REFERENCE,
) -> list[Separatrix]:
    """The unstable manifolds of every saddle on M_+ (the flow eqInvariant; every point of
    Sigma_+ but the stable node, including those that repel in every direction within M_+),
    started at eps along each unstable eigenvector (both signs) and followed to tau_max, all
    in one batched solve. A branch whose first close approach (within tol, after
    leaving its saddle) is another saddle is a heteroclinic connection.

    Parameters
    ----------
    vehicle
        a ``Vehicle`` or ``ReducedVehicle``, unbatched.
    eps
        the distance of each branch's start from its saddle.
    tau_max
        how far each branch is followed, in the energy-level time tau.
    n_save
        saved points per branch.
    tol
        the distance from another saddle that counts as a connection.
    settings
        the integrator (default ``REFERENCE``).

    Returns
    -------
    list[Separatrix]
        one branch per unstable direction and sign, with the saddle it reaches, if any.
    """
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
    y0 = np.column_stack(
        [
            np.zeros(len(starts)),
            np.asarray(starts),
            np.zeros(len(starts)),
            np.full(len(starts), 0.5),
        ]
    )
    taus = np.linspace(0.0, tau_max, n_save)
    sol = simulate(
        vehicle, ZeroRotor(), y0, tau_max, saveat=taus, form=EnergyForm(), settings=settings
    )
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


def heteroclinic_connections(
    seps: list[Separatrix], kinds: dict[str, str]
) -> list[tuple[str, str, float]]:
    """The saddle-to-saddle connections among separatrices.

    Parameters
    ----------
    seps
        the branches (``separatrices``).
    kinds
        the kind of each label (``dict(zip(fp.labels, fp.kinds))``).

    Returns
    -------
    list of tuple
        (from, to, the closest distance over its branches) for each connection.
    """
    best: dict[tuple[str, str], float] = {}
    for s in seps:
        if s.target is not None and kinds.get(s.target, "").startswith("saddle"):
            key = (s.saddle, s.target)
            best[key] = min(best.get(key, np.inf), s.distance)
    return sorted((a, b, d) for (a, b), d in best.items())


def attractor_search(
    vehicles,
    n_angles: int,
    tau_max: float = 200.0,
    seed: int = 0,
    tol: float = 1e-6,
    settings: SolverSettings = PRECISE,
) -> dict[str, float]:
    """The paper's open question on M_+: from n_angles random phi in [0, 2 pi)^N for
    each vehicle of a batch, follow the flow eqInvariant to tau_max and measure the
    distance (max over i of |phi_i mod 2 pi|) to the stable node phi = 0.

    Parameters
    ----------
    vehicles
        a batch of vehicles (leading axis).
    n_angles
        random starts per vehicle.
    tau_max
        how far each start is followed, in the energy-level time tau.
    seed
        the random starts' seed.
    tol
        the distance that counts as having reached the node.
    settings
        the integrator (default ``PRECISE``).

    Returns
    -------
    dict[str, float]
        the fraction within tol, the largest final distance and the number of failed
        solves.
    """
    N = vehicles.N
    n_veh = vehicles.batch_shape[0]
    rng = np.random.default_rng(seed)
    phi0 = rng.uniform(0, 2 * np.pi, (n_veh, n_angles, N))
    y0 = np.concatenate(
        [
            np.zeros((n_veh, n_angles, 1)),
            phi0,
            np.zeros((n_veh, n_angles, 1)),
            np.full((n_veh, n_angles, 1), 0.5),
        ],
        -1,
    )
    expanded = broadcast_batch(vehicles, (n_angles, n_veh))
    expanded = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), expanded)
    sol = simulate(expanded, ZeroRotor(), y0, tau_max, form=EnergyForm(), settings=settings)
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
