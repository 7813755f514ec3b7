"""Calibration of a T42 rig: servo limits and the camera's marker layout, saved as JSON.

Servo limits are found the way a hand is set up by hand: close each finger in small steps and
read the servo's current. Once the tendon is taut the finger springs make the current rise
linearly; its zero crossing is the open limit (a = 0), and the position where the current
reaches a stall threshold is the closed limit (a = 1, backed off a little so a = 1 does not hold
the motor in stall). The camera
part checks that the base markers of the layout are all seen in a frame and fit one plane.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hardware import control_table as ct
from hardware.servos import HardwareError, ServoLimits, T42Servos
from hardware.tracker import ArucoTracker, MarkerLayout
from t42_env.files import atomic_write

CALIBRATION_VERSION = 1


class CalibrationError(HardwareError):
    """Calibration could not finish (nothing found within the allowed travel, markers unseen)."""


@dataclass(frozen=True)
class Calibration:
    """Everything the hardware backend needs to know about one rig.

    ``limits`` (left, right) encoder limits; ``ids``, ``baudrate``, ``model_number``: the bus;
    ``current_limit``: counts (XM430: 2.69 mA); ``layout``: marker layout (m);
    ``camera_matrix`` / ``dist_coeffs``: optional intrinsics.
    """

    limits: tuple[ServoLimits, ServoLimits] = field(
        default_factory=lambda: (ServoLimits.openhand_default(), ServoLimits.openhand_default())
    )
    ids: tuple[int, int] = (1, 2)
    baudrate: int = 1_000_000
    model_number: int = 1020
    current_limit: int = 350
    layout: MarkerLayout = field(default_factory=MarkerLayout)
    camera_matrix: tuple[tuple[float, ...], ...] | None = None
    dist_coeffs: tuple[float, ...] | None = None
    notes: str = ""

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "version": CALIBRATION_VERSION,
            "limits": [{"open": lim.open, "closed": lim.closed} for lim in self.limits],
            "ids": list(self.ids),
            "baudrate": self.baudrate,
            "model_number": self.model_number,
            "current_limit": self.current_limit,
            "layout": self.layout.to_dict(),
            "camera_matrix": None if self.camera_matrix is None else [list(r) for r in
                                                                       self.camera_matrix],
            "dist_coeffs": None if self.dist_coeffs is None else list(self.dist_coeffs),
            "notes": self.notes,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` naming a missing or bad field."""
        if d.get("version") != CALIBRATION_VERSION:
            raise ValueError(f"calibration version {d.get('version')!r} is not "
                             f"{CALIBRATION_VERSION}; re-run `t42 calibrate`")
        try:
            limits = tuple(ServoLimits(int(x["open"]), int(x["closed"])) for x in d["limits"])
            if len(limits) != 2:
                raise ValueError("limits must list two servos (left, right)")
            cam = d.get("camera_matrix")
            dist = d.get("dist_coeffs")
            return cls(
                limits=limits,  # type: ignore[arg-type]
                ids=tuple(int(i) for i in d["ids"]),  # type: ignore[arg-type]
                baudrate=int(d["baudrate"]),
                model_number=int(d["model_number"]),
                current_limit=int(d["current_limit"]),
                layout=MarkerLayout.from_dict(d["layout"]),
                camera_matrix=None if cam is None else tuple(tuple(float(v) for v in r)
                                                             for r in cam),
                dist_coeffs=None if dist is None else tuple(float(v) for v in dist),
                notes=str(d.get("notes", "")),
            )
        except KeyError as exc:
            raise ValueError(f"calibration lacks field {exc.args[0]!r}") from exc

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write JSON atomically (:func:`t42_env.files.atomic_write`: a failed write leaves
        nothing behind)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as tmp:
            tmp.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """Read a file written by :meth:`save`; clear errors for a missing or broken file."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no calibration file at {path}; run `t42 calibrate` first")
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"calibration file {path} is not valid JSON: {exc}") from exc
        return cls.from_dict(d)

    def servos(self, port: str, **kwargs: object) -> T42Servos:
        """A connected :class:`T42Servos` with this calibration's bus settings and limits."""
        return T42Servos(port, ids=self.ids, baudrate=self.baudrate,
                         model_number=self.model_number, limits=self.limits,
                         current_limit=self.current_limit, **kwargs)  # type: ignore[arg-type]

    def tracker(self, **kwargs: object) -> ArucoTracker:
        """An :class:`ArucoTracker` with this calibration's layout and intrinsics."""
        return ArucoTracker(self.layout, camera_matrix=self.camera_matrix,
                            dist_coeffs=self.dist_coeffs, **kwargs)  # type: ignore[arg-type]


