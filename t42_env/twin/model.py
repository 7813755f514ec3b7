"""The MJCF model of the T42 twin, generated from :class:`~t42_env.hand.HandParams`.

One source of truth: every length, pulley radius, spring, joint limit and servo constant comes
from the same ``HandParams`` the energy model uses; what only the physics engine needs (masses,
friction, damping, contact softness, time step) is in :class:`TwinParams`, each with its unit and
its source or the word *estimate*.

World frame = the hand frame (:mod:`t42_env.hand`) with z up, out of the table: origin midway
between the base joints, +x toward the right finger's base, +y away from the palm. What is planar
and what is not:

* **Fingers**: hinge joints about z (the left finger's axis is −z so that a positive angle
  closes it toward +x, the right one's +z), so MuJoCo's joint angles *are* the model's
  (q1, q2). Links are capsules of radius h lying in the plane z = ``object_half_height`` (the
  object's mid-height): a horizontal capsule against the side of an upright cylinder is exactly
  the planar capsule–disk distance test of the energy model. Hinges parallel to gravity: the
  fingers feel no gravity, as on a hand lying flat on the table.
* **Tendon**: one fixed tendon per finger, length ℓ = (r1·q1 + r2·q2)/r_s (spool radians), so
  θ(q) = ℓ − ℓ0 with ℓ0 from :meth:`HandParams.tendon_angle`; inextensible (its stretch is in
  the servo stiffness, as in ``HandParams.servo_stiffness``). The tendon runs over the pulleys;
  friction in the tendon sheath is not modelled.
* **Servo** (``actuator_model="servo_spring"``): a general actuator on the tendon whose force
  (spool torque, N·m) is K·(θ_A − θ(q)) − c·θ̇, clamped to [0, τ]: the compliant servo that
  saturates at its torque limit, and a tendon that pulls, never pushes. The set point θ_A is
  a·``actuator_travel``; a is the actuator's *activation*, integrated from a velocity command
  (``dyntype="integrator"``, ``actrange=[0, 1]``), so the backend ramps it at
  ``HandParams.actuation_rate`` exactly (``t42_env.twin.backend``).
* **Joint springs** with rest angles (``springref``) and hard joint limits (``range``).
* **Object**: an upright cylinder of radius R standing on the table (plane z = 0) under
  gravity, with slide joints x, y, z and a hinge about z: it slides, spins and rolls along
  the fingers, but cannot tip (an approximation; the fingers push at its mid-height). Table
  friction is contact friction (elliptic cone).
* **Palm**: a box whose face is the line y = 0 (a wall for the object, not for the fingers,
  whose base capsules overlap it by construction).
* **Contacts**: finger–object, palm–object, table–object and finger–finger (fingertips meet;
  the energy model has no finger–finger contact). Links of one finger do not collide with
  each other (MuJoCo excludes parent–child pairs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from t42_env.actuators import ServoSpring
from t42_env.hand import LEFT, RIGHT, HandParams
from t42_env.objects import Disk

GRAVITY = 9.81
"""m/s², standard gravity."""

FINGER_JOINTS = ("left_proximal", "left_distal", "right_proximal", "right_distal")
"""Joint names, in the order of their qpos entries."""
OBJECT_JOINTS = ("object_x", "object_y", "object_z", "object_yaw")
"""The free object's joints (absent when it is pinned)."""
SERVOS = ("left_servo", "right_servo")
"""Actuator names; their activations are the normalized actuations (a_left, a_right)."""
FINGER_GEOMS = ("left_proximal", "left_distal", "right_proximal", "right_distal")
OBJECT_GEOM = "object"

# Collision bit masks: a pair collides iff (contype₁ & conaffinity₂) | (contype₂ & conaffinity₁).
_OBJECT_BIT, _FINGER_BIT, _WORLD_BIT = 1, 2, 4


