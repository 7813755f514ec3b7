"""The actuator and object-shape components against brute force, and a new model plugged in."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest
from physics_checks import check_against_bruteforce

from t42_env import EnergyMapLibrary, HandParams
from t42_env.actuators import ACTUATOR_MODELS, Actuator, ServoSpring, TorqueLimitedServo
from t42_env.energy import finger_equilibrium, hand_equilibrium
from t42_env.geometry import wrap_angle
from t42_env.hand import LEFT
from t42_env.objects import Disk, ObjectShape, as_object

R18 = 0.018


@dataclass(frozen=True)
class LinearSpring(Actuator):
    """A toy model defined only here: a servo spring that never saturates, U = ½·K·max(Δθ, 0)²."""

    stiffness: float

    @classmethod
    def from_hand(cls, hand: HandParams) -> LinearSpring:
        return cls(stiffness=hand.servo_stiffness)

    def energy(self, backdrive):
        return 0.5 * self.stiffness * np.maximum(np.asarray(backdrive, dtype=float), 0.0) ** 2

    def backdrive(self, torque):
        return np.maximum(np.asarray(torque, dtype=float), 0.0) / self.stiffness

    def free_tendon_force(self, excess, spool_radius, compliance):
        k, rs = self.stiffness, spool_radius
        return np.maximum(k * np.asarray(excess) / (rs + k * compliance / rs), 0.0)

    def argmin_with_spring(self, alpha, beta, stiffness, rest):
        k = self.stiffness
        return np.maximum(rest, (stiffness * rest + beta * k * alpha) / (stiffness + beta**2 * k))

    def saturating_quadratic(self):
        return self.stiffness, np.inf  # never saturates


@pytest.fixture()
def linear_spring_registered(monkeypatch: pytest.MonkeyPatch) -> str:
    """Register the toy model under a new name, for this test only."""
    monkeypatch.setitem(ACTUATOR_MODELS, "linear_spring", LinearSpring)
    return "linear_spring"


ACTUATORS = [
    TorqueLimitedServo(torque=1.64),
    TorqueLimitedServo(torque=0.05),
    ServoSpring(torque=1.64, stiffness=19.0),
    ServoSpring(torque=0.05, stiffness=0.5),
    LinearSpring(stiffness=0.5),
]
IDS = ["torque-limited", "torque-limited-weak", "servo-spring", "servo-spring-soft", "toy-linear"]


# ---------------------------------------------------------------------------- actuators
@pytest.mark.parametrize("actuator", ACTUATORS, ids=IDS)
def test_argmin_with_spring_against_dense_grid(actuator: Actuator):
    """The closed-form minimiser of ½k(x − rest)² + U(α − βx) against a 10 µrad grid, over slack,
    tendon-limited, elastic and saturated cases."""
    beta, rest = 0.008 / 0.0105, 0.1
    x = rest - 0.5 + np.arange(0, 300_001) * 1e-5  # [rest − 0.5, rest + 2.5] rad
    for k in (0.49, 0.05):
        for alpha in (-0.3, 0.0, 0.05, 0.2, 0.8, 1.6):
            f = 0.5 * k * (x - rest) ** 2 + actuator.energy(alpha - beta * x)
            x_star = float(actuator.argmin_with_spring(np.array(alpha), beta, k, rest))
            assert x[0] < x_star < x[-1]
            f_star = 0.5 * k * (x_star - rest) ** 2 + actuator.energy(alpha - beta * x_star)
            assert f_star <= f.min() + 1e-12
            # Strictly convex (k > 0): the grid's minimiser is within a step of the closed form.
            assert x_star == pytest.approx(x[np.argmin(f)], abs=2e-5)


@pytest.mark.parametrize("actuator", ACTUATORS, ids=IDS)
def test_energy_is_zero_when_slack_and_convex(actuator: Actuator):
    d = np.linspace(-1.0, 3.0, 4001)
    u = actuator.energy(d)
    assert np.all(u[d <= 0] == 0.0)
    assert np.all(np.diff(u) >= -1e-15)  # nondecreasing
    assert np.all(np.diff(u, 2) >= -1e-12)  # convex: the finger energy stays convex in q2


def _zoom_argmin(f, lo, hi, n: int = 41, tol: float = 1e-10):
    """argmin of convex functions f(x) over [lo, hi] (arrays (m,)) by repeated dense grids: the
    minimum of a convex function lies within one step of its grid minimum, so each grid zooms
    to the two steps around it. Returns (x, f(x)), each (m,)."""
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    t = np.linspace(0.0, 1.0, n)
    while True:
        x = lo[:, None] + (hi - lo)[:, None] * t
        fx = f(x)
        i = np.argmin(fx, axis=-1)
        rows = np.arange(x.shape[0])
        if np.all(hi - lo < tol):
            return x[rows, i], fx[rows, i]
        lo, hi = x[rows, np.maximum(i - 1, 0)], x[rows, np.minimum(i + 1, n - 1)]


def _free_finger_bruteforce(hand: HandParams, a: float) -> np.ndarray:
    """argmin over (q1, q2), joint limits ignored, of springs + U(θ_A − θ(q)). The energy is
    jointly convex, so its profile over q1 (minimised over q2) is convex too: nested grid zooms
    find the minimum without any knowledge of the closed form."""
    theta_a = float(hand.actuator_angle(a))

    def energy(q1, q2):
        return hand.spring_energy(q1, q2) + hand.actuator_energy(
            theta_a - hand.tendon_angle(q1, q2)
        )

    def best_q2(q1):  # q1 (m,) → (q2, energy), each (m,)
        return _zoom_argmin(lambda q2: energy(q1[:, None], q2), np.full(q1.size, -2.0),
                            np.full(q1.size, 2.0))

    def profile(q1):  # q1 (1, n) → min over q2, (1, n)
        return best_q2(q1[0])[1][None]

    q1, _ = _zoom_argmin(profile, [-2.0], [2.0])
    q2, _ = best_q2(q1)
    return np.array([q1[0], q2[0]])


@pytest.mark.parametrize(
    "changes",
    [
        {},  # tendon-limited
        {"actuator_torque": 0.05},  # torque-limited
        {"actuator_model": "servo_spring", "servo_stiffness": 0.5},  # elastic servo
        {"actuator_model": "servo_spring", "servo_stiffness": 0.5, "actuator_torque": 0.05},
        {"actuator_model": "linear_spring", "servo_stiffness": 0.5},  # the toy
    ],
    ids=["tendon-limited", "torque-limited", "servo-elastic", "servo-saturated", "toy-linear"],
)
def test_free_finger_closed_form_against_bruteforce(
    hand: HandParams, linear_spring_registered: str, changes
):
    """Each actuator's free-finger tendon force, through HandParams.free_finger_configuration,
    is the minimiser of the finger's energy over (q1, q2)."""
    h = hand.replace(**changes)
    for a in (0.02, 0.06, 0.1):
        expected = h.free_finger_configuration(a)
        np.testing.assert_allclose(_free_finger_bruteforce(h, a), expected, atol=1e-6)


