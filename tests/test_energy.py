"""Physics of the energy model against closed forms, symmetry and brute-force references."""

from __future__ import annotations

import numpy as np
import pytest
from physics_checks import check_against_bruteforce

from t42_env import EnergyMapLibrary, HandParams
from t42_env.energy import (
    caged,
    finger_clearance,
    finger_equilibrium,
    finger_gap,
    hand_equilibrium,
)
from t42_env.geometry import point_segment_distance
from t42_env.hand import LEFT, RIGHT, finger_points
from t42_env.reference import caged_flood_fill, finger_energy_bruteforce

R18 = 0.018


def random_positions(rng: np.random.Generator, hand: HandParams, radius: float, n: int):
    b = hand.base_half_separation
    return np.column_stack([rng.uniform(-b, b, n), rng.uniform(radius, hand.finger_length, n)])


def test_library_mirror_symmetry(lib18_coarse: EnergyMapLibrary):
    """M_(a,b)(x, y) = M_(b,a)(−x, y) for every pair, on the whole grid."""
    lib = lib18_coarse
    n = lib.actuation_values.size
    for l in range(lib.n_maps):
        i, j = divmod(l, n)
        swapped = j * n + i
        np.testing.assert_array_equal(lib.caged[l], lib.caged[swapped][::-1])
        np.testing.assert_allclose(lib.energy[l], lib.energy[swapped][::-1], equal_nan=True)


def test_mirror_maps_pair_each_map_with_its_mirror_only_where_the_library_is_symmetric(
    lib18_coarse: EnergyMapLibrary,
):
    """A library built from a hand is mirror symmetric: ``mirror_maps`` is (a, b) → (b, a), an
    involution; one gradient value changed, or a synthetic asymmetric library, and it is None."""
    import dataclasses

    from env_fixtures import bowl_library

    lib = lib18_coarse
    mirror = lib.mirror_maps
    assert mirror is not None
    np.testing.assert_array_equal(lib.actuations[mirror], lib.actuations[:, ::-1])
    np.testing.assert_array_equal(mirror[mirror], np.arange(lib.n_maps))
    l, i, j = np.unravel_index(np.nanargmax(np.abs(lib.gradient[:, 0])), lib.caged.shape)
    gradient = lib.gradient.copy()
    gradient[l, 0, i, j] *= 1.0 + 1e-6  # the largest force, 10⁻⁶ off: 1000× the tolerance
    assert dataclasses.replace(lib, gradient=gradient).mirror_maps is None
    assert bowl_library().mirror_maps is None


def test_right_finger_against_independent_kinematics(hand: HandParams, rng):
    """The solver's mirror trick for the right finger agrees with a brute force that uses the
    right finger's own kinematics (base at +b, closing toward −x)."""
    pts = random_positions(rng, hand, R18, 12)
    checked = check_against_bruteforce(hand, R18, pts, (0.15, 0.6), step=np.radians(0.2),
                                       side=RIGHT)
    assert checked >= 10


def test_energy_non_negative(lib18_coarse: EnergyMapLibrary):
    e = lib18_coarse.energy
    assert np.isfinite(e).any()
    assert np.nanmin(e) >= 0.0


def test_zero_gradient_where_no_finger_touches():
    """Where a finger touches the object at neither a node nor its four neighbours, its energy
    is its free-finger energy, a constant: its γ = 0 exactly (per finger: FingerField). The
    hand's map M adds finger–finger contact, and fingers that close a loop around a free object
    always touch each other — the loop then has to keep the object inside, which makes M depend
    on the position even where neither finger touches the object (tests/test_contact.py; before
    finger–finger contact this test found such nodes only because the fingers passed through
    each other)."""
    from t42_env.finger_fields import FingerField

    hand = HandParams.t42_parallel_estimate()  # the preset whose free fingers cage an object
    field = FingerField.build(hand, R18, grid_spacing=0.002, values=(0.1, 0.3, 0.5, 0.7))
    X, Y = np.meshgrid(field.xs, field.ys, indexing="ij")
    xy = np.stack([X, Y], axis=-1)[None]
    # Clear by 1 mm: a finger the object stops can end up to ≈ 0.2 mm short of it (the solver
    # samples q1 in columns), which is contact, not a free finger.
    free = finger_clearance(hand, LEFT, R18, xy, field.q) > 1e-3
    inner = free[:, 1:-1, 1:-1] & free[:, :-2, 1:-1] & free[:, 2:, 1:-1]
    inner &= free[:, 1:-1, :-2] & free[:, 1:-1, 2:]
    assert inner.sum() >= 10, "the test needs nodes where the finger touches nothing"
    g = field.gradient[:, :, 1:-1, 1:-1].transpose(0, 2, 3, 1)[inner]
    np.testing.assert_allclose(g, 0.0, atol=1e-9)
    # …and somewhere the finger does touch, the gradient is far from zero.
    assert np.nanmax(np.abs(field.gradient)) > 1.0


