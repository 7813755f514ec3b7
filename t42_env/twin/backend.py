"""The MuJoCo twin behind the :class:`~t42_env.dynamics.Dynamics` protocol (``backend="mujoco"``).

One control period of action l: each servo's set point a ramps from where it is toward the
commanded ``library.actuations[l]`` at :attr:`HandParams.actuation_rate` (each finger on its
own; a jump that does not finish within the period goes on from there with the next action),
and MuJoCo integrates the hand and the object for the period. The ramp is exact: a servo's set
point is its actuator's activation, integrated from a piecewise-constant velocity command that
switches when the ramp arrives (``MujocoDynamics._run``).

At reset the object is placed at the start position with the fingers in the energy model's
equilibrium for the start actuation (:func:`t42_env.dynamics.start_action`, the loosest caging
one; :func:`t42_env.energy.hand_equilibrium`), at rest, the servos at that actuation.

*Caged / dropped* (the twin's rule): after every control period the object must (1) lie on the
library's grid (the workspace the observation covers) and (2) be caged by the twin's *actual*
finger configuration under the energy model's geometric test (:func:`t42_env.energy.caged`:
the palm and the fingers close a loop narrower than the object around its centre). Otherwise it
is dropped, and stays dropped. The test is the same geometry the maps use, applied to the
state the physics produced, not to the energy model's equilibrium.

Observation: the true centre plus Gaussian noise of ``observation_noise`` (m) per axis,
clipped to the grid (:func:`t42_env.dynamics.observe_positions`), two standard normals from the
reset's ``rng`` per observation; the physics itself draws no random numbers, so the same seed
gives the same trajectory. No process noise: the twin's physics is the model error.
"""

from __future__ import annotations

import math
from itertools import pairwise
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.dynamics import (
    DEFAULT_CONTROL_PERIOD,
    DEFAULT_OBSERVATION_NOISE,
    FlowParams,
    Observation,
    observe_positions,
    refuse_unused_fields,
    start_action,
)
from t42_env.energy import caged, hand_equilibrium
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary
from t42_env.twin.model import (
    DEFAULT_TWIN,
    FINGER_GEOMS,
    FINGER_JOINTS,
    OBJECT_GEOM,
    OBJECT_JOINTS,
    SERVOS,
    TwinParams,
    twin_hand,
    twin_mjcf,
)


