"""Cross-checks of the twin against the energy model, shared by the tests and ``t42 twin-gap``.

* :func:`force_check`: the object pinned, the fingers closed from open under an actuation
  pair, the fingers' net contact force on it against the energy model's γ = −∇M (central
  differences of :func:`t42_env.energy.hand_equilibrium`) and the settled finger angles against
  its equilibrium.
* :func:`finger_overlap`: how often the energy model's equilibrium has the two fingers passing
  through each other (it has no finger–finger contact; the twin has).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.energy import finger_gap, hand_equilibrium, hand_force
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary
from t42_env.twin.backend import TwinHand
from t42_env.twin.model import DEFAULT_TWIN, TwinParams

FAR_AWAY = (0.0, 0.3)
"""m: where a free object lies out of the fingers' reach (L1 + L2 = 0.11 m)."""


def close_from_open(twin: TwinHand, actuation: ArrayLike, hold: float = 0.5) -> None:
    """Fingers open and at rest, the servos ramp from 0 to ``actuation`` (at the servo speed,
    within 1 s) and hold it ``hold`` s more. A free object is put out of reach."""
    o = twin.hand.open_configuration
    twin.set_state(o, o, (0.0, 0.0), None if twin.pinned else FAR_AWAY)
    twin.run(actuation, 1.0)
    twin.settle(hold)


@dataclass(frozen=True)
class ForceCheck:
    """One pinned-object comparison: ``gamma`` and ``force`` (2,) N, the angle between them
    (deg, signed), |force|/|γ|, the largest finger-angle difference (deg) and whether the twin's
    fingers touch each other."""

    position: NDArray[np.float64]
    actuation: NDArray[np.float64]
    gamma: NDArray[np.float64]
    force: NDArray[np.float64]
    angle_deg: float
    ratio: float
    q_error_deg: float
    fingers_touch: bool


def force_check(
    hand: HandParams,
    radius: float,
    p: ArrayLike,
    actuation: ArrayLike,
    params: TwinParams = DEFAULT_TWIN,
) -> ForceCheck:
    """The twin (``params``; friction is what they say) with the object pinned at ``p`` (m)
    against the energy model at ``p`` and ``actuation``."""
    p = np.asarray(p, dtype=float)
    a = np.asarray(actuation, dtype=float)
    eq = hand_equilibrium(hand, radius, p[None], a)
    gamma = hand_force(hand, radius, p, a)
    twin = TwinHand(hand, radius, params, pinned_at=(float(p[0]), float(p[1])))
    close_from_open(twin, a)
    force = twin.finger_force()
    angle = float(np.degrees(np.arctan2(gamma[0] * force[1] - gamma[1] * force[0],
                                        gamma @ force)))
    g = float(np.linalg.norm(gamma))
    q_twin = np.concatenate([twin.q_left, twin.q_right])
    q_model = np.concatenate([eq.q_left[0], eq.q_right[0]])
    return ForceCheck(p, a, gamma, force, angle, float(np.linalg.norm(force)) / g if g else
                      float("nan"), float(np.degrees(np.max(np.abs(q_twin - q_model)))),
                      twin.fingers_touch())


def sample_caged(
    hand: HandParams, radius: float, rng: np.random.Generator, actuations: ArrayLike,
    *, min_force: float = 0.5,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A random (position m, actuation pair) that the energy model cages with |γ| ≥
    ``min_force`` N (the fingers hold and push it), positions uniform over x ∈ ±3 cm,
    y ∈ [R, 9 cm]."""
    pairs = np.asarray(actuations, dtype=float)
    while True:
        p = np.array([rng.uniform(-0.03, 0.03), rng.uniform(radius, 0.09)])
        a = pairs[rng.integers(len(pairs))]
        if hand_equilibrium(hand, radius, p[None], a).caged[0] and np.linalg.norm(
                hand_force(hand, radius, p, a)) >= min_force:
            return p, a


def finger_overlap(library: EnergyMapLibrary) -> dict[str, object]:
    """Share of the caged (map, node) pairs whose equilibrium fingers overlap each other (link
    axes closer than 2h away from the bases), overall and by a_left + a_right, and the deepest
    overlap (m)."""
    hand = library.hand
    c = library.caged
    gap = finger_gap(hand, library.q_left[c], library.q_right[c])
    over = gap < 2.0 * hand.link_half_thickness
    total = library.actuations.sum(axis=1)
    per_map = np.zeros(library.n_maps)
    np.add.at(per_map, np.nonzero(c)[0], over)
    by_sum = {}
    for s in np.unique(np.round(total, 6)):
        sel = np.isclose(total, s)
        n = int(c[sel].sum())
        by_sum[f"{s:.1f}"] = float(per_map[sel].sum() / n) if n else None
    return {
        "caged_pairs": int(c.sum()),
        "overlapping_share": float(over.mean()) if over.size else 0.0,
        "by_total_actuation": by_sum,
        "deepest_overlap_m": float(np.max(2.0 * hand.link_half_thickness - gap))
        if over.any() else 0.0,
    }


__all__ = ["FAR_AWAY", "ForceCheck", "close_from_open", "finger_overlap",
           "force_check", "sample_caged"]
