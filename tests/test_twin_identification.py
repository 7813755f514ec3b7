"""The twin identified by open-loop replay (t42_env.twin.identification, ``t42 identify --twin``):
bad grids refused before any replay, the fit's best the argmin of its evaluations at rest, each
evaluation what a direct replay of that twin scores, the at-rest check, and the committed
defaults the committed report's best."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from recording_fixtures import synthetic_recording

import t42_env.twin.identification as twin_id
from experiments.cli import main
from t42_env import HandParams
from t42_env.fidelity import usable
from t42_env.recordings import load_recordings, split_recordings
from t42_env.replay import replay, replay_objective
from t42_env.twin.fidelity import TwinReplay
from t42_env.twin.identification import (
    TWIN_PARAMETERS,
    default_twin_grid,
    fit_twin_by_replay,
    load_based_servo_stiffness,
)
from t42_env.twin.model import DEFAULT_TWIN, SOURCED_TWIN, TwinParams, twin_hand

pytestmark = pytest.mark.twin

DOCS = Path(__file__).resolve().parents[1] / "docs"
REPORT = DOCS / "twin_identification.json"
SHORT_RUN = "testpath_cyl35_2"
"""A training run whose windows 40 s apart (3 of them) replay in seconds."""
SPARSE = 400
"""Recorder rows (40 s) between the small fits' windows."""


@pytest.fixture(scope="module")
def real_split():
    train, held = split_recordings(load_recordings())
    return usable(train), usable(held)


def _tiny_recording():
    n = 50
    return synthetic_recording("tiny", np.tile([0.0, 0.07], (n, 1)), np.zeros((n, 2)),
                               np.zeros((n, 2)), np.full((n, 2), 50.0), np.zeros((n, 2)))


@pytest.mark.parametrize(("grid", "says"), [
    ([], "no stage"),
    ({"finger_friction": [1.0]}, "sequence of stages"),
    ([{}], "non-empty mapping"),
    ([{"finger_friction": []}], "non-empty sequence"),
    ([{"finger_friction": "1.0"}], "non-empty sequence"),
    ([{"finger_friction": [1.16, -0.5]}], "≥ 0"),
    ([{"table_friction": [float("nan")]}], "not a finite number"),
    ([{"object_mass": [0.0]}], "> 0"),
    ([{"servo_stiffness": [-2.0]}], "> 0"),
    ([{"finger_friction": [1.16]}, {"pad_friction": [1.0]}], "unknown parameter 'pad_friction'"),
    ([{"finger_friction": [0.5, 0.5]}], "twice"),
    ([{"finger_friction": [True]}], "not a finite number"),
])
def test_a_bad_grid_is_refused_before_any_replay(grid, says, monkeypatch):
    def no_replay(*args, **kwargs):
        raise AssertionError("a bad grid must be refused before any replay")

    monkeypatch.setattr(twin_id, "replay_windows", no_replay)
    monkeypatch.setattr(TwinReplay, "__call__", no_replay)
    with pytest.raises(ValueError, match=says):
        fit_twin_by_replay(HandParams.t42(), [_tiny_recording()], grid=grid, progress=None)


@pytest.mark.parametrize(("kwargs", "says"), [
    ({"every": 0}, "every must be an integer ≥ 1"),
    ({"every": 2.5}, "every must be an integer ≥ 1"),
    ({"held_out_every": -1}, "held_out_every"),
    ({"held_out": []}, "held_out is empty"),
    ({"recordings": []}, "no training recordings"),
    ({"recordings": ["run.npz"]}, "Recording objects"),
    ({"hand": HandParams.t42().replace(actuator_model="torque_limited")}, "servo_spring"),
])
def test_bad_arguments_are_refused_before_any_replay(kwargs, says, monkeypatch):
    monkeypatch.setattr(twin_id, "replay_windows", lambda *a, **k: pytest.fail("replayed"))
    hand = kwargs.pop("hand", HandParams.t42())
    recs = kwargs.pop("recordings", [_tiny_recording()])
    with pytest.raises(ValueError, match=says):
        fit_twin_by_replay(hand, recs, grid=[{"finger_friction": [1.0]}], progress=None,
                           **kwargs)


