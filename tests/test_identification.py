"""Identification and fidelity: synthetic ground truth, the real recordings, and the identified
defaults being what ``t42 identify`` finds."""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from recording_fixtures import synthetic_recording

from t42_env import HandParams
from t42_env.actuation_calibration import (
    CALIBRATION_ROWS,
    actuation_estimate,
    anchored_actuation,
    command_scale,
)
from t42_env.fidelity import (
    ACTION_LAG,
    MOTION_WINDOW,
    couple_forces_where_touching,
    couple_where_touching,
    motion_windows,
    score,
    usable,
)
from t42_env.finger_fields import FingerField
from t42_env.hand import LEFT, RIGHT
from t42_env.identification import fit_geometry, fit_transmission, full_range_travel, identify
from t42_env.recordings import (
    ACTUATION_PER_STEP,
    BACKDRIVE_PER_LOAD_COUNT,
    load_recordings,
    split_recordings,
)

DOCS = Path(__file__).resolve().parents[1] / "docs"




def test_transmission_fit_recovers_known_pulleys(rng):
    """travel·Δa = (r1·q1 + r2·q2)/r_s + c·load + offset: the regression recovers r1/r_s,
    r2/r_s and c from taut rows, ignoring slack ones, with one offset per recording."""
    hand = HandParams.t42()
    c1, c2, c_load = 0.72, 0.67, 8e-4
    recs = []
    for k in range(3):
        n = 400
        actions = np.column_stack([rng.choice([-1.0, 1.0], n), rng.choice([-1.0, 1.0], n)])
        change = np.zeros((n, 2))
        change[1:] = ACTUATION_PER_STEP * np.cumsum(actions[:-1], axis=0)
        q2 = rng.uniform(0.1, 1.2, (n, 2))
        loads = rng.uniform(40.0, 200.0, (n, 2))
        loads[:20] = 5.0  # slack rows: the tendon relation does not hold there
        theta = hand.actuator_travel * change + 0.3 * k
        q1 = (theta - c2 * q2 - c_load * loads) / c1
        q1[:20] += 0.5
        recs.append(synthetic_recording(f"r{k}", np.zeros((n, 2)),
                                        np.stack([q1[:, 0], q2[:, 0]], 1),
                                        np.stack([q1[:, 1], q2[:, 1]], 1), loads, actions))
    fit = fit_transmission(recs, hand)
    for side in ("left", "right"):
        assert fit[side]["proximal_pulley_over_spool"] == pytest.approx(c1, rel=1e-6)
        assert fit[side]["distal_pulley_over_spool"] == pytest.approx(c2, rel=1e-6)
        assert fit[side]["backdrive_rad_per_load_count"] == pytest.approx(c_load, rel=1e-5)
        assert fit[side]["residual_rms_rad"] < 1e-9
        assert fit[side]["n_rows"] == 3 * 380


def test_actuation_estimate_recovers_the_offset():
    """The absolute command is calibrated from the first taut rows by the tendon relation."""
    hand = HandParams.t42()
    n = 200
    actions = np.tile([[1.0, -1.0]], (n, 1))
    true_offset = np.array([0.21, 0.17])
    change = np.zeros((n, 2))
    change[1:] = ACTUATION_PER_STEP * np.cumsum(actions[:-1], axis=0)
    a = true_offset + change * command_scale(hand)  # the rig's units → the model's
    # Joint angles whose tendon take-up is travel·a less the rig's back-drive under the
    # recorded load (q2 fixed, q1 solved).
    loads = np.full((n, 2), 100.0)
    q2 = 0.3
    take_up = a * hand.actuator_travel - BACKDRIVE_PER_LOAD_COUNT * loads
    take_up = take_up * hand.spool_radius
    q1 = (take_up - hand.distal_pulley_radius * (q2 - hand.distal_tendon_zero)) / (
        hand.proximal_pulley_radius) + hand.proximal_tendon_zero
    rec = synthetic_recording("cal", np.zeros((n, 2)), np.stack([q1[:, 0], np.full(n, q2)], 1),
                     np.stack([q1[:, 1], np.full(n, q2)], 1), loads, actions)
    assert BACKDRIVE_PER_LOAD_COUNT * 100 > 0.01  # the correction matters
    est = actuation_estimate(hand, rec)
    np.testing.assert_allclose(est, a, atol=1e-12)


