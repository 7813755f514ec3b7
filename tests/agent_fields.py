"""Synthetic energy-map libraries with known fields, shared by the agent tests."""

from __future__ import annotations

import numpy as np

from t42_env.maps import EnergyMapLibrary
from t42_env.testing import bowl_library

XS = np.arange(-12, 13) * 1e-3
YS = 0.018 + np.arange(20) * 1e-3
CENTRES = np.stack(
    np.meshgrid(np.linspace(-0.010, 0.010, 5), np.linspace(0.020, 0.035, 5), indexing="ij"), -1
).reshape(-1, 2)


def bowls(k: float = 1000.0, object_radius: float = 0.018) -> EnergyMapLibrary:
    """25 quadratic bowls M_l = ½k|p − c_l|² (γ_l = k(c_l − p)), caged everywhere."""
    return bowl_library(CENTRES, xs=XS, ys=YS, actuations=np.zeros((25, 2)), stiffness=k,
                        object_radius=object_radius)


def plus_x() -> EnergyMapLibrary:
    """One map pushing +x everywhere: nothing to the left of the object is reachable."""
    return EnergyMapLibrary.from_field(
        lambda idx, X, Y: (-0.5 * X + 0.0 * idx, np.ones_like(X * idx, dtype=bool)),
        xs=XS, ys=YS, actuations=np.zeros((1, 2)),
    )