def _addresses(model: mujoco.MjModel, joints: tuple[str, ...]) -> tuple[NDArray, NDArray]:
    """qpos and qvel addresses of the named joints."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in joints]
    return (np.array([model.jnt_qposadr[i] for i in ids]),
            np.array([model.jnt_dofadr[i] for i in ids]))


class TwinHand:
    """A compiled twin (model + data) with named access to its state (SI).

    The low-level piece the backend and the cross-checks share: set the fingers, the object and
    the servos, ramp the servos, step the physics, read the fingers' contact force on the object.
    """

    def __init__(
        self,
        hand: HandParams,
        object_radius: float,
        params: TwinParams = DEFAULT_TWIN,
        *,
        pinned_at: tuple[float, float] | None = None,
    ) -> None:
        self.hand = twin_hand(hand, params)
        """The hand the twin is built from (its servo stiffness the twin's: :func:`twin_hand`)."""
        self.object_radius = float(object_radius)
        self.params = params
        self.pinned = pinned_at is not None
        self.model = mujoco.MjModel.from_xml_string(
            twin_mjcf(hand, object_radius, params, pinned_at=pinned_at))
        self.data = mujoco.MjData(self.model)
        self._finger_q, self._finger_v = _addresses(self.model, FINGER_JOINTS)
        if not self.pinned:
            self._object_q, self._object_v = _addresses(self.model, OBJECT_JOINTS)
        self._servo_ids = np.array(
            [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in SERVOS])
        self._act_adr = self.model.actuator_actadr[self._servo_ids]
        self._object_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, OBJECT_GEOM)
        self._finger_geoms = {mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n)
                              for n in FINGER_GEOMS}
        self._left_bodies = {mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, n)
                             for n in FINGER_GEOMS[:2]}  # bodies are named as their geoms
        self._rate = float(hand.actuation_rate)
        self._force6 = np.zeros(6)

    # ------------------------------------------------------------------ state
    @property
    def timestep(self) -> float:
        """s."""
        return float(self.model.opt.timestep)

    @property
    def q_left(self) -> NDArray[np.float64]:
        """Left finger (q1, q2), rad."""
        return self.data.qpos[self._finger_q[:2]].copy()

    @property
    def q_right(self) -> NDArray[np.float64]:
        """Right finger (q1, q2), rad."""
        return self.data.qpos[self._finger_q[2:]].copy()

    @property
    def object_position(self) -> NDArray[np.float64]:
        """Object centre (x, y), m."""
        if self.pinned:
            return self.data.xpos[self.model.geom_bodyid[self._object_geom], :2].copy()
        return self.data.qpos[self._object_q[:2]].copy()

    @property
    def object_yaw(self) -> float:
        """Object rotation about z since :meth:`set_state`, rad (0 when pinned)."""
        if self.pinned:
            return 0.0
        return float(self.data.qpos[self._object_q[3]])

    @property
    def actuation(self) -> NDArray[np.float64]:
        """Servo set points (a_left, a_right), normalized."""
        return self.data.act[self._act_adr].copy()

    def set_state(
        self,
        q_left: ArrayLike,
        q_right: ArrayLike,
        actuation: ArrayLike,
        position: ArrayLike | None = None,
    ) -> None:
        """Put the hand at rest in (q_left, q_right) (rad) with the servos at ``actuation``,
        the object (if free) at rest at ``position`` (m) on the table, time 0."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._finger_q] = np.concatenate([np.asarray(q_left, float),
                                                 np.asarray(q_right, float)])
        d.act[self._act_adr] = np.clip(np.asarray(actuation, float), 0.0, 1.0)
        if not self.pinned:
            if position is None:
                raise ValueError("a free object needs a position (m)")
            x, y = np.asarray(position, float).reshape(2)
            # The body sits at z = half height: the object stands on the table at qpos_z = 0.
            d.qpos[self._object_q] = [x, y, 0.0, 0.0]
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ motion
    def run(self, target: ArrayLike, duration: float) -> None:
        """Ramp each servo toward ``target`` (a_left, a_right) at the actuation rate while
        simulating ``duration`` s (rounded to whole time steps).

        The velocity command of each servo is ±rate for the whole steps of its ramp, the
        remainder in the step it arrives, 0 after: the integrated set point follows the ramp
        exactly and stops on the target.
        """
        m, d = self.model, self.data
        dt = self.timestep
        n_steps = max(1, round(duration / dt))
        goal = np.clip(np.asarray(target, float), 0.0, 1.0)
        delta = goal - d.act[self._act_adr]
        # Per servo: whole steps at full speed, then one step with the remainder.
        full = np.floor(np.abs(delta) / (self._rate * dt) + 1e-9).astype(int)
        velocity = np.sign(delta) * self._rate
        remainder = (delta - velocity * dt * full) / dt
        events = sorted({0, n_steps, *[min(int(k), n_steps) for k in full],
                         *[min(int(k) + 1, n_steps) for k in full]})
        for start, stop in pairwise(events):
            ctrl = np.where(start < full, velocity, np.where(start == full, remainder, 0.0))
            d.ctrl[self._servo_ids] = ctrl
            mujoco.mj_step(m, d, nstep=stop - start)
        d.ctrl[:] = 0.0

    def settle(self, duration: float) -> None:
        """Hold the current set points for ``duration`` s."""
        self.run(self.actuation, duration)

    # ------------------------------------------------------------------ forces
    def fingers_touch(self) -> bool:
        """Whether a link of one finger is in contact with a link of the other."""
        left = {g for g in self._finger_geoms if self.model.geom_bodyid[g] in self._left_bodies}
        for i in range(self.data.ncon):
            g = {int(self.data.contact[i].geom[0]), int(self.data.contact[i].geom[1])}
            if g <= self._finger_geoms and len(g & left) == 1:
                return True
        return False

    def finger_force(self) -> NDArray[np.float64]:
        """Net contact force (x, y) of the fingers on the object, N (after a step)."""
        m, d = self.model, self.data
        total = np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            if self._object_geom not in (g1, g2) or not ({g1, g2} & self._finger_geoms):
                continue
            mujoco.mj_contactForce(m, d, i, self._force6)
            frame = c.frame.reshape(3, 3)  # rows: normal (geom[0] → geom[1]), tangents
            world = frame.T @ self._force6[:3]  # the force on geom[1], world frame
            total += world if g2 == self._object_geom else -world
        return total[:2]


class MujocoDynamics:
    """:class:`~t42_env.dynamics.Dynamics` on the MuJoCo twin (see the module docstring).

    ``position`` (true centre, m), ``caged`` and ``actuation`` (the servos' set points
    (a_left, a_right)) are the true state; ``twin`` is the :class:`TwinHand`.
    """

    def __init__(
        self,
        library: EnergyMapLibrary,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        params: TwinParams = DEFAULT_TWIN,
        observation_noise: float = DEFAULT_OBSERVATION_NOISE,
    ) -> None:
        self.library = library
        # FlowParams validates the period and the noise level as the simulator does.
        self._obs_params = FlowParams(control_period=control_period,
                                      observation_noise=observation_noise)
        if not math.isclose(control_period / params.timestep,
                            round(control_period / params.timestep), abs_tol=1e-6):
            raise ValueError(f"control_period {control_period} s must be a whole number of "
                             f"time steps ({params.timestep} s)")
        self.twin = TwinHand(library.hand, library.object_radius, params)
        self.caged = False
        self.action = -1
        self._rng: np.random.Generator | None = None
        self._last: Observation | None = None
        self._time = 0.0

    @property
    def control_period(self) -> float:
        """Duration of one action, s."""
        return self._obs_params.control_period

    @property
    def position(self) -> NDArray[np.float64]:
        """True object centre (x, y), m."""
        return self.twin.object_position

    @property
    def true_position(self) -> NDArray[np.float64]:
        """The object's true centre, m (the twin knows it)."""
        return np.array(self.twin.object_position, dtype=float)

    @property
    def actuation(self) -> NDArray[np.float64]:
        """Current servo set points (a_left, a_right), normalized."""
        return self.twin.actuation

    def reset(self, position: ArrayLike, rng: np.random.Generator) -> Observation:
        """Object at ``position`` (m), fingers at the energy model's equilibrium for the start
        actuation, everything at rest."""
        p = np.asarray(position, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position must be a finite (2,) array in m, got {position!r}")
        self.action = start_action(self.library, p)
        a = self.library.actuations[self.action]
        # At rest for the twin's own servo (its stiffness may differ from the maps').
        eq = hand_equilibrium(self.twin.hand, self.library.object_radius, p[None], a)
        if not eq.feasible[0]:
            raise ValueError(f"the object cannot be placed at {p.tolist()} m")
        self.twin.set_state(eq.q_left[0], eq.q_right[0], a, p)
        self.caged = self._held()
        self._rng = rng
        self._time = 0.0
        return self._observe()

    def apply(self, action: int) -> Observation:
        """Ramp the servos toward actuation pair ``action`` and simulate one control period."""
        if self._rng is None:
            raise RuntimeError("call reset() before apply()")
        if not ((type(action) is int or isinstance(action, np.integer))
                and 0 <= action < self.library.n_maps):
            raise ValueError(f"action must be an integer in [0, {self.library.n_maps}), "
                             f"got {action!r}")
        self.action = int(action)
        self.twin.run(self.library.actuations[self.action], self.control_period)
        self._time += self.control_period
        # A dropped object stays dropped, even if it rolls back between the fingers.
        self.caged = self.caged and self._held()
        return self._observe()

    def _held(self) -> bool:
        """On the grid and caged by the twin's actual finger configuration."""
        p = self.position
        if not bool(self.library.contains(p)):
            return False
        hand = self.library.hand
        return bool(caged(hand, self.library.object_radius, p, self.twin.q_left,
                          self.twin.q_right))

    def _observe(self) -> Observation:
        assert self._rng is not None
        z = self._rng.standard_normal(2)
        seen = observe_positions(self.library, self.position[None], z[None], self._obs_params)[0]
        self._last = Observation(position=seen, caged=self.caged, valid=True,
                                 timestamp=self._time)
        return self._last

    def observe(self) -> Observation:
        """The latest observation (observing again does not draw new noise)."""
        if self._last is None:
            raise RuntimeError("call reset() before observe()")
        return self._last

    def close(self) -> None:
        """Nothing to release (the model is freed with the object)."""


TWIN_FLOW_FIELDS = ("control_period", "observation_noise")
"""The env's :class:`FlowParams` fields the twin applies: the rest describe the energy-flow
simulator's physics, which the twin replaces with its own."""


def make_mujoco_dynamics(
    library: EnergyMapLibrary,
    params: FlowParams | None = None,
    *,
    twin: TwinParams | None = None,
    frictionless: bool = False,
    **overrides: Any,
) -> MujocoDynamics:
    """The factory :data:`t42_env.dynamics.BACKENDS` names for ``backend="mujoco"``.

    ``params``: the env's :class:`FlowParams`; its control period (s) and observation noise (m
    per axis) apply, any other field set away from its default is refused
    (:data:`TWIN_FLOW_FIELDS`). ``twin``: the :class:`TwinParams` (default its defaults,
    the contact parameters identified by replay); ``overrides``: fields of it to change
    (``finger_friction=0.5``, …); ``frictionless``: all friction off.
    """
    flow = params if params is not None else FlowParams()
    refuse_unused_fields(flow, "mujoco", TWIN_FLOW_FIELDS,
                         "the MuJoCo twin's own physics moves the object (no process noise, "
                         "its servos always ramp)")
    twin_params = twin or DEFAULT_TWIN
    if overrides:
        twin_params = twin_params.replace(**overrides)
    if frictionless:
        twin_params = twin_params.frictionless()
    return MujocoDynamics(library, flow.control_period, twin_params, flow.observation_noise)


__all__ = ["TWIN_FLOW_FIELDS", "MujocoDynamics", "TwinHand", "make_mujoco_dynamics"]
