"""A Dynamixel Protocol 2.0 bus emulator on a pseudo-terminal.

The emulator owns the master side of a pty; the driver opens the slave path (``port_name``)
with the real ``dynamixel_sdk`` exactly as it would open ``/dev/ttyUSB0``. A thread parses
instruction packets (header, byte stuffing, CRC), answers ping / read / write / sync read /
sync write / reboot with status packets, and advances each servo's motion with a pluggable
:class:`ServoPlant` between packets. :class:`FaultInjector` drops or corrupts replies, silences
an id and raises Hardware Error Status bits, so every error path of the driver can be run.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from hardware import control_table as ct


@dataclass
class ServoPlant:
    """Motion of one emulated servo in position mode, with a tendon load.

    The shaft moves toward the goal at most ``max_speed`` ticks/s (XM430-W350 no-load speed)
    and stops at ``hard_stop`` (the fingers closed on themselves); current is the load torque
    expressed in counts: zero while the tendon is slack, a spring slope once it is taut (past
    ``taut``), and the position controller's stall current (capped by Current Limit) against
    the hard stop. ``closing`` = +1 if closing increases ticks, −1 if it decreases them.
    Numbers are *estimates* for an emulated T42 finger, not measurements.
    """

    taut: int = 300
    """Encoder position where the tendon becomes taut, ticks."""
    hard_stop: int = 3300
    """Encoder position where the closing finger stops, ticks."""
    closing: int = +1
    spring_slope: float = 0.05
    """Current per tick of closure past ``taut``, counts/tick (finger springs)."""
    stall_gain: float = 2.0
    """Current per tick of goal beyond the hard stop, counts/tick (P controller at stall)."""
    max_speed: float = ct.XM430_NO_LOAD_SPEED

    def step(self, present: float, goal: int, dt: float, current_limit: int) -> tuple[float, int]:
        """Advance ``dt`` s toward ``goal``; returns (new present position, present current)."""
        step = np.clip(goal - present, -self.max_speed * dt, self.max_speed * dt)
        new = present + float(step)
        # Closure coordinate: how far the finger is closed past the taut point, ticks.
        closure_stop = self.closing * (self.hard_stop - self.taut)
        closure = self.closing * (new - self.taut)
        if closure > closure_stop:
            new = float(self.hard_stop)
            closure = closure_stop
        load = self.spring_slope * max(closure, 0.0)
        goal_past_stop = self.closing * (goal - self.hard_stop)
        if closure >= closure_stop and goal_past_stop > 0:
            load += self.stall_gain * goal_past_stop
        current = round(min(load, current_limit))
        return new, self.closing * current


@dataclass
class FaultInjector:
    """Faults the emulator applies to the next replies (thread-safe counters)."""

    drop: int = 0
    """Number of upcoming status packets to swallow (the driver sees a timeout)."""
    corrupt: int = 0
    """Number of upcoming status packets to send with a broken CRC."""
    silent_ids: set[int] = field(default_factory=set)
    """Ids that never answer (as if unplugged)."""
    only_ids: set[int] | None = None
    """If set, apply ``drop``/``corrupt`` only to replies from these ids."""
    drop_probability: float = 0.0
    """Chance that any reply is swallowed (random line noise)."""
    corrupt_probability: float = 0.0
    """Chance that any reply has its CRC broken."""
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def take(self, dxl_id: int) -> str | None:
        """Which fault (``"drop"``, ``"corrupt"`` or None) applies to this reply."""
        if dxl_id in self.silent_ids:
            return "drop"
        if self.only_ids is not None and dxl_id not in self.only_ids:
            return None
        if self.drop > 0:
            self.drop -= 1
            return "drop"
        if self.corrupt > 0:
            self.corrupt -= 1
            return "corrupt"
        if self.drop_probability or self.corrupt_probability:
            u = self.rng.random()
            if u < self.drop_probability:
                return "drop"
            if u < self.drop_probability + self.corrupt_probability:
                return "corrupt"
        return None


@dataclass
class EmulatorStats:
    """What the emulator saw and did."""

    packets: int = 0
    bad_crc: int = 0
    replies: int = 0
    dropped: int = 0
    corrupted: int = 0
    goal_writes: int = 0
    listener_errors: int = 0


class _Servo:
    def __init__(self, dxl_id: int, model_number: int, plant: ServoPlant) -> None:
        self.table = bytearray(ct.TABLE_SIZE)
        self.plant = plant
        self.set(ct.MODEL_NUMBER, model_number)
        self.set(ct.FIRMWARE_VERSION, 46)
        self.set(ct.ID, dxl_id)
        self.set(ct.BAUD_RATE, 3)  # 1 Mbps
        self.set(ct.OPERATING_MODE, ct.OPERATING_MODE_POSITION)
        self.set(ct.CURRENT_LIMIT, ct.XM430_CURRENT_LIMIT_DEFAULT)
        self.set(ct.MAX_POSITION_LIMIT, ct.TICKS_PER_REV - 1)
        self.set(ct.MIN_POSITION_LIMIT, 0)
        self.set(ct.PRESENT_TEMPERATURE, 30)
        # Power-up: finger open, tendon just slack (50 ticks on the open side of taut).
        self.position = float(plant.taut - 50 * plant.closing)
        self.set(ct.PRESENT_POSITION, int(self.position))
        self.set(ct.GOAL_POSITION, int(self.position))

    @property
    def id(self) -> int:
        return self.get(ct.ID)

    def get(self, f: ct.Field) -> int:
        raw = int.from_bytes(self.table[f.address : f.address + f.size], "little")
        return ct.to_signed(raw, f.size) if f.signed else raw

    def set(self, f: ct.Field, value: int) -> None:
        self.table[f.address : f.address + f.size] = ct.to_unsigned(int(value), f.size).to_bytes(
            f.size, "little"
        )

    def advance(self, dt: float) -> None:
        if self.get(ct.TORQUE_ENABLE):
            goal = self.get(ct.GOAL_POSITION)
            limit = self.get(ct.CURRENT_LIMIT)
            new, current = self.plant.step(self.position, goal, dt, limit)
        else:
            # Torque off: the finger springs back-drive the shaft open until the tendon slackens.
            goal = self.plant.taut
            new, _ = self.plant.step(self.position, goal, dt, 0)
            current = 0
        velocity = (new - self.position) / dt if dt > 0 else 0.0
        self.position = new
        self.set(ct.PRESENT_POSITION, round(new))
        self.set(ct.PRESENT_CURRENT, current)
        # Present Velocity unit 0.229 rpm = 0.229/60·4096 ticks/s.
        self.set(ct.PRESENT_VELOCITY, round(velocity / (0.229 / 60.0 * ct.TICKS_PER_REV)))
        self.set(ct.MOVING, int(abs(self.get(ct.GOAL_POSITION) - new) > 1.0 and velocity != 0.0))

    def write(self, address: int, data: bytes) -> int:
        """Apply a write; returns the status error number (0 = ok)."""
        end = address + len(data)
        if address < 0 or end > ct.TABLE_SIZE or not data:
            return ct.ERR_ACCESS
        read_only = (ct.MODEL_NUMBER, ct.FIRMWARE_VERSION, ct.HARDWARE_ERROR_STATUS,
                     ct.MOVING, ct.PRESENT_CURRENT, ct.PRESENT_VELOCITY, ct.PRESENT_POSITION,
                     ct.PRESENT_TEMPERATURE)
        for f in read_only:
            if address < f.address + f.size and end > f.address:
                return ct.ERR_ACCESS
        torque = self.get(ct.TORQUE_ENABLE)
        if torque and address < ct.TORQUE_ENABLE.address:
            return ct.ERR_ACCESS  # EEPROM is locked while torque is on
        new = bytearray(self.table)
        new[address:end] = data
        staged = _Servo.__new__(_Servo)
        staged.table = new
        if address <= ct.TORQUE_ENABLE.address < end and staged.get(ct.TORQUE_ENABLE) == 1 and (
            self.get(ct.HARDWARE_ERROR_STATUS)
        ):
            return ct.ERR_RESULT_FAIL  # a servo in error keeps torque off until rebooted
        if address < ct.GOAL_POSITION.address + 4 and end > ct.GOAL_POSITION.address:
            goal = staged.get(ct.GOAL_POSITION)
            if not self.get(ct.MIN_POSITION_LIMIT) <= goal <= self.get(ct.MAX_POSITION_LIMIT):
                return ct.ERR_DATA_LIMIT
        self.table[:] = new
        return 0


class DynamixelEmulator:
    """Emulated Protocol 2.0 servos on a pseudo-terminal; use as a context manager.

    ``port_name`` is the path the driver opens. ``time_scale`` makes emulated time run faster
    than the wall clock (servo motion only), so long moves do not slow tests down.
    ``goal_listener`` is called (in the emulator thread) with ``{id: goal ticks}`` after every
    packet that changed goal positions — the hook the emulated hand's object physics uses.
    """

    def __init__(
        self,
        ids: Iterable[int] = (1, 2),
        *,
        model_number: int = 1020,
        plants: dict[int, ServoPlant] | None = None,
        time_scale: float = 1.0,
        goal_listener: Callable[[dict[int, int]], None] | None = None,
    ) -> None:
        ids = list(ids)
        if not ids or len(set(ids)) != len(ids) or not all(0 <= i < ct.BROADCAST_ID for i in ids):
            raise ValueError(f"ids must be distinct integers in [0, 253], got {ids}")
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        plants = plants or {}
        self.servos = {i: _Servo(i, model_number, plants.get(i, ServoPlant())) for i in ids}
        self.time_scale = float(time_scale)
        self.goal_listener = goal_listener
        self.faults = FaultInjector()
        self.stats = EmulatorStats()
        self.lock = threading.RLock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port_name = os.ttyname(self._slave)
        self.last_listener_error: Exception | None = None
        self._stop = threading.Event()
        self._buffer = bytearray()
        self._last = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="dxl-emulator", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop the thread and close both ends of the pty (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=10.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> DynamixelEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ test helpers
    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Raise Hardware Error Status bits on a servo; like a real one, it drops torque."""
        with self.lock:
            s = self.servos[dxl_id]
            s.set(ct.HARDWARE_ERROR_STATUS, bits)
            if bits:
                s.set(ct.TORQUE_ENABLE, 0)

    def register(self, dxl_id: int, f: ct.Field) -> int:
        """Current value of a register (thread-safe)."""
        with self.lock:
            return self.servos[dxl_id].get(f)

    def advance(self, seconds: float) -> None:
        """Advance every servo by ``seconds`` of emulated time (also done between packets)."""
        with self.lock:
            for s in self.servos.values():
                s.advance(seconds)

    # ------------------------------------------------------------------ the bus
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.02)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            with self.lock:
                for s in self.servos.values():
                    s.advance((now - self._last) * self.time_scale)
            self._last = now
            if not ready:
                continue
            try:
                chunk = os.read(self._master, 4096)
            except OSError:
                return
            self._buffer.extend(chunk)
            for dxl_id, inst, params in self._packets():
                self._handle(dxl_id, inst, params)

    def _packets(self) -> list[tuple[int, int, bytes]]:
        """Split complete packets off the input buffer (resynchronising on garbage)."""
        out = []
        buf = self._buffer
        while True:
            start = buf.find(ct.HEADER)
            if start < 0:
                del buf[: max(len(buf) - 3, 0)]
                return out
            del buf[:start]
            if len(buf) < 7:
                return out
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > 1024:
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            packet = bytes(buf[:total])
            del buf[:total]
            self.stats.packets += 1
            crc = packet[-2] | (packet[-1] << 8)
            if ct.crc16(packet[:-2]) != crc:
                self.stats.bad_crc += 1
                if packet[4] != ct.BROADCAST_ID and packet[4] in self.servos:
                    self._reply(packet[4], ct.ERR_CRC)
                continue
            body = ct.unstuff(packet[7:-2])
            out.append((packet[4], body[0], body[1:]))

    def _reply(self, dxl_id: int, error: int, data: bytes = b"") -> None:
        fault = self.faults.take(dxl_id)
        if fault == "drop":
            self.stats.dropped += 1
            return
        servo = self.servos[dxl_id]
        if servo.get(ct.HARDWARE_ERROR_STATUS):
            error |= ct.ERR_ALERT
        packet = bytearray(ct.build_packet(dxl_id, ct.INST_STATUS, bytes((error,)) + data))
        if fault == "corrupt":
            self.stats.corrupted += 1
            packet[-1] ^= 0x5A
        self.stats.replies += 1
        with contextlib.suppress(OSError):
            os.write(self._master, bytes(packet))

    def _handle(self, dxl_id: int, inst: int, params: bytes) -> None:
        with self.lock:
            goals_before = {i: s.get(ct.GOAL_POSITION) for i, s in self.servos.items()}
            wrote_goal = self._dispatch(dxl_id, inst, params)
            if wrote_goal:
                self.stats.goal_writes += 1
                for servo in self.servos.values():
                    # Like the firmware: Moving rises as soon as a new goal is accepted.
                    far = abs(servo.get(ct.GOAL_POSITION) - servo.position) > 1.0
                    servo.set(ct.MOVING, int(far and bool(servo.get(ct.TORQUE_ENABLE))))
                goals = {i: s.get(ct.GOAL_POSITION) for i, s in self.servos.items()}
                listener = self.goal_listener
            else:
                goals = goals_before
                listener = None
        if listener is not None:
            try:
                listener(goals)
            except Exception as exc:  # the bus must keep answering whatever the world does
                self.stats.listener_errors += 1
                self.last_listener_error = exc

    def _dispatch(self, dxl_id: int, inst: int, params: bytes) -> bool:
        """Execute one instruction; returns whether it wrote a goal position."""
        goal_span = (ct.GOAL_POSITION.address, ct.GOAL_POSITION.address + 4)
        if inst == ct.INST_SYNC_WRITE and dxl_id == ct.BROADCAST_ID and len(params) >= 4:
            address = params[0] | (params[1] << 8)
            size = params[2] | (params[3] << 8)
            data = params[4:]
            wrote = False
            for k in range(0, len(data) - size + 1, size + 1):
                target = data[k]
                if target in self.servos and self.servos[target].write(
                    address, data[k + 1 : k + 1 + size]
                ) == 0:
                    wrote |= address < goal_span[1] and address + size > goal_span[0]
            return wrote
        if inst == ct.INST_SYNC_READ and dxl_id == ct.BROADCAST_ID and len(params) >= 4:
            address = params[0] | (params[1] << 8)
            size = params[2] | (params[3] << 8)
            for target in params[4:]:  # devices answer in the order of the request
                if target in self.servos:
                    self._read_reply(target, address, size)
            return False
        if dxl_id not in self.servos:
            return False
        servo = self.servos[dxl_id]
        if inst == ct.INST_PING:
            model = servo.get(ct.MODEL_NUMBER)
            fw = servo.get(ct.FIRMWARE_VERSION)
            self._reply(dxl_id, 0, bytes((model & 0xFF, model >> 8, fw)))
        elif inst == ct.INST_READ:
            if len(params) != 4:
                self._reply(dxl_id, ct.ERR_DATA_LENGTH)
            else:
                self._read_reply(dxl_id, params[0] | (params[1] << 8),
                                 params[2] | (params[3] << 8))
        elif inst == ct.INST_WRITE:
            if len(params) < 3:
                self._reply(dxl_id, ct.ERR_DATA_LENGTH)
                return False
            address = params[0] | (params[1] << 8)
            err = servo.write(address, params[2:])
            self._reply(dxl_id, err)
            end = address + len(params) - 2
            return err == 0 and address < goal_span[1] and end > goal_span[0]
        elif inst == ct.INST_REBOOT:
            servo.set(ct.HARDWARE_ERROR_STATUS, 0)
            servo.set(ct.TORQUE_ENABLE, 0)
            self._reply(dxl_id, 0)
        else:
            self._reply(dxl_id, ct.ERR_INSTRUCTION)
        return False

    def _read_reply(self, dxl_id: int, address: int, size: int) -> None:
        if address + size > ct.TABLE_SIZE or size == 0:
            self._reply(dxl_id, ct.ERR_ACCESS)
            return
        self._reply(dxl_id, 0, bytes(self.servos[dxl_id].table[address : address + size]))
