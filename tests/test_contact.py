"""Finger–finger contact: the coupled solver against its definition, and the invariants it keeps."""

from __future__ import annotations

import numpy as np
import pytest

from t42_env import EnergyMapLibrary, HandParams
from t42_env.contact import (
    _point_segment,
    _segment_segment,
    contact_gap_threshold,
    interpenetration,
)
from t42_env.energy import finger_clearance, finger_equilibrium, hand_equilibrium
from t42_env.geometry import point_segment_distance, segment_segment_closest
from t42_env.hand import LEFT, RIGHT, finger_points
from t42_env.reference import caged_flood_fill, hand_energy_bruteforce

R18 = 0.018


@pytest.fixture(scope="module")
def hand() -> HandParams:
    """The identified T42, whose finger–finger contact is resolved (its default)."""
    hand = HandParams.t42()
    assert hand.finger_contact
    return hand


def test_contact_off_is_the_separable_model(lib18_coarse: EnergyMapLibrary):
    """With contact off the fingers touch only the object: no cell is a contact cell, and
    wherever the contact model finds none its maps are exactly the separable ones. The
    pre-data parallel preset keeps it off (its coupled solve is not global)."""
    assert not HandParams.t42_parallel_estimate().finger_contact
    off = EnergyMapLibrary.build(HandParams.t42().replace(finger_contact=False), R18,
                                 grid_spacing=0.002)
    assert not off.finger_contact.any()
    assert lib18_coarse.finger_contact.any()
    apart = ~lib18_coarse.finger_contact & off.caged & lib18_coarse.caged
    np.testing.assert_array_equal(lib18_coarse.energy[apart], off.energy[apart])
    np.testing.assert_array_equal(lib18_coarse.q_left[apart], off.q_left[apart])
    with pytest.raises(ValueError, match="finger_contact must be a bool"):
        HandParams.t42().replace(finger_contact=1)


def test_scalar_kernels_match_the_vectorised_geometry(rng):
    """The compiled scalar distances are the geometry module's, on random segments."""
    pts = rng.uniform(-0.1, 0.1, (500, 4, 2))
    d_ref = segment_segment_closest(pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3])[0]
    p_ref = point_segment_distance(pts[:, 0], pts[:, 2], pts[:, 3])
    for k in range(pts.shape[0]):
        (ax, ay), (bx, by), (cx, cy), (dx, dy) = pts[k]
        assert _segment_segment(ax, ay, bx, by, cx, cy, dx, dy) == pytest.approx(d_ref[k],
                                                                                 abs=1e-12)
        assert _point_segment(ax, ay, cx, cy, dx, dy) == pytest.approx(p_ref[k], abs=1e-12)


def test_interpenetration_is_the_least_link_gap(hand: HandParams, rng):
    """interpenetration() = min over the four left–right link pairs of (axis distance −
    threshold), from the hand's own kinematics."""
    lo = [hand.proximal_min_angle, hand.distal_min_angle]
    hi = [hand.proximal_max_angle, hand.distal_max_angle]
    ql, qr = rng.uniform(lo, hi, (300, 2)), rng.uniform(lo, hi, (300, 2))
    lb, lj, lt = finger_points(hand, LEFT, ql[:, 0], ql[:, 1])
    rb, rj, rt = finger_points(hand, RIGHT, qr[:, 0], qr[:, 1])
    pp, other = contact_gap_threshold(hand)
    ref = segment_segment_closest(lb, lj, rb, rj)[0] - pp
    for a, b, c, d in ((lb, lj, rj, rt), (lj, lt, rb, rj), (lj, lt, rj, rt)):
        ref = np.minimum(ref, segment_segment_closest(a, b, c, d)[0] - other)
    np.testing.assert_allclose(interpenetration(hand, ql, qr), ref, atol=1e-12)
    assert (ref < 0).any() and (ref > 0).any()


def _contact_samples(hand: HandParams, rng: np.random.Generator, n: int):
    """Random (position, actuation pair) samples where the fingers touch each other."""
    values = np.round(np.arange(1, 11) * 0.1, 10)
    out = []
    while len(out) < n:
        xy = np.array([rng.uniform(-0.04, 0.04), rng.uniform(0.018, 0.08)])
        a = rng.choice(values, 2)
        eq = hand_equilibrium(hand, R18, xy[None], a)
        if eq.finger_contact[0] and eq.caged[0]:
            out.append((xy, a, eq))
    return out


@pytest.mark.slow
def test_coupled_solver_against_the_4d_bruteforce(hand: HandParams, rng):
    """Where the fingers touch each other, the solver's energy equals the least energy over the
    admissible 4-D configuration space (flood fill on a 2° grid, fingers clear of the object and
    of each other) within the reference's own resolution — the largest energy change to a grid
    neighbour of its minimum — and lies above the separable (interpenetrating) minimum."""
    for xy, a, eq in _contact_samples(hand, rng, 5):
        bf = hand_energy_bruteforce(hand, R18, xy, a, step=np.radians(2.0))
        assert bf.feasible
        assert eq.energy[0] == pytest.approx(bf.energy, abs=bf.resolution)
        assert bf.energy > bf.energy_separable  # the contact costs energy, by definition
        assert interpenetration(hand, eq.q_left[0], eq.q_right[0]) >= -1e-6
        for side, q in ((LEFT, eq.q_left[0]), (RIGHT, eq.q_right[0])):
            assert finger_clearance(hand, side, R18, xy, q) >= -1e-6


