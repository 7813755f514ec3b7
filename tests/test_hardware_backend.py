"""HardwareDynamics, calibration and the gym backend on the emulated hand."""

from __future__ import annotations

import json
import os

import gymnasium as gym
import numpy as np
import pytest

import t42_env  # noqa: F401 - registers T42Caging-v0
from hardware import control_table as ct
from hardware.backend import CameraError, HardwareDynamics, open_camera
from hardware.calibration import (
    Calibration,
    CalibrationError,
    check_layout,
    find_servo_limits,
)
from hardware.emulated import EmulatedHand, emulated_calibration
from hardware.factory import make_hardware_dynamics
from hardware.servos import HardwareError, ServoFault, ServoLimits, T42Servos
from hardware.tracker import ArucoTracker, MarkerLayout
from t42_env.dynamics import Dynamics, EnergyFlowDynamics, FlowParams
from t42_env.testing import attractor, attractor_library


@pytest.fixture(scope="module")
def library():
    return attractor_library()


@pytest.fixture
def hand(library):
    h = EmulatedHand(library, seed=3)
    yield h
    h.close()


@pytest.fixture
def dynamics(hand):
    d = hand.dynamics()
    yield d
    d.close()


def torque(hand: EmulatedHand) -> list[int]:
    return [hand.emulator.register(i, ct.TORQUE_ENABLE) for i in hand.calibration.ids]


# ---------------------------------------------------------------------------- the backend
def test_satisfies_the_dynamics_protocol_and_tracks_the_true_object(dynamics, hand):
    assert isinstance(dynamics, Dynamics)
    start = attractor(44) + np.array([0.001, -0.001])
    obs = dynamics.reset(start, np.random.default_rng(0))
    assert obs.valid and obs.caged
    np.testing.assert_allclose(obs.position, start, atol=1e-3)
    assert torque(hand) == [1, 1]
    for action in (47,) * 5:
        obs = dynamics.apply(action)
        assert obs.valid and obs.caged
        # The tracker sees the world's true object to within a millimetre.
        assert np.linalg.norm(obs.position - hand.true_position) < 1e-3
    # Five periods of commanding map 47 carry the object to its attractor (the first two are
    # mostly the servos' ramp from the loosest caging pair, map 0's).
    np.testing.assert_allclose(hand.true_position, attractor(47), atol=2e-3)
    # The servos hold the goal of action 47 = actuation (0.5, 0.8).
    goals = [hand.emulator.register(i, ct.GOAL_POSITION) for i in hand.calibration.ids]
    want = [lim.to_ticks(a) for lim, a in zip(hand.calibration.limits, (0.5, 0.8), strict=True)]
    np.testing.assert_array_equal(goals, want)
    assert hand.actuation_action(dict(zip(hand.calibration.ids, goals, strict=True))) == 47
    again = dynamics.observe()
    assert np.linalg.norm(again.position - obs.position) < 1e-3


def test_every_action_round_trips_through_encoder_ticks(hand, library):
    cal = hand.calibration
    for action, pair in enumerate(library.actuations):
        goals = {i: int(lim.to_ticks(a)) for i, lim, a in zip(cal.ids, cal.limits, pair,
                                                                strict=True)}
        assert hand.actuation_action(goals) == action


def test_invalid_action_is_rejected(dynamics):
    dynamics.reset(attractor(44), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"integer in \[0, 100\)"):
        dynamics.apply(100)


def test_lost_tracking_releases_the_hand_and_ends_the_episode(dynamics, hand):
    dynamics.reset(attractor(44), np.random.default_rng(0))
    last = dynamics.apply(45).position
    hand.camera.source = lambda: (None, [])  # the object's marker disappears from view
    obs = dynamics.apply(45)
    assert not obs.valid and not obs.caged
    np.testing.assert_array_equal(obs.position, last)  # the last valid one, flagged invalid
    assert torque(hand) == [0, 0]
    assert dynamics.stats.lost == dynamics.max_lost_frames and dynamics.stats.releases == 1
    assert not dynamics.apply(50).caged  # stays dropped; nothing is commanded any more
    # The next reset takes hold again.
    hand.camera.source = hand._scene
    assert dynamics.reset(attractor(44), np.random.default_rng(1)).caged
    assert torque(hand) == [1, 1]


def test_dropped_object_is_reported():
    # Attractors spread beyond the cage: map 9 pulls the object out over the rim.
    wide = attractor_library(attractor_span=0.1)
    with EmulatedHand(wide, seed=2) as hand:
        dyn = hand.dynamics()
        try:
            obs = dyn.reset(np.array([0.0, 0.08]), np.random.default_rng(0))
            for _ in range(6):
                if not obs.caged:
                    break
                obs = dyn.apply(9)
            assert not hand.caged
            assert not obs.caged and torque(hand) == [0, 0]
            assert dyn.stats.releases == 1
        finally:
            dyn.close()


