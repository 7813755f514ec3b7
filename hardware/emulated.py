"""The emulated T42: the world hardware-in-the-loop runs in.

:class:`EmulatedHand` is the world: a :class:`~hardware.emulator.DynamixelEmulator` whose two
servos are the T42's tendons, an object *plant* moving the object whenever the goal positions
are written (one control period per command) — the simulator's own energy-flow physics
(:class:`~t42_env.dynamics.EnergyFlowDynamics`, ``plant="flow"``) or the MuJoCo twin
(:class:`~t42_env.twin.backend.MujocoDynamics`, ``plant="mujoco"``: a world the planner was not
built from) — and a :class:`~hardware.synthetic_camera.
SyntheticCamera` that renders the result with ArUco markers. The code under test — the real
``dynamixel_sdk`` driver, the ArUco tracker and :class:`~hardware.backend.HardwareDynamics` —
only sees the pty and the frames, exactly as on the real hand.

The experiment that runs policies on it is :mod:`experiments.hil` (``t42 hil --emulated``).
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.backend import HardwareDynamics
from hardware.calibration import Calibration
from hardware.emulator import DynamixelEmulator, ServoPlant
from hardware.servos import ServoLimits
from hardware.synthetic_camera import SyntheticCamera
from t42_env.actions import actuation_to_action
from t42_env.dynamics import DEFAULT_CONTROL_PERIOD, Dynamics, EnergyFlowDynamics, FlowParams
from t42_env.hand import LEFT, RIGHT, finger_points
from t42_env.maps import EnergyMapLibrary

if TYPE_CHECKING:
    from t42_env.twin.model import TwinParams

EMULATED_LATENCY_MS = 50.0
"""Reply timeout allowance on the emulated bus, ms: generous, so that a loaded machine's
scheduling delays are not mistaken for lost packets (real U2D2: 16 ms)."""

EMULATED_TIME_SCALE = 25.0
"""Emulated servo seconds per wall-clock second, so a full-travel move takes ≈ 40 ms."""

HARD_STOP_MARGIN = 40
"""Ticks between the calibrated closed limit and the emulated finger's hard stop."""


def emulated_calibration() -> Calibration:
    """The emulated rig's calibration: mirrored servos (left closes toward higher ticks, right
    toward lower), tendons taut at 300 / 3800 ticks, fingers closed at 3260 / 840 ticks."""
    return Calibration(limits=(ServoLimits(300, 3260), ServoLimits(3800, 840)),
                       notes="emulated T42 (hardware.emulated.emulated_calibration)")


def plants_for(calibration: Calibration) -> dict[int, ServoPlant]:
    """Servo plants whose tendon is taut at each open limit and whose finger stops just past
    each closed limit, so that calibrating them gives back ``calibration`` (± the step)."""
    plants = {}
    for dxl_id, lim in zip(calibration.ids, calibration.limits, strict=True):
        closing = 1 if lim.closed > lim.open else -1
        plants[dxl_id] = ServoPlant(taut=lim.open, hard_stop=lim.closed + closing *
                                    HARD_STOP_MARGIN, closing=closing)
    return plants


PLANTS = ("flow", "mujoco")
"""Object physics of the emulated hand: the energy flow the planner plans on, or the twin."""


def _warm_up(plant: Dynamics) -> None:
    """Run the plant once so its JIT compilation happens now, not inside the emulator thread
    (where a seconds-long first call would stall the bus and look like lost packets)."""
    lib = plant.library  # type: ignore[attr-defined]
    l, i, j = np.argwhere(lib.caged)[0]
    plant.reset(np.array([lib.xs[i], lib.ys[j]]), np.random.default_rng(0))
    plant.apply(int(l))


