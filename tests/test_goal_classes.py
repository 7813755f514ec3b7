"""The goal-class breakdown of experiments.goal_classes: features against closed forms."""

import numpy as np
import pytest

from experiments.goal_classes import breakdown, goal_features
from t42_env.testing import ATTRACTOR_STIFFNESS, attractor, attractor_library


def test_holding_force_is_the_nearest_bowl_minimum_times_k():
    """Bowls: |γ_l(p)| = k·|p − c_l|, so the holding force is k × the distance to the nearest
    minimum among the maps that cage there (all of them inside the cage disk), inf outside."""
    lib = attractor_library()
    rng = np.random.default_rng(3)
    inside = np.array([0.0, 0.06]) + rng.uniform(-0.02, 0.02, (12, 2))
    outside = np.array([[0.038, 0.098]])  # in the grid's corner, beyond the 36 mm cage
    feats = goal_features(lib, np.vstack([inside, outside]))
    c = attractor(np.arange(lib.n_maps))
    nearest = np.hypot(*(inside[:, None, :] - c[None]).transpose(2, 0, 1)).min(axis=1)
    np.testing.assert_allclose(feats["holding_force_n"][:-1], ATTRACTOR_STIFFNESS * nearest,
                               rtol=1e-6, atol=1e-9)
    assert np.isinf(feats["holding_force_n"][-1])
    np.testing.assert_allclose(feats["clearance_m"], np.r_[inside[:, 1], 0.098] - 0.018)


def test_breakdown_counts_every_task_once_in_half_open_bands():
    success = [1, 0, 1, 1, 0, 1]
    feature = [0.0, 1.0, 1.0, 2.5, 7.0, np.inf]
    rows = breakdown(success, feature, (1.0, 5.0))
    assert [r["tasks"] for r in rows] == [1, 3, 2]  # 1.0 falls in [1, 5), inf in [5, inf)
    assert [r["success_rate"] for r in rows] == [1.0, 2 / 3, 0.5]
    assert all(lo <= r["success_rate"] <= hi for r in rows for lo, hi in [r["success_ci95"]])
    assert breakdown([], [], (1.0,))[0]["success_rate"] is None
    with pytest.raises(ValueError, match="shape"):
        breakdown([1, 0], [0.5], (1.0,))