def test_servo_fault_mid_episode_releases_and_raises_then_closes_cleanly(library):
    hand = EmulatedHand(library, seed=1)
    dyn = hand.dynamics()
    try:
        dyn.reset(attractor(44), np.random.default_rng(0))
        hand.emulator.set_hardware_error(2, ct.HW_ELECTRICAL_SHOCK)
        with pytest.raises(ServoFault, match="servo 2: electrical shock"):
            dyn.apply(45)
        assert torque(hand) == [0, 0]
    finally:
        dyn.close()
    assert not hand.emulator._thread.is_alive()
    assert not dyn.servos.is_open
    with pytest.raises(HardwareError, match="closed"):
        dyn.observe()
    dyn.close()  # idempotent


def test_bus_failure_releases_and_raises(hand):
    dynamics = hand.dynamics(retries=1)
    try:
        dynamics.reset(attractor(44), np.random.default_rng(0))
        hand.emulator.faults.drop = 10**6
        with pytest.raises(HardwareError, match="failed after 2 attempts"):
            dynamics.apply(45)
        assert dynamics.stats.releases == 1
        hand.emulator.faults.drop = 0
        # Torque-off was attempted on the way out; with the bus back it is confirmed off.
        assert dynamics.servos.release() == []
        assert torque(hand) == [0, 0]
        assert not dynamics.apply(45).caged  # released: the episode is over
    finally:
        dynamics.close()


def test_gym_make_with_the_hardware_backend(library):
    env = gym.make("T42Caging-v0", library=library, backend="hardware", emulated=True)
    try:
        obs, info = env.reset(seed=0, options={"start": attractor(22), "goal": attractor(26)})
        assert info["valid"] and not info["dropped"]
        np.testing.assert_allclose(obs["observation"], attractor(22), atol=1e-3)
        for _ in range(4):
            obs, reward, terminated, _truncated, info = env.step(26)
            if terminated:
                break
        assert info["is_success"] and terminated
        expected = env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert reward == expected
    finally:
        env.close()


def test_the_envs_flow_settings_reach_the_emulated_hand(library):
    """gym.make's control period, process noise and ramp setting drive the emulated world: its
    object follows the energy flow of exactly those parameters."""
    settings = {"control_period": 0.1, "process_noise": 0.0, "actuation_ramp": False}
    env = gym.make("T42Caging-v0", library=library, backend="hardware", emulated=True,
                   **settings)
    try:
        dyn = env.unwrapped.dynamics
        hand = dyn.closers[0].__self__
        assert dyn.control_period == 0.1
        env.reset(seed=0, options={"start": attractor(22), "goal": attractor(26)})
        reference = EnergyFlowDynamics(library, FlowParams(**settings))
        reference.reset(attractor(22), np.random.default_rng(1))
        # From the start pair to map 26's is more than the servos' ramp covers in 0.1 s.
        target = library.actuations[26]
        assert np.abs(target - hand.plant.actuation).max() > library.hand.actuation_rate * 0.1
        for _ in range(3):
            env.step(26)
            reference.apply(26)
            np.testing.assert_array_equal(hand.plant.actuation, target)  # switched at once
            # No process noise: the very flow of these parameters, whatever the seeds.
            np.testing.assert_allclose(hand.true_position, reference.position, atol=1e-12)
        assert hand.steps == 3
    finally:
        env.close()


def test_flow_settings_a_hand_cannot_apply_are_refused(library, tmp_path):
    # The emulated hand is observed through its camera; the real one has its own physics. Both
    # refuse before a pseudo-terminal, a port or a camera is opened.
    with pytest.raises(ValueError, match=r"backend 'hardware' cannot apply "
                                         r"observation_noise=0\.002: .*synthetic camera"):
        gym.make("T42Caging-v0", library=library, backend="hardware", emulated=True,
                 observation_noise=0.002)
    with pytest.raises(ValueError, match=r"cannot apply process_noise=0\.2, "
                                         r"actuation_ramp=False: the real hand's physics"):
        gym.make("T42Caging-v0", library=library, backend="hardware",
                 port=str(tmp_path / "ttyUSB9"), process_noise=0.2, actuation_ramp=False)
    assert list(tmp_path.iterdir()) == []


def test_circle_tracking_backend_on_a_bare_cylinder(library):
    dyn = make_hardware_dynamics(library=library, emulated=True,
                                 object_mode="circle", seed=5)
    hand = dyn.closers[0].__self__
    try:
        assert not hand.camera.object_marker
        obs = dyn.reset(attractor(33), np.random.default_rng(0))
        for _ in range(5):  # two periods of the servos' ramp from map 0's pair, then settling
            obs = dyn.apply(36)
        assert obs.valid and np.linalg.norm(obs.position - hand.true_position) < 1e-3
        np.testing.assert_allclose(obs.position, attractor(36), atol=2e-3)
    finally:
        dyn.close()