@dataclass(frozen=True)
class ServoSweep:
    """What the limit search saw for one servo: positions (ticks) and currents (counts)."""

    positions: NDArray[np.int64]
    currents: NDArray[np.int64]
    limits: ServoLimits


def find_servo_limits(
    servos: T42Servos,
    *,
    closing: Sequence[int] = (1, -1),
    step: int = 32,
    taut_current: int = 8,
    stall_current: int = 250,
    backoff: int = 40,
    max_travel: int = 4000,
    settle_timeout: float = 2.0,
    max_seconds: float = 120.0,
) -> tuple[ServoSweep, ServoSweep]:
    """Close each finger in ``step``-tick increments until its current (counts, signed by the
    closing direction) passes ``taut_current`` (→ open limit) and then ``stall_current``
    (→ closed limit, minus ``backoff`` ticks). ``closing``: +1 if a finger closes toward higher
    ticks. ``servos`` must have been opened with position limits wide enough to sweep.

    Every sweep is bounded by travel and time: :class:`CalibrationError` if a threshold is not
    reached within ``max_travel`` ticks, the position register range or ``max_seconds`` per
    finger; the hand is released either way. ``step`` must be in [1, ``max_travel``] ticks.
    """
    closing = tuple(int(c) for c in closing)
    if len(closing) != 2 or any(c not in (1, -1) for c in closing):
        raise ValueError(f"closing must be two of +1/-1 (left, right), got {closing!r}")
    if not 0 < taut_current < stall_current:
        raise ValueError("need 0 < taut_current < stall_current (counts)")
    if not (isinstance(max_travel, int | np.integer) and max_travel >= 1):
        raise ValueError(f"max_travel must be a positive number of ticks, got {max_travel!r}")
    if not (isinstance(step, int | np.integer) and 1 <= step <= max_travel):
        raise ValueError(f"step must be an integer in [1, {max_travel}] ticks (the closing "
                         f"direction is set by `closing`), got {step!r}")
    if not max_seconds > 0:
        raise ValueError(f"max_seconds must be > 0 s, got {max_seconds!r}")
    sweeps = []
    try:
        for k in range(2):
            sweeps.append(_sweep_one(servos, k, closing[k], step, taut_current, stall_current,
                                     backoff, max_travel, settle_timeout, max_seconds))
    finally:
        servos.release()
    return sweeps[0], sweeps[1]


