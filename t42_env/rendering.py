"""Draw the hand, the object, the goal and the current energy map to an RGB array (numpy only).

Top view in the hand frame (+y up the image). The applied map is shaded (dark = low energy)
with iso-energy contour lines, grey where the object would not be caged; the fingers are drawn
as capsules at the equilibrium the library stores for the object's nearest node, or — where
that is unknown (synthetic libraries, NaN) — at the free-finger closed form. Either way the
two fingers touch but never overlap (finger–finger contact, :mod:`t42_env.contact`).
"""

from __future__ import annotations

import weakref

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.contact import free_fingers
from t42_env.hand import LEFT, RIGHT, HandParams, finger_points
from t42_env.maps import EnergyMapLibrary

MARGIN = 0.015
"""m of world shown around the hand's reach and the caged workspace."""
N_CONTOURS = 10
"""Iso-energy levels drawn per map."""

COLORS: dict[str, tuple[int, int, int]] = {
    "background": (255, 255, 255),
    "uncaged": (225, 225, 225),
    "low": (40, 60, 140),
    "high": (250, 230, 120),
    "contour": (60, 60, 60),
    "palm": (90, 90, 90),
    "finger": (70, 110, 200),
    "object": (40, 170, 70),
    "dropped": (210, 50, 50),
    "goal": (220, 30, 160),
}


_WINDOWS: weakref.WeakKeyDictionary[EnergyMapLibrary, tuple[float, float, float, float]] = (
    weakref.WeakKeyDictionary())


def view_window(library: EnergyMapLibrary) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the drawn world, m, computed once per library: symmetric
    in x, it holds the palm, the object's disk at every caged node (the caged workspace), both
    fingers splayed to their outward limit, and every finger configuration the library stores
    for a caged node (all that is drawn while the object is caged), plus :data:`MARGIN`."""
    window = _WINDOWS.get(library)
    if window is not None:
        return window
    hand, r, h = library.hand, library.object_radius, library.hand.link_half_thickness
    caged = library.caged_any
    if caged.any():
        i, j = np.nonzero(caged)
        disks = np.stack([library.xs[i], library.ys[j]], axis=-1)
    else:
        disks = np.array([[library.xs[0], library.ys[0]], [library.xs[-1], library.ys[-1]]])
    lo, hi = [disks.min(axis=0) - r, [0.0, 0.0]], [disks.max(axis=0) + r, [0.0, 0.0]]
    splayed = np.array([[hand.proximal_min_angle, q2] for q2 in
                        (hand.distal_min_angle, hand.distal_rest_angle, hand.distal_max_angle)])
    for side, q in ((LEFT, library.q_left), (RIGHT, library.q_right)):
        held = q[library.caged]
        configs = np.concatenate([splayed, held[np.isfinite(held).all(axis=-1)]])
        for pts in finger_points(hand, side, configs[:, 0], configs[:, 1]):
            lo.append(pts.min(axis=0) - h)
            hi.append(pts.max(axis=0) + h)
    low, high = np.min(lo, axis=0), np.max(hi, axis=0)
    half = float(max(-low[0], high[0])) + MARGIN
    window = (-half, half, float(low[1]) - MARGIN, float(high[1]) + MARGIN)
    _WINDOWS[library] = window
    return window


def pixel_coordinates(library: EnergyMapLibrary, size: int) -> tuple[NDArray, NDArray]:
    """World coordinates (m) of the pixel centres, each (H, W); width = ``size``."""
    x0, x1, y0, y1 = view_window(library)
    scale = (x1 - x0) / size
    height = round((y1 - y0) / scale)
    xs = x0 + (np.arange(size) + 0.5) * scale
    ys = y1 - (np.arange(height) + 0.5) * scale  # row 0 at the top
    return np.meshgrid(xs, ys)


def world_to_pixel(library: EnergyMapLibrary, size: int, xy: ArrayLike) -> tuple[int, int]:
    """(row, column) of the pixel containing world point ``xy`` (m)."""
    x0, x1, _, y1 = view_window(library)
    scale = (x1 - x0) / size
    p = np.asarray(xy, dtype=float)
    return int((y1 - p[1]) / scale), int((p[0] - x0) / scale)


def _segment_distance(px: NDArray, py: NDArray, a: NDArray, b: NDArray) -> NDArray:
    d = b - a
    t = np.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / max(float(d @ d), 1e-18), 0.0, 1.0)
    return np.hypot(px - (a[0] + t * d[0]), py - (a[1] + t * d[1]))


def finger_configuration(
    library: EnergyMapLibrary, action: int, position: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(q_left, q_right), rad, of the hand holding actuation ``action`` with the object at
    ``position``: the library's equilibrium at the nearest node, else the free-finger closed
    form (clipped to the joint limits), else open."""
    hand = library.hand
    p = np.clip(np.asarray(position, dtype=float), [library.xs[0], library.ys[0]],
                [library.xs[-1], library.ys[-1]])
    i, j = (int(k) for k in library.node_index(p))
    q = [library.q_left[action, i, j], library.q_right[action, i, j]]
    fallback = _free_configuration(hand, library.actuations[action])
    return tuple(qk if np.all(np.isfinite(qk)) else fb for qk, fb in zip(q, fallback, strict=True))


