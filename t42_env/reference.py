"""Brute-force references for the energy model: slow, simple, independent of its shortcuts.

Used by the tests and the benchmark to check :mod:`t42_env.energy`:

* :func:`caged_flood_fill` rasterises the object centre's free space (palm, four capsules) and
  flood-fills it from the object: caged iff the fill never reaches the raster's outer edge.
* :func:`finger_energy_bruteforce` rasterises one finger's configuration space with the object
  present, flood-fills it from the open configuration (admissible = connected to open) and takes
  the least energy over that component — the definition, evaluated on a grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from t42_env.hand import LEFT, RIGHT, HandParams, finger_points
from t42_env.objects import ObjectShape, as_object


def caged_flood_fill(
    hand: HandParams,
    radius: float | ObjectShape,
    xy: ArrayLike,
    q_left: ArrayLike,
    q_right: ArrayLike,
    *,
    cell: float = 2.5e-4,
) -> bool:
    """Flood-fill caged test for one object position ``xy`` (2,) and finger configurations (2,).

    ``radius`` is the disk's radius (m) or a shape; ``cell`` is the raster spacing, m. The
    object's free space is y ≥ R (its palm height) and clearance ≥ 0 from every link capsule
    (less one cell, so that an object wedged between two links — touching both, as splayed
    fingers hold it — keeps its own raster cell; only gaps within a cell of the object's size
    change topology, and those are ambiguous on a raster anyway); the object is caged iff its
    component never touches the raster border (which lies beyond the fingers' reach).
    """
    p = np.asarray(xy, dtype=float)
    obj = as_object(radius)
    h = hand.link_half_thickness
    segs = []
    for side, q in ((LEFT, np.asarray(q_left, float)), (RIGHT, np.asarray(q_right, float))):
        base, joint, tip = finger_points(hand, side, q[0], q[1])
        segs += [(base, joint), (joint, tip)]
    reach = hand.finger_length + (obj.bounding_radius + h) + 4 * cell
    xs = np.arange(-hand.base_half_separation - reach, hand.base_half_separation + reach, cell)
    ys = np.arange(obj.palm_height, reach + 4 * cell, cell)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X, Y], axis=-1)
    free = np.ones(X.shape, dtype=bool)
    for a, b in segs:
        free &= obj.capsule_clearance(pts, a, b, h) >= -cell
    labels, _ = ndimage.label(free)
    # The object touches a link, so its own cell may be blocked: use the nearest free cell.
    i = int(np.clip(np.rint((p[0] - xs[0]) / cell), 0, xs.size - 1))
    j = int(np.clip(np.rint((p[1] - ys[0]) / cell), 0, ys.size - 1))
    win = labels[max(i - 2, 0) : i + 3, max(j - 2, 0) : j + 3]
    if not np.any(win):
        return False
    wi, wj = np.nonzero(win)
    k = np.argmin((wi + max(i - 2, 0) - i) ** 2 + (wj + max(j - 2, 0) - j) ** 2)
    lab = win[wi[k], wj[k]]
    # Escape = reaching the left, right or top border (the bottom row is the palm, y = R).
    border = np.concatenate([labels[0, :], labels[-1, :], labels[:, -1]])
    return bool(lab not in set(border.tolist()))


@dataclass(frozen=True)
class BruteForceFinger:
    """Result of :func:`finger_energy_bruteforce`: least energy (J) and its configuration (rad)
    over the admissible component, and over the whole free space (ignoring reachability)."""

    energy: float
    q: NDArray[np.float64]
    energy_any_free: float
    q_any_free: NDArray[np.float64]
    feasible: bool


def finger_energy_bruteforce(
    hand: HandParams,
    side: int,
    radius: float | ObjectShape,
    xy: ArrayLike,
    actuation: float,
    *,
    step: float = np.radians(0.25),
) -> BruteForceFinger:
    """Least energy of finger ``side`` over its admissible configurations, on a q-grid of
    ``step`` rad, for the object (a disk's radius, m, or a shape) at ``xy`` (2,) and actuator
    value ``actuation`` ∈ [0, 1]."""
    p = np.asarray(xy, dtype=float)
    obj = as_object(radius)
    h = hand.link_half_thickness
    q1 = np.arange(hand.proximal_min_angle, hand.proximal_max_angle + step / 2, step)
    # Integer multiples of the step, so that q2 = 0 (the open finger) is a grid value.
    q2 = np.arange(np.ceil(hand.distal_min_angle / step), hand.distal_max_angle / step + 0.5) * step
    open_j = int(np.argmin(np.abs(q2)))
    Q1, Q2 = np.meshgrid(q1, q2, indexing="ij")
    base, joint, tip = finger_points(hand, side, Q1, Q2)
    clear = np.minimum(
        obj.capsule_clearance(p, base, joint, h), obj.capsule_clearance(p, joint, tip, h)
    )
    free = clear >= 0.0
    theta_a = float(hand.actuator_angle(actuation))
    energy = hand.spring_energy(Q1, Q2) + hand.actuator_energy(theta_a - hand.tendon_angle(Q1, Q2))
    nan = np.array([np.nan, np.nan])
    if not free[0, open_j] or p[1] < obj.palm_height:
        return BruteForceFinger(np.nan, nan, np.nan, nan, False)
    labels, _ = ndimage.label(free)
    admissible = labels == labels[0, open_j]
    e_adm = np.where(admissible, energy, np.inf)
    e_free = np.where(free, energy, np.inf)
    k = np.unravel_index(np.argmin(e_adm), e_adm.shape)
    kf = np.unravel_index(np.argmin(e_free), e_free.shape)
    return BruteForceFinger(
        energy=float(e_adm[k]),
        q=np.array([Q1[k], Q2[k]]),
        energy_any_free=float(e_free[kf]),
        q_any_free=np.array([Q1[kf], Q2[kf]]),
        feasible=True,
    )