@pytest.mark.parametrize(
    "changes",
    [
        # tendon-limited: the finger takes up exactly θ_A
        {"actuator_model": "torque_limited"},
        # torque-limited: the springs balance τ·r_i/r_s first
        {"actuator_model": "torque_limited", "actuator_torque": 0.05},
        {"actuator_model": "servo_spring", "servo_stiffness": 0.5},  # soft servo spring
    ],
)
def test_free_finger_matches_closed_form(hand: HandParams, changes):
    """A finger that touches nothing sits at the closed-form tendon-vs-springs equilibrium
    (commands above the slack of the T42's tendon: it is just taut at a = 0 with the finger
    fully open, so the free finger rests until θ_A exceeds θ(q_rest))."""
    h = hand.replace(**changes)
    slack = float(h.tendon_angle(*h.rest_configuration) / h.actuator_travel)
    values = np.array([0.3, 0.45, 0.6])
    assert values.min() > slack
    expected = h.free_finger_configuration(values)
    assert np.all(expected[:, 0] < h.proximal_max_angle)
    assert np.all(expected[:, 1] < h.distal_max_angle)
    # A small object near the far (right) finger base: out of the left finger's way.
    eq = finger_equilibrium(h, LEFT, 0.005, [[0.04, 0.006]], values)
    assert not eq.touching.any()
    np.testing.assert_allclose(eq.q[:, 0, :], expected, atol=2e-4)


def test_closed_form_branches_differ(hand: HandParams):
    """The three parametrisations above really exercise different branches: the rigid servo
    takes up the whole command, the weak one less than half of the tendon's excess over its
    rest take-up, the soft servo spring something in between."""
    a = np.array([0.45])
    rigid = hand.replace(actuator_model="torque_limited")
    theta_rest = float(rigid.tendon_angle(*rigid.rest_configuration))
    theta = rigid.tendon_angle(*rigid.free_finger_configuration(a)[0])
    assert theta == pytest.approx(rigid.actuator_angle(0.45))
    weak = rigid.replace(actuator_torque=0.05).free_finger_configuration(a)[0]
    assert rigid.tendon_angle(*weak) - theta_rest < 0.5 * (theta - theta_rest)
    soft = hand.replace(servo_stiffness=0.5).free_finger_configuration(a)[0]
    assert theta_rest < hand.tendon_angle(*soft) < theta


@pytest.mark.slow
def test_no_admissible_configuration_beyond_the_object(hand: HandParams, rng):
    """The equilibrium lies in the component of free configuration space connected to the
    open finger (brute-force flood fill), never past the object — even where a configuration
    past the object, collision-free but unreachable, would have less energy."""
    pts = random_positions(rng, hand, R18, 30)
    values = (0.2, 1.0)
    eq = finger_equilibrium(hand, LEFT, R18, pts, values)
    trapped = 0
    for n, p in enumerate(pts):
        if not eq.feasible[n]:
            continue
        for k, a in enumerate(values):
            bf = finger_energy_bruteforce(hand, LEFT, R18, p, a, step=np.radians(0.2))
            q = eq.q[k, n]
            assert finger_clearance(hand, LEFT, R18, p, q) >= -1e-9  # no penetration
            assert eq.energy[k, n] == pytest.approx(bf.energy, abs=0.01)
            if bf.energy_any_free < bf.energy - 0.05:
                trapped += 1
                assert eq.energy[k, n] > bf.energy_any_free + 0.04
    assert trapped >= 5, "the sample should contain the trap the model must avoid"


@pytest.mark.slow
def test_caged_agrees_with_flood_fill(hand: HandParams, rng):
    """Fast caged test vs a raster flood fill of the object's free space, on random samples
    (samples whose finger gap is within two raster cells of the object's size are ambiguous on
    the raster and left out)."""
    cell = 4e-4
    pts = random_positions(rng, hand, R18, 40)
    agree = total = n_caged = 0
    for actuation in ((0.1, 0.1), (0.1, 1.0), (0.3, 0.7), (1.0, 1.0)):
        eq = hand_equilibrium(hand, R18, pts, actuation)
        gap = finger_gap(hand, eq.q_left, eq.q_right)
        for n, p in enumerate(pts):
            if not eq.feasible[n] or abs(gap[n] - 2 * (R18 + hand.link_half_thickness)) < 2 * cell:
                continue
            ref = caged_flood_fill(hand, R18, p, eq.q_left[n], eq.q_right[n], cell=cell)
            agree += ref == bool(eq.caged[n])
            total += 1
            n_caged += ref
    assert total >= 60 and 0 < n_caged < total
    assert agree == total


