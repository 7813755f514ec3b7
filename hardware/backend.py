"""The real hand behind the simulator's :class:`~t42_env.dynamics.Dynamics` protocol.

``apply(l)`` sync-writes the goal positions of actuation pair l, waits until both servos have
settled (stopped moving) or ``settle_timeout`` passes, holds the command for at least the
control period, and observes the object with the camera. Safety: goals are clamped to the
calibrated limits by :class:`~hardware.servos.T42Servos`; a servo hardware error or a bus
failure releases the hand (torque off) and raises; losing the object for ``max_lost_frames``
consecutive frames, or seeing it leave the caged workspace, releases the hand and reports the
object dropped (``caged=False``) so the episode ends.

``gym.make("T42Caging-v0", backend="hardware", port=..., camera=...)`` builds this backend
through :func:`hardware.factory.make_hardware_dynamics` (with ``emulated=True``: on the emulated
hand), which the ``hardware`` package registers as the backend on import.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hardware.servos import HardwareError, T42Servos
from hardware.tracker import ArucoTracker, TrackResult
from t42_env.dynamics import Observation, start_action
from t42_env.maps import EnergyMapLibrary

REAL_CAMERA_QUEUE = 2
"""Frames a V4L2 webcam typically keeps queued; dropped before each observation. *Estimate*."""


class CameraError(HardwareError):
    """The camera cannot be opened or stopped delivering frames."""


class FrameSource(Protocol):
    """What the backend needs from a camera: ``cv2.VideoCapture``'s ``read`` and ``release``."""

    def read(self) -> tuple[bool, Any]: ...

    def release(self) -> None: ...


@dataclass
class TrackingStats:
    """Camera counts since the backend was made."""

    frames: int = 0
    valid: int = 0
    lost: int = 0
    releases: int = 0
    settle_timeouts: int = 0

    def as_dict(self) -> dict[str, int]:
        """Plain dict (for JSON)."""
        return dict(self.__dict__)


