"""Small vectorised planar geometry: segment distances, contact angles, point in polygon, the
nearest node of a regular grid."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def node_index(x: ArrayLike, start: float, spacing: float, n: int, *, clip: bool = True
               ) -> NDArray[np.int64]:
    """Index of the node nearest to coordinate(s) ``x`` (m) on the axis start + k·spacing,
    k = 0 … n − 1: the one nearest-node rule of the project (half-way rounds to even, as
    ``np.rint``; the flow kernels' ``_node`` is its numba twin). ``clip``: clamp to the axis;
    ``False`` leaves off-axis indices (< 0 or ≥ n) for the caller to reject."""
    k = np.rint((np.asarray(x, dtype=float) - start) / spacing)
    if clip:
        k = np.clip(k, 0, n - 1)
    return k.astype(np.int64)


def angle_from_y(d: Array) -> Array:
    """Angle (rad) of vectors d (..., 2) measured from +y toward +x: atan2(d_x, d_y)."""
    return np.arctan2(d[..., 0], d[..., 1])


def wrap_angle(a: Array) -> Array:
    """Angles wrapped to (−π, π]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def contact_half_width(distance: Array, length: float | Array, clearance: float) -> Array:
    """Half-width (rad) of the cone of directions in which a segment pivoting at the origin
    comes closer than ``clearance`` to a point at ``distance``.

    A segment of ``length`` pointing at angle δ from the point's direction is within
    ``clearance`` of it iff |δ| < half-width. π where the point is within ``clearance`` of the
    pivot itself, NaN where no direction reaches it (distance ≥ length + clearance).
    """
    d = np.asarray(distance, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        tangent = np.sqrt(np.maximum(d * d - clearance * clearance, 0.0))
        side = np.arcsin(np.clip(clearance / d, -1.0, 1.0))
        cos_end = (d * d + length * length - clearance * clearance) / (2.0 * d * length)
        end = np.arccos(np.clip(cos_end, -1.0, 1.0))
    out = np.where(tangent <= length, side, end)
    out = np.where(d >= length + clearance, np.nan, out)
    return np.where(d <= clearance, np.pi, out)


def point_segment_distance(p: Array, a: Array, b: Array) -> Array:
    """Distance from points p to segments [a, b], all broadcast (..., 2), m."""
    ab = b - a
    ap = p - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    t = np.clip(np.sum(ap * ab, axis=-1) / denom, 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab, axis=-1)


def segment_segment_closest(
    p1: Array, q1: Array, p2: Array, q2: Array
) -> tuple[Array, Array, Array]:
    """Closest points of segments [p1, q1] and [p2, q2] (broadcast, (..., 2)).

    Returns (distance, s, t): the closest points are p1 + s·(q1 − p1) and p2 + t·(q2 − p2),
    s, t ∈ [0, 1]. Clamped parametric solution on the two lines; handles parallel segments.
    Written per component (no reductions over the last axis): it is on the map build's hot path.
    """
    d1x, d1y = q1[..., 0] - p1[..., 0], q1[..., 1] - p1[..., 1]
    d2x, d2y = q2[..., 0] - p2[..., 0], q2[..., 1] - p2[..., 1]
    rx, ry = p1[..., 0] - p2[..., 0], p1[..., 1] - p2[..., 1]
    a = d1x * d1x + d1y * d1y
    e = d2x * d2x + d2y * d2y
    f = d2x * rx + d2y * ry
    c = d1x * rx + d1y * ry
    b = d1x * d2x + d1y * d2y
    tiny = 1e-300
    denom = a * e - b * b
    # s on the infinite lines (parallel: pick 0), clamped; then t from s.
    s = np.where(
        denom > 1e-18 * np.maximum(a * e, tiny), (b * f - c * e) / np.maximum(denom, tiny), 0.0
    )
    s = np.clip(s, 0.0, 1.0)
    t_line = (b * s + f) / np.maximum(e, tiny)
    t = np.clip(t_line, 0.0, 1.0)
    # Only when t had to be clamped does s move: to the point of segment 1 closest to t's end.
    s = np.where(t == t_line, s, np.clip((b * t - c) / np.maximum(a, tiny), 0.0, 1.0))
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    return np.hypot(dx, dy), s, t


def point_in_polygon(p: Array, vertices: Array) -> NDArray[np.bool_]:
    """Even-odd test of points p (..., 2) against polygons ``vertices`` (..., V, 2) (broadcast).

    Repeated vertices (zero-length edges) are allowed.
    """
    v0 = vertices
    v1 = np.roll(vertices, -1, axis=-2)
    px = p[..., None, 0]
    py = p[..., None, 1]
    y0, y1 = v0[..., 1], v1[..., 1]
    x0, x1 = v0[..., 0], v1[..., 0]
    straddle = (y0 > py) != (y1 > py)
    with np.errstate(invalid="ignore", divide="ignore"):
        x_cross = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    crossings = np.sum(straddle & (px < x_cross), axis=-1)
    return (crossings % 2) == 1
