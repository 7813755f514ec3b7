"""Hardware backend for the real Model T42: Dynamixel servos and an ArUco camera.

Modules (import what you need; importing the package registers ``backend="hardware"`` with
:func:`t42_env.dynamics.register_backend`, lazily: nothing heavy is imported until it is used):

- :mod:`hardware.servos` — :class:`T42Servos`, the Protocol 2.0 driver over ``dynamixel_sdk``.
- :mod:`hardware.tracker` — :class:`ArucoTracker` and :class:`MarkerLayout` (OpenCV 5 ArUco).
- :mod:`hardware.calibration` — :class:`Calibration` files, servo-limit search, layout check.
- :mod:`hardware.backend` — :class:`HardwareDynamics`, the real hand behind ``Dynamics``.
- :mod:`hardware.factory` — ``make_hardware_dynamics``, the ``backend="hardware"`` of
  ``T42Caging-v0`` (real rig or emulated hand).
- :mod:`hardware.emulator` — a Protocol 2.0 bus emulator on a pseudo-terminal, with faults.
- :mod:`hardware.synthetic_camera` — renders ArUco frames of the hand plane.
- :mod:`hardware.emulated` — :class:`EmulatedHand`, the emulated world (bus emulator, object
  plant, synthetic camera); the HIL experiment on it is :mod:`experiments.hil`.
- :mod:`hardware.control_table` — X-series control table and packet facts.

``hardware`` builds on ``t42_env`` only (never on ``agents`` or ``experiments``).
"""

from t42_env.dynamics import register_backend

register_backend("hardware", "hardware.factory:make_hardware_dynamics")
