"""Open-loop replay: recorded command sequences fed through a world, scored against the real hand.

The judge of a simulator of the T42 is what it predicts over time, beside what trivial rules
predict. From each recording, every :data:`REPLAY_EVERY` recorder rows (2 s), a *window* starts
at the recorded object position with the hand at the calibrated actuation there
(:func:`t42_env.actuation_calibration.anchored_actuation`); the recorded commands are then
replayed open loop, one recorder row (0.1 s) at a time, and the predicted position is compared
with the
recorded one after each horizon of :data:`REPLAY_HORIZONS` (1, 3 and 10 s) that the window's
clean rows reach. Commands reach the rig's servos :data:`COMMAND_LATENCY` rows after they were
recorded.

Predictors (each maps windows to positions after every row, and whether the object is held):

- :class:`WorldReplay` — a world's dynamics: the energy flow of :mod:`t42_env.dynamics`
  (:func:`~t42_env.dynamics.flow_track`) with given :class:`~t42_env.dynamics.FlowParams`;
- :func:`persistence` — the object stays where the window started;
- :func:`constant_velocity` — it keeps the mean velocity of the second before the window;
- :class:`ActionDrift` — each action class moves it by its mean one-row displacement on the
  training runs (a state-blind rule of 2 numbers per class);
- :class:`NearestNeighbours` — a learned transition model (k nearest neighbours of the
  training runs' transitions, features after Sintov et al.: object position, actuator
  positions, servo loads), the data-driven reference a physics model should approach.

Scores per horizon (:func:`replay_scores`): the median and 90th percentile of the position
error, its ratio to persistence's, the share of windows where the predictor beats persistence,
and false drops (the predictor lost an object the real hand still held: every window's object
is tracked to its end). The real object's direction over each window is scored per axis beside
the trivial rules of :data:`TRIVIAL_RULES`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from t42_env.actuation_calibration import anchored_actuation, command_scale
from t42_env.dynamics import FlowParams, flow_track
from t42_env.hand import HandParams
from t42_env.maps import EnergyMapLibrary
from t42_env.recordings import BACKDRIVE_PER_LOAD_COUNT, RECORDER_RATE_HZ, Recording

Array = NDArray[np.float64]

REPLAY_HORIZONS: tuple[int, ...] = (10, 30, 100)
"""Recorder rows after which a replay is scored: 1, 3 and 10 s at 10 Hz."""
REPLAY_EVERY = 20
"""Recorder rows (2 s) between window starts."""
VELOCITY_ROWS = 10
"""Rows (1 s) before a window whose mean velocity :func:`constant_velocity` continues."""
COMMAND_LATENCY = 5
"""Recorder rows (0.5 s) by which the rig's servos follow its recorded commands: its actor
applies the current command every 4th row (2.5 Hz) of a sequence published independently of
the recorder, and the servo loads respond 4–6 rows after a switch (data README,
:data:`t42_env.fidelity.ACTION_LAG`). A replay applies each command that much later — a
property of the recording rig, not of the hand."""
REPLAY_ACTUATION_VALUES: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(11))
"""Per-finger actuation values of a replayed world's library: the env's 0.1 … 1.0 and 0, since
the recorded hands go below the env's loosest command (a finger at 0–0.1 is not the same as
one at 0.1 where the object pushes it open)."""
REPLAY_GRID_SPACING = 0.002
"""m: map grid of a replayed world's library (the recorded positions' tracker noise is
0.2 mm; 2 mm cells keep a replay of three objects within a minute cold)."""
CLEAR_MOTION = 1.0e-3
"""m: a window's displacement component counts as clear motion above 1 mm (as the fidelity
scores' direction of motion)."""


