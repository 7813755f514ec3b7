"""Real T42 recordings (t42_env.recordings): synthetic ground truth, bad input, the real data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from t42_env.recordings import (
    ACTUATION_PER_STEP,
    COLUMNS,
    DEFAULT_HELD_OUT,
    MIN_MAPPING_T,
    RIG_MAPPING,
    RecordingError,
    default_data_dir,
    fit_hand_frame,
    load_recordings,
    load_session,
    object_radius_from_name,
    read_raw,
    split_recordings,
)

# --- synthetic ground truth --------------------------------------------------------------------

B = 0.026  # m, base half-separation
R_PROX = (0.058, 0.060)  # m, proximal marker radius (left, right)
L1 = 0.0625  # m, base → distal joint
R_DIST = 0.016  # m, distal joint → distal marker
SENTINEL = (0.4208, 1.0864)  # m, what the real tracker writes for a lost marker


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _synthetic(
    n: int, origin: tuple[float, float], theta: float, seed: int, q1_span: float = 1.0
) -> dict[str, np.ndarray]:
    """A known hand: q trajectories, hand-frame points, and the camera-frame file arrays."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    ph = rng.uniform(0, 2 * np.pi, 4)

    def triangle(phase: np.ndarray) -> np.ndarray:  # in [−1, 1], constant |slope|, as a servo
        return 2.0 / np.pi * np.arcsin(np.sin(phase))

    q_left = np.column_stack(
        [
            np.radians(-15 + 45 * q1_span * triangle(2 * np.pi * t + ph[0])),
            np.radians(35 + 25 * np.sin(3 * np.pi * t + ph[1])),
        ]
    )
    q_right = np.column_stack(
        [
            np.radians(-5 + 40 * q1_span * triangle(3 * np.pi * t + ph[2])),
            np.radians(30 + 20 * np.sin(5 * np.pi * t + ph[3])),
        ]
    )
    hand_pts = []
    for q, sign, r_prox in ((q_left, 1.0, R_PROX[0]), (q_right, -1.0, R_PROX[1])):
        base = np.array([-sign * B, 0.0])
        u1 = np.column_stack([sign * np.sin(q[:, 0]), np.cos(q[:, 0])])
        u2 = np.column_stack([sign * np.sin(q[:, 0] + q[:, 1]), np.cos(q[:, 0] + q[:, 1])])
        hand_pts.append((base + r_prox * u1, base + L1 * u1 + R_DIST * u2))
    (m0, m2), (m1, m3) = hand_pts
    markers_hand = np.stack([m0, m1, m2, m3], axis=1)  # (n, 4, 2)
    obj_hand = np.column_stack([0.04 * np.sin(2 * np.pi * t), 0.07 + 0.01 * np.cos(2 * np.pi * t)])
    obj_angle = 0.3 * np.sin(4 * np.pi * t)

    rot = _rot(theta)
    o = np.asarray(origin)
    markers_cam = markers_hand @ rot.T + o + rng.normal(0.0, 5e-6, markers_hand.shape)
    obj_cam = obj_hand @ rot.T + o
    load_left = 100.0 + 20.0 * np.sin(2 * np.pi * t)  # closing-positive, as returned
    load_right = 40.0 + 10.0 * np.cos(2 * np.pi * t)
    states = np.column_stack(
        [obj_cam * 1e3, obj_angle + theta, markers_cam.reshape(n, 8), load_right, -load_left]
    )
    # file column 0 drives the right finger, column 1 the left one (each finger turns the way
    # its own command says, +1 closing, as the rig's do); N + 1 rows
    def commands(q1: np.ndarray, size: float) -> np.ndarray:
        return size * np.sign(np.diff(q1, append=q1[-1:] * 2 - q1[-2:-1]))

    actions = np.column_stack([commands(q_right[:, 0], 1.0), commands(q_left[:, 0], 1.5)])
    actions = np.vstack([actions, actions[-1:]])
    return {
        "states": states,
        "actions": actions,
        "q_left": q_left,
        "q_right": q_right,
        "obj_hand": obj_hand,
        "obj_angle": obj_angle,
        "loads": np.column_stack([load_left, load_right]),
        "markers_hand": markers_hand,
    }


def _meta(obj: str = "cyl35", kind: str = "test path", **extra) -> str:
    return json.dumps({"object": obj, "kind": kind, "columns": list(COLUMNS), **extra})