def test_caged_false_when_fingers_open(hand: HandParams):
    """Fingers opened to their outward limit close no loop: nothing is caged between them, and
    neither is it where the base joints' inflated capsules meet (the palm joins them anyway)."""
    q_open = hand.open_configuration
    for y in (0.02, 0.05, 0.09):
        assert not caged(hand, R18, [0.0, y], q_open, q_open)
    q_parallel = np.array([0.0, 0.0])
    assert finger_gap(hand, q_parallel, q_parallel) == pytest.approx(2 * hand.base_half_separation)
    assert not caged(hand, 0.005, [0.0, 0.05], q_parallel, q_parallel)


def test_library_gradient_matches_fine_finite_differences(lib18_coarse: EnergyMapLibrary, rng):
    """γ on the grid vs central differences (0.1 mm) of an independent pointwise evaluation,
    where the fingers do not touch each other (a finger–finger contact's coupled minimum comes
    from a search whose mJ-level resolution 0.1 mm differences would amplify to tens of N)."""
    lib = lib18_coarse
    errors = []
    while len(errors) < 60:
        l = int(rng.integers(lib.n_maps))
        i = int(rng.integers(2, lib.xs.size - 2))
        j = int(rng.integers(2, lib.ys.size - 2))
        window = (l, slice(i - 2, i + 3), slice(j - 2, j + 3))
        if not lib.caged[window].all() or lib.finger_contact[window].any():
            continue
        p = np.array([lib.xs[i], lib.ys[j]])
        d = 1e-4
        probe = p + np.array([[d, 0], [-d, 0], [0, d], [0, -d]])
        e = hand_equilibrium(lib.hand, lib.object_radius, probe, lib.actuations[l]).energy
        fine = -np.array([e[0] - e[1], e[2] - e[3]]) / (2 * d)
        errors.append(
            np.linalg.norm(fine - lib.gradient[l, :, i, j]) / max(np.linalg.norm(fine), 1)
        )
    errors = np.array(errors)
    assert np.median(errors) < 0.02
    assert np.percentile(errors, 90) < 0.10


@pytest.mark.slow
def test_larger_object_smaller_caged_workspace(hand: HandParams):
    areas = []
    for radius in (0.018, 0.022, 0.027):
        lib = EnergyMapLibrary.build(hand, radius, grid_spacing=0.003)
        areas.append(lib.caged_any.sum() * lib.grid_spacing**2)
    assert areas[0] > areas[1] > areas[2] > 0


def test_stronger_actuator_stores_more_energy(hand: HandParams, rng):
    """Energy is monotone in the command: closing a finger further can only back-drive it more."""
    pts = random_positions(rng, hand, R18, 50)
    eq = finger_equilibrium(hand, LEFT, R18, pts, np.linspace(0.1, 1.0, 10))
    ok = eq.feasible
    assert np.all(np.diff(eq.energy[:, ok], axis=0) >= -1e-9)


def test_bad_inputs_raise(hand: HandParams):
    with pytest.raises(ValueError, match="actuation"):
        finger_equilibrium(hand, LEFT, R18, [[0.0, 0.05]], [1.2])
    with pytest.raises(ValueError, match="radius"):
        finger_equilibrium(hand, LEFT, -0.01, [[0.0, 0.05]], [0.5])
    with pytest.raises(ValueError, match="side"):
        finger_equilibrium(hand, 0, R18, [[0.0, 0.05]], [0.5])
    with pytest.raises(ValueError, match="pair"):
        hand_equilibrium(hand, R18, [[0.0, 0.05]], [0.5])
    with pytest.raises(ValueError, match="positive"):
        HandParams(proximal_length=-1.0)
    with pytest.raises(ValueError, match="actuator_model"):
        HandParams(actuator_model="magic")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "changes",
    [
        {"joint_springs": False},
        {"actuator_model": "servo_spring", "servo_stiffness": 2.0},
        {"distal_min_angle": -np.radians(30.0)},
    ],
    ids=["pure-eq3", "servo-spring", "distal-bends-back"],
)
def test_model_variants_against_bruteforce(hand: HandParams, rng, changes):
    """The pure Eq. 3 form (no joint springs) and the servo-spring actuator are solved as
    exactly as the default: same brute-force definition, same tolerance."""
    h = hand.replace(**changes)
    pts = random_positions(rng, h, R18, 10)
    assert check_against_bruteforce(h, R18, pts, (0.2, 0.7), step=np.radians(0.2)) >= 8
    lib = EnergyMapLibrary.build(h, R18, grid_spacing=0.004)
    assert np.nanmin(lib.energy) >= 0.0 and lib.caged.any()