@dataclass(frozen=True)
class ReplayWindows:
    """Windows of one recording: start rows ``start`` (W,) into its kept rows, each with
    ``length`` (W,) clean rows after it (at most the longest horizon), the recorded positions
    ``real`` (W, H + 1, 2) m from the start on (NaN past the window's length), the calibrated
    start actuation ``actuation`` (W, 2), the servos' pairs ``path`` (W, H, 2) after each row
    (the start actuation plus the recorded increments as they reach the servos, in the model's
    units, within [0, 1]), the rig's ``actions`` (W, H, 2) as they reach the servos in each row
    and the servo ``loads`` (W, 2) at the start."""

    recording: Recording
    start: NDArray[np.int64]
    length: NDArray[np.int64]
    real: Array
    actuation: Array
    path: Array
    actions: Array
    loads: Array

    @property
    def n_windows(self) -> int:
        """Number of windows W."""
        return int(self.start.size)

    @property
    def origin(self) -> Array:
        """(W, 2) recorded start positions, m."""
        return self.real[:, 0]


def replay_windows(
    hand: HandParams, rec: Recording, *, horizon: int = max(REPLAY_HORIZONS),
    every: int = REPLAY_EVERY, backdrive: float = BACKDRIVE_PER_LOAD_COUNT,
    latency: int = COMMAND_LATENCY,
) -> ReplayWindows:
    """The windows of ``rec`` (see the module docstring): a start every ``every`` file rows
    whose next row is clean, reaching up to ``horizon`` clean rows; the start actuation
    calibrated with ``backdrive`` rad of spool per load count, the commands reaching the
    servos ``latency`` rows after they were recorded (those still on their way at the start
    arrive during the window)."""
    rows = rec.row_index
    n = rec.n_steps
    # Clean run length after each kept row: how many following kept rows are consecutive.
    step_ok = np.diff(rows) == 1
    run = np.zeros(n, dtype=np.int64)
    for k in range(n - 2, -1, -1):
        run[k] = run[k + 1] + 1 if step_ok[k] else 0
    start = np.flatnonzero((rows % every == 0) & (run >= 1))
    length = np.minimum(run[start], horizon)
    act = anchored_actuation(hand, rec, backdrive=backdrive)
    scale = command_scale(hand)
    steps = np.arange(horizon + 1)
    idx = np.minimum(start[:, None] + steps, n - 1)
    inside = steps[None, :] <= length[:, None]
    real = np.where(inside[..., None], rec.object_xy[idx], np.nan)
    change = rec.actuation_change * scale
    a0 = act[start]
    # The calibration sees where the servos are; the commands they follow are `latency` old.
    lagged = np.clip(idx - latency, 0, None)
    path = a0[:, None, :] + change[lagged[:, 1:]] - change[lagged[:, :1]]
    path = np.clip(path, 0.0, 1.0)
    actions = np.where(inside[:, 1:, None], rec.actions[lagged[:, :-1]], 0.0)
    return ReplayWindows(rec, start, length, real, a0, path, actions, rec.loads[start])


Prediction = tuple[Array, NDArray[np.bool_]]
"""Positions (W, H + 1, 2) m from the start on, and held (W, H + 1)."""
Predictor = Callable[[ReplayWindows], Prediction]


def persistence(win: ReplayWindows) -> Prediction:
    """The object stays where the window started."""
    horizon = win.path.shape[1]
    pos = np.repeat(win.origin[:, None], horizon + 1, axis=1)
    return pos, np.ones(pos.shape[:2], dtype=bool)


def constant_velocity(win: ReplayWindows, rows: int = VELOCITY_ROWS) -> Prediction:
    """The object keeps the mean velocity of the ``rows`` recorded rows before the window (of
    as many clean ones as there are; none: it stays)."""
    rec = win.recording
    back = np.maximum(win.start - rows, 0)
    # Only rows in the same clean stretch: file rows exactly (start − back) apart.
    same = rec.row_index[win.start] - rec.row_index[back] == win.start - back
    back = np.where(same, back, win.start)
    span = np.maximum(win.start - back, 1)
    v = (rec.object_xy[win.start] - rec.object_xy[back]) / span[:, None]
    steps = np.arange(win.path.shape[1] + 1)
    pos = win.origin[:, None] + steps[None, :, None] * v[:, None]
    return pos, np.ones(pos.shape[:2], dtype=bool)


