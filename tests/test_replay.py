"""Open-loop replay (t42_env.replay): windows, the trivial and learned references, the world's
replay, and the scores — on recordings whose truth is known."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from env_fixtures import real_library
from recording_fixtures import synthetic_recording

from t42_env.actuation_calibration import actuation_estimate, anchored_actuation, command_scale
from t42_env.dynamics import FlowParams, flow_track
from t42_env.hand import HandParams
from t42_env.recordings import ACTUATION_PER_STEP, BACKDRIVE_PER_LOAD_COUNT
from t42_env.replay import (
    ActionDrift,
    NearestNeighbours,
    WorldReplay,
    constant_velocity,
    persistence,
    replay,
    replay_scores,
    replay_windows,
    scores_by_start_load,
    trivial_direction,
)

pytestmark = pytest.mark.slow  # the real library, replays over hundreds of rows

HAND = HandParams.t42()
CLASSES = {(1.0, -1.0): (6e-5, -1e-5), (-1.0, 1.0): (-7e-5, 0.0), (1.0, 1.0): (0.0, -2e-5),
           (0.0, 0.0): (0.0, 0.0)}
"""m per row each action class moves the synthetic object (as it reaches the servos)."""


def _drifting(n: int = 600, *, latency: int = 0, seed: int = 0, rows=None, loads=None):
    """A recording whose object moves by :data:`CLASSES`' drift of the command that reached the
    servos ``latency`` rows before, in blocks of 40 rows of one command; fingers still. With
    ``rows`` (the kept file rows) it has one row per kept one."""
    if rows is not None:
        n = len(rows)
    rng = np.random.default_rng(seed)
    classes = list(CLASSES)
    acts = np.repeat([classes[k] for k in rng.integers(0, len(classes), n // 40 + 1)], 40,
                     axis=0)[:n]
    arrived = np.vstack([np.zeros((latency, 2)), acts])[:n]
    step = np.array([CLASSES[tuple(a)] for a in arrived])
    xy = np.array([0.0, 0.075]) + np.vstack([np.zeros((1, 2)), np.cumsum(step[:-1], axis=0)])
    zeros = np.zeros((n, 2))
    loads = zeros + 100.0 if loads is None else loads
    return synthetic_recording(f"drift{seed}", xy, zeros + 0.3, zeros + 0.3, loads, acts,
                               row_index=rows)


def test_windows_start_every_2_s_and_follow_the_commands_late():
    """A window starts every 20 file rows whose next row is clean and reaches as many clean rows
    as follow (at most 100); its pairs are the start actuation plus the commanded change as it
    reaches the servos ``latency`` rows later, its actions the commands then."""
    rows = np.r_[np.arange(0, 250), np.arange(253, 600)]  # file rows 250–252 are garbage
    rec = _drifting(rows=rows)
    win = replay_windows(HAND, rec, latency=5)
    starts = rec.row_index[win.start]
    assert np.all(starts % 20 == 0) and 240 in starts and 260 in starts
    k = int(np.flatnonzero(starts == 240)[0])
    assert win.length[k] == 9  # file rows 241 … 249 are the clean ones after 240
    assert np.all(win.length[starts >= 260] <= 100)
    assert np.isnan(win.real[k, 10]).all() and not np.isnan(win.real[k, 9]).any()
    k = int(np.flatnonzero(starts == 300)[0])
    s = win.start[k]
    a0 = anchored_actuation(HAND, rec)[s]
    np.testing.assert_allclose(win.actuation[k], a0)
    change = rec.actuation_change * command_scale(HAND)
    expect = a0 + change[s + 1 - 5 : s + 101 - 5] - change[s - 5]
    np.testing.assert_allclose(win.path[k], np.clip(expect, 0.0, 1.0))
    np.testing.assert_array_equal(win.actions[k], rec.actions[s - 5 : s + 95])
    assert ACTUATION_PER_STEP * command_scale(HAND) * 100 < 0.1  # small steps of the command


def test_action_drift_learns_the_classes_and_replays_a_world_that_is_only_drift():
    """On recordings whose object moves by a fixed drift per class (arriving ``latency`` rows
    late), the rule recovers the drifts exactly and replays them with no error; persistence
    errs by the displacement; the scores say so."""
    train = [_drifting(seed=s, latency=5) for s in (1, 2, 3)]
    rule = ActionDrift(train, latency=5)
    for c, d in CLASSES.items():
        if c != (0.0, 0.0):
            np.testing.assert_allclose(rule.drift[c], d, atol=1e-12)
    held = [_drifting(seed=7, latency=5)]
    windows, _, scores = replay(HAND, held, {"action_drift": rule}, latency=5)
    for h, row in scores["horizons"].items():
        assert row["action_drift"]["median_mm"] == pytest.approx(0.0, abs=1e-9), h
        assert row["action_drift"]["false_drops"] == 0.0
        assert row["persistence"]["ratio_to_persistence"] == 1.0
        assert row["persistence"]["beats_persistence"] == 0.0
    assert scores["horizons"]["10"]["action_drift"]["beats_persistence"] > 0.8
    moved = windows[0].real[:, 100] - windows[0].origin
    assert np.median(np.linalg.norm(moved[windows[0].length >= 100], axis=1)) > 1e-3


def test_constant_velocity_and_the_trivial_rules():
    rec = _drifting(seed=4)
    win = replay_windows(HAND, rec, latency=0)
    pos, held = constant_velocity(win)
    k = int(np.flatnonzero(win.start >= 10)[0])
    v = (rec.object_xy[win.start[k]] - rec.object_xy[win.start[k] - 10]) / 10
    np.testing.assert_allclose(pos[k, 7], win.origin[k] + 7 * v)
    assert held.all()
    p0, _ = persistence(win)
    np.testing.assert_array_equal(p0[:, 50], win.origin)
    rules = trivial_direction(np.array([[[1.0, -1.0], [1.0, -1.0]], [[-1.0, 1.0], [0.0, 1.5]],
                                        [[1.0, 1.0], [0.0, 0.0]]]))
    np.testing.assert_array_equal(rules, [[1.0, -1.0], [-1.0, -1.0], [0.0, -1.0]])


def test_knn_reference_learns_a_deterministic_world():
    """A transition model fitted on runs of a drift-only world predicts another run of it far
    better than persistence."""
    train = [_drifting(seed=s, latency=5) for s in (1, 2, 3, 4)]
    model = NearestNeighbours(HAND, train, k=5, latency=5)
    _, _, scores = replay(HAND, [_drifting(seed=8, latency=5)], {"knn": model}, latency=5)
    assert scores["horizons"]["10"]["knn"]["ratio_to_persistence"] < 0.2


def test_scores_by_start_load_partition_the_windows():
    """The load bins hold every window that reaches the horizon once, in increasing load; per
    bin persistence errs by the real displacement, an exact predictor by nothing, and the
    bins' shares of windows beaten add up to the overall share."""
    train = [_drifting(seed=s, latency=5) for s in (1, 2)]
    rule = ActionDrift(train, latency=5)
    rng = np.random.default_rng(3)
    held = [_drifting(seed=s, latency=5, loads=rng.uniform(20, 300, (600, 2)) * [1, -1])
            for s in (5, 6)]
    windows, predictions, _ = replay(HAND, held, {"action_drift": rule}, latency=5)
    noisy = [(pos + 1e-3 * (k % 2), held) for k, (pos, held) in
             enumerate(predictions["action_drift"])]  # exact on one run, 1 mm off on the other
    predictions = {**predictions, "noisy": noisy}
    split = scores_by_start_load(windows, predictions, bins=3)
    assert split["horizon_s"] == 10
    bins = split["bins"]
    reaching = sum(int((w.length >= 100).sum()) for w in windows)
    assert sum(b["n_windows"] for b in bins) == reaching and len(bins) == 3
    for lower, upper in itertools.pairwise(bins):
        assert lower["load_counts"][1] < upper["load_counts"][0]
    for b in bins:
        assert b["persistence"]["median_mm"] == pytest.approx(b["real_displacement_median_mm"])
        assert b["action_drift"]["median_mm"] == pytest.approx(0.0, abs=1e-9)
    overall = replay_scores(windows, predictions)["horizons"]["10"]["noisy"]["beats_persistence"]
    weighted = sum(b["n_windows"] * b["noisy"]["beats_persistence"] for b in bins) / reaching
    assert weighted == pytest.approx(overall) and 0.0 < overall < 1.0


