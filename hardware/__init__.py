"""Hardware backend for the real Model T42: Dynamixel servos and an ArUco camera.

Modules (import what you need; the package itself imports nothing heavy):

- :mod:`hardware.servos` — :class:`T42Servos`, the Protocol 2.0 driver over ``dynamixel_sdk``.
- :mod:`hardware.tracker` — :class:`ArucoTracker` and :class:`MarkerLayout` (OpenCV 5 ArUco).
- :mod:`hardware.calibration` — :class:`Calibration` files, servo-limit search, layout check.
- :mod:`hardware.backend` — :class:`HardwareDynamics` and ``make_hardware_dynamics``, the
  ``backend="hardware"`` of ``T42Caging-v0``.
- :mod:`hardware.emulator` — a Protocol 2.0 bus emulator on a pseudo-terminal, with faults.
- :mod:`hardware.synthetic_camera` — renders ArUco frames of the hand plane.
- :mod:`hardware.hil` — :class:`EmulatedHand` and :func:`run_hil` (``t42 hil --emulated``).
- :mod:`hardware.control_table` — X-series control table and packet facts.
- :mod:`hardware.testing` — small synthetic libraries for tests and examples.
"""