@dataclass(frozen=True)
class TwinParams:
    """What the physics engine needs beyond :class:`HandParams` (SI; sources per field)."""

    timestep: float = 0.0005
    """s. Integration step; must be ≤ ½ ``contact_timeconst`` (MuJoCo's stability rule for
    soft constraints). The static cross-checks give the same forces at 0.25 ms."""
    finger_friction: float = 2.0
    """Finger–object (and finger–finger) sliding friction coefficient. *Identified by replay*,
    ``docs/twin_identification.json`` (``t42 identify --twin``,
    :func:`t42_env.twin.identification.fit_twin_by_replay`): the best of 0.5 / 1.16 / 2.0, the
    largest tried, its objective still falling there (7.27 / 6.15 / 5.87 with the sourced table
    friction and mass). Sourced value (:data:`SOURCED_TWIN`): 1.16, the Gazebo T42 model's
    (avishais/gazebo_adaptive_hand_simulator, ``rubber_friction_coefficient`` of the distal
    pads). Applied to the proximal links too (*assumption*: the T42's links carry urethane
    pads)."""
    palm_friction: float = 0.3
    """Palm–object friction coefficient. *Estimate*: PLA on PLA (3-D printed palm and
    object)."""
    table_friction: float = 0.3
    """Table–object friction coefficient. *Estimate*: PLA on acrylic, the μ_c behind
    :data:`t42_env.dynamics.DEFAULT_FRICTION_FORCE` (μ_c·m·g = 0.06 N with 20 g); kept by the
    replay identification (``docs/twin_identification.json``): of 0.1 / 0.3 / 0.6 / 1.0, the
    larger two replay better but leave a held object sliding on the table (the pads press it
    down; :func:`t42_env.twin.identification.at_rest`), which the real hand's does not."""
    object_mass: float = 0.050
    """kg. *Identified by replay*, ``docs/twin_identification.json``: the best of 10 / 20 /
    50 g, the largest tried (a solid PLA cylinder of 35 mm × 40 mm is ≈ 48 g). Sourced value:
    the 20 g estimate behind ``DEFAULT_FRICTION_FORCE``, a 3-D printed cylinder."""
    object_half_height: float = 0.020
    """m. *Estimate*: half the cylinder's height; the fingers lie in its mid-plane."""
    proximal_mass: float = 0.015
    """kg. *Estimate*: a 3-D printed proximal link with its pad (62.5 × 20 × ≈15 mm)."""
    distal_mass: float = 0.010
    """kg. *Estimate*: the distal link with its pad."""
    servo_damping: float = 0.03
    """c, N·m·s/rad of spool: the servo's velocity feedback. *Estimate*, a light numerical
    damping, not identified: a free finger following the servo ramp overshoots its equilibrium
    by ≈ 1.6° (q1, a = 0.236 → 0.6), and an instant set-point step (which the ramp never
    commands) would ring with ≈ 30° overshoot. The XM430's back-EMF alone would give
    τ_stall/ω_no-load ≈ 0.85 N·m·s/rad, but that is what limits its speed, already modelled by
    the ramp at ``HandParams.servo_speed``: adding it here would count the limit twice."""
    joint_damping: float = 0.001
    """N·m·s/rad at each finger joint: bearing and flexure losses. *Estimate* (small)."""
    contact_timeconst: float = 0.001
    """s, contact ``solref`` time constant: stiff contacts (steady penetration ≈ 0.01 mm at a few
    newtons). At 2 ms the penetration (≈ 0.04 mm) shifted the net finger force on a pinned
    object by up to 2.6 % from the energy model's γ near contact transitions (0.1–1 % at 1 ms;
    ``t42 twin-gap``). *Numerical choice*, not a material property."""
    contact_impedance: tuple[float, float, float] = (0.95, 0.99, 0.001)
    """``solimp`` (d_min, d_max, width m). *Numerical choice*: harder than MuJoCo's default
    (d_max 0.95), so less steady penetration. Contacts and joint limits share ``solref`` and
    ``solimp``."""
    noslip_iterations: int = 10
    """Iterations of MuJoCo's no-slip post-pass. *Numerical choice*: MuJoCo's soft friction
    otherwise lets an object held below the friction limit creep (≈ 0.5 mm/s measured on a
    caged object at rest), which static friction does not. The post-pass stops the creep; the
    price is that the split of a statically indeterminate load (the object's weight between the
    table and the fingers' friction) is arbitrary within the friction cones."""
    servo_stiffness: float | None = None
    """K, N·m/rad of spool: the twin's servo stiffness. ``None``: the energy model's
    (:attr:`HandParams.servo_stiffness`), so that the twin and the model it is built from share
    one servo (the cross-checks compare them like that). *Identified by replay*,
    ``docs/twin_identification.json``: of the energy model's 2.767 and the load-based 6.159,
    the energy model's replays better at every pad friction (5.87 against 8.03 at μ 2)."""
    finger_contacts: bool = True
    """Fingers collide with each other (the real ones do when they close past each other)."""
    gravity: bool = True
    """Gravity presses the object onto the table (False: it floats; no table friction)."""

    def __post_init__(self) -> None:
        positive = ("timestep", "object_mass", "object_half_height", "proximal_mass",
                    "distal_mass", "contact_timeconst")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"TwinParams.{name} must be a positive finite number, got {v!r}")
        for name in ("finger_friction", "palm_friction", "table_friction", "servo_damping",
                     "joint_damping"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TwinParams.{name} must be a finite number ≥ 0, got {v!r}")
        k = self.servo_stiffness
        if k is not None and not (isinstance(k, int | float) and not isinstance(k, bool)
                                  and math.isfinite(k) and k > 0):
            raise ValueError(f"TwinParams.servo_stiffness must be None or a positive finite "
                             f"number (N·m/rad), got {k!r}")
        if not (isinstance(self.noslip_iterations, int) and self.noslip_iterations >= 0):
            raise ValueError(f"TwinParams.noslip_iterations must be an integer ≥ 0, "
                             f"got {self.noslip_iterations!r}")
        if self.timestep > 0.5 * self.contact_timeconst + 1e-15:
            raise ValueError(f"timestep {self.timestep} s must be ≤ contact_timeconst/2 = "
                             f"{0.5 * self.contact_timeconst} s (soft-constraint stability)")

    def frictionless(self) -> TwinParams:
        """The same twin with every friction coefficient 0 (frictionless contacts)."""
        return replace(self, finger_friction=0.0, palm_friction=0.0, table_friction=0.0)

    def replace(self, **changes: object) -> TwinParams:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)  # type: ignore[arg-type]


