"""The Dynamixel driver (real dynamixel_sdk) against the Protocol 2.0 emulator on a pty."""

from __future__ import annotations

import os

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from hardware import control_table as ct
from hardware.emulator import DynamixelEmulator, ServoPlant
from hardware.servos import (
    CommError,
    PortError,
    ServoFault,
    ServoLimits,
    ServoModelError,
    T42Servos,
)

LATENCY_MS = 60.0  # generous reply timeout: a loaded 2-core machine must not look like a fault
LIMITS = (ServoLimits(300, 3260), ServoLimits(3800, 840))
PLANTS = {1: ServoPlant(taut=300, hard_stop=3300, closing=+1),
          2: ServoPlant(taut=3800, hard_stop=800, closing=-1)}


@pytest.fixture
def emulator():
    emu = DynamixelEmulator((1, 2), plants=PLANTS, time_scale=50.0)
    yield emu
    emu.close()


@pytest.fixture
def servos(emulator):
    s = T42Servos(emulator.port_name, limits=LIMITS, latency_ms=LATENCY_MS)
    yield s
    s.close()


def settle(servos: T42Servos, polls: int = 400):
    """Read until both servos stop (bounded by a poll count, not by time)."""
    state = servos.read_state()
    for _ in range(polls):
        nxt = servos.read_state()
        if not nxt.moving.any() and np.array_equal(nxt.position, state.position):
            return nxt
        state = nxt
    raise AssertionError(f"servos never settled: {servos.stats}")


# ---------------------------------------------------------------------------- protocol facts
def test_crc_matches_the_sdk_on_random_packets():
    sdk = PacketHandler(2.0)
    rng = np.random.default_rng(3)
    for _ in range(200):
        data = rng.integers(0, 256, size=int(rng.integers(1, 64))).tolist()
        assert ct.crc16(bytes(data)) == sdk.updateCRC(0, data, len(data))


def test_byte_stuffing_round_trip_and_header_never_appears():
    payload = bytes([0x03, 0xFF, 0xFF, 0xFD, 0x10, 0xFF, 0xFF, 0xFD, 0xFD])
    stuffed = ct.stuff(payload)
    assert ct.unstuff(stuffed) == payload
    assert b"\xff\xff\xfd\xfd" in stuffed and len(stuffed) == len(payload) + 2


def test_signed_register_encoding():
    assert ct.to_signed(ct.to_unsigned(-5, 2), 2) == -5
    assert ct.to_signed(0xFFFF, 2) == -1
    assert ct.to_signed(0x7FFF, 2) == 32767
    assert ct.to_signed(ct.to_unsigned(-123456, 4), 4) == -123456


# ---------------------------------------------------------------------------- round trips
def test_ping_and_model_numbers(servos):
    assert servos.ping() == {1: 1020, 2: 1020}


def test_goal_reaches_present_position_through_sync_write_and_read(servos, emulator):
    goals = servos.command([0.5, 0.25])
    np.testing.assert_array_equal(goals, [LIMITS[0].to_ticks(0.5), LIMITS[1].to_ticks(0.25)])
    # The emulator's control table holds exactly what the sync write sent (a sync write has
    # no reply: the read's round trip guarantees the emulator has processed it).
    servos.read_state()
    assert emulator.register(1, ct.GOAL_POSITION) == goals[0]
    assert emulator.register(2, ct.GOAL_POSITION) == goals[1]
    state = settle(servos)
    np.testing.assert_array_equal(state.position, goals, err_msg=str(servos.stats))
    np.testing.assert_allclose(servos.actuation(state.position), [0.5, 0.25], atol=1e-3)


def test_current_sign_follows_the_closing_direction(servos):
    servos.command([1.0, 1.0])
    state = settle(servos)
    # Left closes toward +ticks (positive load current), right toward −ticks (negative).
    assert state.current[0] > 0 > state.current[1]
    assert abs(state.current[0]) == abs(state.current[1])  # mirrored, identical fingers
    assert state.current_amps[0] == pytest.approx(state.current[0] * ct.CURRENT_UNIT_A)