def _write(path: Path, states, actions, meta: str | None = None, **extra) -> Path:
    arrays = {"states": states, "actions": actions, "meta": np.array(meta or _meta()), **extra}
    np.savez(path, **arrays)
    return path


GARBAGE_ROWS = {
    "a": [0, 7, 8, 9, 150, 299],
    "b": [3, 100],
    "short": [1, 5],
    "c": [10, 11, 250],
}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory):
    """Two sessions: 'cyl35:test path' (a, b and a 30-row 'short' file with a short arc) and
    'cyl20:manual run' (c), with different camera origins and rotations."""
    d = tmp_path_factory.mktemp("synthetic")
    truth = {}
    specs = {
        "a": (300, (0.024, 0.021), np.radians(2.0), 1, "cyl35", "test path", 1.0),
        "b": (200, (0.024, 0.021), np.radians(2.0), 2, "cyl35", "test path", 1.0),
        "short": (32, (0.024, 0.021), np.radians(2.0), 3, "cyl35", "test path", 0.02),
        "c": (400, (0.019, 0.028), np.radians(-3.0), 4, "cyl20", "manual run", 1.0),
    }
    for name, (n, origin, theta, seed, obj, kind, span) in specs.items():
        g = _synthetic(n, origin, theta, seed, q1_span=span)
        states = g["states"].copy()
        for k, row in enumerate(GARBAGE_ROWS[name]):
            col = 3 + 2 * (k % 4)
            states[row, col : col + 2] = SENTINEL if k % 3 else (-0.5, np.nan)
        _write(d / f"{name}.npz", states, g["actions"], _meta(obj, kind))
        truth[name] = {**g, "origin": np.asarray(origin), "theta": theta, "n": n}
    return d, truth, load_recordings(d)


def test_synthetic_frame_is_recovered_per_session(synthetic):
    _, truth, recs = synthetic
    assert [r.name for r in recs] == ["a", "b", "c", "short"]
    by = {r.name: r for r in recs}
    assert by["a"].frame is by["b"].frame is by["short"].frame
    assert by["c"].frame is not by["a"].frame
    assert by["a"].session == "cyl35:test path" and by["c"].session == "cyl20:manual run"
    for name in ("a", "c"):
        f, t = by[name].frame, truth[name]
        assert np.linalg.norm(f.origin - t["origin"]) < 1e-4
        assert abs(np.degrees(f.rotation - t["theta"])) < 0.1
        assert f.base_half_separation == pytest.approx(B, abs=1e-4)
        np.testing.assert_allclose(f.marker_radius, R_PROX, atol=1e-4)
        assert np.all(f.residual_rms < 1e-4)
    assert by["a"].frame.n_rows == sum(
        truth[k]["n"] - len(GARBAGE_ROWS[k]) for k in ("a", "b", "short")
    )


def test_synthetic_per_step_quantities(synthetic):
    _, truth, recs = synthetic
    for r in recs:
        t = truth[r.name]
        keep = np.setdiff1d(np.arange(t["n"]), GARBAGE_ROWS[r.name])
        np.testing.assert_array_equal(r.row_index, keep)  # exactly the garbage rows dropped
        assert r.n_steps == len(keep) and r.n_file_rows == t["n"]
        np.testing.assert_allclose(r.time, keep / 10.0)
        tol = np.radians(0.2)
        np.testing.assert_allclose(r.q_left, t["q_left"][keep], atol=tol)
        np.testing.assert_allclose(r.q_right, t["q_right"][keep], atol=tol)
        np.testing.assert_allclose(r.object_xy, t["obj_hand"][keep], atol=1e-4)
        np.testing.assert_allclose(r.object_angle, t["obj_angle"][keep], atol=np.radians(0.1))
        np.testing.assert_allclose(r.markers, t["markers_hand"][keep], atol=2e-4)
        # (left, right) swap of the file's actions, N rows, and closing-positive loads
        np.testing.assert_array_equal(r.actions, t["actions"][keep][:, [1, 0]])
        np.testing.assert_allclose(r.loads, t["loads"][keep])
        # cumulative commanded change over every file row (garbage rows too), 0 at row 0
        a_lr = t["actions"][: t["n"], [1, 0]]
        change = np.vstack([[0.0, 0.0], np.cumsum(a_lr[:-1], axis=0)]) * ACTUATION_PER_STEP
        np.testing.assert_allclose(r.actuation_change, change[keep])
    assert pytest.approx(1.625e-4) == ACTUATION_PER_STEP