def _classes(actions: Array) -> list[tuple[float, float]]:
    return [tuple(a) for a in np.unique(actions.reshape(-1, 2), axis=0).tolist()]


def _lagged_transitions(rec: Recording, latency: int
                        ) -> tuple[NDArray[np.int64], NDArray[np.int64], Array]:
    """One-row transitions (i0, i1) of ``rec`` and the command that reaches the servos over
    each: the one recorded ``latency`` rows before (rows with no such command are left out)."""
    i0, i1 = rec.transitions(1)
    known = i0 >= latency
    i0, i1 = i0[known], i1[known]
    return i0, i1, rec.actions[i0 - latency]


class ActionDrift:
    """Each action class moves the object by its mean one-row displacement on the training
    runs (``drift``: class (left, right) → (dx, dy) m per row; unknown classes do not move),
    the class being the command that reaches the servos over the row (``latency``)."""

    def __init__(self, training: Sequence[Recording], *,
                 latency: int = COMMAND_LATENCY) -> None:
        sums: dict[tuple[float, float], Array] = {}
        counts: dict[tuple[float, float], int] = {}
        for rec in training:
            i0, i1, acts = _lagged_transitions(rec, latency)
            d = rec.object_xy[i1] - rec.object_xy[i0]
            for c in _classes(acts):
                m = np.all(acts == c, axis=1)
                sums[c] = sums.get(c, 0.0) + d[m].sum(axis=0)
                counts[c] = counts.get(c, 0) + int(m.sum())
        self.drift = {c: sums[c] / counts[c] for c in sums}

    def __call__(self, win: ReplayWindows) -> Prediction:
        step = np.zeros(win.actions.shape)
        for c, d in self.drift.items():
            step[np.all(win.actions == c, axis=-1)] = d
        pos = win.origin[:, None] + np.concatenate(
            [np.zeros((win.n_windows, 1, 2)), np.cumsum(step, axis=1)], axis=1)
        return pos, np.ones(pos.shape[:2], dtype=bool)

    def as_dict(self) -> dict[str, list[float]]:
        """The rule's numbers, m per row, by class."""
        return {f"({c[0]:+g}, {c[1]:+g})": d.tolist() for c, d in sorted(self.drift.items())}


KNN_NEIGHBOURS = 50
"""Neighbours :class:`NearestNeighbours` averages (its training transitions are one-row
steps, so the average also filters the tracker's ≈ 0.2 mm per-frame noise)."""
KNN_SCALES = np.array([1e3, 1e3, 1e2, 1e2, 1e-1, 1e-1])
"""Feature scales of :class:`NearestNeighbours`: object position in mm, actuation in units of
0.01, loads in units of 10 counts (comparable spreads across the features)."""


