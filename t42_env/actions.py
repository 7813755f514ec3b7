"""The discrete action set: action index l ↔ actuation pair a = (a_left, a_right).

With the value set v (default {0.1, 0.2, …, 1.0}), action ``l = n·i + j`` commands
``a = (v[i], v[j])`` where ``n = len(v)``. The value set is a parameter everywhere.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

DEFAULT_ACTUATION_VALUES: tuple[float, ...] = tuple(round(0.1 * k, 10) for k in range(1, 11))
"""Normalized actuator positions per finger; 0 = fully open, 1 = fully closed command."""


def validate_actuation_values(values: ArrayLike) -> NDArray[np.float64]:
    """Check a value set: 1-D, strictly increasing, inside [0, 1]. Returns it as an array."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"actuation values must be a non-empty 1-D sequence, got shape {v.shape}")
    if not np.all(np.isfinite(v)) or v.min() < 0.0 or v.max() > 1.0:
        raise ValueError(f"actuation values must lie in [0, 1], got {v.tolist()}")
    if np.any(np.diff(v) <= 0):
        raise ValueError(f"actuation values must be strictly increasing, got {v.tolist()}")
    return v


def actuation_pairs(values: ArrayLike = DEFAULT_ACTUATION_VALUES) -> NDArray[np.float64]:
    """All actuation pairs, shape (n², 2), row l = (v[l // n], v[l % n])."""
    v = validate_actuation_values(values)
    left, right = np.meshgrid(v, v, indexing="ij")
    return np.stack([left.ravel(), right.ravel()], axis=-1)


def action_to_actuation(
    action: ArrayLike, values: ArrayLike = DEFAULT_ACTUATION_VALUES
) -> NDArray[np.float64]:
    """Actuation pair(s) (..., 2) for integer action index(es) in [0, n²)."""
    v = validate_actuation_values(values)
    n = v.size
    a = np.asarray(action)
    if not np.issubdtype(a.dtype, np.integer):
        if not np.all(np.equal(np.mod(a, 1), 0)):
            raise ValueError(f"actions must be integers in [0, {n * n}), got {action!r}")
        a = a.astype(np.int64)
    if np.any((a < 0) | (a >= n * n)):
        raise ValueError(f"actions must be integers in [0, {n * n}), got {action!r}")
    return np.stack([v[a // n], v[a % n]], axis=-1)


def actuation_to_action(
    actuation: ArrayLike, values: ArrayLike = DEFAULT_ACTUATION_VALUES, *, atol: float = 1e-9
) -> NDArray[np.int64]:
    """Action index(es) for actuation pair(s) (..., 2) that lie exactly on the value set."""
    v = validate_actuation_values(values)
    a = np.asarray(actuation, dtype=float)
    if a.shape[-1:] != (2,):
        raise ValueError(f"actuation must have a trailing dimension of 2, got shape {a.shape}")
    idx = np.abs(a[..., None] - v).argmin(axis=-1)
    if not np.allclose(v[idx], a, atol=atol):
        raise ValueError(f"actuation {a.tolist()} is not on the value set {v.tolist()}")
    return idx[..., 0] * v.size + idx[..., 1]


def mirror_action(action: ArrayLike, values: ArrayLike = DEFAULT_ACTUATION_VALUES) -> NDArray:
    """The action with left and right swapped: (a, b) → (b, a)."""
    n = validate_actuation_values(values).size
    a = np.asarray(action)
    return (a % n) * n + a // n