def test_library_fingers_never_interpenetrate(lib18_coarse: EnergyMapLibrary):
    """No (node, pair) cell of a built library holds fingers inside each other, and the fingers
    do touch each other somewhere (the identified hand's closing fingers meet)."""
    lib = lib18_coarse
    gap = interpenetration(lib.hand, lib.q_left, lib.q_right)
    defined = np.isfinite(gap)
    assert defined.any()
    assert gap[defined].min() >= -1e-6
    assert lib.finger_contact.any() and (lib.finger_contact & lib.caged).any()
    # Where they touch, they touch: the least link gap is the threshold, within the search step.
    touching = gap[lib.finger_contact & defined]
    assert np.median(touching) < 1e-4


def test_library_contact_is_mirror_symmetric(lib18_coarse: EnergyMapLibrary):
    """Cell (a, b) at (x, y) is cell (b, a) at (−x, y) with the fingers swapped, exactly — except
    the fingers of a cell that is its own mirror image (a = b, x = 0): touching fingers there
    have two mirror-image minima of one energy (which finger lies over the other), and the cell
    holds one of them."""
    lib = lib18_coarse
    n = lib.actuation_values.size
    centre = np.isclose(lib.xs, 0.0, atol=1e-12)
    for l in range(lib.n_maps):
        i, j = divmod(l, n)
        m = j * n + i
        np.testing.assert_array_equal(lib.finger_contact[l], lib.finger_contact[m][::-1])
        np.testing.assert_array_equal(lib.energy[l], lib.energy[m][::-1])
        np.testing.assert_array_equal(lib.caged[l], lib.caged[m][::-1])
        keep = ~centre if i == j else np.ones_like(centre)
        np.testing.assert_array_equal(lib.q_left[l][keep], lib.q_right[m][::-1][keep])


def test_contact_energy_at_least_the_separable_energy(lib18_coarse: EnergyMapLibrary):
    """Keeping the fingers apart can only cost energy: where they touch, the map's energy is at
    least the sum of the two fingers' own minima (up to the precision the finger solve finds
    its minimum to: the coupled SQP undercuts it by up to 6·10⁻⁵ J in 14 of 36 802 contact
    cells of the identified hand, far inside the 0.01 J the brute-force reference checks the
    finger solve to); elsewhere it is exactly that sum."""
    lib = lib18_coarse
    X, Y = np.meshgrid(lib.xs, lib.ys, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel()], axis=-1)
    v = lib.actuation_values
    e_l = finger_equilibrium(lib.hand, LEFT, R18, p, v).energy.reshape(v.size, *X.shape)
    e_r = finger_equilibrium(lib.hand, RIGHT, R18, p, v).energy.reshape(v.size, *X.shape)
    separable = (e_l[:, None] + e_r[None]).reshape(lib.energy.shape)
    caged = lib.caged
    touch = caged & lib.finger_contact
    assert touch.any()
    assert np.all(lib.energy[touch] >= separable[touch] - 1e-4)
    assert np.mean(lib.energy[touch] >= separable[touch] - 1e-9) > 0.999
    assert np.mean(lib.energy[touch] > separable[touch] + 1e-3) > 0.5
    free = caged & ~lib.finger_contact
    np.testing.assert_allclose(lib.energy[free], separable[free], rtol=0, atol=1e-9)


def test_pointwise_equilibrium_matches_the_library(lib18_coarse: EnergyMapLibrary, rng):
    """hand_equilibrium at grid nodes reproduces the library's coupled cells (same closing path,
    same search) exactly in the half of the cells the library solves — pairs (a, b) with a < b,
    and a = b at x ≤ 0 — whose mirror images fill the rest."""
    lib = lib18_coarse
    n = lib.actuation_values.size
    checked = 0
    for l in rng.permutation(lib.n_maps):
        i, j = divmod(int(l), n)
        solved = lib.finger_contact[l] & lib.caged[l]
        if i > j:
            continue
        if i == j:
            solved &= (lib.xs <= 0.0)[:, None]
        touch = np.argwhere(solved)
        if touch.size == 0:
            continue
        ij = touch[rng.choice(len(touch), min(8, len(touch)), replace=False)]
        xy = np.column_stack([lib.xs[ij[:, 0]], lib.ys[ij[:, 1]]])
        eq = hand_equilibrium(lib.hand, R18, xy, lib.actuations[l])
        assert eq.finger_contact.all()
        np.testing.assert_allclose(eq.energy, lib.energy[l][ij[:, 0], ij[:, 1]], atol=1e-12)
        np.testing.assert_allclose(eq.q_left, lib.q_left[l][ij[:, 0], ij[:, 1]], atol=1e-12)
        checked += len(ij)
        if checked >= 40:
            break
    assert checked >= 40