def test_the_world_replay_is_the_worlds_own_track():
    """Windows whose 'recorded' object is where the world itself carries it along the path:
    the world's replay errs by nothing; a frictionless world replays them differently."""
    lib = real_library()
    rec = _drifting(seed=5)
    win = replay_windows(HAND, rec, latency=0)
    rng = np.random.default_rng(3)
    w = min(win.n_windows, 8)
    nodes = np.argwhere(lib.gripped[lib.map_index((0.4, 0.4))])
    pick = nodes[rng.choice(len(nodes), w, replace=False)]
    origin = np.stack([lib.xs[pick[:, 0]], lib.ys[pick[:, 1]]], axis=-1)
    a0 = np.full((w, 2), 0.4)
    path = a0[:, None] + np.cumsum(np.tile([[0.002, -0.002]], (w, 100, 1)), axis=1)
    params = FlowParams(control_period=0.1)
    truth, held = flow_track(lib, origin, a0, path, params)
    real = np.concatenate([origin[:, None], truth], axis=1)
    real[~np.concatenate([np.ones((w, 1), bool), held], axis=1)] = np.nan
    made = dataclasses.replace(win, start=win.start[:w], length=np.full(w, 100),
                               real=real, actuation=a0, path=path,
                               actions=win.actions[:w], loads=win.loads[:w])
    world = WorldReplay(HAND, grid_spacing=None, actuation_values=None)
    world._libraries[rec.object_radius] = lib  # the library the truth was made on
    pos, ok = world(made)
    keep = held[:, -1]
    assert keep.sum() >= 4
    np.testing.assert_allclose(pos[keep], real[keep], atol=1e-12)
    scores = replay_scores([made], {"persistence": [persistence(made)], "world": [(pos, ok)]})
    assert scores["horizons"]["10"]["n_windows"] == w
    frictionless = WorldReplay(HAND, FlowParams.frictionless(), grid_spacing=None,
                               actuation_values=None)
    frictionless._libraries[rec.object_radius] = lib
    pos_f, _ = frictionless(made)
    assert np.max(np.linalg.norm(pos_f[keep, -1] - real[keep, -1], axis=1)) > 1e-3