DEFAULT_TWIN = TwinParams()
"""The twin with its defaults: contact parameters identified by replay
(``docs/twin_identification.json``), the rest sourced or estimated."""
SOURCED_TWIN = TwinParams(finger_friction=1.16, table_friction=0.3, object_mass=0.020,
                          servo_stiffness=None)
"""The twin before its identification by replay: pad friction from the Gazebo T42 model,
table friction and object mass the estimates behind the flow's friction force, the energy
model's servo (what :func:`t42_env.twin.identification.fit_twin_by_replay` starts from, so
nothing identified leaks into the fit)."""


def twin_hand(hand: HandParams, params: TwinParams = DEFAULT_TWIN) -> HandParams:
    """The hand the twin builds: ``hand`` with the twin's servo stiffness where
    ``params.servo_stiffness`` sets one (the energy model's otherwise)."""
    if params.servo_stiffness is None or params.servo_stiffness == hand.servo_stiffness:
        return hand
    return hand.replace(servo_stiffness=float(params.servo_stiffness))


def servo_actuator(hand: HandParams) -> ServoSpring:
    """The hand's actuator as a :class:`~t42_env.actuators.ServoSpring` (the model the twin
    builds: a position servo with a force range); ``ValueError`` for another model."""
    actuator = hand.actuator
    if not isinstance(actuator, ServoSpring):
        raise ValueError(f"the MuJoCo twin models the compliant servo (actuator_model="
                         f"'servo_spring'); got {hand.actuator_model!r}, whose rigid servo has "
                         "no finite position gain")
    return actuator