def _sweep_one(servos: T42Servos, k: int, closing: int, step: int, taut: int, stall: int,
               backoff: int, max_travel: int, settle_timeout: float,
               max_seconds: float) -> ServoSweep:
    deadline = time.monotonic() + max_seconds
    state = servos.read_state()
    goal = state.position.copy()
    start = int(goal[k])
    positions: list[int] = []
    currents: list[int] = []
    open_at: int | None = None
    while abs(int(goal[k]) - start) <= max_travel:
        if time.monotonic() > deadline:
            raise CalibrationError(f"servo {servos.ids[k]}: no stall within {max_seconds:g} s "
                                   f"({abs(int(goal[k]) - start)} ticks of travel); check the "
                                   "servo and the tendon")
        goal[k] += closing * step
        if not 0 <= goal[k] < ct.TICKS_PER_REV:
            break
        servos.command_raw(goal)
        state = _wait_still(servos, settle_timeout)
        pos, cur = int(state.position[k]), int(state.current[k]) * closing
        positions.append(pos)
        currents.append(cur)
        if open_at is None and cur >= taut:
            open_at = pos
        if cur >= stall:
            if open_at is None:
                raise CalibrationError(f"servo {servos.ids[k]}: stalled before the tendon read "
                                       "taut; lower taut_current or check the tendon")
            closed = pos - closing * backoff
            taut_at = _taut_intercept(np.array(positions), np.array(currents), taut, stall,
                                      fallback=open_at)
            try:
                limits = ServoLimits(open=taut_at, closed=closed)
            except ValueError as exc:
                raise CalibrationError(f"servo {servos.ids[k]}: {exc}") from exc
            # Back off before the next servo so this finger does not stay in stall.
            goal[k] = taut_at
            servos.command_raw(goal)
            return ServoSweep(np.array(positions), np.array(currents), limits)
    raise CalibrationError(
        f"servo {servos.ids[k]}: current never reached {stall} counts within "
        f"{abs(int(goal[k]) - start)} ticks of travel (closing direction {closing:+d}); "
        "check the closing direction and the tendon"
    )


def _taut_intercept(positions: NDArray[np.int64], currents: NDArray[np.int64], taut: int,
                    stall: int, *, fallback: int) -> int:
    """Where the tendon becomes taut, ticks: the zero crossing of a straight line fitted to
    current vs position over the spring region (taut ≤ current < ½ stall), which removes the
    lag of a pure threshold (the threshold is met only some way past the taut point)."""
    spring = (currents >= taut) & (currents < stall // 2)
    if spring.sum() < 3:
        return int(fallback)
    slope, intercept = np.polyfit(positions[spring].astype(float), currents[spring], 1)
    if slope == 0:
        return int(fallback)
    p0 = -intercept / slope
    # Only trust the line between the start of the sweep and the threshold crossing.
    lo, hi = sorted((int(positions[0]), int(fallback)))
    return int(np.clip(np.rint(p0), lo, hi))


def _wait_still(servos: T42Servos, timeout: float, tol: int = 2):
    """Poll until both servos stop moving (position unchanged within ``tol`` ticks)."""
    t0 = time.monotonic()
    last = servos.read_state()
    while True:
        state = servos.read_state()
        if (not state.moving.any() and np.all(np.abs(state.position - last.position) <= tol)) or (
            time.monotonic() - t0 > timeout
        ):
            return state
        last = state


def check_layout(tracker: ArucoTracker, frame: NDArray[np.uint8]) -> dict[str, object]:
    """Check one frame against the layout: every base marker seen, homography residual small.

    Returns a report (markers seen / missing, residual px); raises :class:`CalibrationError`
    if base markers are missing or the fit is poor.
    """
    markers = tracker.detect_markers(frame)
    base = sorted(tracker.layout.base)
    seen = [i for i in base if i in markers]
    missing = [i for i in base if i not in markers]
    result = tracker.locate(frame)
    report = {
        "base_seen": seen,
        "base_missing": missing,
        "object_seen": tracker.layout.object_id in markers,
        "reprojection_px": result.reprojection_px,
        "other_ids": sorted(set(markers) - set(base) - {tracker.layout.object_id}),
    }
    if missing:
        raise CalibrationError(f"base markers {missing} of the layout are not visible "
                               f"(seen: {seen}); check lighting, focus and the layout ids")
    if result.quality == "bad_fit" or not np.isfinite(result.reprojection_px):
        raise CalibrationError(
            f"base markers do not fit the layout (residual {result.reprojection_px:.2f} px); "
            "check the marker positions and sizes in the layout"
        )
    return report