def test_unknown_actuator_name_lists_the_registered_ones():
    with pytest.raises(ValueError, match="'servo_spring', 'torque_limited', got 'magic'"):
        HandParams(actuator_model="magic")
    with pytest.raises(ValueError, match="torque must be a positive finite number"):
        TorqueLimitedServo(torque=0.0)
    with pytest.raises(ValueError, match="stiffness must be a positive finite number"):
        ServoSpring(torque=1.0, stiffness=float("nan"))


def test_hand_builds_its_actuator_from_the_flat_fields(hand: HandParams):
    assert hand.actuator == ServoSpring(torque=hand.actuator_torque,
                                        stiffness=hand.servo_stiffness)
    parallel = HandParams.t42_parallel_estimate()
    assert parallel.actuator == TorqueLimitedServo(torque=parallel.actuator_torque)
    servo = hand.replace(actuator_model="servo_spring", servo_stiffness=3.0)
    assert servo.actuator == ServoSpring(torque=hand.actuator_torque, stiffness=3.0)
    # Still flat and serialisable: the cache and library files rebuild HandParams from a dict.
    assert HandParams(**dataclasses.asdict(servo)) == servo
    assert next(iter(ACTUATOR_MODELS)) == HandParams.actuator_model  # the default comes first


def test_new_actuator_model_needs_no_edits_elsewhere(linear_spring_registered):
    """The toy model, registered by name, drives the solver, the free-finger closed form, the
    brute-force reference and the library unchanged — and its physics shows: below the servo
    spring's torque limit the two agree, above it the servo saturates (its finger stops) while
    the spring without a limit keeps closing in proportion to the command. (On the parallel
    preset, whose tendon zero is its rest: there the command is the tendon's excess.)"""
    hand = HandParams.t42_parallel_estimate()
    toy = hand.replace(actuator_model=linear_spring_registered, servo_stiffness=0.5,
                       actuator_torque=0.05)
    servo = toy.replace(actuator_model="servo_spring")
    assert isinstance(toy.actuator, LinearSpring)
    values = np.array([0.02, 0.1, 0.2])
    # A small object near the far finger's base: the left finger touches nothing.
    far = [[0.04, 0.006]]
    q_toy = finger_equilibrium(toy, LEFT, 0.005, far, values).q[:, 0]
    q_servo = finger_equilibrium(servo, LEFT, 0.005, far, values).q[:, 0]
    np.testing.assert_allclose(q_toy, toy.free_finger_configuration(values), atol=2e-4)
    np.testing.assert_allclose(q_toy[0], q_servo[0], atol=2e-4)  # unsaturated: same physics
    np.testing.assert_allclose(q_servo[1], q_servo[2], atol=2e-4)  # saturated: stops at τ
    rest = toy.rest_configuration
    np.testing.assert_allclose(q_toy[2] - rest, 2.0 * (q_toy[1] - rest), rtol=1e-3)  # linear
    assert np.all(q_toy[1:] > q_servo[1:] + 0.05)

    # With the object in contact, against the brute-force definition.
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-0.026, 0.026, 6), rng.uniform(R18, 0.1, 6)])
    assert check_against_bruteforce(toy, R18, pts, (0.3, 0.8), step=np.radians(0.25)) >= 6
    lib = EnergyMapLibrary.build(toy, R18, grid_spacing=0.004)
    assert lib.caged.any() and np.nanmin(lib.energy) >= 0.0


