"""Pad carry (t42_env.grip): the stuck two-contact chain's first-order response, against finite
differences of real constrained minima, symmetry, and what a slack or missing finger means."""

from __future__ import annotations

import numpy as np
import pytest

from t42_env import HandParams
from t42_env.energy import hand_equilibrium
from t42_env.grip import DISTAL, NOT_TOUCHING, pad_carry, touching_links
from t42_env.reference import StuckChain

pytestmark = pytest.mark.slow  # constrained minima of the stuck chain

R = 0.0175  # m: the recordings' cyl35
HAND = HandParams.t42()


def _equilibrium(xy, actuation):
    eq = hand_equilibrium(HAND, R, np.asarray(xy, dtype=float)[None], np.asarray(actuation))
    assert eq.feasible[0]
    return eq.q_left[0], eq.q_right[0]


@pytest.fixture(scope="module")
def pinched():
    """The object high between both distal pads, an asymmetric actuation."""
    xy, a = np.array([0.006, 0.075]), np.array([0.42, 0.36])
    ql, qr = _equilibrium(xy, a)
    links = touching_links(HAND, R, xy[None], ql[None], qr[None])[0]
    assert tuple(links) == (DISTAL, DISTAL)
    return xy, a, ql, qr


def test_carry_is_the_derivative_of_the_stuck_chains_minimum(pinched):
    """At a configuration where the stuck chain is in equilibrium, the analytic carry equals
    central differences of the chain's minimum (SLSQP on the plainly written chain) under a
    small change of either finger's command."""
    xy, a, ql, qr = pinched
    chain = StuckChain(HAND, R, np.r_[ql, qr, 0.0], xy, (2, 2))
    z = chain.minimum(a, chain.z0)  # the chain's own equilibrium near the frictionless one
    c = chain.centre(z, 0)
    np.testing.assert_allclose(c, chain.centre(z, 1), atol=1e-9)
    res = pad_carry(HAND, R, c[None], z[None, :2], z[None, 2:4], a)
    assert res.gripped[0]
    # The contacts of the relaxed chain, re-anchored there (rolling is path-independent).
    at = StuckChain(HAND, R, z, c, (2, 2))
    delta = 2e-4
    for f in range(2):
        step = np.zeros(2)
        step[f] = delta
        plus = at.centre(at.minimum(a + step, z), 0)
        minus = at.centre(at.minimum(a - step, z), 0)
        np.testing.assert_allclose(res.carry[0, :, f], (plus - minus) / (2 * delta),
                                   rtol=2e-3, atol=1e-4)
    assert np.abs(res.carry).max() > 0.01  # m per unit: a real motion, not a trivial zero


def test_carry_is_mirror_symmetric(pinched):
    """The right finger is the left one mirrored: at (−x, y) under the swapped actuation the
    carry is mirrored in x with its columns swapped."""
    xy, a, ql, qr = pinched
    res = pad_carry(HAND, R, xy[None], ql[None], qr[None], a)
    m_xy = xy * [-1.0, 1.0]
    mql, mqr = _equilibrium(m_xy, a[::-1])
    mirrored = pad_carry(HAND, R, m_xy[None], mql[None], mqr[None], a[::-1])
    flip = np.diag([-1.0, 1.0])
    np.testing.assert_allclose(mirrored.carry[0], flip @ res.carry[0][:, ::-1], atol=1e-9)
    np.testing.assert_allclose(mirrored.roll[0], -res.roll[0][::-1], atol=1e-9)


def test_opposite_commands_carry_the_object_toward_the_opening_finger():
    """Centred and squeezed evenly: closing the left finger while the right one opens moves the
    object to +x (as in every recorded (+1, −1) window); closing both moves it along the centre
    line only."""
    xy, a = np.array([0.0, 0.075]), np.array([0.4, 0.4])
    ql, qr = _equilibrium(xy, a)
    res = pad_carry(HAND, R, xy[None], ql[None], qr[None], a)
    assert res.gripped[0]
    c = res.carry[0]
    shift = c @ np.array([1.0, -1.0])
    squeeze = c @ np.array([1.0, 1.0])
    assert shift[0] > 0.05  # m per unit: ≥ 5 mm per 0.1 of differential command
    assert abs(squeeze[0]) < 1e-6 * abs(shift[0]) + 1e-9  # symmetric: no sideways motion


def test_no_pad_no_carry():
    """Where a finger does not touch the object, or its tendon is slack, it carries nothing:
    not gripped at all, or a zero column for the slack finger's command."""
    xy = np.array([[0.0, 0.075]])
    slack = np.array([0.05, 0.05])  # both tendons slack: the fingers rest open
    ql, qr = _equilibrium(xy[0], slack)
    links = touching_links(HAND, R, xy, ql[None], qr[None])
    res = pad_carry(HAND, R, xy, ql[None], qr[None], slack)
    if np.any(links == NOT_TOUCHING):
        assert not res.gripped[0]
    np.testing.assert_array_equal(res.carry[0], 0.0)
    # Far from any finger: nothing touches.
    far = np.array([[0.0, 0.2]])
    open_q = np.tile(HAND.open_configuration, (1, 1))
    assert tuple(touching_links(HAND, R, far, open_q, open_q)[0]) == (NOT_TOUCHING,) * 2
    assert not pad_carry(HAND, R, far, open_q, open_q, (0.5, 0.5)).gripped[0]
