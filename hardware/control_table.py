"""Dynamixel Protocol 2.0 facts shared by the driver and the emulator.

Control-table addresses and sizes are the X-series (XM430-W350) ones from the ROBOTIS e-Manual;
MX-28 with Protocol 2.0 firmware uses the same layout. Packet constants and the CRC-16
(polynomial 0x8005, initial value 0, no reflection) are the published Protocol 2.0 format.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    """One control-table item: address, size in bytes, signedness, EEPROM (torque-off only)."""

    address: int
    size: int
    signed: bool = False
    eeprom: bool = False


MODEL_NUMBER = Field(0, 2, eeprom=True)
FIRMWARE_VERSION = Field(6, 1, eeprom=True)
ID = Field(7, 1, eeprom=True)
BAUD_RATE = Field(8, 1, eeprom=True)
RETURN_DELAY_TIME = Field(9, 1, eeprom=True)
DRIVE_MODE = Field(10, 1, eeprom=True)
OPERATING_MODE = Field(11, 1, eeprom=True)
CURRENT_LIMIT = Field(38, 2, eeprom=True)
MAX_POSITION_LIMIT = Field(48, 4, eeprom=True)
MIN_POSITION_LIMIT = Field(52, 4, eeprom=True)
TORQUE_ENABLE = Field(64, 1)
LED = Field(65, 1)
HARDWARE_ERROR_STATUS = Field(70, 1)
GOAL_CURRENT = Field(102, 2, signed=True)
PROFILE_VELOCITY = Field(112, 4)
GOAL_POSITION = Field(116, 4)
MOVING = Field(122, 1)
PRESENT_CURRENT = Field(126, 2, signed=True)
PRESENT_VELOCITY = Field(128, 4, signed=True)
PRESENT_POSITION = Field(132, 4, signed=True)
PRESENT_TEMPERATURE = Field(146, 1)

TABLE_SIZE = 147
"""Bytes of control table the emulator keeps (0 … Present Temperature)."""

# Sync read block used by the driver: Moving (122) … Present Position (132..135) in one packet.
STATE_BLOCK_START = MOVING.address
STATE_BLOCK_SIZE = PRESENT_POSITION.address + PRESENT_POSITION.size - MOVING.address

OPERATING_MODE_POSITION = 3
"""Position control mode (0 … 4095 within the position limits)."""

MODEL_NAMES: dict[int, str] = {
    1020: "XM430-W350",
    1030: "XM430-W210",
    30: "MX-28 (Protocol 2.0)",
}
"""Model numbers (register 0) of servos published T42 setups use, from the e-Manual."""

TICKS_PER_REV = 4096
"""Encoder resolution of the X series and MX-28, ticks per revolution (0.088°/tick)."""

CURRENT_UNIT_A = 0.00269
"""Present Current / Current Limit unit of the XM430-W350, A per count (e-Manual: 2.69 mA)."""

XM430_NO_LOAD_SPEED = 46.0 / 60.0 * TICKS_PER_REV
"""XM430-W350 no-load speed at 12 V, ticks/s (e-Manual: 46 rpm)."""

XM430_CURRENT_LIMIT_DEFAULT = 1193
"""Factory Current Limit of the XM430-W350, counts (3.2 A)."""

# Hardware Error Status bits (register 70).
HW_INPUT_VOLTAGE = 0x01
HW_OVERHEATING = 0x04
HW_MOTOR_ENCODER = 0x08
HW_ELECTRICAL_SHOCK = 0x10
HW_OVERLOAD = 0x20

HW_ERROR_NAMES: dict[int, str] = {
    HW_INPUT_VOLTAGE: "input voltage",
    HW_OVERHEATING: "overheating",
    HW_MOTOR_ENCODER: "motor encoder",
    HW_ELECTRICAL_SHOCK: "electrical shock",
    HW_OVERLOAD: "overload",
}

# Protocol 2.0 packet format.
HEADER = bytes((0xFF, 0xFF, 0xFD, 0x00))
BROADCAST_ID = 0xFE
INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REBOOT = 0x08
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83

# Status packet error field (low 7 bits a number, bit 7 the hardware alert).
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERR_ALERT = 0x80


def hardware_error_text(bits: int) -> str:
    """Human-readable names of the set Hardware Error Status bits."""
    names = [name for bit, name in HW_ERROR_NAMES.items() if bits & bit]
    return ", ".join(names) if names else f"unknown bits 0x{bits:02x}"


def crc16(data: bytes | bytearray) -> int:
    """Protocol 2.0 CRC-16: polynomial 0x8005, initial value 0, MSB first, no final XOR."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Byte stuffing: insert 0xFD after every FF FF FD inside the instruction/parameters."""
    out = bytearray()
    for b in payload:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Undo :func:`stuff`: drop the 0xFD that follows FF FF FD."""
    out = bytearray()
    i = 0
    while i < len(payload):
        out.append(payload[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(payload) and (
            payload[i + 1] == 0xFD
        ):
            i += 1
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet (header, id, length, instruction, stuffed params, CRC)."""
    body = stuff(bytes((instruction,)) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes((dxl_id, length & 0xFF, length >> 8))
    crc = crc16(head + body)
    return head + body + bytes((crc & 0xFF, crc >> 8))


def to_unsigned(value: int, size: int) -> int:
    """Two's-complement encoding of ``value`` in ``size`` bytes."""
    return value & ((1 << (8 * size)) - 1)


def to_signed(value: int, size: int) -> int:
    """Decode a ``size``-byte two's-complement register value (the SDK returns it unsigned)."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value