def test_factory_errors_are_clear(library, tmp_path):
    with pytest.raises(ValueError, match="needs port="):
        make_hardware_dynamics(library=library)
    with pytest.raises(ValueError, match="do not pass port="):
        make_hardware_dynamics(library=library, emulated=True,
                               port="/dev/ttyUSB0")
    with pytest.raises(FileNotFoundError, match="t42 calibrate"):
        make_hardware_dynamics(library=library, port="/dev/null",
                               calibration=tmp_path / "none.json")
    with pytest.raises(CameraError, match="no such device"):
        open_camera(str(tmp_path / "video9"))
    with pytest.raises(CameraError, match="cannot be opened"):
        open_camera(97)


def test_discarded_frames_are_grabbed_before_each_observation(hand, library):
    dyn = hand.dynamics(discard_frames=2)
    try:
        dyn.reset(attractor(44), np.random.default_rng(0))
        before = hand.camera.frames
        assert dyn.apply(45).valid
        assert hand.camera.frames - before == 3 and dyn.stats.frames == 2
    finally:
        dyn.close()


def test_backend_validates_its_arguments(hand, library):
    servos = T42Servos(hand.port_name, limits=hand.calibration.limits, latency_ms=60.0)
    try:
        with pytest.raises(ValueError, match="control_period"):
            HardwareDynamics(servos, ArucoTracker(), hand.camera, library, control_period=0.0)
        with pytest.raises(ValueError, match="max_lost_frames"):
            HardwareDynamics(servos, ArucoTracker(), hand.camera, library, control_period=0.2,
                             max_lost_frames=0)
    finally:
        servos.close()


# ---------------------------------------------------------------------------- calibration
def test_servo_limit_search_recovers_the_emulated_rig(hand):
    truth = emulated_calibration().limits
    wide = (ServoLimits(0, 4095), ServoLimits(0, 4095))
    with T42Servos(hand.port_name, limits=wide, latency_ms=60.0) as servos:
        left, right = find_servo_limits(servos, closing=(1, -1), step=32)
        assert torque(hand) == [0, 0]  # the search lets go when it is done
    for found, want in ((left, truth[0]), (right, truth[1])):
        assert abs(found.limits.closed - want.closed) <= 32
        assert abs(found.limits.open - want.open) <= 64
        # Current grows monotonically with closure once the tendon is taut.
        c = found.currents[found.currents > 0]
        assert np.all(np.diff(c) >= -1)


def test_wrong_closing_direction_fails_cleanly(hand):
    wide = (ServoLimits(0, 4095), ServoLimits(0, 4095))
    with T42Servos(hand.port_name, limits=wide, latency_ms=60.0) as servos:
        with pytest.raises(CalibrationError, match="never reached"):
            find_servo_limits(servos, closing=(-1, -1), step=64)
        assert torque(hand) == [0, 0]


def test_servo_limit_search_validates_its_step_and_is_bounded_in_time(hand):
    wide = (ServoLimits(0, 4095), ServoLimits(0, 4095))
    with T42Servos(hand.port_name, limits=wide, latency_ms=60.0) as servos:
        # A zero step never ends, a negative one drives the finger the wrong way.
        for step in (0, -32, 5000):
            with pytest.raises(ValueError, match=r"step must be an integer in \[1, 4000\]"):
                find_servo_limits(servos, step=step)
        with pytest.raises(CalibrationError, match="no stall within 1e-09 s"):
            find_servo_limits(servos, step=32, max_seconds=1e-9)
        assert torque(hand) == [0, 0]  # released on the way out


def test_calibration_file_round_trip_and_errors(tmp_path):
    cal = Calibration(limits=(ServoLimits(310, 3250), ServoLimits(3790, 850)), ids=(3, 4),
                      camera_matrix=((600.0, 0.0, 320.0), (0.0, 600.0, 240.0), (0.0, 0.0, 1.0)),
                      dist_coeffs=(-0.1, 0.01, 0.0, 0.0, 0.0), notes="bench rig")
    path = cal.save(tmp_path / "cal.json")
    assert Calibration.load(path) == cal
    d = json.loads(path.read_text())
    d.pop("limits")
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="lacks field 'limits'"):
        Calibration.load(tmp_path / "bad.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        Calibration.load(tmp_path / "junk.json")
    d["version"] = 99
    (tmp_path / "old.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="version 99"):
        Calibration.load(tmp_path / "old.json")
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]


def test_backend_loads_a_saved_calibration(library, tmp_path):
    path = emulated_calibration().save(tmp_path / "cal.json")
    dyn = make_hardware_dynamics(library=library, emulated=True,
                                 calibration=path)
    try:
        assert dyn.servos.limits == emulated_calibration().limits
    finally:
        dyn.close()


def test_layout_check_reports_missing_markers(hand):
    _, frame = hand.camera.read()
    report = check_layout(ArucoTracker(), frame)
    assert report["base_missing"] == [] and report["reprojection_px"] < 1.0
    more = MarkerLayout(base={**MarkerLayout().base, 7: (0.0, -0.07)})
    with pytest.raises(CalibrationError, match=r"base markers \[7\]"):
        check_layout(ArucoTracker(more), frame)
