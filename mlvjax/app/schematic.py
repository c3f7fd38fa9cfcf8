"""A drawing of the mechanism with its parameters (our version of the paper's Fig. 1).

The sleigh (mass m_0, inertia I_0, rotor of angular momentum k(t), wheel pair at point C,
centre of mass a_0 ahead of it) and N trailer platforms (m_i, I_i; each hinged at its
front, its wheel pair c_i behind the front hinge, halfway to the rear one (assumption C1),
its centre of mass a_i behind the front hinge), the angles phi_i measured from the sleigh's
axis, the heading psi from Ox. Drawn at a configuration with visible angles, to scale for
the given vehicle (by default an illustrative one, ``ILLUSTRATION``, whose centres of mass
sit visibly apart from the hinges).
"""

from pathlib import Path

import numpy as np

from ..model import Vehicle
from .drawing import EDGE_COLOURS, VehicleArtist, scale_of, vehicle_shapes
from .plotting import subplots

ILLUSTRATION = Vehicle(
    m0=1.0, I0=1.0, a0=0.8, m=[1.0, 1.0], I=[1.0, 1.0], a=[0.5, 0.6], c=[1.0, 1.1]
)


def draw_schematic(path, vehicle=None, psi: float = 0.25, phi=None) -> Path:
    """Write the labelled drawing of a vehicle to ``path`` (PNG).

    Parameters
    ----------
    path
        the file to write.
    vehicle
        the vehicle drawn (default ``ILLUSTRATION``).
    psi
        the sleigh's heading.
    phi
        the hitch angles (default: alternating angles of 0.45 rad).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    vehicle = ILLUSTRATION if vehicle is None else vehicle
    N = vehicle.N
    phi = np.array([0.45 * (-1) ** i for i in range(N)]) if phi is None else np.asarray(phi, float)
    s = vehicle_shapes(0.0, 0.0, psi, phi, vehicle)
    unit = scale_of(vehicle)
    fig, ax = subplots(figsize=(9, 5.2), layout="constrained")
    VehicleArtist(ax, vehicle, s)
    nrm = np.stack([-s.tangents[:, 1], s.tangents[:, 0]], axis=-1)
    off = 0.42 * unit

    def dimension(a, b, normal, text, colour):
        """A measured distance a-b, drawn beside the body at offset ``off``."""
        a2, b2 = a + off * normal, b + off * normal
        ax.annotate(
            "", xy=b2, xytext=a2, arrowprops={"arrowstyle": "<->", "color": colour, "lw": 1}
        )
        for p, q in ((a, a2), (b, b2)):
            ax.plot(*np.stack([p, q]).T, ":", color=colour, lw=0.8)
        ax.text(
            *(0.5 * (a2 + b2) + 0.12 * unit * normal),
            text,
            color=colour,
            ha="center",
            va="center",
            fontsize=11,
        )

    C, G0 = s.wheels[0], s.centres[0]
    dimension(C, G0, nrm[0], "$a_0$", EDGE_COLOURS[0])
    ax.text(*(G0 - 0.27 * unit * nrm[0]), "$m_0, I_0$", fontsize=10, ha="center", va="center")
    theta = np.linspace(0.3, 2 * np.pi - 0.3, 60)  # the rotor at the sleigh's centre of mass
    r = 0.1 * unit
    ax.plot(
        G0[0] + r * np.cos(theta + psi),
        G0[1] + r * np.sin(theta + psi),
        color="purple",
        lw=1.5,
        zorder=6,
    )
    ax.text(
        *(G0 + 0.22 * unit * s.tangents[0]),
        "$k(t)$",
        color="purple",
        fontsize=11,
        ha="center",
        va="center",
    )
    ax.text(*(C + 0.05 * unit * s.tangents[0] + 0.03 * unit * nrm[0]), "$C$", fontsize=11, zorder=6)
    for i in range(N):
        front, wheel, com = s.hinges[i], s.wheels[i + 1], s.centres[i + 1]
        side = nrm[i + 1] * (1 if i % 2 else -1)
        colour = EDGE_COLOURS[(i + 1) % 6]
        dimension(front, wheel, side, f"$c_{i + 1}$", colour)
        dimension(front, com, -side, f"$a_{i + 1}$", colour)
        rear_half = front - 1.55 * float(vehicle.c[i]) * s.tangents[i + 1]
        ax.text(
            *rear_half, f"$m_{i + 1}, I_{i + 1}$", fontsize=10, ha="center", va="center", zorder=6
        )
        # phi_i: from the sleigh's axis (dashed, through the hinge) to trailer i's axis
        ax.plot(*np.stack([front, front - 0.9 * unit * s.tangents[0]]).T, "--", color="0.5", lw=0.8)
        back = np.arctan2(-s.tangents[0, 1], -s.tangents[0, 0])
        arc = back + np.linspace(0.0, phi[i], 30)
        rr = 0.6 * unit
        ax.plot(front[0] + rr * np.cos(arc), front[1] + rr * np.sin(arc), color=colour, lw=1)
        mid = back + 0.5 * phi[i]
        ax.text(
            front[0] + 1.2 * rr * np.cos(mid),
            front[1] + 1.2 * rr * np.sin(mid),
            rf"$\varphi_{i + 1}$",
            color=colour,
            fontsize=12,
            ha="center",
            va="center",
        )
    # the sleigh's heading psi: from a parallel of Ox to its axis C x_1
    for direction, name in ((np.array([1.0, 0.0]), "$x$"), (s.tangents[0], "$x_1$")):
        end = C + 2.3 * unit * direction
        ax.plot(*np.stack([C, end]).T, "--", color="0.4", lw=0.8, zorder=1)
        ax.text(*(end + 0.1 * unit * direction), name, fontsize=11, va="center")
    arc = np.linspace(0.0, psi, 20)
    ax.plot(C[0] + 1.9 * unit * np.cos(arc), C[1] + 1.9 * unit * np.sin(arc), color="k", lw=1)
    ax.text(
        C[0] + 2.0 * unit * np.cos(psi / 2),
        C[1] + 2.0 * unit * np.sin(psi / 2),
        r"$\psi$",
        fontsize=12,
        va="center",
    )
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(
        f"The (N+1)-link vehicle, N = {N}: the sleigh with a rotor and {N} trailer "
        "platforms (parameters of Table 1)",
        fontsize=10,
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path