def test_synthetic_transitions_skip_garbage(synthetic):
    _, _, recs = synthetic
    a = next(r for r in recs if r.name == "a")
    i0, i1 = a.transitions(1)
    assert np.all(a.row_index[i1] - a.row_index[i0] == 1)
    # file rows 6 → 10 span the dropped 7, 8, 9: no transition starts at kept row of file row 6
    assert 6 not in a.row_index[i0]
    j0, dxy = a.displacement(5)
    np.testing.assert_allclose(dxy, a.object_xy[j0 + 5] - a.object_xy[j0])
    assert np.all(a.row_index[j0 + 5] - a.row_index[j0] == 5)


def test_short_file_needs_the_session_pool(synthetic):
    d, _, recs = synthetic
    with pytest.raises(RecordingError, match="good rows"):
        fit_hand_frame([read_raw(d / "short.npz")[0]], name="short.npz")
    short = next(r for r in recs if r.name == "short")
    assert short.n_steps == 30
    np.testing.assert_allclose(
        load_session([d / "short.npz"], frame=short.frame, mapping=short.mapping)[0].q_left,
        short.q_left)
    with pytest.raises(RecordingError, match="which servo drives which finger"):
        load_session([d / "short.npz"], frame=short.frame)  # 30 rows cannot tell
    with pytest.raises(RecordingError, match="different sessions"):
        load_session([d / "a.npz", d / "c.npz"])


# --- bad input ---------------------------------------------------------------------------------


def _good_arrays(n: int = 80):
    g = _synthetic(n, (0.02, 0.02), 0.0, 0)
    return g["states"], g["actions"]