def test_the_twins_own_servo_stiffness_is_validated_and_built():
    hand = HandParams.t42()
    with pytest.raises(ValueError, match="servo_stiffness"):
        TwinParams(servo_stiffness=0.0)
    assert twin_hand(hand, TwinParams(servo_stiffness=None)) is hand
    assert twin_hand(hand, TwinParams(servo_stiffness=6.0)).servo_stiffness == 6.0


@pytest.mark.slow
def test_the_fit_is_the_argmin_of_direct_replays(real_split, monkeypatch):
    """On one run, three windows and a two-stage grid: every evaluation's objective is what
    ``replay()`` scores for that twin built directly (the hand's servo stiffness replaced
    rather than the twin's), the second stage runs at the first stage's best pad friction,
    no point is run twice, and the best is the argmin. The held-out comparison has every
    predictor (the energy world replaced by persistence here: its real library is minutes
    to build cold), persistence's ratio 1."""
    train, held = real_split
    hand = HandParams.t42()
    run = [r for r in train if r.name == SHORT_RUN]
    lines: list[str] = []

    class StandIn:  # the energy world's place in the held-out table, without its library
        def __init__(self, hand, *args, **kwargs):
            pass

        def __call__(self, win):
            return twin_id.persistence(win)

    monkeypatch.setattr(twin_id, "WorldReplay", StandIn)
    grid = [{"finger_friction": [0.5, 1.16]},
            {"servo_stiffness": [hand.servo_stiffness, 6.0]}]
    rep = fit_twin_by_replay(hand, run, grid=grid, every=SPARSE, held_out=held[:1],
                             held_out_every=SPARSE, progress=lines.append)
    evals = rep["evaluations"]
    assert len(evals) == 3 == len(lines) - 2  # the incumbent's (μ, K) is not run again
    keys = {tuple(e[n] for n in TWIN_PARAMETERS) for e in evals}
    assert len(keys) == len(evals)
    assert all(e["at_rest"]["n_starts"] > 0 for e in evals)
    settled = [e for e in evals if e["at_rest"]["at_rest"]]
    assert rep["best"] == min(settled, key=lambda e: e["objective"])
    free = min(evals, key=lambda e: e["objective"])
    assert rep["best_not_at_rest"] == (None if free is rep["best"] else free)
    first = min([e for e in evals[:2] if e["at_rest"]["at_rest"]], key=lambda e: e["objective"])
    assert evals[2]["finger_friction"] == first["finger_friction"]
    assert evals[2]["servo_stiffness"] == 6.0 and evals[2]["stage"] == 1
    assert rep["base"] == evals[1]  # the sourced twin: μ 1.16 and the hand's K
    for e in evals:
        h = hand.replace(servo_stiffness=e["servo_stiffness"])
        twin = TwinReplay(h, SOURCED_TWIN.replace(finger_friction=e["finger_friction"],
                                                  table_friction=e["table_friction"],
                                                  object_mass=e["object_mass"]))
        _, _, scores = replay(h, run, {"world": twin}, every=SPARSE)
        assert e["objective"] == pytest.approx(replay_objective(scores), rel=1e-12)
        assert e["horizons"]["10"]["median_mm"] == pytest.approx(
            scores["horizons"]["10"]["world"]["median_mm"], rel=1e-12)
    out = rep["held_out"]
    names = {"persistence", "world", "action_drift", "knn", "twin"}
    assert names <= set(out["summary"]) and out["recordings"] == [held[0].name]
    assert ("twin_base" in out["summary"]) == (rep["best"] is not rep["base"])
    for h in ("1", "3", "10"):
        assert out["summary"]["persistence"][h]["ratio_to_persistence"] == pytest.approx(1.0)
        assert out["summary"]["world"][h] == out["summary"]["persistence"][h]
    assert ("twin_not_at_rest" in out["summary"]) == (rep["best_not_at_rest"] is not None)
    transient = out["start_transient"]
    assert transient["n_windows"] > 0
    assert set(transient["twins"]) == set(out["summary"]) & {"twin", "twin_base",
                                                             "twin_not_at_rest"}
    for t in transient["twins"].values():
        assert 0.0 <= t["first_row_mm"][0] <= t["first_row_mm"][1]
    json.dumps(rep)  # JSON-ready