def test_commands_are_clamped_to_the_calibrated_limits(servos):
    goals = servos.command([1.7, -0.4])
    np.testing.assert_array_equal(goals, [3260, 3800])
    servos.command_ticks([5000, 0])
    np.testing.assert_array_equal(servos.goal, [3260, 840])
    with pytest.raises(ValueError, match="two finite numbers"):
        servos.command([np.nan, 0.2])


def test_configuration_written_at_open(servos, emulator):
    for dxl_id, lim in zip((1, 2), LIMITS, strict=True):
        assert emulator.register(dxl_id, ct.OPERATING_MODE) == ct.OPERATING_MODE_POSITION
        assert emulator.register(dxl_id, ct.CURRENT_LIMIT) == 350
        assert emulator.register(dxl_id, ct.MIN_POSITION_LIMIT) == min(lim.open, lim.closed)
        assert emulator.register(dxl_id, ct.MAX_POSITION_LIMIT) == max(lim.open, lim.closed)
        assert emulator.register(dxl_id, ct.TORQUE_ENABLE) == 1


def test_torque_off_on_close_and_context_manager(emulator):
    with T42Servos(emulator.port_name, limits=LIMITS, latency_ms=LATENCY_MS) as s:
        assert emulator.register(1, ct.TORQUE_ENABLE) == 1
        assert s.is_open
    assert not s.is_open
    assert emulator.register(1, ct.TORQUE_ENABLE) == 0
    assert emulator.register(2, ct.TORQUE_ENABLE) == 0
    s.close()  # idempotent


def test_emulator_rejects_eeprom_writes_with_torque_on_and_goals_beyond_limits(emulator):
    port = PortHandler(emulator.port_name)
    assert port.openPort()
    ph = PacketHandler(2.0)
    try:
        assert ph.write1ByteTxRx(port, 1, ct.TORQUE_ENABLE.address, 1) == (COMM_SUCCESS, 0)
        result, error = ph.write1ByteTxRx(port, 1, ct.OPERATING_MODE.address, 1)
        assert result == COMM_SUCCESS and error == ct.ERR_ACCESS
        result, error = ph.write4ByteTxRx(port, 1, ct.GOAL_POSITION.address, 5000)
        assert result == COMM_SUCCESS and error == ct.ERR_DATA_LIMIT
        assert emulator.register(1, ct.OPERATING_MODE) == ct.OPERATING_MODE_POSITION
    finally:
        port.closePort()


# ---------------------------------------------------------------------------- error paths
def test_missing_port_names_the_port(tmp_path):
    with pytest.raises(PortError, match="does not exist"):
        T42Servos(str(tmp_path / "ttyUSB9"))


def test_busy_port_is_refused_and_the_first_driver_keeps_working(servos, emulator):
    with pytest.raises(PortError, match="busy"):
        T42Servos(emulator.port_name, limits=LIMITS, latency_ms=LATENCY_MS)
    assert servos.ping() == {1: 1020, 2: 1020}


def test_unsupported_baudrate_and_bad_ids_are_value_errors():
    with pytest.raises(ValueError, match="baudrate 12345"):
        T42Servos("/dev/null", baudrate=12345, connect=False)
    with pytest.raises(ValueError, match="two distinct"):
        T42Servos("/dev/null", ids=(1, 1), connect=False)


def test_no_reply_from_an_id_raises_after_bounded_retries(emulator):
    emulator.faults.silent_ids = {2}
    with pytest.raises(CommError, match=r"ping of servo 2 failed after 3 attempts.*timeout"):
        T42Servos(emulator.port_name, limits=LIMITS, retries=2, latency_ms=LATENCY_MS)
    # The failed open released what it had touched and freed the port for the next try.
    emulator.faults.silent_ids = set()
    with T42Servos(emulator.port_name, limits=LIMITS, latency_ms=LATENCY_MS) as s:
        assert s.ping() == {1: 1020, 2: 1020}


def test_wrong_model_number_is_named(emulator):
    with pytest.raises(ServoModelError, match=r"model 1020 .*XM430-W350.*expected 30"):
        T42Servos(emulator.port_name, model_number=30, latency_ms=LATENCY_MS)


def test_dropped_replies_are_retried_and_counted(servos, emulator):
    emulator.faults.only_ids = {1}  # one lost reply = one failed sync read
    emulator.faults.drop = 2
    state = servos.read_state()
    assert state.position.shape == (2,)
    assert servos.stats.retries == 2 and servos.stats.timeouts == 2
    assert emulator.stats.dropped == 2