def test_anchored_actuation_follows_a_drifting_offset():
    """A tendon whose take-up creeps (the right finger of long manual runs): the re-anchored
    calibration follows it from the rows already seen, the single start calibration does not;
    both stay within [0, 1]."""
    n = 2000
    rows = np.arange(n)
    actions = np.zeros((n, 2))
    truth = np.column_stack([np.full(n, 0.3), 0.3 - 0.1 * rows / n])  # offset creeps by 0.1
    q1 = (truth * HAND.actuator_travel * HAND.spool_radius
          - HAND.distal_pulley_radius * (0.3 - HAND.distal_tendon_zero)
          ) / HAND.proximal_pulley_radius + HAND.proximal_tendon_zero
    q = [np.column_stack([q1[:, f], np.full(n, 0.3)]) for f in range(2)]
    rec = synthetic_recording("creep", np.zeros((n, 2)), q[0], q[1], np.full((n, 2), 40.0),
                              actions)
    back = BACKDRIVE_PER_LOAD_COUNT * 40.0 / HAND.actuator_travel
    anchored = anchored_actuation(HAND, rec)
    once = actuation_estimate(HAND, rec)
    late = rows > 1000
    assert np.max(np.abs(anchored[late, 1] - (truth[late, 1] + back))) < 0.01
    assert np.max(np.abs(once[late, 1] - (truth[late, 1] + back))) > 0.05
    assert anchored.min() >= 0.0 and anchored.max() <= 1.0