@pytest.mark.slow
def test_the_at_rest_check_tells_a_settling_twin_from_a_sliding_one(real_split):
    """Held at the training runs' starts, the sourced twin's object settles (the pads carry
    its weight); with the table's friction raised to μ 1 under a 50 g object it does not:
    the pads press it into the table and it slides on at the friction limit."""
    train, _ = real_split
    hand = HandParams.t42()
    windows = twin_id._windows(hand, train, twin_id.AT_REST_EVERY)
    calm = twin_id.at_rest(hand, windows, SOURCED_TWIN)
    assert calm["at_rest"] and calm["moving_share"] == 0.0
    assert calm["n_starts"] >= 50 and calm["drift_mm"][2] < 0.1
    braked = twin_id.at_rest(hand, windows, SOURCED_TWIN.replace(
        finger_friction=2.0, table_friction=1.0, object_mass=0.05))
    assert not braked["at_rest"] and braked["moving_share"] > twin_id.AT_REST_MAX_SHARE


@pytest.mark.slow
def test_defaults_are_what_identify_twin_finds(real_split):
    """``TwinParams()``'s pad and table friction, object mass and servo stiffness are the best
    of the committed report ``docs/twin_identification.json`` (``t42 identify --twin``), whose
    grid is the default one on the default training split — the load-based stiffness
    ``t42 identify`` records — and whose best is its evaluations' argmin."""
    train, held = real_split
    report = json.loads(REPORT.read_text())
    hand = HandParams.t42()
    load_based = load_based_servo_stiffness(train)
    identification = json.loads((DOCS / "identification.json").read_text())
    assert load_based == pytest.approx(
        identification["replay"]["load_based_servo_stiffness"], rel=1e-9)
    assert report["grid"] == [{k: list(v) for k, v in stage.items()}
                              for stage in default_twin_grid(hand, load_based)]
    assert report["training_recordings"] == [r.name for r in train]
    assert report["held_out"]["recordings"] == [r.name for r in held]
    assert report["every_rows"] == twin_id.TWIN_FIT_EVERY
    best = report["best"]
    settled = [e for e in report["evaluations"] if e["at_rest"]["at_rest"]]
    assert best == min(settled, key=lambda e: e["objective"])
    free = report["best_not_at_rest"]
    assert free is None or (not free["at_rest"]["at_rest"]
                            and free["objective"] < best["objective"])
    assert TwinParams() == DEFAULT_TWIN
    for name in ("finger_friction", "table_friction", "object_mass"):
        assert getattr(DEFAULT_TWIN, name) == best[name], name
    assert twin_hand(hand, DEFAULT_TWIN).servo_stiffness == best["servo_stiffness"]
    assert report["start"] == {"finger_friction": SOURCED_TWIN.finger_friction,
                               "table_friction": SOURCED_TWIN.table_friction,
                               "object_mass": SOURCED_TWIN.object_mass,
                               "servo_stiffness": hand.servo_stiffness}
    assert all(math.isfinite(e["objective"]) for e in report["evaluations"])


def test_identify_twin_refuses_hand_fit_flags_before_work(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(twin_id, "fit_twin_by_replay",
                        lambda *a, **k: pytest.fail("the fit must not start"))
    for argv, says in ((["--twin", "--no-compliance"], "--no-compliance"),
                       (["--twin", "--no-replay"], "--no-replay"),
                       (["--every", "5", "--no-compliance"], "applies with --twin only"),
                       (["--twin", "--every", "0"], "argument --every")):
        code = main(["identify", *argv, "-o", str(tmp_path / "t.json")])
        err = capsys.readouterr().err
        assert code == 2, argv
        assert says in err and "Traceback" not in err
    assert not (tmp_path / "t.json").exists()