def test_motion_windows_hold_one_action_after_the_lag():
    n = 200
    actions = np.zeros((n, 2))
    actions[10:100] = [1.0, -1.0]
    actions[100:200] = [-1.0, 1.0]
    xy = np.column_stack([np.linspace(0, 0.02, n), np.full(n, 0.07)])
    rec = synthetic_recording("w", xy, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)),
                              actions)
    win = motion_windows(rec, np.zeros((n, 2)))
    assert win.i0.size > 0
    for s, act in zip(win.i0, win.action, strict=True):
        seg = actions[s - ACTION_LAG : s + MOTION_WINDOW]
        assert np.all(seg == act) and np.any(act != 0)
    np.testing.assert_allclose(win.displacement[:, 0],
                               xy[win.i0 + MOTION_WINDOW, 0] - xy[win.i0, 0])
    np.testing.assert_allclose(win.actuation_end - win.actuation_start,
                               MOTION_WINDOW * ACTUATION_PER_STEP * win.action)
    idle = synthetic_recording("idle", xy, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)),
                      np.zeros((n, 2)))
    none = motion_windows(idle, np.zeros((n, 2)))
    assert none.i0.size == 0 and none.displacement.shape == none.actuation_end.shape == (0, 2)


def test_model_made_recording_scores_perfectly():
    """A recording made by the model itself — fingers at its equilibrium for the recorded object
    positions and commands, loads the torque its compliant servos hold — calibrates to the true
    actuation, is caged where the model cages it, and has its finger angles predicted to within
    interpolation error."""
    hand = HandParams.t42()
    ff = FingerField.build(hand, 0.0175, grid_spacing=0.002)
    n = 120
    t = np.linspace(0.0, 1.0, n)
    xy = np.column_stack([0.01 * np.sin(2 * np.pi * t), 0.07 + 0.005 * t])
    actions = np.tile([[1.0, -1.0]], (n, 1))
    change = np.zeros((n, 2))
    change[1:] = ACTUATION_PER_STEP * np.cumsum(actions[:-1], axis=0)
    a = np.array([0.34, 0.34]) + change * command_scale(hand)
    q = [ff.finger_configuration(side, xy, a[:, k]) for k, side in enumerate((LEFT, RIGHT))]
    assert all(np.all(np.isfinite(qk)) for qk in q)
    backdrive = np.column_stack([a[:, k] * hand.actuator_travel - hand.tendon_angle(*q[k].T)
                                 for k in range(2)])
    torque = hand.servo_stiffness * np.maximum(backdrive, 0.0)
    assert np.all(torque < hand.actuator_torque) and np.all(backdrive > 0.005)  # pressing
    # The loads such a rig reads: its back-drive per count turns them back into the back-drive.
    rec = synthetic_recording("model", xy, q[0], q[1], backdrive / BACKDRIVE_PER_LOAD_COUNT,
                              actions)
    np.testing.assert_allclose(actuation_estimate(hand, rec), a, atol=2e-3)
    s = score(hand, [rec], fields={0.0175: ff})
    assert s.caged_share == pytest.approx(float(ff.is_caged(xy, a).mean()))
    assert s.caged_share > 0.9
    assert s.finger_angle_median_all_deg < 0.5
    assert n > CALIBRATION_ROWS


# ---------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def real_split():
    train, held = split_recordings(load_recordings())
    return usable(train), usable(held)


@pytest.fixture(scope="module")
def held_out_field() -> Callable[[float], FingerField]:
    """``held_out_field(radius)``: the identified hand's finger field for that object on the
    2 mm grid :func:`score` builds it on, built once per module (and only when a test asks:
    under xdist the tests below may run in different processes). A field is the separable
    fingers' (its arrays are the same with ``finger_contact`` on or off), so it is built for
    the separable hand the tests couple from."""
    import dataclasses

    separable = dataclasses.replace(HandParams.t42(), finger_contact=False)
    return functools.cache(lambda r: FingerField.build(separable, r, grid_spacing=0.002))


def test_real_geometry(real_split):
    """The recordings' hand: base joints 50–54 mm apart, the distal joint 62.5 mm along the
    proximal link (the URDF's L1), fingers leaning outward past −50°."""
    train, _ = real_split
    geo = fit_geometry(train)
    assert 0.025 < geo["base_half_separation_m"] < 0.027
    assert geo["distal_joint_left"]["along_link_m"] == pytest.approx(0.0625, abs=0.002)
    assert abs(geo["distal_joint_left"]["lateral_m"]) < 0.002
    assert geo["proximal_min_angle_rad"] < math.radians(-50)