def _bad_files(d: Path) -> dict[str, tuple[Path, str]]:
    s, a = _good_arrays()
    out: dict[str, tuple[Path, str]] = {}
    good = _write(d / "good.npz", s, a)
    data = good.read_bytes()
    (d / "truncated.npz").write_bytes(data[: len(data) // 2])
    out["truncated"] = (d / "truncated.npz", "not a readable .npz")
    (d / "garbage.npz").write_bytes(b"this is not an archive at all\n" * 10)
    out["garbage"] = (d / "garbage.npz", "not a readable .npz")
    np.savez(d / "nostates.npz", actions=a, meta=np.array(_meta()))
    out["nostates"] = (d / "nostates.npz", "lacks array 'states'")
    out["columns"] = (_write(d / "columns.npz", s[:, :12], a), "(N, 13)")
    out["actions_short"] = (_write(d / "actions_short.npz", s, a[:40]), "fewer than the 80 states")
    out["actions_cols"] = (_write(d / "actions_cols.npz", s, a[:, :1]), "'actions' must have shape")
    s_nan = s.copy()
    s_nan[5, 1] = np.nan
    out["nonfinite"] = (_write(d / "nonfinite.npz", s_nan, a), "non-finite object")
    meta_no_obj = json.dumps({"kind": "test path"})
    out["meta_object"] = (_write(d / "meta_object.npz", s, a, meta_no_obj), "'object'")
    out["meta_json"] = (_write(d / "meta_json.npz", s, a, "{not json"), "not valid JSON")
    np.save(d / "single.npy", s)
    (d / "single.npy").rename(d / "single.npz")
    out["npy"] = (d / "single.npz", "not an .npz archive")
    out["missing"] = (d / "absent.npz", "does not exist")
    return out


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory):
    return _bad_files(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize(
    "case",
    [
        "truncated",
        "garbage",
        "nostates",
        "columns",
        "actions_short",
        "actions_cols",
        "nonfinite",
        "meta_object",
        "meta_json",
        "npy",
        "missing",
    ],
)
def test_bad_file_names_file_and_problem(bad_files, case):
    path, problem = bad_files[case]
    with pytest.raises(RecordingError) as err:
        read_raw(path)
    assert path.name in str(err.value)
    assert problem in str(err.value)
    assert isinstance(err.value, ValueError)


def test_good_file_reads(bad_files):
    path = bad_files["truncated"][0].with_name("good.npz")
    states, actions, meta = read_raw(path)
    assert states.shape == (80, 13) and actions.shape == (81, 2) and meta["object"] == "cyl35"


def test_bad_directories(tmp_path: Path):
    with pytest.raises(RecordingError, match="does not exist") as err:
        load_recordings(tmp_path / "nowhere")
    assert "nowhere" in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="no recording files") as err:
        load_recordings(tmp_path / "empty")
    assert "empty" in str(err.value)
    d = tmp_path / "mixed"
    d.mkdir()
    s, a = _good_arrays()
    _write(d / "fine.npz", s, a)
    _write(d / "broken.npz", s[:, :11], a)
    with pytest.raises(RecordingError, match=r"broken\.npz"):
        load_recordings(d)


def test_degenerate_frame():
    s, _ = _good_arrays(100)
    s[:, 3:11] = s[0, 3:11]  # the hand never moves: no circle
    with pytest.raises(RecordingError, match="degenerate"):
        fit_hand_frame([s], name="still.npz")
    s2, _ = _good_arrays(100)
    s2[:, 3:11] = np.where(np.arange(100)[:, None] < 70, SENTINEL[0], s2[:, 3:11])
    with pytest.raises(RecordingError, match="30 good rows"):
        fit_hand_frame([s2], name="mostly_garbage.npz")


def test_default_data_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    monkeypatch.setenv("T42_DATA_DIR", str(tmp_path))
    assert default_data_dir() == tmp_path
    monkeypatch.delenv("T42_DATA_DIR")
    repo = Path(__file__).resolve().parent.parent
    assert default_data_dir() == repo.parent / "shared" / "data" / "t42-real"


# --- the real recordings -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def real():
    d = default_data_dir()
    assert d.is_dir(), f"real T42 recordings expected in {d} (set T42_DATA_DIR)"
    return load_recordings(d)


def test_real_all_files_load(real):
    expected = {f"testpath_cyl{o}_{k}" for o in (20, 30, 35) for k in range(6)}
    expected |= {f"manual_cyl35_{k}" for k in range(7)}
    assert [r.name for r in real] == sorted(expected)  # 18 test paths + 7 manual runs = 25
    assert next(r for r in real if r.name == "testpath_cyl20_3").n_steps == 27
    assert next(r for r in real if r.name == "manual_cyl35_1").n_steps == 190
    assert {r.object_radius for r in real} == {0.010, 0.015, 0.0175}


def test_real_frames(real):
    frames = {r.session: r.frame for r in real}
    assert len(frames) == 4
    for session, f in frames.items():
        assert 0.024 <= f.base_half_separation <= 0.028, session
        assert np.all((f.marker_radius > 0.055) & (f.marker_radius < 0.065)), session
        assert f.residual_rms[0] < 0.5e-3 and f.residual_rms[1] < 2e-3, session


def test_real_per_step_quantities(real):
    for r in real:
        assert np.mean(r.object_xy[:, 1] > 0) >= 0.99, r.name
        assert len(r.actions) == len(r.loads) == r.n_steps
    q1_left = np.concatenate([r.q_left[:, 0] for r in real])
    q1_right = np.concatenate([r.q_right[:, 0] for r in real])
    assert q1_left.min() < np.radians(-40) and q1_left.max() > np.radians(20)
    assert q1_right.min() < np.radians(-40) and q1_right.max() > np.radians(20)
    # testpath_cyl35_0: the left finger closes onto the object, the right one opens
    r = next(r for r in real if r.name == "testpath_cyl35_0")
    assert np.all(r.actions == [1.0, -1.0])
    assert r.loads[:, 0].mean() > 80 and r.loads[:, 0].mean() > 3 * r.loads[:, 1].mean()
    assert r.loads[-100:, 1].mean() < r.loads[:100, 1].mean()  # the opening finger unloads
    assert r.actuation_change[-1, 0] > 0 > r.actuation_change[-1, 1]


def test_real_default_split(real):
    train, held = split_recordings(real)
    assert sorted(r.name for r in held) == sorted(DEFAULT_HELD_OUT)
    assert len(train) + len(held) == len(real)
    assert {r.object_name for r in held} == {"cyl20", "cyl30", "cyl35"}
    assert all(r.n_steps > 800 for r in held)
    with pytest.raises(ValueError, match="not found"):
        split_recordings(train, DEFAULT_HELD_OUT)


def test_joint_distance_per_finger(synthetic):
    d, _, recs = synthetic
    paths = [d / "a.npz", d / "b.npz", d / "short.npz"]
    a = load_session(paths, joint_distance=(L1, 0.05))[0]
    ref = next(r for r in recs if r.name == "a")
    np.testing.assert_allclose(a.q_left, ref.q_left)
    np.testing.assert_allclose(a.q_right[:, 0], ref.q_right[:, 0])
    assert np.max(np.abs(a.q_right[:, 1] - ref.q_right[:, 1])) > np.radians(5)


# --- which servo drives which finger -----------------------------------------------------------


def _session_dir(d: Path, *, swap: bool = False, random_actions: bool = False,
                 obj: str = "cyl35") -> tuple[Path, dict[str, np.ndarray]]:
    """One session of two synthetic files, wired as the rig (column 1 → left finger) or
    swapped (column 0 → left, and the loads' columns and signs with it); or with commands
    that the fingers do not follow."""
    d.mkdir()
    truth = {}
    for name, seed in (("a", 11), ("b", 12)):
        g = _synthetic(300, (0.024, 0.021), np.radians(2.0), seed)
        states, actions = g["states"].copy(), g["actions"].copy()
        if swap:
            actions = actions[:, ::-1]
            states[:, 11], states[:, 12] = -states[:, 12].copy(), -states[:, 11].copy()
        if random_actions:
            rng = np.random.default_rng(seed)
            actions = rng.choice([-1.0, 0.0, 1.0], size=actions.shape)
        _write(d / f"{name}.npz", states, actions, _meta(obj))
        truth[name] = g
    return d, truth


def test_rig_wiring_is_read_from_the_data(synthetic):
    _, _, recs = synthetic
    for r in recs:
        if r.name != "short":
            assert r.mapping == RIG_MAPPING, r.name
            assert r.mapping.evidence["t_finger"] > MIN_MAPPING_T


def test_swapped_wiring_is_detected_and_used(tmp_path: Path):
    """A hand wired the other way round: column 0 drives the left finger, load1 reports the
    right servo with the opposite sign. The loader finds it and gives the same recording."""
    d, truth = _session_dir(tmp_path / "swapped", swap=True)
    recs = load_recordings(d)
    for r in recs:
        assert r.mapping.action_columns == (0, 1) and r.mapping.load_columns == (0, 1)
        assert r.mapping.evidence["t_finger"] < -MIN_MAPPING_T
        g = truth[r.name]
        keep = r.row_index
        np.testing.assert_array_equal(r.actions, g["actions"][keep][:, [1, 0]])
        np.testing.assert_allclose(r.loads, g["loads"][keep])
    # Imposing the rig's wiring on it gives the swapped commands: what scoring would get wrong.
    forced = load_recordings(d, mapping=RIG_MAPPING)
    assert not np.array_equal(forced[0].actions, recs[0].actions)


def test_commands_the_fingers_do_not_follow_are_refused(tmp_path: Path):
    d, _ = _session_dir(tmp_path / "random", random_actions=True)
    with pytest.raises(RecordingError, match="which servo drives which finger") as err:
        load_recordings(d)
    assert "pass mapping=" in str(err.value) and "random" in str(err.value)


def test_object_names_with_a_suffix(tmp_path: Path):
    assert object_radius_from_name("cyl35") == pytest.approx(0.0175)
    assert object_radius_from_name("cyl35_red") == pytest.approx(0.0175)
    assert object_radius_from_name("cyl22.5-blue") == pytest.approx(0.01125)
    for bad in ("box35", "cyl", "cyl0", "35cyl"):
        with pytest.raises(ValueError, match="does not give its size"):
            object_radius_from_name(bad)
    d, _ = _session_dir(tmp_path / "red", obj="cyl35_red")
    recs = load_recordings(d)
    assert all(r.object_radius == pytest.approx(0.0175) for r in recs)
    assert {r.session for r in recs} == {"cyl35_red:test path"}
    d2, _ = _session_dir(tmp_path / "box", obj="box35")
    with pytest.raises(RecordingError, match=r"a\.npz.*does not give its size"):
        load_recordings(d2)


def test_a_second_hand_is_its_own_session(tmp_path: Path):
    """Files that name their hand are fitted per hand: two hands of one rig with one object do
    not share a frame or a wiring."""
    d = tmp_path / "two"
    d.mkdir()
    for name, seed, hand, origin in (("a", 21, "red", (0.024, 0.021)),
                                     ("b", 22, "blue", (0.030, 0.015))):
        g = _synthetic(300, origin, 0.0, seed)
        _write(d / f"{name}.npz", g["states"], g["actions"], _meta("cyl35", hand=hand))
    recs = load_recordings(d)
    assert {r.session for r in recs} == {"cyl35:red:test path", "cyl35:blue:test path"}
    assert recs[0].frame is not recs[1].frame
    assert abs(recs[0].frame.origin[0] - recs[1].frame.origin[0]) > 0.005