class EmulatedHand:
    """The emulated T42: bus emulator + object physics (``plant``) + synthetic camera.

    ``calibration``: the rig's calibration (default :func:`emulated_calibration`); the
    emulated plants follow it. ``plant``: ``"flow"`` (energy flow, ``flow_params``: its
    parameters, control period included) or ``"mujoco"`` (the twin, ``twin``: its
    :class:`~t42_env.twin.model.TwinParams`; the camera draws its actual fingers).
    Camera options: ``noise_sigma`` grey levels, ``blur_sigma`` px, ``jitter_px`` px.
    ``drop_rate`` / ``corrupt_rate``: chance of each servo reply being lost / corrupted.
    ``object_marker=False``: a bare cylinder (track it with ``object_mode="circle"``).
    ``seed`` feeds the object's process noise, the camera and the bus faults.
    """

    def __init__(
        self,
        library: EnergyMapLibrary,
        *,
        calibration: Calibration | None = None,
        flow_params: FlowParams | None = None,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        plant: str = "flow",
        twin: TwinParams | None = None,
        time_scale: float = EMULATED_TIME_SCALE,
        noise_sigma: float = 2.0,
        blur_sigma: float = 0.6,
        jitter_px: float = 0.5,
        drop_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        object_marker: bool = True,
        seed: int = 0,
    ) -> None:
        for name, v in (("drop_rate", drop_rate), ("corrupt_rate", corrupt_rate)):
            if not 0.0 <= v < 0.5:
                raise ValueError(f"{name} must be in [0, 0.5), got {v}")
        self.library = library
        self.calibration = calibration if calibration is not None else emulated_calibration()
        seeds = np.random.SeedSequence(seed).spawn(3)
        self.plant_name = plant
        self.plant = _make_plant(plant, library, flow_params, control_period, twin)
        self._rng = np.random.default_rng(seeds[0])
        _warm_up(self.plant)
        self._lock = threading.Lock()
        self.placed = False
        self.steps = 0
        self.emulator = DynamixelEmulator(
            self.calibration.ids, model_number=self.calibration.model_number,
            plants=plants_for(self.calibration), time_scale=time_scale,
            goal_listener=self._on_goals,
        )
        self.emulator.faults.drop_probability = drop_rate
        self.emulator.faults.corrupt_probability = corrupt_rate
        self.emulator.faults.rng = np.random.default_rng(seeds[1])
        self.camera = SyntheticCamera(
            self._scene, layout=self.calibration.layout, object_radius=library.object_radius,
            noise_sigma=noise_sigma, blur_sigma=blur_sigma, jitter_px=jitter_px,
            object_marker=object_marker, seed=int(seeds[2].generate_state(1)[0]),
        )

    # ------------------------------------------------------------------ the world
    @property
    def port_name(self) -> str:
        """The pty path the driver opens."""
        return self.emulator.port_name

    @property
    def true_position(self) -> NDArray[np.float64]:
        """Where the object really is, m (NaN before placement)."""
        with self._lock:
            return self.plant.true_position

    @property
    def caged(self) -> bool:
        """Whether the object is still held."""
        with self._lock:
            return bool(self.placed and self.plant.caged)

    def place(self, position: ArrayLike) -> None:
        """Put the object at ``position`` (m) in the hand (the operator's job on a real rig)."""
        with self._lock:
            self.plant.reset(np.asarray(position, dtype=float), self._rng)
            self.placed = True

    def actuation_action(self, goals: dict[int, int]) -> int:
        """The library action nearest to the commanded goal positions (ticks)."""
        values = self.library.actuation_values
        a = [lim.to_actuation(goals[i]) for i, lim in zip(self.calibration.ids,
                                                           self.calibration.limits, strict=True)]
        snapped = [values[int(np.argmin(np.abs(values - v)))] for v in a]
        return int(actuation_to_action(snapped, values))

    def _on_goals(self, goals: dict[int, int]) -> None:
        # Called by the emulator thread after every goal write: one control period of flow.
        action = self.actuation_action(goals)
        with self._lock:
            if self.placed and self.plant.caged:
                self.plant.apply(action)
                self.steps += 1

    def _scene(self) -> tuple[NDArray[np.float64] | None, list[NDArray[np.float64]]]:
        lib = self.library
        twin = getattr(self.plant, "twin", None)
        with self._lock:
            if not self.placed:
                return None, []
            p = self.plant.true_position
            caged = self.plant.caged
            action = self.plant.action
            # The twin draws its own fingers; the flow the map's equilibrium at the nearest node.
            if twin is not None:
                configs = (twin.q_left, twin.q_right)
            else:
                i, j = (int(k) for k in lib.node_index(p))
                configs = (lib.q_left[action, i, j], lib.q_right[action, i, j])
        if not caged:
            # A dropped object slides out past the fingertips, off the caging workspace.
            return np.array([p[0], lib.ys[-1] + 2 * lib.object_radius]), []
        fingers = []
        for side, (q1, q2) in zip((LEFT, RIGHT), configs, strict=True):
            if np.isfinite(q1) and np.isfinite(q2):
                base, joint, tip = finger_points(lib.hand, side, q1, q2)
                fingers.append(np.stack([base, joint, tip]))
        return p, fingers

    # ------------------------------------------------------------------ the backend on it
    def dynamics(
        self,
        *,
        control_period: float | None = None,
        retries: int = 3,
        latency_ms: float | None = None,
        object_mode: str = "marker",
        **kwargs: object,
    ) -> HardwareDynamics:
        """A :class:`HardwareDynamics` driving this hand through the real SDK and the tracker
        (``object_mode`` "marker" or "circle"); closing it closes the hand too."""
        calib = self.calibration
        servos = calib.servos(self.port_name, retries=retries,
                              latency_ms=latency_ms if latency_ms is not None
                              else EMULATED_LATENCY_MS)
        kwargs.setdefault("hold", False)  # emulated time: no need to wait in wall-clock time
        return HardwareDynamics(
            servos, calib.tracker(object_mode=object_mode,
                                  object_radius=self.library.object_radius),
            self.camera, self.library,
            control_period=control_period if control_period is not None
            else self.plant.control_period,
            placer=self.place, closers=(self.close,), **kwargs,  # type: ignore[arg-type]
        )

    def close(self) -> None:
        """Stop the emulator and close its pty."""
        self.emulator.close()

    def __enter__(self) -> EmulatedHand:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _make_plant(
    plant: str, library: EnergyMapLibrary, flow_params: FlowParams | None,
    control_period: float, twin: TwinParams | None,
) -> Dynamics:
    if plant == "flow":
        return EnergyFlowDynamics(library, flow_params if flow_params is not None else
                                  FlowParams(control_period=control_period))
    if plant == "mujoco":  # the twin's own factory: it refuses what the twin cannot apply
        from t42_env.twin.backend import make_mujoco_dynamics

        return make_mujoco_dynamics(library, flow_params if flow_params is not None else
                                    FlowParams(control_period=control_period), twin=twin)
    raise ValueError(f"plant must be one of {list(PLANTS)}, got {plant!r}")