def _free_configuration(hand: HandParams, actuation: NDArray) -> list[NDArray[np.float64]]:
    if not hand.joint_springs:
        return [hand.rest_configuration] * 2
    # The free fingers' equilibrium, kept apart where they would close into each other.
    return list(free_fingers(hand, actuation))


def render_frame(
    library: EnergyMapLibrary,
    position: ArrayLike,
    goal: ArrayLike,
    action: int,
    *,
    size: int = 320,
    dropped: bool = False,
    goal_tolerance: float | None = None,
) -> NDArray[np.uint8]:
    """An (H, W, 3) uint8 image of map ``action``, the hand, the object at ``position`` and the
    goal (m). The object is green while caged, red once ``dropped``."""
    px, py = pixel_coordinates(library, size)
    img = np.empty((*px.shape, 3), dtype=np.uint8)
    img[:] = COLORS["background"]

    # The map: nearest grid node of each pixel inside the grid.
    inside = library.contains(np.stack([px, py], axis=-1))
    gi, gj = library.node_index(np.stack([px, py], axis=-1))
    energy = library.energy[action][gi, gj]
    finite = inside & np.isfinite(energy)
    img[inside & ~finite] = COLORS["uncaged"]
    if finite.any():
        e = energy[finite]
        lo, hi = float(e.min()), float(e.max())
        t = (energy - lo) / (hi - lo) if hi > lo else np.zeros_like(energy)
        t = np.where(finite, np.clip(t, 0.0, 1.0), 0.0)
        low, high = np.array(COLORS["low"]), np.array(COLORS["high"])
        shade = low + t[..., None] * (high - low)
        img[finite] = shade[finite].astype(np.uint8)
        level = np.minimum((t * N_CONTOURS).astype(int), N_CONTOURS - 1)
        edge = np.zeros_like(finite)
        edge[:, 1:] |= (level[:, 1:] != level[:, :-1]) & finite[:, 1:] & finite[:, :-1]
        edge[1:, :] |= (level[1:, :] != level[:-1, :]) & finite[1:, :] & finite[:-1, :]
        img[edge] = COLORS["contour"]

    hand = library.hand
    scale = px[0, 1] - px[0, 0]
    img[np.abs(py) <= max(1.5 * scale, 0.001)] = COLORS["palm"]
    for side, q in zip((LEFT, RIGHT), finger_configuration(library, action, position),
                       strict=True):
        base, joint, tip = finger_points(hand, side, q[0], q[1])
        for a, b in ((base, joint), (joint, tip)):
            img[_segment_distance(px, py, a, b) <= hand.link_half_thickness] = COLORS["finger"]

    g = np.asarray(goal, dtype=float)
    r = library.object_radius
    ring = np.abs(np.hypot(px - g[0], py - g[1]) - r) <= 1.5 * scale
    p = np.asarray(position, dtype=float)
    disk = np.hypot(px - p[0], py - p[1]) <= r
    img[disk] = COLORS["dropped" if dropped else "object"]
    img[ring] = COLORS["goal"]
    tol = goal_tolerance if goal_tolerance is not None else 2 * scale
    img[np.hypot(px - g[0], py - g[1]) <= max(tol, 2 * scale)] = COLORS["goal"]
    return img
