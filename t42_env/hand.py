"""The Yale OpenHand Model T42: parameters and planar finger kinematics.

Planar model seen from above (``docs/design/physics.md``). Hand frame: origin midway between the two
proximal (base) joints, +x toward the right finger's base, +y out of the palm along the fingers.
Each finger has a proximal link (length ``L1``) and a distal link (``L2``), both modelled as
capsules of half-thickness ``h``. Joint angles per finger are ``q1`` (proximal, measured from +y)
and ``q2`` (distal, relative to the proximal link); positive angles close the finger toward the
hand's centre line. The left finger (``side=-1``) sits at ``(-b, 0)`` and closes toward +x, the
right finger (``side=+1``) mirrors it.

Every default below carries its unit and its source: *identified* (fitted to the real
recordings by ``t42 identify``, ``docs/design/identification.md``), *defined* (a convention),
or *estimate* (not measured on a real hand: the first candidates for identification).
:meth:`HandParams.t42_parallel_estimate` keeps the first, pre-data estimate of every field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.actuators import Actuator, actuator_class

LEFT: int = -1
RIGHT: int = +1


@dataclass(frozen=True)
class HandParams:
    """Geometry, transmission and compliance of a two-finger, two-link tendon-driven hand (SI).

    Use :meth:`t42` for the Model T42 defaults.
    """

    proximal_length: float = 0.0625
    """L1, m. Gazebo T42 model (avishais/gazebo_adaptive_hand_simulator URDF: 0.062551 m). The
    real recordings agree: the left distal marker circles a point 62.6 mm (all runs) or
    63.3 mm (training split) along the proximal link (``t42 identify``)."""
    distal_length: float = 0.048
    """L2 joint to tip, m. Distal mesh of the same model (≈47.96 mm ahead of the joint)."""
    link_half_thickness: float = 0.010
    """h, m. Proximal link is 20.25 mm thick, distal ≈23 mm in the meshes; *estimate* 10 mm."""
    base_half_separation: float = 0.02592
    """b, m. *Identified* (``t42 identify``): half the distance between the centres of the circles
    the proximal markers move on, the mean of 25.3–26.4 mm over the four recording sessions;
    the Gazebo T42 URDF's 26 mm agrees. The object does not fit between parallel fingers: it
    rests on fingers that lean outward (``proximal_min_angle``)."""
    proximal_pulley_radius: float = 0.007634
    """r1, m. *Identified* (``t42 identify``): the tendon take-up per rad of q1, from regressing
    the commanded spool rotation on the left finger's joint angles over taut-tendon rows
    (r1/r_s = 0.727; rms residual 0.035 rad of spool over 13574 rows)."""
    distal_pulley_radius: float = 0.007169
    """r2, m. *Identified* with r1 (r2/r_s = 0.683), on the left finger: the right finger's
    noisy distal marker biases its own fit (r1/r_s 1.03, r2/r_s 0.55)."""
    proximal_spring: float = 0.178
    """k1, N·m/rad. *Estimate*: GRAB Model O code value (units not stated there)."""
    distal_spring: float = 1.068
    """k2, N·m/rad. *Identified ratio* k2/k1 = 6 (``t42 identify``: the compliance candidate
    whose energy model best predicts the training runs' caged positions, finger angles and
    directions of motion); the absolute scale follows the k1 estimate."""
    spool_radius: float = 0.0105
    """r_s, m. T42 tendon spool CAD."""
    actuator_torque: float = 1.64
    """τ, N·m: torque the back-driven servo holds. *Estimate*: openhand_node caps the servo at 0.4
    of its maximum torque; 0.4 × 4.1 N·m (XM430-W350 stall torque at 12 V)."""
    actuator_travel: float = 2.750319
    """Spool rotation from a = 0 to a = 1, rad. *Defined*: the tendon take-up from its zero to
    both joint limits, so a ∈ [0, 1] spans the finger from just taut when fully open to fully
    closed (``hardware.servos`` calibrates a = 1 at closed too, but its a = 0 where the tendon
    goes taut at rest: see ``hardware/README.md``). The recording rig's own mapping (0.95 rev
    per unit, its openhand Model_T42) only converts its increments
    (:data:`t42_env.recordings.RECORDED_ACTUATOR_TRAVEL`)."""
    servo_speed: float = 4.8
    """ω_max, rad/s of spool: how fast a commanded actuation change is carried out (the servo
    ramps each actuator toward its new command at this speed; ``t42_env.dynamics``). *Estimate*:
    the XM430-W350's no-load speed, 46 rpm at 12 V (datasheet); loaded, it turns slower. One
    step of 0.1 in a takes 0.1·actuator_travel/ω ≈ 0.057 s, the widest jump (0.9) ≈ 0.52 s."""
    actuator_model: str = "servo_spring"
    """Name of the actuator model in :data:`t42_env.actuators.ACTUATOR_MODELS`, built from these
    flat fields by :attr:`actuator`. ``"torque_limited"``: E = τ·max(Δθ, 0), the paper's
    Eq. 1–3. ``"servo_spring"``: the paper's text ("linear springs around their commanded
    setpoints"), E = ½·K·Δθ² saturating to the linear form once K·Δθ reaches τ. *Identified*:
    the recorded back-drive grows with the servo load (``t42 identify``), a compliant servo,
    not one rigid up to its torque limit."""
    servo_stiffness: float = 2.7667
    """K, N·m/rad, used by ``"servo_spring"`` only. *Identified by open-loop replay*
    (``t42 identify``, :func:`t42_env.identification.fit_by_replay`): with sticking pads the
    object goes where the closed chain of fingers and object lets it, and how far the servos
    give sets how far that is (``docs/design/sticking-pads.md``). The transmission fit's
    back-drive per load count with the torque-per-count estimate
    :data:`t42_env.recordings.TORQUE_PER_LOAD_COUNT` gives a stiffer one
    (``docs/identification.json``: ``replay.load_based_servo_stiffness``)."""
    finger_contact: bool = True
    """Resolve finger–finger contact (:mod:`t42_env.contact`): where the two fingers' own
    equilibria would interpenetrate, solve their coupled equilibrium with the links at least 2h
    apart (touching fingertips form an arch that cages). On for the identified hand because the
    real fingers stop against each other, and the model with it predicts the held-out
    recordings better (``docs/design/contact.md``). The coupled solve is local (from five
    starts): it has converged on the identified hand, but on the parallel preset, whose fingers
    curl over the object, it misses lower minima, so that preset keeps it off. It makes the
    cold library build several times slower. ``False``: the fingers touch only the object and
    may pass through each other (the separable maps: each finger's energy on its own)."""
    joint_springs: bool = True
    """Include ½k1Δq1² + ½k2q2². ``False`` gives the pure Eq. 3 form, where the finger's
    configuration on the contact frontier is not unique."""
    proximal_min_angle: float = math.radians(-61.0)
    """Outward limit of q1, rad: how far the object can push the finger open (negative = the
    proximal link leans outward, past parallel). *Identified*: the most splayed proximal angle in
    the real recordings (``t42 identify``: the 0.1th percentile over both fingers). The joint may
    open further; this is the range the data support."""
    proximal_max_angle: float = math.radians(90.0)
    """Upper (closing) joint limit of q1, rad. *Estimate* (the recordings reach +42°)."""
    proximal_rest_angle: float = math.radians(-10)
    """q1 at which the proximal spring is relaxed, rad. *Identified* with k2/k1 (a grid of 0°,
    −10°, −20°: the free finger leans slightly outward)."""
    proximal_tendon_zero: float = math.radians(-61.0)
    """q1 of the configuration (with q2 = ``distal_tendon_zero``) at which the tendon is just taut
    at a = 0, rad. *Assumption*: the open finger (``proximal_min_angle``), so that every command
    a > 0 keeps the finger from opening further; the recordings only give the take-up's changes,
    not its zero."""
    distal_min_angle: float = 0.0
    """Lower joint limit of q2, rad: 0 is a hard stop at the straight finger (the recordings show
    no distal angle below ≈ 0). A negative value lets the object bend the distal link backward
    against its spring: a model variant, not a measured T42 property."""
    distal_max_angle: float = math.radians(90.0)
    """Upper joint limit of q2, rad. *Estimate* (the recordings reach ≈ 87°)."""
    distal_rest_angle: float = math.radians(20)
    """q2 at which the distal spring is relaxed, rad. *Identified* with k2/k1 (a grid of 10°, 20°,
    30°; the recordings never show q2 below ≈ 10° on the clean left finger)."""
    distal_tendon_zero: float = math.radians(20)
    """q2 of the tendon's zero configuration (see ``proximal_tendon_zero``), rad. *Assumption*:
    the distal rest angle."""

    @classmethod
    def t42(cls) -> HandParams:
        """The Model T42 as identified on the real recordings (see each field for its source)."""
        return cls()

    @classmethod
    def t42_parallel_estimate(cls) -> HandParams:
        """The first, pre-data estimate: base joints 100 mm apart and fingers that never open
        past parallel (outward limit = spring rest = tendon zero = 0), whose fingers touch only
        the object (``finger_contact=False``: the coupled solve is not global on this hand,
        see that field). Kept so reports can show what the identified hand changes; it is not
        the real T42."""
        return cls(
            base_half_separation=0.050, proximal_min_angle=0.0, proximal_tendon_zero=0.0,
            proximal_rest_angle=0.0, distal_rest_angle=0.0, distal_tendon_zero=0.0,
            proximal_pulley_radius=0.00635, distal_pulley_radius=0.008, distal_spring=0.49,
            actuator_travel=0.75 * 2.0 * math.pi, actuator_model="torque_limited",
            servo_stiffness=19.0, finger_contact=False,
        )

    def replace(self, **changes: object) -> HandParams:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        positive = (
            "proximal_length",
            "distal_length",
            "link_half_thickness",
            "base_half_separation",
            "proximal_pulley_radius",
            "distal_pulley_radius",
            "spool_radius",
            "actuator_torque",
            "actuator_travel",
            "servo_stiffness",
            "servo_speed",
        )
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"HandParams.{name} must be a positive finite number, got {value}")
        for name in ("finger_contact", "joint_springs"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"HandParams.{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("proximal_spring", "distal_spring"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"HandParams.{name} must be ≥ 0 (N·m/rad), got {value}")
        # An unknown name fails with the registered names; the component checks its own fields.
        _ = self.actuator
        angles = ("proximal_min_angle", "proximal_max_angle", "proximal_rest_angle",
                  "proximal_tendon_zero", "distal_min_angle", "distal_max_angle",
                  "distal_rest_angle", "distal_tendon_zero")
        for name in angles:
            value = getattr(self, name)
            if not np.isfinite(value):
                raise ValueError(f"HandParams.{name} must be a finite angle (rad), got {value}")
        q1_lo, q1_hi = self.proximal_min_angle, self.proximal_max_angle
        if not -math.pi / 2 < q1_lo < q1_hi <= math.pi / 2 + 1e-9:
            raise ValueError("need −π/2 < proximal_min_angle < proximal_max_angle ≤ π/2, got "
                             f"{self.proximal_min_angle}, {self.proximal_max_angle} rad")
        if not 0 < self.distal_max_angle <= math.pi / 2 + 1e-9:
            raise ValueError("need 0 < distal_max_angle ≤ π/2")
        if not -math.pi / 2 < self.distal_min_angle <= 0.0:
            raise ValueError("need −π/2 < distal_min_angle ≤ 0")
        for joint in ("proximal", "distal"):
            lo, hi = getattr(self, f"{joint}_min_angle"), getattr(self, f"{joint}_max_angle")
            for name in (f"{joint}_rest_angle", f"{joint}_tendon_zero"):
                if not lo - 1e-12 <= getattr(self, name) <= hi + 1e-12:
                    raise ValueError(f"HandParams.{name} must lie within the joint's range "
                                     f"[{lo:.4f}, {hi:.4f}] rad, got {getattr(self, name)}")

    # ------------------------------------------------------------------ derived quantities
    @property
    def finger_length(self) -> float:
        """L1 + L2, m."""
        return self.proximal_length + self.distal_length

    @property
    def rest_configuration(self) -> NDArray[np.float64]:
        """(q1, q2) at which both joint springs are relaxed, rad."""
        return np.array([self.proximal_rest_angle, self.distal_rest_angle])

    @property
    def open_configuration(self) -> NDArray[np.float64]:
        """(q1, q2) of the finger opened as far as it goes: the proximal joint at its outward
        limit, the distal joint straight (or at its lower limit if that is above 0), rad. An
        object is admissible where the finger can get around it from here."""
        return np.array([self.proximal_min_angle, max(self.distal_min_angle, 0.0)])

    def max_object_radius(self) -> float:
        """Largest object radius (m) that fits between the two fingers opened as far as they go
        (straight, at the outward limit): half the widest gap between their link axes, less h.

        With fingers leaning outward the widest gap is at the fingertips; an object that rests
        on the splayed fingers is valid, one wider than that gap fits nowhere.
        """
        lean = max(0.0, -math.sin(self.proximal_min_angle))
        return self.base_half_separation + self.finger_length * lean - self.link_half_thickness

    def actuator_angle(self, actuation: ArrayLike) -> NDArray[np.float64]:
        """Commanded spool angle θ_A (rad) for normalized actuation a ∈ [0, 1] (0 = open)."""
        return np.asarray(actuation, dtype=float) * self.actuator_travel

    @property
    def actuation_rate(self) -> float:
        """Fastest change of the normalized actuation a, 1/s: ω_max / actuator travel."""
        return self.servo_speed / self.actuator_travel

    def tendon_angle(self, q1: ArrayLike, q2: ArrayLike) -> NDArray[np.float64]:
        """Spool angle θ(q) (rad) that takes up the tendon for joint angles q (inextensible)."""
        dq1 = np.asarray(q1, dtype=float) - self.proximal_tendon_zero
        dq2 = np.asarray(q2, dtype=float) - self.distal_tendon_zero
        return (self.proximal_pulley_radius * dq1 + self.distal_pulley_radius * dq2) / (
            self.spool_radius
        )

    def spring_energy(self, q1: ArrayLike, q2: ArrayLike) -> NDArray[np.float64]:
        """Joint spring energy ½k1(q1 − q1_rest)² + ½k2(q2 − q2_rest)², J (zero without joint
        springs)."""
        if not self.joint_springs:
            return np.zeros(np.broadcast(np.asarray(q1), np.asarray(q2)).shape)
        dq1 = np.asarray(q1, dtype=float) - self.proximal_rest_angle
        dq2 = np.asarray(q2, dtype=float) - self.distal_rest_angle
        return 0.5 * self.proximal_spring * dq1**2 + 0.5 * self.distal_spring * dq2**2

    @property
    def actuator(self) -> Actuator:
        """The actuator component named by ``actuator_model``, built from the flat fields."""
        return actuator_class(self.actuator_model).from_hand(self)

    def actuator_energy(self, backdrive: ArrayLike) -> NDArray[np.float64]:
        """Energy stored by a back-driven actuator, J, for back-drive Δθ = θ_A − θ(q) (rad)."""
        return self.actuator.energy(backdrive)

    def backdrive(self, torque: ArrayLike) -> NDArray[np.float64]:
        """Back-drive Δθ (rad) of the servo holding ``torque`` (N·m): see
        :meth:`t42_env.actuators.Actuator.backdrive`."""
        return self.actuator.backdrive(torque)

    def free_finger_configuration(self, actuation: ArrayLike) -> NDArray[np.float64]:
        """Closed-form equilibrium (q1, q2) of a finger touching nothing, rad, shape (..., 2).

        Tendon vs springs: with tendon force λ (N) each joint settles where
        k_i·(q_i − q_i,rest) = λ·r_i, so Δq_i = λ·r_i/k_i from the rest configuration. The
        inextensible tendon caps the closure at θ(q) = θ_A, and λ = 0 while θ_A ≤ θ_rest =
        θ(q_rest) (slack tendon); the actuator sets λ from the excess θ_A − θ_rest
        (:meth:`t42_env.actuators.Actuator.free_tendon_force`: τ/r_s at most when torque-limited,
        K·Δθ/r_s for the servo spring). The result ignores the joint limits: it is the true
        equilibrium only while it lies inside them.
        """
        if not self.joint_springs:
            raise ValueError("the free-finger configuration is not unique without joint springs")
        rest = self.rest_configuration
        excess = self.actuator_angle(actuation) - self.tendon_angle(rest[0], rest[1])
        r = np.array([self.proximal_pulley_radius, self.distal_pulley_radius])
        compliance = r / np.array([self.proximal_spring, self.distal_spring])  # m/(N·m)·rad
        s = float(np.sum(r * compliance))  # Σ r_i²/k_i, m²/(N·m)
        lam = self.actuator.free_tendon_force(excess, self.spool_radius, s)
        return rest + lam[..., None] * compliance

def finger_points(
    hand: HandParams, side: int, q1: ArrayLike, q2: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Base, joint and tip positions (m), each of shape (..., 2), of finger ``side`` (−1 or +1)."""
    if side not in (LEFT, RIGHT):
        raise ValueError(f"side must be -1 (left) or +1 (right), got {side}")
    q1 = np.asarray(q1, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    shape = np.broadcast(q1, q2).shape
    base = np.broadcast_to(np.array([side * hand.base_half_separation, 0.0]), (*shape, 2))
    # A closing angle turns the left finger toward +x and the right one toward −x.
    prox = np.stack([-side * np.sin(q1), np.cos(q1)], axis=-1)
    dist = np.stack([-side * np.sin(q1 + q2), np.cos(q1 + q2)], axis=-1)
    joint = base + hand.proximal_length * np.broadcast_to(prox, (*shape, 2))
    tip = joint + hand.distal_length * np.broadcast_to(dist, (*shape, 2))
    return np.array(base), joint, tip