def test_defaults_are_what_identify_finds(real_split):
    """``HandParams.t42()`` carries the geometry and transmission that ``identify`` fits on the
    default training split (rounded as written in hand.py), and the compliance and the
    replay-fitted servo stiffness and back-drive per load count recorded in the committed report
    ``docs/identification.json`` (whose load-based stiffness and regressed back-drive are what
    the fit here finds)."""
    train, _ = real_split
    result = identify(train, compliance=False, replay_fit=False)
    fitted = result.hand
    hand = HandParams.t42()
    assert hand.base_half_separation == pytest.approx(fitted.base_half_separation, abs=5e-5)
    assert hand.proximal_min_angle == pytest.approx(fitted.proximal_min_angle,
                                                    abs=math.radians(0.5))
    assert hand.proximal_tendon_zero == hand.proximal_min_angle
    assert hand.proximal_pulley_radius == pytest.approx(fitted.proximal_pulley_radius, abs=5e-5)
    assert hand.distal_pulley_radius == pytest.approx(fitted.distal_pulley_radius, abs=5e-5)
    assert hand.actuator_model == fitted.actuator_model == "servo_spring"
    assert hand.actuator_travel == pytest.approx(full_range_travel(hand), abs=1e-3)
    assert hand.finger_contact and fitted.finger_contact  # the identified hand's model choice
    report = json.loads((DOCS / "identification.json").read_text())
    best = report["compliance"]["best"]
    assert hand.distal_spring == pytest.approx(hand.proximal_spring * best["spring_ratio"])
    assert hand.distal_rest_angle == pytest.approx(math.radians(best["distal_rest_deg"]))
    assert hand.proximal_rest_angle == pytest.approx(math.radians(best["proximal_rest_deg"]))
    replay = report["replay"]
    assert replay["load_based_servo_stiffness"] == pytest.approx(fitted.servo_stiffness, rel=1e-3)
    regressed = result.report["transmission"]["left"]["backdrive_rad_per_load_count"]
    assert replay["regressed_backdrive_rad_per_count"] == pytest.approx(regressed, rel=1e-3)
    assert hand.servo_stiffness == pytest.approx(replay["best"]["servo_stiffness"], rel=1e-3)
    assert pytest.approx(replay["best"]["backdrive_rad_per_count"],
                                                     rel=1e-3) == BACKDRIVE_PER_LOAD_COUNT
    assert replay["best"]["objective"] == min(e["objective"] for e in replay["evaluations"])


@pytest.mark.slow
def test_identified_hand_beats_the_parallel_estimate_on_held_out_runs(real_split,
                                                                     held_out_field):
    """On the held-out recordings the identified hand cages far more real positions and
    predicts the finger angles far better than the pre-data parallel-finger estimate."""
    _, held = real_split
    fields = {rec.object_radius: held_out_field(rec.object_radius) for rec in held}
    t42 = score(HandParams.t42(), held, fields=fields, every=10)
    parallel = score(HandParams.t42_parallel_estimate(), held, every=10)
    assert t42.caged_share > 0.9 > 0.6 > parallel.caged_share
    assert t42.finger_angle_median_all_deg < 0.5 * parallel.finger_angle_median_all_deg


@pytest.mark.slow
def test_coupled_fingers_cage_where_the_separable_ones_pass_through(real_split,
                                                                   held_out_field):
    """In the held-out run where the model's separable fingers interpenetrate (the 20 mm test
    path), the coupled equilibrium (``HandParams.finger_contact``) keeps them apart there,
    changes nothing elsewhere, and cages more of the real positions: an arch of touching
    fingers closes the cage the separable ones leave open."""
    import dataclasses

    from t42_env.contact import interpenetration

    _, held = real_split
    contact_hand = HandParams.t42()
    hand = dataclasses.replace(contact_hand, finger_contact=False)
    rec = next(r for r in held if "cyl20" in r.name)
    ff = held_out_field(rec.object_radius)  # the separable hand's
    rows = np.arange(0, rec.n_steps, 20)
    p, a = rec.object_xy[rows], anchored_actuation(hand, rec)[rows]  # as score calibrates
    q = ff.hand_configuration(p, a)
    hits = ff.is_caged(p, a, configuration=q)
    touching = ff.finger_contact(p, a, configuration=q)
    assert touching.sum() >= 5
    q2, hits2 = q.copy(), hits.copy()
    assert contact_hand.finger_contact  # the identified hand's default
    couple_where_touching(contact_hand, rec.object_radius, p, a, touching, q2, hits2)
    np.testing.assert_array_equal(q2[~touching], q[~touching])
    np.testing.assert_array_equal(hits2[~touching], hits[~touching])
    assert np.all(interpenetration(hand, q2[touching, 0], q2[touching, 1]) > -1e-6)
    assert hits2[touching].mean() > hits[touching].mean()
    with_contact = score(contact_hand, [rec], fields={rec.object_radius: ff}, every=20)
    assert with_contact.coupled_contact
    assert with_contact.caged_share == pytest.approx(hits2.mean())


