"""The T42's two tendon servos over the real ``dynamixel_sdk`` (Protocol 2.0).

:class:`T42Servos` opens the port, checks every id answers with the expected model number,
puts the servos in position mode with a current limit, and commands normalized actuations
``a ∈ [0, 1]`` (0 = open) through calibrated encoder limits, the openhand_node convention
``ticks = open + a · (closed − open)`` (the sign of the span carries the servo's direction).
Both goals go out in one ``GroupSyncWrite``; position, current (signed) and motion come back
in one ``GroupSyncRead``, Hardware Error Status in a second one. Failed transactions (timeout,
corrupt reply, CRC error reported by the servo) are retried a bounded number of times; a
hardware error releases the hand (torque off) and raises.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import serial
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from numpy.typing import ArrayLike, NDArray

from hardware import control_table as ct

SUPPORTED_BAUDRATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
"""Baud rates both the X series and the SDK's PortHandler accept, bit/s."""

USB_LATENCY_MS = 16.0
"""FTDI/U2D2 USB latency timer the SDK assumes, ms (its ``LATENCY_TIMER``)."""


class HardwareError(RuntimeError):
    """Base class of every hardware failure; the message says what to do."""


class PortError(HardwareError):
    """The serial port is missing, busy, not permitted or rejects the baud rate."""


class CommError(HardwareError):
    """A servo did not answer correctly after the allowed retries."""


class ServoModelError(HardwareError):
    """A servo answered with another model number than expected."""


class ServoFault(HardwareError):
    """A servo reported a hardware error (Hardware Error Status); the hand was released."""


@dataclass(frozen=True)
class ServoLimits:
    """Calibrated encoder positions of one finger's servo, ticks: tendon taut (a = 0), closed
    (a = 1). ``closed < open`` for a servo that closes toward lower ticks."""

    open: int
    closed: int

    def __post_init__(self) -> None:
        for name in ("open", "closed"):
            v = getattr(self, name)
            if not 0 <= v < ct.TICKS_PER_REV:
                raise ValueError(f"ServoLimits.{name} must be in [0, {ct.TICKS_PER_REV}), got {v}")
        if abs(self.closed - self.open) < 16:
            raise ValueError(f"ServoLimits span {self.closed - self.open} ticks is too small")

    @classmethod
    def openhand_default(cls) -> ServoLimits:
        """openhand_node Model_T42: min 0.05 and span 0.75 of one revolution (205 … 3277)."""
        lo = round(0.05 * ct.TICKS_PER_REV)
        return cls(open=lo, closed=lo + round(0.75 * ct.TICKS_PER_REV))

    def to_ticks(self, a: ArrayLike) -> NDArray[np.int64]:
        """Encoder goal(s) for normalized actuation ``a`` (clamped to [0, 1])."""
        a = np.clip(np.asarray(a, dtype=float), 0.0, 1.0)
        return np.rint(self.open + a * (self.closed - self.open)).astype(np.int64)

    def to_actuation(self, ticks: ArrayLike) -> NDArray[np.float64]:
        """Normalized actuation for encoder position(s) (not clamped)."""
        return (np.asarray(ticks, dtype=float) - self.open) / (self.closed - self.open)


@dataclass
class BusStats:
    """Counts of what happened on the bus since the port was opened."""

    transactions: int = 0
    retries: int = 0
    timeouts: int = 0
    corrupt: int = 0
    hardware_faults: int = 0
    failures: int = 0

    def as_dict(self) -> dict[str, int]:
        """Plain dict (for JSON)."""
        return dict(self.__dict__)


@dataclass(frozen=True)
class ServoState:
    """One synchronous read of both servos (left, right)."""

    position: NDArray[np.int64]
    """Present Position, ticks, shape (2,)."""
    current: NDArray[np.int64]
    """Present Current, signed counts (XM430: 2.69 mA each), shape (2,)."""
    velocity: NDArray[np.int64]
    """Present Velocity, signed counts (0.229 rpm each), shape (2,)."""
    moving: NDArray[np.bool_]
    """Moving flag, shape (2,)."""

    @property
    def current_amps(self) -> NDArray[np.float64]:
        """Present Current in A (XM430-W350 unit)."""
        return self.current * ct.CURRENT_UNIT_A