def tendon_offset(hand: HandParams) -> float:
    """ℓ0, rad of spool: the fixed tendon's length ℓ = (r1·q1 + r2·q2)/r_s at the tendon-zero
    configuration, so θ(q) = ℓ − ℓ0 (:meth:`HandParams.tendon_angle` at q = 0 is −ℓ0)."""
    return -float(hand.tendon_angle(0.0, 0.0))


def _fmt(*values: float) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _geom_contact(friction: float) -> str:
    """Contact attributes of a geom that decides its pairs' friction (priority 1 beats the
    object's 0): frictionless (condim 1) when μ = 0."""
    condim = 3 if friction > 0 else 1
    return f'priority="1" condim="{condim}" friction="{_fmt(friction, 0, 0)}"'


def _finger(hand: HandParams, params: TwinParams, side: int, z: float) -> str:
    name = "left" if side == LEFT else "right"
    # A positive angle closes the finger toward the centre line: clockwise (−z) for the left
    # finger at x = −b, counter-clockwise (+z) for the right one.
    axis = _fmt(0, 0, -1) if side == LEFT else _fmt(0, 0, 1)
    stiff = (hand.proximal_spring, hand.distal_spring) if hand.joint_springs else (0.0, 0.0)
    affinity = _OBJECT_BIT | (_FINGER_BIT if params.finger_contacts else 0)
    geom = (f'type="capsule" size="{_fmt(hand.link_half_thickness)}" contype="{_FINGER_BIT}" '
            f'conaffinity="{affinity}" {_geom_contact(params.finger_friction)}')
    l1, l2 = hand.proximal_length, hand.distal_length
    return f"""
    <body name="{name}_proximal" pos="{_fmt(side * hand.base_half_separation, 0, z)}">
      <joint name="{name}_proximal" type="hinge" axis="{axis}" limited="true"
             range="{_fmt(hand.proximal_min_angle, hand.proximal_max_angle)}"
             stiffness="{_fmt(stiff[0])}" springref="{_fmt(hand.proximal_rest_angle)}"
             damping="{_fmt(params.joint_damping)}"/>
      <geom name="{name}_proximal" fromto="{_fmt(0, 0, 0, 0, l1, 0)}"
            mass="{_fmt(params.proximal_mass)}" {geom} rgba="0.85 0.85 0.85 1"/>
      <body name="{name}_distal" pos="{_fmt(0, l1, 0)}">
        <joint name="{name}_distal" type="hinge" axis="{axis}" limited="true"
               range="{_fmt(hand.distal_min_angle, hand.distal_max_angle)}"
               stiffness="{_fmt(stiff[1])}" springref="{_fmt(hand.distal_rest_angle)}"
               damping="{_fmt(params.joint_damping)}"/>
        <geom name="{name}_distal" fromto="{_fmt(0, 0, 0, 0, l2, 0)}"
              mass="{_fmt(params.distal_mass)}" {geom} rgba="0.2 0.3 0.7 1"/>
      </body>
    </body>"""


def _servo(hand: HandParams, params: TwinParams, side: int) -> str:
    name = "left" if side == LEFT else "right"
    servo = servo_actuator(hand)
    k, tau, c = servo.stiffness, servo.torque, params.servo_damping
    rate = hand.actuation_rate
    # force = K·travel·a + K·ℓ0 − K·ℓ − c·ℓ̇ = K·(θ_A − θ(q)) − c·θ̇, clamped to [0, τ].
    return (f'<general name="{name}_servo" tendon="{name}_tendon" dyntype="integrator" '
            f'actlimited="true" actrange="0 1" ctrllimited="true" ctrlrange="{_fmt(-rate, rate)}" '
            f'gaintype="fixed" gainprm="{_fmt(k * hand.actuator_travel)}" biastype="affine" '
            f'biasprm="{_fmt(k * tendon_offset(hand), -k, -c)}" forcelimited="true" '
            f'forcerange="{_fmt(0.0, tau)}"/>')


