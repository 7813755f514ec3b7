"""Synthetic energy-map libraries with closed-form fields, for tests and examples.

No energy model: map l is a quadratic *bowl* M_l = ½·k·|p − c_l|² around its minimum c_l
(γ_l = k·(c_l − p)), caged inside a disk (or everywhere), so the flow under a constant action
runs straight to c_l and tests can compare with closed forms. :func:`bowl_library` is the one
builder; :func:`attractor_library` is the preset the hardware tests and ``t42 hil --synthetic``
use (its minima tile a 10 × 10 lattice, action l = 10·i + j ↔ column i, row j).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.actions import actuation_pairs
from t42_env.maps import EnergyMapLibrary

ATTRACTOR_STIFFNESS = 1000.0
"""k, N/m: makes |γ| = 10 N at 10 mm, beyond the flow's speed cap, so the object moves briskly."""


def bowl_library(
    centres: ArrayLike,
    *,
    xs: ArrayLike,
    ys: ArrayLike,
    actuations: ArrayLike,
    stiffness: float = ATTRACTOR_STIFFNESS,
    cage: tuple[tuple[float, float], float] | None = None,
    object_radius: float = 0.018,
) -> EnergyMapLibrary:
    """Map l: E = ½·k·|p − c_l|² (J) with minimum ``centres[l]`` (m), on the grid ``xs`` × ``ys``
    (m); caged inside the disk ``cage = ((x, y), radius)`` (m), or everywhere (``None``).
    ``actuations`` (L, 2) labels the maps (``actuation_pairs()`` for a full 10 × 10 grid)."""
    c = np.asarray(centres, dtype=float).reshape(-1, 2)

    def field(idx: NDArray, X: NDArray, Y: NDArray) -> tuple[NDArray, NDArray]:
        cl = c[idx[:, 0, 0]]
        energy = 0.5 * stiffness * ((X - cl[:, 0, None, None]) ** 2
                                    + (Y - cl[:, 1, None, None]) ** 2)
        if cage is None:
            return energy, np.ones_like(energy, dtype=bool)
        (x0, y0), r = cage
        inside = (X - x0) ** 2 + (Y - y0) ** 2 <= r**2
        return energy, np.broadcast_to(inside, energy.shape)

    return EnergyMapLibrary.from_field(field, xs=xs, ys=ys, actuations=actuations,
                                       object_radius=object_radius)


def attractor(action: int | NDArray[np.int64], *, center: tuple[float, float] = (0.0, 0.06),
              attractor_span: float = 0.04) -> NDArray[np.float64]:
    """The attractor(s) c_l (m), shape (..., 2), of action(s) l in :func:`attractor_library`."""
    a = np.asarray(action)
    ticks = np.linspace(-attractor_span / 2, attractor_span / 2, 10)
    return np.stack([center[0] + ticks[a // 10], center[1] + ticks[a % 10]], axis=-1)


def attractor_library(
    *,
    spacing: float = 0.002,
    center: tuple[float, float] = (0.0, 0.06),
    cage_radius: float = 0.036,
    attractor_span: float = 0.04,
    stiffness: float = ATTRACTOR_STIFFNESS,
    object_radius: float = 0.018,
) -> EnergyMapLibrary:
    """100 bowls whose minima (:func:`attractor`) tile a square of side ``attractor_span`` (m)
    about ``center``, on a 41 × 41 grid of ``spacing`` (m), caged inside a disk of
    ``cage_radius`` (m): a task between two attractors is always solvable."""
    act = actuation_pairs()
    return bowl_library(
        attractor(np.arange(act.shape[0]), center=center, attractor_span=attractor_span),
        xs=center[0] + np.arange(-20, 21) * spacing, ys=center[1] + np.arange(-20, 21) * spacing,
        actuations=act, stiffness=stiffness, cage=(center, cage_radius),
        object_radius=object_radius,
    )