class NearestNeighbours:
    """A learned one-row transition model: per action class, the mean next-row change of
    (object position, loads) over the ``k`` training transitions nearest in (object position,
    actuation, loads), scaled by :data:`KNN_SCALES`. Rolled out open loop: the actuation
    follows the commands, position and loads the model."""

    def __init__(self, hand: HandParams, training: Sequence[Recording], *,
                 k: int = KNN_NEIGHBOURS, backdrive: float = BACKDRIVE_PER_LOAD_COUNT,
                 latency: int = COMMAND_LATENCY) -> None:
        from scipy.spatial import cKDTree

        self.k = k
        feats, deltas, acts = [], [], []
        for rec in training:
            f = self._features(rec.object_xy, anchored_actuation(hand, rec, backdrive=backdrive),
                               rec.loads)
            i0, i1, a = _lagged_transitions(rec, latency)
            feats.append(f[i0])
            deltas.append(f[i1] - f[i0])
            acts.append(a)
        x, y, a = np.concatenate(feats), np.concatenate(deltas), np.concatenate(acts)
        self.trees = {}
        for c in _classes(a):
            m = np.all(a == c, axis=1)
            if m.sum() >= k:
                self.trees[c] = (cKDTree(x[m]), y[m])

    @staticmethod
    def _features(xy: Array, actuation: Array, loads: Array) -> Array:
        return np.column_stack([xy, actuation, loads]) * KNN_SCALES

    def __call__(self, win: ReplayWindows) -> Prediction:
        horizon = win.path.shape[1]
        f = self._features(win.origin, win.actuation, win.loads)
        out = np.empty((win.n_windows, horizon + 1, 2))
        out[:, 0] = win.origin
        for j in range(horizon):
            acts = win.actions[:, j]
            d = np.zeros_like(f)
            for c in _classes(acts):
                m = np.all(acts == c, axis=1)
                if c in self.trees:
                    tree, y = self.trees[c]
                    _, idx = tree.query(f[m], k=self.k)
                    d[m] = y[idx].mean(axis=1)
            f = f + d
            f[:, 2:4] = win.path[:, j] * KNN_SCALES[2:4]  # the actuation follows the commands
            out[:, j + 1] = f[:, :2] / KNN_SCALES[:2]
        return out, np.ones(out.shape[:2], dtype=bool)


class WorldReplay:
    """A world's dynamics as a predictor: the energy flow with ``params`` on each recording's
    object (its library from the cache: ``grid_spacing`` m, ``actuation_values``; ``None``:
    the env's defaults), one recorder row per control period (the commands are the recorded
    increments, far below what the servos can follow in a row, so the servo speed does not
    limit them)."""

    def __init__(self, hand: HandParams, params: FlowParams = FlowParams(), *,
                 grid_spacing: float | None = REPLAY_GRID_SPACING,
                 actuation_values: Sequence[float] | None = REPLAY_ACTUATION_VALUES,
                 progress: bool = False) -> None:
        self.hand = hand
        self.params = dataclasses.replace(params, control_period=1.0 / RECORDER_RATE_HZ,
                                          actuation_ramp=True)
        self.grid_spacing = grid_spacing
        self.actuation_values = actuation_values
        self.progress = progress
        self._libraries: dict[float, EnergyMapLibrary] = {}

    def library(self, radius: float) -> EnergyMapLibrary:
        """The world's library for an object of ``radius`` m (built or loaded once)."""
        if radius not in self._libraries:
            kw: dict[str, object] = {}
            if self.grid_spacing is not None:
                kw["grid_spacing"] = self.grid_spacing
            if self.actuation_values is not None:
                kw["actuation_values"] = self.actuation_values
            self._libraries[radius], _ = EnergyMapLibrary.cached(self.hand, radius,
                                                                 progress=self.progress, **kw)
        return self._libraries[radius]

    def __call__(self, win: ReplayWindows) -> Prediction:
        lib = self.library(win.recording.object_radius)
        lo, hi = float(lib.actuations.min()), float(lib.actuations.max())
        start = np.clip(win.actuation, lo, hi)
        path = np.clip(win.path, lo, hi)
        out = np.empty((win.n_windows, path.shape[1] + 1, 2))
        held = np.ones(out.shape[:2], dtype=bool)
        out[:, 0] = win.origin
        inside = lib.contains(win.origin)
        if inside.any():
            pos, ok = flow_track(lib, win.origin[inside], start[inside], path[inside],
                                 self.params)
            out[inside, 1:] = pos
            held[inside, 1:] = ok
        held[~inside] = False  # outside the world's grid: it holds nothing there
        out[~inside] = win.origin[~inside, None]
        return out, held