def test_arch_of_touching_fingers_cages(hand: HandParams):
    """Both fingers closed hard over a low, centred object meet above it: they touch (gap = the
    threshold), do not interpenetrate, and the arch they form cages the object — as the flood
    fill of its free space confirms."""
    xy = np.array([[0.0, 0.03]])
    eq = hand_equilibrium(hand, R18, xy, (0.8, 0.8))
    assert eq.finger_contact[0] and eq.caged[0]
    gap = interpenetration(hand, eq.q_left[0], eq.q_right[0])
    assert -1e-6 <= gap <= 1e-3
    assert caged_flood_fill(hand, R18, xy[0], eq.q_left[0], eq.q_right[0], cell=4e-4)


@pytest.mark.parametrize("changes", [{}, {"actuator_model": "torque_limited"},
                                     {"joint_springs": False}])
def test_compiled_finger_energy_is_the_hands(hand: HandParams, rng, changes):
    """The kernel's finger energy (the actuator in its saturating-quadratic form) equals
    HandParams.spring_energy + actuator_energy, on random configurations and commands."""
    from t42_env.contact import _finger_energy, kernel_parameters
    from t42_env.objects import Disk

    h = hand.replace(**changes)
    p = kernel_parameters(h, Disk(R18))
    q = rng.uniform([h.proximal_min_angle, 0.0], [h.proximal_max_angle, h.distal_max_angle],
                    (200, 2))
    theta = rng.uniform(0.0, h.actuator_travel, 200)
    ref = h.spring_energy(q[:, 0], q[:, 1]) + h.actuator_energy(
        theta - h.tendon_angle(q[:, 0], q[:, 1]))
    got = [_finger_energy(p, q[k, 0], q[k, 1], theta[k]) for k in range(200)]
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_free_fingers_touch_but_never_overlap(hand: HandParams):
    """With nothing between them, fingers closed hard meet (their closed forms would overlap)
    and the drawing's fallback keeps them apart, touching; loosely closed ones stay the closed
    form."""
    from t42_env.contact import GAP_TOLERANCE, free_fingers

    lo = [hand.proximal_min_angle, hand.distal_min_angle]
    hi = [hand.proximal_max_angle, hand.distal_max_angle]
    closed = np.clip(hand.free_finger_configuration(np.array([1.0, 1.0])), lo, hi)
    assert interpenetration(hand, closed[0], closed[1]) < 0
    ql, qr = free_fingers(hand, np.array([1.0, 1.0]))
    assert -GAP_TOLERANCE <= interpenetration(hand, ql, qr) < 1e-3
    loose = np.array([0.1, 0.1])
    np.testing.assert_allclose(np.stack(free_fingers(hand, loose)),
                               np.clip(hand.free_finger_configuration(loose), lo, hi))



@pytest.mark.parametrize("actuation", [(0.2, 0.3), (0.3, 0.2)])
def test_local_solver_reaches_the_torque_limited_kink(actuation: tuple[float, float]):
    """A rigid (torque-limited) servo's energy τ·max(Δθ, 0) has a kink where the tendon is just
    taut, and a free finger's minimum lies on it. With nothing to touch (object far away,
    fingers apart) the local solver, from the open hand, reaches that closed-form minimum — not
    a point on the kink where a model that sees one side of it stalls (29 mJ above it, 0.22 rad
    away, before the kink was modelled)."""
    from t42_env.contact import _refine, kernel_parameters
    from t42_env.objects import Disk

    h = HandParams.t42().replace(actuator_model="torque_limited", finger_contact=True)
    p = kernel_parameters(h, Disk(R18))
    a = np.array(actuation)
    free = h.free_finger_configuration(a)
    lo = [h.proximal_min_angle, h.distal_min_angle]
    hi = [h.proximal_max_angle, h.distal_max_angle]
    # The closed form is the minimum here: within the joint ranges, the fingers apart.
    np.testing.assert_array_equal(np.clip(free, lo, hi), free)
    assert interpenetration(h, free[0], free[1]) > 0
    theta = h.actuator_angle(a)
    backdrive = theta - h.tendon_angle(free[:, 0], free[:, 1])
    assert np.isclose(backdrive, 0.0, atol=1e-12).any()  # one finger's minimum is on its kink
    q = np.concatenate([h.open_configuration, h.open_configuration]).astype(float)
    e = _refine(p, 1e3, 1e3, float(theta[0]), float(theta[1]), 1e-13, q)
    e_ref = float(np.sum(h.spring_energy(free[:, 0], free[:, 1])
                         + h.actuator_energy(backdrive)))
    assert e == pytest.approx(e_ref, abs=1e-9)
    np.testing.assert_allclose(q, free.ravel(), atol=1e-6)