@pytest.mark.slow
def test_motion_forces_come_from_the_coupled_fingers_where_they_touch(real_split,
                                                                      held_out_field):
    """The direction-of-motion scores of a contact hand use the coupled equilibrium's γ in the
    windows where the separable fingers interpenetrate (start or end actuation), and the
    separable fields' elsewhere; the coupled γ there is a central difference of the coupled
    energy, which differs from the separable one."""
    import dataclasses

    from t42_env.energy import hand_force

    _, held = real_split
    hand = HandParams.t42()
    separable = dataclasses.replace(hand, finger_contact=False)
    rec = next(r for r in held if "cyl20" in r.name)
    ff = held_out_field(rec.object_radius)  # the separable hand's
    win = motion_windows(rec, actuation_estimate(hand, rec), scale=command_scale(hand))
    g_start = ff.hand_force(win.position, win.actuation_start)
    g_end = ff.hand_force(win.position, win.actuation_end)
    g0, g1 = g_start.copy(), g_end.copy()
    couple_forces_where_touching(hand, rec.object_radius, ff, win, g_start, g_end)
    touching = (ff.finger_contact(win.position, win.actuation_start)
                | ff.finger_contact(win.position, win.actuation_end))
    assert 0 < touching.sum() < touching.size
    np.testing.assert_array_equal(g_start[~touching], g0[~touching])
    np.testing.assert_array_equal(g_end[~touching], g1[~touching])
    k = int(np.flatnonzero(touching)[0])
    a_end = np.clip(win.actuation_end[k], 0.0, 1.0)
    np.testing.assert_allclose(g_end[k], hand_force(hand, rec.object_radius, win.position[k],
                                                    a_end))
    assert not np.allclose(g_end[touching], g1[touching])
    # Where nothing touches, the central difference is the separable fields' γ (their 2 mm
    # grid's interpolation: within 10 % + 0.2 N).
    free = int(np.flatnonzero(~touching & np.isfinite(g1).all(axis=1))[0])
    fd = hand_force(separable, rec.object_radius, win.position[free],
                    np.clip(win.actuation_end[free], 0.0, 1.0))
    assert np.linalg.norm(fd - g1[free]) < 0.1 * np.linalg.norm(fd) + 0.2


def test_another_split_is_scored_whole(tmp_path):
    """``t42 fidelity --data DIR`` on a directory holding none of the default held-out runs
    (say, a held-back split) scores every run in it; the default directory keeps the split."""
    import argparse
    import shutil

    from experiments.commands.identify import _recordings
    from t42_env.recordings import DEFAULT_HELD_OUT, default_data_dir

    names = ("testpath_cyl35_0", "testpath_cyl35_1")
    for name in names:
        shutil.copy(default_data_dir() / f"{name}.npz", tmp_path)
    train, held = _recordings(argparse.Namespace(data=str(tmp_path), held_out=None))
    assert train == [] and sorted(r.name for r in held) == list(names)
    train, held = _recordings(argparse.Namespace(data=None, held_out=None))
    assert {r.name for r in held} <= set(DEFAULT_HELD_OUT) and len(train) > len(held)


def test_static_targets_need_every_score_at_its_target():
    """The cap on the calibration's back-drive holds where every static score meets its
    target: caged share, finger angles, and the action effect's directions at or above the
    trivial rules' (a tie passes); one failing score fails it."""
    from t42_env.identification import static_targets_met

    def scores(caged=0.99, angles=3.0, effect=(0.97, 0.9), rules=(0.96, 0.7)):
        return {"caged_share": caged, "finger_angle_median_all_deg": angles,
                "motion": {"action_effect": {"all": {"x": effect[0], "y": effect[1]}},
                           "trivial_rules": {"all": {"x": rules[0], "y": rules[1]}}}}

    assert static_targets_met(scores())
    assert static_targets_met(scores(effect=(0.96, 0.7)))
    assert not static_targets_met(scores(caged=0.94))
    assert not static_targets_met(scores(angles=5.1))
    assert not static_targets_met(scores(effect=(0.95, 0.9)))
    assert not static_targets_met(scores(effect=(0.97, 0.6)))
    assert not static_targets_met({**scores(), "motion": {}})
