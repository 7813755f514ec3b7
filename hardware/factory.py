"""``backend="hardware"``: the factory ``gym.make("T42Caging-v0", backend="hardware", ...)``
calls, on the real rig (a serial port and a camera) or on the emulated hand.

It sits above both :mod:`hardware.backend` (the :class:`HardwareDynamics` it returns) and
:mod:`hardware.emulated` (which builds one on its own pseudo-terminal), so neither imports the
other back. The ``hardware`` package registers it with :func:`t42_env.dynamics.register_backend`
on import.
"""

from __future__ import annotations

import os
from dataclasses import fields
from typing import Any

from hardware.backend import REAL_CAMERA_QUEUE, FrameSource, HardwareDynamics, open_camera
from hardware.calibration import Calibration
from t42_env.dynamics import FlowParams, refuse_unused_fields
from t42_env.maps import EnergyMapLibrary

REAL_FLOW_FIELDS = ("control_period",)
"""The env's :class:`FlowParams` fields the real hand applies: its physics and its camera are
its own."""
EMULATED_FLOW_FIELDS = tuple(f.name for f in fields(FlowParams) if f.name != "observation_noise")
"""The fields the emulated hand applies: its object moves by the energy flow with the env's
parameters (noise, ramp, …); what the env observes comes from the synthetic camera and the
tracker, whose error is the camera's (:class:`hardware.emulated.EmulatedHand`'s
``noise_sigma``, ``blur_sigma``, ``jitter_px``), not ``observation_noise``."""


def make_hardware_dynamics(
    *,
    library: EnergyMapLibrary,
    params: FlowParams | None = None,
    port: str | None = None,
    camera: int | str | FrameSource = 0,
    calibration: Calibration | str | os.PathLike[str] | None = None,
    emulated: bool = False,
    seed: int = 0,
    retries: int = 3,
    latency_ms: float | None = None,
    object_mode: str = "marker",
    **kwargs: Any,
) -> HardwareDynamics:
    """The hardware backend (``gym.make(..., backend="hardware", ...)`` calls this).

    ``params``: the env's :class:`FlowParams` (default the defaults): the real hand takes its
    control period (:data:`REAL_FLOW_FIELDS`), the emulated one every field but the observation
    noise (:data:`EMULATED_FLOW_FIELDS`); a field set away from its default that the hand
    cannot apply is refused.
    ``port``: serial device of the U2D2 (required unless ``emulated``); ``camera``: device
    index, path or a frame source; ``calibration``: a :class:`Calibration` or the path of a
    file saved by ``t42 calibrate`` (``None``: openhand_node default limits and the default
    layout — fine for the emulated hand, a guess on a real one). ``emulated=True`` runs the
    same code against the emulated hand (:class:`hardware.emulated.EmulatedHand`, seeded by
    ``seed``). ``object_mode``: track the object's ArUco marker (``"marker"``) or its disk
    (``"circle"``). Other keyword arguments go to :class:`HardwareDynamics`.
    """
    flow = params if params is not None else FlowParams()
    if emulated:
        refuse_unused_fields(flow, "hardware", EMULATED_FLOW_FIELDS,
                             "the emulated hand is observed through its synthetic camera")
    else:
        refuse_unused_fields(flow, "hardware", REAL_FLOW_FIELDS,
                             "the real hand's physics and camera are its own")
    calib = calibration
    if isinstance(calib, str | os.PathLike):
        calib = Calibration.load(calib)
    if emulated:
        from hardware.emulated import EmulatedHand

        if port is not None:
            raise ValueError("emulated=True runs on its own pseudo-terminal: do not pass port=")

        hand = EmulatedHand(library, calibration=calib, flow_params=flow, seed=seed,
                            object_marker=object_mode == "marker")
        try:
            return hand.dynamics(retries=retries,
                                 latency_ms=latency_ms, object_mode=object_mode, **kwargs)
        except BaseException:
            hand.close()
            raise
    if port is None:
        raise ValueError("backend 'hardware' needs port=… (e.g. '/dev/ttyUSB0'), or "
                         "emulated=True for the emulated hand")
    calib = calib if calib is not None else Calibration()
    cam = open_camera(camera)
    try:
        servos = calib.servos(port, retries=retries,
                              latency_ms=latency_ms if latency_ms is not None else 16.0)
    except BaseException:
        cam.release()
        raise
    kwargs.setdefault("discard_frames", REAL_CAMERA_QUEUE)
    tracker = calib.tracker(object_mode=object_mode, object_radius=library.object_radius)
    return HardwareDynamics(servos, tracker, cam, library, control_period=flow.control_period,
                            **kwargs)
