"""The vehicle drawn as bodies: the sleigh and each trailer as a platform with its wheel
pair, the hinges and the centres of mass, at any configuration (x, y, psi, phi).

``vehicle_shapes`` gives the outlines in the fixed frame (numpy, from the geometry of
``mlvjax.model``: ``hinges``, ``wheel_points``, ``centres_of_mass``); ``VehicleArtist``
draws them on an axis and moves them to a new configuration (the animation's frames).
Sizes (body widths, wheels) are drawn in proportion to the vehicle's length.
"""

from dataclasses import dataclass, fields

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.patches import Circle, Polygon

from ..model import centres_of_mass, hinges, tangents, wheel_points

BODY_COLOURS = ["#f4c7c3", "#c6d4f5", "#d0d0d0", "#cde8cf", "#e2d1ef", "#f7dcc0"]
EDGE_COLOURS = ["red", "blue", "black", "tab:green", "tab:purple", "tab:orange"]


@dataclass(frozen=True)
class Shapes:
    """Configurations' outlines, over any leading axes (...): bodies (..., N+1, 4, 2) (sleigh
    first), wheels and axles as segments (..., 3 (N+1), 2, 2), hinges (..., N, 2) (trailer
    i's front hinge; the first is C), centres of mass (..., N+1, 2), wheel points
    (..., N+1, 2), unit tangents (..., N+1, 2). ``shapes[j]`` picks configuration j."""

    bodies: np.ndarray
    segments: np.ndarray
    hinges: np.ndarray
    centres: np.ndarray
    wheels: np.ndarray
    tangents: np.ndarray

    def __getitem__(self, j) -> "Shapes":
        return Shapes(*(getattr(self, f.name)[j] for f in fields(self)))


def scale_of(vehicle) -> float:
    """The drawing's unit: the longest platform (a trailer 2 c_i, the sleigh a0 + margin)."""
    c = np.asarray(vehicle.c, dtype=float)
    return float(max([float(vehicle.a0) + 0.5, *(2 * c)]))


def vehicle_shapes(x, y, psi, phi, vehicle) -> Shapes:
    """The outlines of configurations x, y, psi (shape (...)) and phi (..., N), computed for
    all of them at once (an animation's frames: one call, not one a frame)."""
    phi = np.asarray(phi, dtype=float)
    tau = np.asarray(tangents(psi, phi))  # (..., N+1, 2)
    nrm = np.stack([-tau[..., 1], tau[..., 0]], axis=-1)
    h = np.asarray(hinges(x, y, psi, phi, vehicle.c))  # (..., N+1, 2): C, ..., rear end
    w = np.asarray(wheel_points(x, y, psi, phi, vehicle.c))
    com = np.asarray(centres_of_mass(x, y, psi, phi, vehicle))
    unit = scale_of(vehicle)
    half, gap = 0.13 * unit, 0.06 * unit
    # the sleigh: from behind C to beyond its centre of mass, along its axis
    rear = w[..., 0, :] - 0.2 * unit * tau[..., 0, :]
    front = w[..., 0, :] + (float(vehicle.a0) + 0.3 * unit) * tau[..., 0, :]
    sleigh = _box(rear, front, nrm[..., 0, :], half)[..., None, :, :]
    # each trailer between its hinges, drawn a little short of both
    t = tau[..., 1:, :]
    trailers = _box(h[..., 1:, :] + gap * t, h[..., :-1, :] - gap * t, nrm[..., 1:, :], 0.8 * half)
    # each wheel pair: an axle across the axis, a wheel at each end
    left, right = w + 1.35 * half * nrm, w - 1.35 * half * nrm
    along = 0.12 * unit * tau
    segments = np.stack(
        [
            np.stack([left, right], -2),
            np.stack([left - along, left + along], -2),
            np.stack([right - along, right + along], -2),
        ],
        axis=-3,
    )
    segments = segments.reshape(segments.shape[:-4] + (-1, 2, 2))  # (..., 3 (N+1), 2, 2)
    return Shapes(
        np.concatenate([sleigh, trailers], axis=-3), segments, h[..., :-1, :], com, w, tau
    )


def _box(a, b, normal, half):
    """The rectangles from a to b (..., 2) of half-width half: (..., 4, 2)."""
    return np.stack(
        [a + half * normal, b + half * normal, b - half * normal, a - half * normal], axis=-2
    )


class VehicleArtist:
    """The vehicle on a matplotlib axis, drawn at one configuration of ``Shapes`` (from
    ``vehicle_shapes``); ``update(shapes)`` moves it to another."""

    def __init__(self, ax, vehicle, shapes: Shapes, *, zorder: int = 3):
        unit = scale_of(vehicle)
        self.bodies = [
            ax.add_patch(
                Polygon(
                    b,
                    closed=True,
                    fc=BODY_COLOURS[i % 6],
                    ec=EDGE_COLOURS[i % 6],
                    lw=1.2,
                    zorder=zorder,
                )
            )
            for i, b in enumerate(shapes.bodies)
        ]
        self.wheels = ax.add_collection(
            LineCollection(
                list(shapes.segments),
                colors="k",
                zorder=zorder + 1,
                linewidths=[0.8, 3.5, 3.5] * len(shapes.bodies),
            )
        )  # thin axle, thick wheels
        self.hinges = [
            ax.add_patch(Circle(p, 0.03 * unit, fc="white", ec="k", lw=1, zorder=zorder + 2))
            for p in shapes.hinges
        ]
        (self.centres,) = ax.plot(*shapes.centres.T, "o", ms=4, color="k", zorder=zorder + 2)

    def update(self, shapes: Shapes) -> None:
        for patch, b in zip(self.bodies, shapes.bodies):
            patch.set_xy(b)
        self.wheels.set_segments(shapes.segments)
        for patch, p in zip(self.hinges, shapes.hinges):
            patch.center = tuple(p)
        self.centres.set_data(*shapes.centres.T)