def test_corrupted_replies_are_retried_and_counted(servos, emulator):
    emulator.faults.corrupt = 1
    assert servos.ping() == {1: 1020, 2: 1020}
    assert servos.stats.corrupt == 1 and servos.stats.retries == 1
    assert emulator.stats.corrupted == 1


def test_corrupt_instruction_packet_gets_a_crc_error_and_is_retried(servos, emulator):
    # A raw packet with a broken CRC: the servo answers with the CRC error number.
    port = servos._port
    packet = bytearray(ct.build_packet(1, ct.INST_PING))
    packet[-1] ^= 0xFF
    port.clearPort()
    port.writePort(bytes(packet))
    port.setPacketTimeout(11)
    rx, result = PacketHandler(2.0).rxPacket(port, False)
    assert result == COMM_SUCCESS and rx[8] == ct.ERR_CRC
    assert emulator.stats.bad_crc == 1


def test_persistent_timeouts_raise_comm_error(servos, emulator):
    emulator.faults.drop = 100
    with pytest.raises(CommError, match="failed after 4 attempts"):
        servos.read_state()
    assert servos.stats.failures == 1 and servos.stats.timeouts == 4
    servos.retries = 0
    # Releasing on a dead bus does not raise: it reports what it could not do.
    problems = servos.release()
    assert len(problems) == 2 and all("register 64" in p for p in problems)
    emulator.faults.drop = 0


def test_hardware_error_releases_the_hand_and_raises(servos, emulator):
    servos.command([0.6, 0.6])
    emulator.set_hardware_error(2, ct.HW_OVERLOAD | ct.HW_OVERHEATING)
    with pytest.raises(ServoFault, match="servo 2: overheating, overload; torque released"):
        servos.read_state()
    assert emulator.register(1, ct.TORQUE_ENABLE) == 0
    assert emulator.register(2, ct.TORQUE_ENABLE) == 0
    assert not servos.torque_enabled and servos.stats.hardware_faults == 1


def test_reboot_clears_a_latched_error_and_the_hand_can_take_hold_again(servos, emulator):
    emulator.set_hardware_error(1, ct.HW_OVERLOAD)
    with pytest.raises(ServoFault):
        servos.read_state()
    with pytest.raises(ServoFault):
        servos.enable()  # a servo in error refuses torque until rebooted
    servos.reboot()
    assert emulator.register(1, ct.HARDWARE_ERROR_STATUS) == 0
    servos.enable()
    assert [emulator.register(i, ct.TORQUE_ENABLE) for i in (1, 2)] == [1, 1]
    servos.command([0.3, 0.3])
    np.testing.assert_array_equal(settle(servos).position, servos.goal)


def test_limits_mapping_follows_openhand_and_mirrors():
    lim = ServoLimits.openhand_default()
    assert (lim.open, lim.closed) == (205, 205 + 3072)  # min 0.05, span 0.75 of 4096 ticks
    mirrored = ServoLimits(3800, 840)
    a = np.linspace(0.0, 1.0, 11)
    for limits in (lim, mirrored):
        np.testing.assert_allclose(limits.to_actuation(limits.to_ticks(a)), a, atol=1e-3)
    assert mirrored.to_ticks(1.0) == 840 and mirrored.to_ticks(0.0) == 3800
    with pytest.raises(ValueError, match="too small"):
        ServoLimits(1000, 1005)
    with pytest.raises(ValueError, match="closed must be in"):
        ServoLimits(100, 5000)


def test_alert_bit_on_a_write_reply_is_a_fault(servos, emulator):
    emulator.set_hardware_error(1, ct.HW_INPUT_VOLTAGE)
    with pytest.raises(ServoFault, match="servo 1: input voltage"):
        servos.enable()
    assert emulator.register(2, ct.TORQUE_ENABLE) == 0


def test_emulator_closes_its_pty_and_thread():
    emu = DynamixelEmulator((1,))
    name = emu.port_name
    assert os.path.exists(name)
    emu.close()
    assert not emu._thread.is_alive()
    with pytest.raises(OSError):
        os.fstat(emu._master)
    emu.close()  # idempotent