def twin_mjcf(
    hand: HandParams,
    object_radius: float,
    params: TwinParams = DEFAULT_TWIN,
    *,
    pinned_at: tuple[float, float] | None = None,
) -> str:
    """The MJCF (XML text) of the twin: hand, palm, table and a cylinder of ``object_radius``
    (m). ``pinned_at`` = (x, y), m: the object is welded there (no joints) — for measuring the
    fingers' force on it; else it is free in the plane (position set through its joints)."""
    hand = twin_hand(hand, params)
    disk = Disk.fitting(hand, object_radius)
    servo_actuator(hand)  # fail early on a model the twin cannot build
    r, hz = disk.radius, params.object_half_height
    reach = hand.base_half_separation + hand.finger_length + hand.link_half_thickness
    solref = _fmt(params.contact_timeconst, 1.0)
    solimp = _fmt(*params.contact_impedance)
    gravity = -GRAVITY if params.gravity else 0.0
    if pinned_at is None:
        body_pos = _fmt(0, 0, hz)
        joints = ('<joint name="object_x" type="slide" axis="1 0 0"/>'
                  '<joint name="object_y" type="slide" axis="0 1 0"/>'
                  '<joint name="object_z" type="slide" axis="0 0 1"/>'
                  '<joint name="object_yaw" type="hinge" axis="0 0 1"/>')
    else:
        body_pos = _fmt(pinned_at[0], pinned_at[1], hz)
        joints = ""
    world = f'contype="{_WORLD_BIT}" conaffinity="0"'
    return f"""<mujoco model="t42_twin">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_fmt(params.timestep)}" gravity="{_fmt(0, 0, gravity)}"
          integrator="implicitfast" cone="elliptic"
          noslip_iterations="{params.noslip_iterations}"/>
  <default>
    <geom solref="{solref}" solimp="{solimp}"/>
    <joint solreflimit="{solref}" solimplimit="{solimp}"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="{_fmt(2 * reach, 2 * reach, 0.01)}" {world}
          {_geom_contact(params.table_friction)} rgba="0.9 0.9 0.85 1"/>
    <geom name="palm" type="box" pos="{_fmt(0, -0.01, hz)}" size="{_fmt(reach, 0.01, hz)}"
          {world} {_geom_contact(params.palm_friction)} rgba="0.3 0.3 0.3 1"/>
    {_finger(hand, params, LEFT, hz)}
    {_finger(hand, params, RIGHT, hz)}
    <body name="object" pos="{body_pos}">
      {joints}
      <geom name="{OBJECT_GEOM}" type="cylinder" size="{_fmt(r, hz)}"
            mass="{_fmt(params.object_mass)}" contype="{_OBJECT_BIT}" conaffinity="{_WORLD_BIT}"
            priority="0" condim="1" friction="0 0 0" rgba="0.9 0.5 0.1 1"/>
    </body>
  </worldbody>
  <tendon>
    <fixed name="left_tendon">
      <joint joint="left_proximal" coef="{_fmt(hand.proximal_pulley_radius / hand.spool_radius)}"/>
      <joint joint="left_distal" coef="{_fmt(hand.distal_pulley_radius / hand.spool_radius)}"/>
    </fixed>
    <fixed name="right_tendon">
      <joint joint="right_proximal" coef="{_fmt(hand.proximal_pulley_radius / hand.spool_radius)}"/>
      <joint joint="right_distal" coef="{_fmt(hand.distal_pulley_radius / hand.spool_radius)}"/>
    </fixed>
  </tendon>
  <actuator>
    {_servo(hand, params, LEFT)}
    {_servo(hand, params, RIGHT)}
  </actuator>
</mujoco>
"""


def finger_qpos(q_left: np.ndarray, q_right: np.ndarray) -> np.ndarray:
    """The fingers' qpos block (4,) from the model's (q1, q2) per finger, rad."""
    return np.concatenate([np.asarray(q_left, float), np.asarray(q_right, float)])


__all__ = [
    "DEFAULT_TWIN",
    "FINGER_GEOMS",
    "FINGER_JOINTS",
    "GRAVITY",
    "OBJECT_GEOM",
    "OBJECT_JOINTS",
    "SERVOS",
    "SOURCED_TWIN",
    "TwinParams",
    "finger_qpos",
    "servo_actuator",
    "tendon_offset",
    "twin_hand",
    "twin_mjcf",
]