TRIVIAL_RULES: dict[str, str] = {
    "x": "toward the finger that opens relative to the other: sign(Σ (command_left − "
         "command_right)) over the window",
    "y": "toward the palm: always −1",
}
"""The one-line rules every direction score is printed beside."""


def trivial_direction(commands: Array) -> Array:
    """The rules of :data:`TRIVIAL_RULES` for windows of commanded increments ``commands``
    (W, H, 2) (left, right): (W, 2) predicted signs of the x and y motion."""
    c = np.asarray(commands, dtype=float).sum(axis=1)
    return np.column_stack([np.sign(c[:, 0] - c[:, 1]), -np.ones(c.shape[0])])


def replay_scores(
    windows: Sequence[ReplayWindows], predictions: Mapping[str, Sequence[Prediction]],
    *, horizons: Sequence[int] = REPLAY_HORIZONS, clear: float = CLEAR_MOTION,
) -> dict[str, object]:
    """Scores (JSON-ready) of every predictor on the same windows: per horizon (in s) the
    position error's median and 90th percentile (mm), its ratio to persistence's median, the
    share of windows it beats persistence in, false drops, and the direction of motion per axis
    (windows that moved clearly) beside the trivial rules. ``predictions[name][r]`` is the
    predictor's output on ``windows[r]``."""
    out: dict[str, object] = {"n_recordings": len(windows), "trivial_rules": TRIVIAL_RULES,
                              "horizons": {}}
    for h in horizons:
        ends, real, start = _at_horizon(windows, h)
        moved = real - start
        stay = np.linalg.norm(moved, axis=1)
        rules = np.concatenate([trivial_direction(w.actions[e, :h])
                                for w, e in zip(windows, ends, strict=True)])
        row: dict[str, object] = {"n_windows": int(real.shape[0])}
        for name, preds in predictions.items():
            pos, held = _predicted(preds, ends, h)
            err = np.linalg.norm(pos - real, axis=1)
            row[name] = {
                "median_mm": 1e3 * float(np.median(err)) if err.size else None,
                "p90_mm": 1e3 * float(np.percentile(err, 90)) if err.size else None,
                "ratio_to_persistence": (float(np.median(err) / np.median(stay))
                                         if err.size and np.median(stay) > 0 else None),
                "beats_persistence": float(np.mean(err < stay)) if err.size else None,
                "false_drops": float(np.mean(~held)) if held.size else None,
                "direction": _directions(pos - start, moved, clear),
            }
        row["trivial_rules"] = _directions(rules, moved, clear)
        out["horizons"][f"{h / RECORDER_RATE_HZ:g}"] = row
    return out


def _at_horizon(windows: Sequence[ReplayWindows], h: int
                ) -> tuple[list[NDArray[np.bool_]], Array, Array]:
    """The windows whose clean rows reach ``h`` (a mask per recording), and their recorded
    positions after ``h`` rows and at the start, (n, 2) m each, concatenated."""
    ends = [w.length >= h for w in windows]
    real = np.concatenate([w.real[e, h] for w, e in zip(windows, ends, strict=True)])
    start = np.concatenate([w.origin[e] for w, e in zip(windows, ends, strict=True)])
    return ends, real, start


def _predicted(preds: Sequence[Prediction], ends: Sequence[NDArray[np.bool_]], h: int
               ) -> tuple[Array, NDArray[np.bool_]]:
    """A predictor's positions (n, 2) m and held flags (n,) after ``h`` rows on the windows
    ``ends`` selects (:func:`_at_horizon`)."""
    pos = np.concatenate([p[0][e, h] for p, e in zip(preds, ends, strict=True)])
    held = np.concatenate([p[1][e, h] for p, e in zip(preds, ends, strict=True)])
    return pos, held