def _contact_normals(hand: HandParams, side: int, xy, q):
    """Unit normals (…, 2) from finger ``side``'s closest link point to the object centre."""
    base, joint, tip = finger_points(hand, side, q[..., 0], q[..., 1])
    best_d, best_cp = None, None
    for a, b in ((base, joint), (joint, tip)):
        ab = b - a
        t = np.clip(np.sum((xy - a) * ab, -1) / np.sum(ab * ab, -1), 0.0, 1.0)
        cp = a + t[..., None] * ab
        d = np.linalg.norm(xy - cp, axis=-1)
        if best_d is None:
            best_d, best_cp = d, cp
        else:
            closer = d < best_d
            best_d = np.where(closer, d, best_d)
            best_cp = np.where(closer[..., None], cp, best_cp)
    n = xy - best_cp
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_gradient_is_the_frictionless_contact_force(lib18_coarse: EnergyMapLibrary):
    """Envelope theorem: with one finger touching, dM/dp = −λ·n, so γ points along the contact
    normal (from the link toward the object's centre). Checked where the left finger alone
    touches, with one link, and where the finite differences straddle no change of regime: the
    normal varies by < 3° between a node and its four neighbours, and the tendon is slack at
    all five or at none (the energy has a kink where it goes taut)."""
    lib = lib18_coarse
    hand, r = lib.hand, lib.object_radius
    X, Y = np.meshgrid(lib.xs, lib.ys, indexing="ij")
    xy = np.stack([X, Y], axis=-1)[None]
    # One contact point: the left finger touches with one link only (splayed fingers also
    # cradle the object in the knee between both links — two normals, two forces).
    base, joint, tip = finger_points(hand, LEFT, lib.q_left[..., 0], lib.q_left[..., 1])
    rho = r + hand.link_half_thickness
    gaps = [point_segment_distance(xy, a, b) - rho for a, b in ((base, joint), (joint, tip))]
    one_link = ((gaps[0] < 1e-6) & (gaps[1] > 1e-4)) | ((gaps[1] < 1e-6) & (gaps[0] > 1e-4))
    only_left = (
        (finger_clearance(hand, LEFT, r, xy, lib.q_left) < 1e-6)
        & one_link
        & (finger_clearance(hand, RIGHT, r, xy, lib.q_right) > 1e-4)
        & lib.caged
        & ~lib.finger_contact  # the other finger pushes on this one: not the object alone
    )
    n = _contact_normals(hand, LEFT, xy, lib.q_left)
    theta_a = hand.actuator_angle(lib.actuations[:, 0])[:, None, None]
    slack = theta_a - hand.tendon_angle(lib.q_left[..., 0], lib.q_left[..., 1]) < -1e-9
    c = (slice(None), slice(1, -1), slice(1, -1))
    smooth = only_left[c].copy()
    for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = (slice(None), slice(1 + di, lib.xs.size - 1 + di), slice(1 + dj, lib.ys.size - 1 + dj))
        smooth &= only_left[nb] & (np.sum(n[nb] * n[c], axis=-1) > np.cos(np.radians(3.0)))
        smooth &= slack[nb] == slack[c]
    g = lib.gradient.transpose(0, 2, 3, 1)[c][smooth]
    normal = n[c][smooth]
    assert g.shape[0] >= 100
    cos = np.sum(g * normal, axis=-1) / np.linalg.norm(g, axis=-1)
    assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max() < 2.0


def test_chunked_threads_give_the_arrays_of_one_pass(hand: HandParams, rng, monkeypatch):
    """The finger solve runs chunk by chunk on one thread per core (``map_chunks``): chunks of
    7 positions — their ends falling anywhere — give bit for bit what one chunk gives."""
    import t42_env.energy as energy_module

    p = np.column_stack([rng.uniform(-0.06, 0.06, 40), rng.uniform(0.02, 0.1, 40)])
    v = np.array([0.2, 0.6, 1.0])
    whole = finger_equilibrium(hand, LEFT, 0.018, p, v)
    monkeypatch.setattr(energy_module, "CHUNK", 7)
    chunked = finger_equilibrium(hand, LEFT, 0.018, p, v)
    for name in ("q", "energy", "touching", "feasible"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name))
    assert energy_module.map_chunks(lambda s: list(range(20))[s], 20, 3) == [
        list(range(k, min(k + 3, 20))) for k in range(0, 20, 3)]
