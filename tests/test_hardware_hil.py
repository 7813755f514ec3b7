"""Hardware in the loop: policy → real SDK → emulated servos → energy flow → frames → ArUco."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.cli import main
from experiments.hil import greedy_policy, run_episode, run_hil
from hardware import control_table as ct
from hardware.calibration import Calibration
from hardware.emulated import EmulatedHand, emulated_calibration
from t42_env.testing import attractor, attractor_library


@pytest.fixture(scope="module")
def library():
    return attractor_library()


def nearest_attractor_policy(xy, goal):
    """Oracle for the attractor library: the map whose attractor is nearest to the goal."""
    return int(np.argmin(np.linalg.norm(attractor(np.arange(100)) - goal, axis=1)))


TASKS = [(attractor(22), attractor(77)), (attractor(70), attractor(5))]


def test_short_episode_reaches_its_goal_seeing_only_arucos(library):
    with EmulatedHand(library, seed=0) as hand:
        dyn = hand.dynamics()
        try:
            ep = run_episode(dyn, hand, greedy_policy(library), attractor(22), attractor(27),
                             goal_tolerance=0.003, max_steps=10)
        finally:
            dyn.close()
    assert ep.status == "success" and 1 <= ep.steps <= 10
    assert ep.final_error <= 0.004  # judged on the track (≤ 3 mm) + tracking error
    assert ep.tracking_errors.size == ep.steps + 1 and ep.tracking_errors.max() < 1e-3
    assert dyn.stats.frames >= ep.steps + 1 and dyn.stats.lost == 0


def test_hil_with_line_noise_retries_and_still_succeeds(library):
    report = run_hil(library, tasks=TASKS, policy=nearest_attractor_policy, seed=4,
                     drop_rate=0.03, corrupt_rate=0.02, max_steps=12)
    assert report["success_rate"] == 1.0 and report["sim_success_rate"] == 1.0
    bus = report["bus"]
    assert bus["retries"] > 0 and bus["failures"] == 0 and bus["hardware_faults"] == 0
    # Every injected fault on the wire was met by one retry on the driver's side.
    assert bus["timeouts"] + bus["corrupt"] == bus["retries"]
    assert bus["emulator_dropped"] + bus["emulator_corrupted"] > 0
    assert report["tracking_error_mm"] < 1.0
    json.dumps(report)  # JSON-ready


def test_fault_injection_ends_in_a_clean_release(library):
    report = run_hil(library, tasks=TASKS, policy=nearest_attractor_policy, seed=0,
                     fault_at=(0, 1), max_steps=12)
    assert report["statuses"][0] == "fault"
    assert "overload" in report["faults"][0] and "torque released" in report["faults"][0]
    # The servo in error stays down (as a real one until rebooted): the next episode cannot
    # take hold and reports the same fault instead of driving a half-dead hand.
    assert report["statuses"][1] == "fault" and "overload" in report["faults"][1]
    assert report["bus"]["hardware_faults"] == 2 and report["releases"] == 1


def test_lost_tracking_is_not_reported_as_a_drop(library):
    """The marker vanishes from the frames (the real tracker then finds no object): the
    watchdog lets go and the episode ends as "lost_tracking", not "dropped"."""
    with EmulatedHand(library, seed=0) as hand:
        dyn = hand.dynamics()

        def policy(xy, goal):
            hand.camera.object_marker = False  # from now on the frames show a bare disk
            return nearest_attractor_policy(xy, goal)

        try:
            ep = run_episode(dyn, hand, policy, attractor(22), attractor(77), max_steps=5)
        finally:
            dyn.close()
    assert ep.status == "lost_tracking" and ep.steps == 1
    assert hand.caged  # the object itself was never dropped
    assert dyn.stats.lost == dyn.max_lost_frames


def test_fault_leaves_torque_off_and_everything_closed(library):
    hand = EmulatedHand(library, seed=0)
    dyn = hand.dynamics()
    try:
        dyn.reset(attractor(22), np.random.default_rng(0))
        hand.emulator.set_hardware_error(1, ct.HW_OVERLOAD)
        ep = run_episode(dyn, hand, nearest_attractor_policy, attractor(22), attractor(77))
        assert ep.status == "fault" and "servo 1: overload" in ep.fault
        assert [hand.emulator.register(i, ct.TORQUE_ENABLE) for i in (1, 2)] == [0, 0]
    finally:
        dyn.close()
    assert not hand.emulator._thread.is_alive() and not dyn.servos.is_open


def test_cli_hil_json(capsys):
    code = main(["hil", "--emulated", "--synthetic", "--episodes", "2", "--policy", "greedy",
                 "--unrestricted",
                 "--max-steps", "15", "--drop-rate", "0.02", "--object", "circle", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["episodes"] == 2 and 0.0 <= report["success_rate"] <= 1.0
    assert report["object_mode"] == "circle" and report["frames_lost"] == 0
    assert report["tracking_error_mm"] < 1.0
    assert {"retries", "timeouts", "corrupt", "hardware_faults"} <= set(report["bus"])


def test_hil_draws_the_tasks_compare_draws(tmp_path, monkeypatch):
    """The episodes' tasks are the seeded world-reachable set of t42 compare (read back from
    its cache: the same file), or with ``unrestricted`` its unrestricted set."""
    import env_fixtures as fx

    from agents.evaluation import make_task_set
    from experiments.hil import hil_tasks
    from experiments.report import world_reachable_task_set
    from t42_env.testing import bowl_library

    monkeypatch.setenv("T42_CACHE_DIR", str(tmp_path))
    # The fixtures' bowl on a 4 mm grid: its servo MDP (4 mm nodes) builds in seconds.
    bowl = bowl_library(fx.bowl_centres(), xs=fx.XS[::4], ys=fx.YS[::4],
                        actuations=fx.actuation_pairs(), stiffness=fx.STIFFNESS,
                        cage=(tuple(fx.CENTRE), fx.CAGE_RADIUS), object_radius=fx.RADIUS)
    drawn = hil_tasks(bowl, 3, seed=4)
    assert len(list((tmp_path / "tasks").glob("world-reachable-*.json"))) == 1
    same = world_reachable_task_set(bowl, 3, seed=4)
    np.testing.assert_array_equal([s for s, _ in drawn], same.starts)
    np.testing.assert_array_equal([g for _, g in drawn], same.goals)
    free = hil_tasks(bowl, 3, seed=4, unrestricted=True)
    np.testing.assert_array_equal([g for _, g in free],
                                  make_task_set(bowl, 3, seed=4, reachable=False).goals)


def test_cli_hil_needs_emulated(capsys):
    assert main(["hil"]) == 2
    assert "--emulated" in capsys.readouterr().err


def test_cli_calibrate_emulated_saves_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "cal.json"
    assert main(["calibrate", "--emulated", "--synthetic", "-o", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["camera"]["base_missing"] == []
    cal = Calibration.load(out)
    for found, want in zip(cal.limits, emulated_calibration().limits, strict=True):
        assert abs(found.closed - want.closed) <= 32 and abs(found.open - want.open) <= 64


def test_cli_calibrate_missing_port_is_one_clean_error(tmp_path, capsys):
    code = main(["calibrate", "--port", str(tmp_path / "ttyUSB7"), "-o", str(tmp_path / "c")])
    assert code == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
    assert not (tmp_path / "c").exists()  # nothing half-written