def scores_by_start_load(
    windows: Sequence[ReplayWindows], predictions: Mapping[str, Sequence[Prediction]],
    *, horizon: int = max(REPLAY_HORIZONS), bins: int = 4,
) -> dict[str, object]:
    """Where a predictor wins and loses, split by how hard the hand grips at a window's start:
    ``horizon_s`` and ``bins``, the windows reaching ``horizon`` rows in ``bins`` quantile
    bins of the start's summed servo load magnitude (counts), each with its load range, the
    real displacement's median (mm) and per predictor the median error (mm) and the share of
    windows it beats persistence in.
    The bins partition the windows (ties at an edge go to the lower bin)."""
    ends, real, start = _at_horizon(windows, horizon)
    load = np.concatenate([np.abs(w.loads[e]).sum(axis=1)
                           for w, e in zip(windows, ends, strict=True)])
    stay = np.linalg.norm(real - start, axis=1)
    rows: list[dict[str, object]] = []
    out: dict[str, object] = {"horizon_s": horizon / RECORDER_RATE_HZ, "bins": rows}
    if load.size == 0:
        return out
    edges = np.quantile(load, np.linspace(0.0, 1.0, bins + 1))
    which = np.clip(np.searchsorted(edges, load, side="left") - 1, 0, bins - 1)
    errors = {name: np.linalg.norm(_predicted(preds, ends, horizon)[0] - real, axis=1)
              for name, preds in predictions.items()}
    for b in range(bins):
        sel = which == b
        if not sel.any():
            continue
        rows.append({
            "load_counts": [float(load[sel].min()), float(load[sel].max())],
            "n_windows": int(sel.sum()),
            "real_displacement_median_mm": 1e3 * float(np.median(stay[sel])),
            **{name: {"median_mm": 1e3 * float(np.median(err[sel])),
                      "beats_persistence": float(np.mean(err[sel] < stay[sel]))}
               for name, err in errors.items()},
        })
    return out


def _directions(predicted: Array, real: Array, clear: float) -> dict[str, object]:
    """Share of windows whose x / y direction ``predicted`` gets right where the real object
    moved clearly on that axis (a zero or undefined prediction is a miss)."""
    out: dict[str, object] = {}
    for ax, label in ((0, "x"), (1, "y")):
        use = np.abs(real[:, ax]) > clear
        with np.errstate(invalid="ignore"):
            hits = np.sign(predicted[use, ax]) == np.sign(real[use, ax])
        out[label] = float(np.mean(hits)) if use.any() else None
        out[f"n_{label}"] = int(use.sum())
    return out


def replay_objective(scores: Mapping[str, object], name: str = "world") -> float:
    """Lower is better: predictor ``name``'s median error over persistence's, averaged over
    the horizons of :func:`replay_scores`' ``scores`` (what ``t42 identify`` minimises)."""
    rows = scores["horizons"].values()  # type: ignore[union-attr]
    return float(np.mean([row[name]["ratio_to_persistence"] for row in rows]))


def replay(
    hand: HandParams, recordings: Sequence[Recording], predictors: Mapping[str, Predictor],
    *, horizons: Sequence[int] = REPLAY_HORIZONS, every: int = REPLAY_EVERY,
    backdrive: float = BACKDRIVE_PER_LOAD_COUNT, latency: int = COMMAND_LATENCY,
) -> tuple[list[ReplayWindows], dict[str, list[Prediction]], dict[str, object]]:
    """Windows of ``recordings`` (calibrated with ``backdrive``, :func:`replay_windows`),
    every predictor's output on them, and :func:`replay_scores` (persistence is always among
    the predictors: every ratio is to it)."""
    windows = [replay_windows(hand, r, horizon=max(horizons), every=every, backdrive=backdrive,
                              latency=latency) for r in recordings]
    windows = [w for w in windows if w.n_windows]
    predictors = {"persistence": persistence, **predictors}
    predictions = {name: [p(w) for w in windows] for name, p in predictors.items()}
    return windows, predictions, replay_scores(windows, predictions, horizons=horizons)