class HardwareDynamics:
    """:class:`~t42_env.dynamics.Dynamics` on the real (or emulated) hand.

    ``placer(position)``: puts the object at ``position`` at reset (emulated hand; on a real
    rig ``None``: the object is wherever the operator put it, and ``reset`` reports where).
    ``hold``: keep each command for at least ``control_period`` s (real hand: the object keeps
    flowing after the servos arrive); ``settle_timeout``: s, longest wait for the servos;
    ``settle_tolerance``: ticks. ``max_lost_frames``: consecutive frames without the object
    before the watchdog releases the hand. ``discard_frames``: frames grabbed and dropped before
    each observation (a webcam's driver queues a few: without this the tracker would see the
    object before the move). ``closers``: extra things to close with the backend.
    An invalid observation carries the last valid position with ``valid=False`` (the env's
    observation space has no room for NaN); a lost marker is flagged, never interpolated.
    """

    def __init__(
        self,
        servos: T42Servos,
        tracker: ArucoTracker,
        camera: FrameSource,
        library: EnergyMapLibrary,
        *,
        control_period: float,
        placer: Callable[[NDArray[np.float64]], None] | None = None,
        hold: bool = True,
        settle_timeout: float = 2.0,
        settle_tolerance: int = 8,
        max_lost_frames: int = 3,
        discard_frames: int = 0,
        clock: Callable[[], float] = time.monotonic,
        closers: tuple[Callable[[], None], ...] = (),
    ) -> None:
        if not (np.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control_period must be > 0 s, got {control_period!r}")
        if not settle_timeout > 0:
            raise ValueError(f"settle_timeout must be > 0 s, got {settle_timeout!r}")
        if max_lost_frames < 1:
            raise ValueError(f"max_lost_frames must be ≥ 1, got {max_lost_frames}")
        self.servos = servos
        self.tracker = tracker
        self.camera = camera
        self.library = library
        self.control_period = float(control_period)
        self.placer = placer
        self.hold = hold
        self.settle_timeout = float(settle_timeout)
        self.settle_tolerance = int(settle_tolerance)
        self.max_lost_frames = int(max_lost_frames)
        if discard_frames < 0:
            raise ValueError(f"discard_frames must be ≥ 0, got {discard_frames}")
        self.discard_frames = int(discard_frames)
        self.clock = clock
        self.closers = closers
        self.stats = TrackingStats()
        self.action = -1
        self.last_track: TrackResult | None = None
        self._last_good = np.array([0.0, float(library.ys[len(library.ys) // 2])])
        self._last: Observation | None = None
        self._released = False
        self._closed = False

    # ------------------------------------------------------------------ Dynamics protocol
    def reset(self, position: NDArray[np.float64], rng: np.random.Generator) -> Observation:
        """Torque on, close to the loosest actuation that cages ``position``, place the object
        (emulated hand) and observe. ``rng`` is unused: the real world brings its own noise."""
        self._check_open()
        p = np.asarray(position, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position must be a finite (2,) array in m, got {position!r}")
        if self._released or not self.servos.torque_enabled:
            self.servos.enable()
            self._released = False
        self.action = start_action(self.library, p)
        self._command(self.action)
        if self.placer is not None:
            self.placer(p)
        self._last_good = p.copy()
        return self._observe()

    def apply(self, action: int) -> Observation:
        """Command actuation pair ``action``, wait for the servos, observe."""
        self._check_open()
        if not (isinstance(action, int | np.integer) and 0 <= action < self.library.n_maps):
            raise ValueError(f"action must be an integer in [0, {self.library.n_maps}), "
                             f"got {action!r}")
        if self._released:
            # The watchdog let go: nothing is held any more, so the object stays dropped.
            return self._dropped()
        self.action = int(action)
        self._command(self.action)
        return self._observe()

    def observe(self) -> Observation:
        """Observe without acting (a fresh camera frame)."""
        self._check_open()
        if self._released:
            return self._dropped()
        return self._observe()

    def close(self) -> None:
        """Release the hand, close the port and the camera, then anything in ``closers``."""
        if self._closed:
            return
        self._closed = True
        errors = []
        for fn in (self.servos.close, self.camera.release, *self.closers):
            try:
                fn()
            except Exception as exc:  # keep closing the rest; report at the end
                errors.append(exc)
        if errors:
            raise HardwareError(f"closing the hardware backend: {errors[0]}") from errors[0]

    # ------------------------------------------------------------------ internals
    @property
    def actuation(self) -> NDArray[np.float64]:
        """The commanded actuation pair: ``apply`` waits until the servos have settled there
        (NaN before the first reset)."""
        if self.action < 0:
            return np.full(2, np.nan)
        return self.library.actuations[self.action].astype(float)

    @property
    def true_position(self) -> None:
        """Unknown on a real hand: only the camera's observation exists."""
        return None

    @property
    def position(self) -> NDArray[np.float64]:
        """Last valid tracked position, m (the real hand has no other notion of the truth)."""
        return self._last_good.copy()

    def _check_open(self) -> None:
        if self._closed:
            raise HardwareError("the hardware backend is closed")

    def _command(self, action: int) -> None:
        """Sync-write the goals and wait for settle (and the hold time); a fault propagates."""
        t0 = self.clock()
        try:
            self.servos.command(self.library.actuations[action])
            self._wait_settled(t0)
        except HardwareError:
            self.servos.release()  # T42Servos already released on a ServoFault; harmless twice
            self._released = True
            self.stats.releases += 1
            raise
        if self.hold:
            remaining = self.control_period - (self.clock() - t0)
            if remaining > 0:
                time.sleep(remaining)

    def _wait_settled(self, t0: float) -> None:
        goal = self.servos.goal
        last = None
        while True:
            state = self.servos.read_state()
            near = np.all(np.abs(state.position - goal) <= self.settle_tolerance)
            still = last is not None and not state.moving.any() and np.all(
                np.abs(state.position - last) <= 1
            )
            if near or still:
                return
            if self.clock() - t0 > self.settle_timeout:
                self.stats.settle_timeouts += 1
                return
            last = state.position

    def _grab(self) -> TrackResult:
        for _ in range(self.discard_frames):
            self.camera.read()
        ok, frame = self.camera.read()
        t = self.clock()
        self.stats.frames += 1
        if not ok:
            return self.tracker.locate(None, t)
        return self.tracker.locate(frame, t)

    def _observe(self) -> Observation:
        track = None
        for _ in range(self.max_lost_frames):
            track = self._grab()
            if track.valid:
                break
            self.stats.lost += 1
        assert track is not None
        self.last_track = track
        if not track.valid:
            # Watchdog: the object is not seen; do not keep squeezing what we cannot see.
            self._release()
            obs = Observation(self._last_good.copy(), caged=False, valid=False,
                              timestamp=track.timestamp)
            self._last = obs
            return obs
        self.stats.valid += 1
        p = track.position
        caged = in_workspace(self.library, p)
        if not caged:
            self._release()  # out of the workspace: dropped
        self._last_good = p.copy()
        obs = Observation(p.copy(), caged=caged, valid=True, timestamp=track.timestamp)
        self._last = obs
        return obs

    def _dropped(self) -> Observation:
        last = self._last
        t = self.clock()
        if last is None:
            return Observation(self._last_good.copy(), caged=False, valid=False, timestamp=t)
        return Observation(last.position.copy(), caged=False, valid=last.valid, timestamp=t)

    def _release(self) -> None:
        if not self._released:
            self.servos.release()
            self._released = True
            self.stats.releases += 1


def in_workspace(library: EnergyMapLibrary, xy: NDArray[np.float64]) -> bool:
    """Whether ``xy`` (m) is on the map grid at a node some actuation cages: the hardware's
    notion of "still held" (it cannot see the cage itself)."""
    if not bool(library.contains(xy)):
        return False
    maps = np.arange(library.n_maps)
    return bool(library.is_caged(maps, np.broadcast_to(xy, (maps.size, 2))).any())


def open_camera(camera: int | str | FrameSource) -> FrameSource:
    """A frame source: an object with ``read``/``release`` as is, or ``cv2.VideoCapture`` of a
    device index ≥ 0 / path / URL; raises :class:`CameraError` if it cannot be opened. A
    negative index is refused before OpenCV sees it (OpenCV 5.1's ``VideoCapture(-1)``
    segfaults)."""
    if hasattr(camera, "read") and hasattr(camera, "release"):
        return camera  # type: ignore[return-value]
    if isinstance(camera, bool) or not isinstance(camera, int | np.integer | str):
        raise CameraError(f"camera must be a device index, a path or a URL, got {camera!r}")
    text = str(camera).strip()
    if text.lstrip("+-").isdigit():
        source: int | str = int(text)
        if source < 0:
            raise CameraError(f"camera index must be ≥ 0, got {camera!r}")
    elif "://" in text or os.path.exists(text):
        source = text
    else:
        raise CameraError(f"camera {camera!r}: no such device or file (use an index like 0, a "
                          "/dev/videoN path, a video file or a stream URL)")
    import cv2

    cap = cv2.VideoCapture(source)
    if not cap.isOpened():
        cap.release()
        raise CameraError(f"camera {camera!r} cannot be opened (is it connected, and not in use "
                          "by another program?)")
    return cap