# ---------------------------------------------------------------------------- object shapes
def _capsule_clearance_sampled(p, a, b, radius, h):
    """Distance from p to 20 001 points along [a, b], less R and h."""
    t = np.linspace(0.0, 1.0, 20_001)[:, None]
    pts = a + t * (b - a)
    return np.min(np.linalg.norm(pts - p, axis=-1)) - radius - h


def test_disk_capsule_clearance_against_sampling(rng):
    disk = Disk(R18)
    for _ in range(50):
        p, a, b = rng.uniform(-0.1, 0.1, (3, 2))
        got = float(disk.capsule_clearance(p, a, b, 0.01))
        assert got == pytest.approx(_capsule_clearance_sampled(p, a, b, R18, 0.01), abs=1e-6)


def test_disk_link_cone_against_swept_link(rng):
    """A link pivoting at the origin overlaps the disk exactly in the directions of the cone
    (checked on 3600 directions, away from a 1 mrad band at the cone's edges)."""
    disk, h, length = Disk(R18), 0.01, 0.06
    phi = np.linspace(-np.pi, np.pi, 3600, endpoint=False)
    tips = length * np.stack([np.sin(phi), np.cos(phi)], axis=-1)  # angle from +y toward +x
    kinds = set()
    for offset in rng.uniform(-0.1, 0.1, (60, 2)):
        centre, hw = disk.link_cone(offset, length, h)
        overlap = disk.capsule_clearance(offset, np.zeros(2), tips, h) < 0
        dist = np.linalg.norm(offset)
        if np.isnan(hw):
            kinds.add("unreachable")
            assert dist >= length + R18 + h and not overlap.any()
        elif hw == np.pi:
            kinds.add("pivot inside")
            assert dist <= R18 + h and overlap.all()
        else:
            kinds.add("cone")
            delta = np.abs(wrap_angle(phi - centre))
            clear_of_edge = np.abs(delta - hw) > 1e-3
            np.testing.assert_array_equal(overlap[clear_of_edge], (delta < hw)[clear_of_edge])
    assert kinds == {"unreachable", "pivot inside", "cone"}


def test_disk_passage_palm_and_fit(hand: HandParams):
    disk, h = Disk(R18), 0.01
    width = disk.passage_width(h)
    assert width == pytest.approx(2 * (R18 + h))
    # Between two parallel link axes a gap g apart, the disk midway clears both iff g ≥ width.
    for gap, fits in ((width * 1.001, True), (width * 0.999, False)):
        clear = [
            float(disk.capsule_clearance([0.0, 0.0], [-1.0, y], [1.0, y], h))
            for y in (-gap / 2, gap / 2)
        ]
        assert (min(clear) >= 0) == fits
    assert disk.palm_height == R18 and disk.bounding_radius == R18
    disk.check_fits(hand)
    with pytest.raises(ValueError, match="fit between the fingers"):
        Disk(hand.max_object_radius() + 1e-4).check_fits(hand)
    assert as_object(R18) == disk and as_object(disk) is disk
    assert isinstance(disk, ObjectShape)


@pytest.mark.parametrize("bad", [0.0, -0.01, float("nan"), float("inf")])
def test_bad_radius_raises(hand: HandParams, bad):
    with pytest.raises(ValueError, match="radius must be a positive finite number"):
        Disk(bad)
    with pytest.raises(ValueError, match="radius"):
        hand_equilibrium(hand, bad, [[0.0, 0.05]], (0.5, 0.5))


def test_shape_and_radius_give_the_same_equilibrium(hand: HandParams, rng):
    pts = np.column_stack([rng.uniform(-0.05, 0.05, 40), rng.uniform(R18, 0.1, 40)])
    by_radius = hand_equilibrium(hand, R18, pts, (0.3, 0.7))
    by_shape = hand_equilibrium(hand, Disk(R18), pts, (0.3, 0.7))
    for field in ("q_left", "q_right", "energy", "caged", "feasible"):
        np.testing.assert_array_equal(getattr(by_radius, field), getattr(by_shape, field))


@pytest.mark.parametrize("actuator", [ServoSpring(torque=1.64, stiffness=6.0), LinearSpring(2.0)])
def test_backdrive_inverts_the_servo_torque(actuator):
    """The back-drive at which the servo's energy slope dU/dΔθ equals a held torque T is
    ``backdrive(T)`` (below any torque limit): the servo's compliance, as the recordings'
    back-drive per load measures it."""
    torques = np.linspace(0.05, 1.5, 12)
    d = actuator.backdrive(torques)
    h = 1e-7
    slope = (actuator.energy(d + h) - actuator.energy(d - h)) / (2 * h)
    np.testing.assert_allclose(slope, torques, rtol=1e-5)


def test_torque_limited_servo_does_not_give_way_below_its_limit():
    np.testing.assert_array_equal(TorqueLimitedServo(torque=1.64).backdrive([0.1, 1.0]), 0.0)