class _Port(PortHandler):
    """The SDK's PortHandler with the USB latency as a parameter instead of a constant.

    The SDK waits ``bytes · t_byte + 2 · LATENCY_TIMER + 2`` ms for a reply; a long latency
    keeps a loaded machine (or a slow USB hub) from turning scheduling delays into timeouts.
    """

    def __init__(self, port_name: str, latency_ms: float) -> None:
        super().__init__(port_name)
        self.latency_ms = float(latency_ms)

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0


def available_ports() -> list[str]:
    """Serial ports the OS lists (``/dev/ttyUSB0`` …), for error messages."""
    from serial.tools import list_ports

    return sorted(p.device for p in list_ports.comports())


class T42Servos:
    """Both finger servos of a T42 on one Protocol 2.0 bus; a context manager.

    ``ids`` = (left, right). ``limits`` = calibrated (left, right) :class:`ServoLimits`
    (default: openhand_node's). ``current_limit`` in counts (XM430-W350: 2.69 mA; default
    350 ≈ 0.94 A, *estimate* of openhand_node's 0.4 torque cap). ``retries`` bounds the repeats
    of a failed transaction; ``latency_ms`` is the USB latency the reply timeout allows for.
    ``connect=False`` skips the port and servo set-up (call :meth:`open`).
    """

    def __init__(
        self,
        port: str,
        *,
        ids: Sequence[int] = (1, 2),
        baudrate: int = 1_000_000,
        model_number: int = 1020,
        limits: Sequence[ServoLimits] | None = None,
        current_limit: int = 350,
        profile_velocity: int = 0,
        retries: int = 3,
        latency_ms: float = USB_LATENCY_MS,
        connect: bool = True,
    ) -> None:
        self.ids = tuple(int(i) for i in ids)
        if len(self.ids) != 2 or len(set(self.ids)) != 2:
            raise ValueError(f"ids must be two distinct servo ids (left, right), got {ids!r}")
        if not all(0 <= i <= 252 for i in self.ids):
            raise ValueError(f"servo ids must be in [0, 252], got {self.ids}")
        if baudrate not in SUPPORTED_BAUDRATES:
            raise ValueError(f"baudrate {baudrate} not supported; use one of {SUPPORTED_BAUDRATES}")
        if not 0 <= current_limit <= ct.XM430_CURRENT_LIMIT_DEFAULT:
            raise ValueError(
                f"current_limit must be in [0, {ct.XM430_CURRENT_LIMIT_DEFAULT}] counts, "
                f"got {current_limit}"
            )
        if retries < 0:
            raise ValueError(f"retries must be ≥ 0, got {retries}")
        self.port_name = port
        self.baudrate = baudrate
        self.model_number = model_number
        self.limits = tuple(limits) if limits is not None else (ServoLimits.openhand_default(),) * 2
        if len(self.limits) != 2:
            raise ValueError("limits must be a (left, right) pair of ServoLimits")
        self.current_limit = current_limit
        self.profile_velocity = profile_velocity
        self.retries = retries
        self.stats = BusStats()
        self.goal = np.zeros(2, dtype=np.int64)
        self._port = _Port(port, latency_ms)
        self._packet = PacketHandler(2.0)
        self._lock_fd: int | None = None
        self._torque = False
        if connect:
            self.open()

    # ------------------------------------------------------------------ lifecycle
    @property
    def is_open(self) -> bool:
        """Whether the port is open."""
        return bool(self._port.is_open)

    def open(self) -> None:
        """Open the port, check the servos, configure position mode and limits; torque on."""
        self._open_port()
        try:
            for dxl_id in self.ids:
                self._check_model(dxl_id)
            for dxl_id, lim in zip(self.ids, self.limits, strict=True):
                self._write(dxl_id, ct.TORQUE_ENABLE, 0)
                self._write(dxl_id, ct.OPERATING_MODE, ct.OPERATING_MODE_POSITION)
                self._write(dxl_id, ct.CURRENT_LIMIT, self.current_limit)
                # The firmware itself then refuses goals outside the calibrated range.
                self._write(dxl_id, ct.MIN_POSITION_LIMIT, min(lim.open, lim.closed))
                self._write(dxl_id, ct.MAX_POSITION_LIMIT, max(lim.open, lim.closed))
                self._write(dxl_id, ct.PROFILE_VELOCITY, self.profile_velocity)
            self._sync_write = GroupSyncWrite(self._port, self._packet,
                                              ct.GOAL_POSITION.address, ct.GOAL_POSITION.size)
            self._state_read = GroupSyncRead(self._port, self._packet,
                                             ct.STATE_BLOCK_START, ct.STATE_BLOCK_SIZE)
            self._error_read = GroupSyncRead(self._port, self._packet,
                                             ct.HARDWARE_ERROR_STATUS.address, 1)
            for dxl_id in self.ids:
                self._state_read.addParam(dxl_id)
                self._error_read.addParam(dxl_id)
            self.enable()
        except BaseException:
            self.close()
            raise

    def _open_port(self) -> None:
        name = self.port_name
        if not os.path.exists(name):
            ports = available_ports()
            raise PortError(
                f"serial port {name!r} does not exist; available ports: "
                f"{', '.join(ports) if ports else 'none (is the U2D2 plugged in?)'}"
            )
        try:
            ok = self._port.setBaudRate(self.baudrate)  # opens the port
        except serial.SerialException as exc:
            if (isinstance(exc.__context__, OSError) and exc.__context__.errno == errno.EACCES) or (
                "Permission denied" in str(exc)
            ):
                raise PortError(
                    f"no permission to open {name!r}; add your user to the 'dialout' group"
                ) from exc
            raise PortError(f"cannot open serial port {name!r}: {exc}") from exc
        if not ok:
            raise PortError(f"serial port {name!r} rejected baud rate {self.baudrate}")
        fd = self._port.ser.fileno()
        try:
            # Advisory exclusive lock: a second driver on the same port would garble packets.
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            self._port.closePort()
            raise PortError(
                f"serial port {name!r} is busy (another program holds it); close it first"
            ) from exc
        self._lock_fd = fd

    def close(self) -> None:
        """Torque off (best effort) and close the port. Idempotent; never raises."""
        if self._port.is_open:
            self.release()
            with contextlib.suppress(Exception):
                self._port.closePort()
        self._lock_fd = None

    def __enter__(self) -> T42Servos:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ torque
    def enable(self) -> None:
        """Torque on, holding the present position (goal := present first, so nothing jumps)."""
        for dxl_id in self.ids:
            present = ct.to_signed(self._read(dxl_id, ct.PRESENT_POSITION),
                                   ct.PRESENT_POSITION.size)
            lim = self.limits[self.ids.index(dxl_id)]
            hold = int(np.clip(present, min(lim.open, lim.closed), max(lim.open, lim.closed)))
            self._write(dxl_id, ct.GOAL_POSITION, hold)
            self.goal[self.ids.index(dxl_id)] = hold
            self._write(dxl_id, ct.TORQUE_ENABLE, 1)
        self._torque = True

    def release(self) -> list[str]:
        """Torque off on every servo, best effort (the springs open the fingers).

        Never raises: returns the problems met, so a fault path can still report them.
        """
        problems = []
        for dxl_id in self.ids:
            try:
                self._write(dxl_id, ct.TORQUE_ENABLE, 0, check_alert=False)
            except HardwareError as exc:
                problems.append(str(exc))
        self._torque = False
        return problems

    def reboot(self) -> None:
        """Reboot both servos (Protocol 2.0 Reboot): clears a latched hardware error once its
        cause is gone. Torque is off afterwards; call :meth:`enable` to take hold again."""
        for dxl_id in self.ids:
            self._retry(f"reboot of servo {dxl_id}",
                        lambda i=dxl_id: self._packet.reboot(self._port, i), dxl_id=dxl_id,
                        check_alert=False)
        self._torque = False

    @property
    def torque_enabled(self) -> bool:
        """Whether this driver last switched torque on (and not off since)."""
        return self._torque

    # ------------------------------------------------------------------ commands
    def command(self, actuation: ArrayLike) -> NDArray[np.int64]:
        """Sync-write the goal positions for actuation (a_left, a_right) ∈ [0, 1]²; clamps to
        the calibrated range. Returns the goals, ticks."""
        a = np.asarray(actuation, dtype=float)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(
                f"actuation must be two finite numbers (left, right), got {actuation!r}"
            )
        ticks = np.array([lim.to_ticks(v) for lim, v in zip(self.limits, a, strict=True)])
        self.command_ticks(ticks)
        return ticks

    def command_ticks(self, ticks: ArrayLike) -> None:
        """Sync-write raw goal positions (left, right), ticks, clamped to the calibrated range."""
        t = np.asarray(ticks, dtype=np.int64)
        for k, lim in enumerate(self.limits):
            t[k] = np.clip(t[k], min(lim.open, lim.closed), max(lim.open, lim.closed))
        self.command_raw(t)

    def command_raw(self, ticks: ArrayLike) -> None:
        """Sync-write goal positions without clamping to the calibration (calibration only;
        the servos' own position limits still apply)."""
        t = np.asarray(ticks, dtype=np.int64)
        self._sync_write.clearParam()
        for dxl_id, v in zip(self.ids, t, strict=True):
            self._sync_write.addParam(dxl_id, list(int(v).to_bytes(4, "little", signed=False)))
        self._retry("sync write of Goal Position", lambda: (self._sync_write.txPacket(), 0))
        self.goal = t.copy()

    def set_position_limits(self, low: int, high: int) -> None:
        """Write Min/Max Position Limit on both servos (torque briefly off), ticks."""
        was_on = self._torque
        self.release()
        for dxl_id in self.ids:
            self._write(dxl_id, ct.MIN_POSITION_LIMIT, int(low))
            self._write(dxl_id, ct.MAX_POSITION_LIMIT, int(high))
        if was_on:
            self.enable()

    def read_state(self) -> ServoState:
        """Sync-read Moving … Present Position of both servos and check Hardware Error Status.

        Raises :class:`ServoFault` (after releasing the hand) if a servo reports an error.
        """
        self._retry("sync read of Hardware Error Status",
                    lambda: (self._checked(self._error_read), 0))
        errors = {i: self._error_read.getData(i, ct.HARDWARE_ERROR_STATUS.address, 1)
                  for i in self.ids}
        if any(errors.values()):
            self._fault(errors)
        self._retry("sync read of servo state", lambda: (self._checked(self._state_read), 0))
        out = {name: [] for name in ("position", "current", "velocity", "moving")}
        for dxl_id in self.ids:
            for name, f in (("position", ct.PRESENT_POSITION), ("current", ct.PRESENT_CURRENT),
                            ("velocity", ct.PRESENT_VELOCITY), ("moving", ct.MOVING)):
                raw = self._state_read.getData(dxl_id, f.address, f.size)
                out[name].append(ct.to_signed(raw, f.size) if f.signed else raw)
        return ServoState(
            position=np.array(out["position"], dtype=np.int64),
            current=np.array(out["current"], dtype=np.int64),
            velocity=np.array(out["velocity"], dtype=np.int64),
            moving=np.array(out["moving"], dtype=bool),
        )

    def actuation(self, ticks: ArrayLike) -> NDArray[np.float64]:
        """Normalized actuation (left, right) for encoder positions (left, right)."""
        t = np.asarray(ticks, dtype=float)
        return np.array([lim.to_actuation(v) for lim, v in zip(self.limits, t, strict=True)])

    def ping(self) -> dict[int, int]:
        """Model number of every id (raises if one does not answer)."""
        return {i: self._check_model(i) for i in self.ids}

    # ------------------------------------------------------------------ transactions
    def _check_model(self, dxl_id: int) -> int:
        box: dict[str, int] = {}

        def ping() -> tuple[int, int]:
            model, result, error = self._packet.ping(self._port, dxl_id)
            box["model"] = model
            return result, error

        self._retry(f"ping of servo {dxl_id}", ping, dxl_id=dxl_id, check_alert=False)
        model = box["model"]
        if model != self.model_number:
            want = ct.MODEL_NAMES.get(self.model_number, "?")
            got = ct.MODEL_NAMES.get(model, "unknown model")
            raise ServoModelError(
                f"servo {dxl_id} on {self.port_name} is model {model} ({got}); expected "
                f"{self.model_number} ({want}) — pass model_number= for another servo"
            )
        return model

    def _write(self, dxl_id: int, f: ct.Field, value: int, *, check_alert: bool = True) -> None:
        raw = ct.to_unsigned(int(value), f.size)
        writer = {1: self._packet.write1ByteTxRx, 2: self._packet.write2ByteTxRx,
                  4: self._packet.write4ByteTxRx}[f.size]
        self._retry(f"write of register {f.address} on servo {dxl_id}",
                    lambda: writer(self._port, dxl_id, f.address, raw), dxl_id=dxl_id,
                    check_alert=check_alert)

    def _read(self, dxl_id: int, f: ct.Field) -> int:
        reader = {1: self._packet.read1ByteTxRx, 2: self._packet.read2ByteTxRx,
                  4: self._packet.read4ByteTxRx}[f.size]
        box: dict[str, int] = {}

        def read() -> tuple[int, int]:
            value, result, error = reader(self._port, dxl_id, f.address)
            box["value"] = value
            return result, error

        self._retry(f"read of register {f.address} on servo {dxl_id}", read, dxl_id=dxl_id)
        return box["value"]

    def _retry(
        self,
        what: str,
        transaction: Callable[[], tuple[int, int]],
        *,
        dxl_id: int | None = None,
        check_alert: bool = True,
    ) -> None:
        """Run ``transaction`` (→ (comm result, status error)) with bounded retries."""
        if not self._port.is_open:
            raise PortError(f"{what}: port {self.port_name!r} is not open")
        last = ""
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            self.stats.transactions += 1
            result, error = transaction()
            if result == COMM_SUCCESS and (error & 0x7F) != ct.ERR_CRC:
                if error & ct.ERR_ALERT and check_alert and dxl_id is not None:
                    status = self._read_error_status(dxl_id)
                    self._fault({dxl_id: status})
                if error & 0x7F:
                    self.stats.failures += 1
                    raise CommError(f"{what} rejected: {self._packet.getRxPacketError(error)}")
                return
            if result == COMM_RX_TIMEOUT:
                self.stats.timeouts += 1
                last = "no reply (timeout)"
            elif result == COMM_RX_CORRUPT or (error & 0x7F) == ct.ERR_CRC:
                self.stats.corrupt += 1
                last = "corrupt packet (CRC)"
            else:
                last = self._packet.getTxRxResult(result) or f"result {result}"
            # A reply that was only late would otherwise be read as the answer to the retry:
            # let the line go quiet, then drop whatever arrived.
            time.sleep(self._port.latency_ms / 1000.0)
            self._port.clearPort()
        self.stats.failures += 1
        who = f" — is servo {dxl_id} powered and set to {self.baudrate} bit/s?" if (
            dxl_id is not None
        ) else ""
        raise CommError(f"{what} failed after {self.retries + 1} attempts: {last}{who}")

    def _checked(self, group: GroupSyncRead) -> int:
        """Run a sync read; a reply of the wrong length (a stray packet) counts as corrupt."""
        result = group.txRxPacket()
        if result == COMM_SUCCESS and any(
            len(group.data_dict[i]) != group.data_length for i in self.ids
        ):
            return COMM_RX_CORRUPT
        return result

    def _read_error_status(self, dxl_id: int) -> int:
        value, result, _ = self._packet.read1ByteTxRx(self._port, dxl_id,
                                                      ct.HARDWARE_ERROR_STATUS.address)
        return value if result == COMM_SUCCESS else -1

    def _fault(self, errors: dict[int, int]) -> None:
        self.stats.hardware_faults += 1
        problems = self.release()
        parts = [f"servo {i}: " + (ct.hardware_error_text(b) if b >= 0 else "unreadable")
                 for i, b in errors.items() if b]
        extra = f" (release problems: {'; '.join(problems)})" if problems else ""
        raise ServoFault(
            "hardware error — " + "; ".join(parts) + f"; torque released{extra}. "
            "Power-cycle or reboot the servo after removing the cause."
        )

