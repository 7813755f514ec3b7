"""Shared physics assertions for the tests: the fast solver against its brute-force definition."""

from __future__ import annotations

import numpy as np
import pytest

from t42_env import HandParams
from t42_env.energy import finger_equilibrium
from t42_env.hand import LEFT
from t42_env.reference import finger_energy_bruteforce


def check_against_bruteforce(
    hand: HandParams, radius: float, points: np.ndarray, values: tuple[float, ...], *,
    step: float, side: int = LEFT,
) -> int:
    """Assert that finger ``side``'s equilibrium energy at ``points`` (n, 2) and actuator
    ``values`` equals the brute-force minimum over its admissible configurations within
    0.01 J (one q-grid step at the steepest energy slope bounds the brute force's error) and
    that both agree on feasibility; returns the number of feasible checks."""
    eq = finger_equilibrium(hand, side, radius, points, list(values))
    checked = 0
    for n, p in enumerate(points):
        for k, a in enumerate(values):
            bf = finger_energy_bruteforce(hand, side, radius, p, a, step=step)
            assert bf.feasible == bool(eq.feasible[n])
            if bf.feasible:
                assert eq.energy[k, n] == pytest.approx(bf.energy, abs=0.01)
                checked += 1
    return checked
