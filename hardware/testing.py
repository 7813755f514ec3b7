"""Small synthetic energy-map libraries for hardware tests and examples (no energy model).

:func:`attractor_library` gives map l a quadratic bowl M_l = ½·k·|p − c_l|² around an attractor
c_l laid out on a 10 × 10 grid (action l = 10·i + j ↔ attractor column i, row j), caged inside
a disk: the object flows straight to c_l, so a task between two attractors is always solvable.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from t42_env.actions import actuation_pairs
from t42_env.maps import EnergyMapLibrary

ATTRACTOR_STIFFNESS = 1000.0
"""k, N/m: makes |γ| = 10 N at 10 mm, beyond the flow's speed cap, so the object moves briskly."""


def attractor_library(
    *,
    spacing: float = 0.002,
    center: tuple[float, float] = (0.0, 0.06),
    cage_radius: float = 0.036,
    attractor_span: float = 0.04,
    stiffness: float = ATTRACTOR_STIFFNESS,
    object_radius: float = 0.018,
) -> EnergyMapLibrary:
    """The synthetic library described in the module docstring (SI units)."""
    xs = center[0] + np.arange(-20, 21) * spacing
    ys = center[1] + np.arange(-20, 21) * spacing
    act = actuation_pairs()
    cx, cy = attractor(np.arange(act.shape[0]), center=center, attractor_span=attractor_span).T

    def field(l: NDArray, x: NDArray, y: NDArray) -> tuple[NDArray, NDArray]:
        li = l[:, 0, 0]
        dx = x - cx[li][:, None, None]
        dy = y - cy[li][:, None, None]
        energy = 0.5 * stiffness * (dx**2 + dy**2)
        caged = (x - center[0]) ** 2 + (y - center[1]) ** 2 <= cage_radius**2
        return energy, np.broadcast_to(caged, energy.shape)

    return EnergyMapLibrary.from_field(field, xs=xs, ys=ys, actuations=act,
                                       object_radius=object_radius)


def attractor(action: int | NDArray[np.int64], *, center: tuple[float, float] = (0.0, 0.06),
              attractor_span: float = 0.04) -> NDArray[np.float64]:
    """The attractor(s) c_l (m), shape (..., 2), of action(s) l in :func:`attractor_library`."""
    a = np.asarray(action)
    ticks = np.linspace(-attractor_span / 2, attractor_span / 2, 10)
    return np.stack([center[0] + ticks[a // 10], center[1] + ticks[a % 10]], axis=-1)
