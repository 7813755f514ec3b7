"""The MuJoCo twin's contact parameters, identified by open-loop replay (``t42 identify --twin``).

The energy world's servo stiffness and calibration are fitted by replaying the training runs
open loop (:func:`t42_env.identification.fit_by_replay`); this is the same judge for the twin
(:class:`t42_env.twin.fidelity.TwinReplay`): the objective is
:func:`t42_env.replay.replay_objective`, the twin's median position error over persistence's,
averaged over 1, 3 and 10 s, on windows of the training runs.

A replay of the twin costs MuJoCo time (≈ 5 ms per recorder row on one core), not a library,
so the search is a coarse profile over a grid in *stages*: the product of the first stage's
values (pad friction × servo stiffness by default), then each later stage's values with every
other parameter at the best found so far. Parameters (SI):

- ``finger_friction``: pad–object friction coefficient (:attr:`TwinParams.finger_friction`);
- ``table_friction``: table–object friction coefficient (:attr:`TwinParams.table_friction`);
- ``object_mass``: kg (:attr:`TwinParams.object_mass`);
- ``servo_stiffness``: K, N·m/rad (:attr:`TwinParams.servo_stiffness`, the twin's servo; the
  energy model's is :attr:`HandParams.servo_stiffness`).

Evaluations with the same parameters are run once. The report (JSON-ready) holds every
evaluation, the best, and, given held-out runs, the twin beside the energy world, persistence,
the per-action drift and the kNN transition model on them.
"""

from __future__ import annotations

import itertools
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence

from t42_env.hand import HandParams
from t42_env.recordings import (
    BACKDRIVE_PER_LOAD_COUNT,
    RECORDED_ACTUATOR_TRAVEL,
    TORQUE_PER_LOAD_COUNT,
    Recording,
)
from t42_env.replay import (
    REPLAY_EVERY,
    ActionDrift,
    NearestNeighbours,
    Prediction,
    ReplayWindows,
    WorldReplay,
    persistence,
    replay_objective,
    replay_scores,
    replay_windows,
)
from t42_env.twin.fidelity import TwinReplay
from t42_env.twin.model import SOURCED_TWIN, TwinParams, servo_actuator, twin_hand

TWIN_PARAMETERS: dict[str, str] = {
    "finger_friction": "pad–object friction coefficient",
    "table_friction": "table–object friction coefficient",
    "object_mass": "kg",
    "servo_stiffness": "N·m/rad",
}
"""The parameters :func:`fit_twin_by_replay` searches, with their units."""

FRICTION_ALTERNATIVES = (0.5, 1.16, 2.0)
"""Pad friction coefficients of the first stage: the Gazebo T42 model's 1.16 and a factor
≈ 2 either way."""
TABLE_FRICTION_ALTERNATIVES = (0.1, 0.3, 0.6, 1.0)
"""Table friction coefficients of the second stage (the estimate 0.3 among them)."""
OBJECT_MASS_ALTERNATIVES = (0.010, 0.020, 0.050)
"""kg, object masses of the third stage (the estimate 20 g among them)."""
TWIN_FIT_EVERY = 150
"""Recorder rows (15 s) between the training windows' starts: 143 windows (12 665 replayed
rows) on the default training split, one evaluation 1–2.5 min on one loaded core, so that the
default grid's 11 evaluations and the held-out comparison (windows every
:data:`t42_env.replay.REPLAY_EVERY` rows, as ``t42 fidelity``'s) take ≈ 30 min
(``docs/design/twin.md``)."""

Grid = Sequence[Mapping[str, Sequence[float]]]
"""Stages of a twin grid: per stage, parameter name → the values it tries."""
Progress = Callable[[str], None]


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def load_based_servo_stiffness(recordings: Sequence[Recording]) -> float:
    """K, N·m/rad, from the transmission fit's back-drive per load count on ``recordings``
    (the left finger's, as :func:`t42_env.identification.identify`) and the torque-per-count
    estimate :data:`t42_env.recordings.TORQUE_PER_LOAD_COUNT`: ``t42 identify``'s load-based
    stiffness (``docs/identification.json``: ``replay.load_based_servo_stiffness``)."""
    from t42_env.identification import fit_transmission

    # Only the command travel of the hand enters the regression: the rig's own.
    fit = fit_transmission(recordings, HandParams.t42().replace(
        actuator_travel=RECORDED_ACTUATOR_TRAVEL))
    left = fit.get("left")
    if left is None or not left["backdrive_rad_per_load_count"] > 0:
        raise ValueError("the recordings give no positive back-drive per load count (too few "
                         "taut rows): no load-based servo stiffness")
    return TORQUE_PER_LOAD_COUNT / float(left["backdrive_rad_per_load_count"])


def default_twin_grid(hand: HandParams, load_based_stiffness: float) -> list[dict[str, tuple]]:
    """The default stages: pad friction (:data:`FRICTION_ALTERNATIVES`) × servo stiffness
    {``hand``'s, ``load_based_stiffness``} (N·m/rad), then table friction
    (:data:`TABLE_FRICTION_ALTERNATIVES`), then object mass (:data:`OBJECT_MASS_ALTERNATIVES`,
    kg), each at the best so far."""
    return [
        {"finger_friction": FRICTION_ALTERNATIVES,
         "servo_stiffness": (float(hand.servo_stiffness), float(load_based_stiffness))},
        {"table_friction": TABLE_FRICTION_ALTERNATIVES},
        {"object_mass": OBJECT_MASS_ALTERNATIVES},
    ]


def validate_grid(grid: Grid) -> list[dict[str, tuple[float, ...]]]:
    """``grid`` as lists of floats, or a ``ValueError`` saying what is wrong with it: no stage,
    an empty stage, an unknown parameter, no values, a value that is not a finite number, a
    negative friction coefficient, a mass or stiffness ≤ 0, a value twice in one list."""
    if isinstance(grid, Mapping):
        raise ValueError("the twin grid is a sequence of stages (name → values each), got one "
                         "mapping: wrap it in a list")
    stages = list(grid)
    if not stages:
        raise ValueError("the twin grid has no stage: nothing to search")
    out = []
    for s, stage in enumerate(stages):
        if not isinstance(stage, Mapping) or not stage:
            raise ValueError(f"twin grid stage {s} must be a non-empty mapping of parameter → "
                             f"values, got {stage!r}")
        clean: dict[str, tuple[float, ...]] = {}
        for name, values in stage.items():
            if name not in TWIN_PARAMETERS:
                raise ValueError(f"twin grid stage {s}: unknown parameter {name!r} (known: "
                                 f"{', '.join(TWIN_PARAMETERS)})")
            if isinstance(values, str) or not isinstance(values, Sequence) or not values:
                raise ValueError(f"twin grid stage {s}: {name} needs a non-empty sequence of "
                                 f"values, got {values!r}")
            vals = []
            for v in values:
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(f"twin grid stage {s}: {name} = {v!r} is not a finite "
                                     "number")
                if name.endswith("friction") and v < 0:
                    raise ValueError(f"twin grid stage {s}: {name} = {v!r}: a friction "
                                     "coefficient must be ≥ 0")
                if not name.endswith("friction") and v <= 0:
                    raise ValueError(f"twin grid stage {s}: {name} = {v!r} "
                                     f"{TWIN_PARAMETERS[name]} must be > 0")
                vals.append(float(v))
            if len(set(vals)) != len(vals):
                raise ValueError(f"twin grid stage {s}: {name} lists a value twice: {vals}")
            clean[name] = tuple(vals)
        out.append(clean)
    return out


def _twin_params(base: TwinParams, point: Mapping[str, float]) -> TwinParams:
    """``base`` with the point's parameters (all four of :data:`TWIN_PARAMETERS`)."""
    return base.replace(**point)


def _summary(scores: Mapping[str, object], name: str) -> dict[str, dict[str, float | None]]:
    """Per horizon, predictor ``name``'s median and p90 error (mm), ratio to persistence,
    share of windows beating persistence and false drops."""
    keys = ("median_mm", "p90_mm", "ratio_to_persistence", "beats_persistence", "false_drops")
    return {h: {k: row[name][k] for k in keys}
            for h, row in scores["horizons"].items()}  # type: ignore[union-attr]


def _windows(hand: HandParams, recordings: Sequence[Recording], every: int
             ) -> list[ReplayWindows]:
    wins = [replay_windows(hand, r, every=every, backdrive=BACKDRIVE_PER_LOAD_COUNT)
            for r in recordings]
    return [w for w in wins if w.n_windows]


AT_REST_EVERY = 400
"""Recorder rows (40 s) between the training windows whose starts :func:`at_rest` holds
(62 starts on the default training split)."""
AT_REST_HOLD = 2.0
"""s: how long :func:`at_rest` holds the start actuation; the drift is measured over its
last 0.2 s control period."""
AT_REST_DRIFT = 1.0e-4
"""m per 0.2 s (0.5 mm/s): a held object moving more than this is still moving (the bound of
``tests/test_twin.py``'s at-rest check)."""
AT_REST_MAX_SHARE = 0.05
"""The share of held starts allowed to move more than :data:`AT_REST_DRIFT`."""


def at_rest(hand: HandParams, windows: Sequence[ReplayWindows], params: TwinParams
            ) -> dict[str, object]:
    """Whether the twin ``params`` keeps a held object still, as the real hand does ("it
    moves when the actuation changes and stays put when it does not", ``docs/design/
    sticking-pads.md``): from each window's start (the fingers at the energy model's
    equilibrium, as :class:`~t42_env.twin.fidelity.TwinReplay` starts), the start actuation is
    held :data:`AT_REST_HOLD` s and the object's displacement over the last 0.2 s measured.
    Returns the number of starts, that drift (mm: median, p90, max), the share of starts
    moving more than :data:`AT_REST_DRIFT` and ``at_rest``: that share at most
    :data:`AT_REST_MAX_SHARE`."""
    import numpy as np

    from t42_env.energy import hand_equilibrium
    from t42_env.twin.backend import TwinHand

    h = twin_hand(hand, params)
    models: dict[float, TwinHand] = {}
    drift = []
    period = 0.2
    for w in windows:
        r = w.recording.object_radius
        for k in range(w.n_windows):
            p, a = w.origin[k], w.actuation[k]
            eq = hand_equilibrium(h, r, p[None], a)
            if not eq.feasible[0]:
                continue
            if r not in models:
                models[r] = TwinHand(h, r, params)
            twin = models[r]
            twin.set_state(eq.q_left[0], eq.q_right[0], a, p)
            twin.run(a, AT_REST_HOLD - period)
            before = twin.object_position
            twin.run(a, period)
            drift.append(float(np.linalg.norm(twin.object_position - before)))
    if not drift:
        raise ValueError("no window start the model can place: nothing to hold at rest")
    d = np.array(drift)
    share = float(np.mean(d > AT_REST_DRIFT))
    return {"n_starts": int(d.size),
            "drift_mm": [1e3 * float(v) for v in np.percentile(d, [50, 90, 100])],
            "moving_share": share, "at_rest": share <= AT_REST_MAX_SHARE}


def fit_twin_by_replay(
    hand: HandParams,
    train_recordings: Sequence[Recording],
    grid: Grid | None = None,
    every: int = TWIN_FIT_EVERY,
    *,
    base: TwinParams = SOURCED_TWIN,
    held_out: Sequence[Recording] | None = None,
    held_out_every: int = REPLAY_EVERY,
    progress: Progress | None = _stderr,
) -> dict[str, object]:
    """Profile search of the twin's pad friction, table friction, object mass and servo
    stiffness by open-loop replay of ``train_recordings`` (windows every ``every`` recorder
    rows, calibrated as ``t42 fidelity``'s), scored by :func:`~t42_env.replay.replay_objective`
    of :class:`~t42_env.twin.fidelity.TwinReplay` (lower is better: 1 is persistence).

    ``grid``: stages (see the module docstring; default :func:`default_twin_grid` with the
    load-based stiffness of ``train_recordings``), starting from ``base`` (default: the
    sourced twin, :data:`~t42_env.twin.model.SOURCED_TWIN`) and its servo stiffness
    (``hand``'s where it sets none). ``hand``: the energy model the twin is built
    from (geometry, springs; its ``servo_stiffness`` is the energy world's). ``held_out``:
    also replay these (windows every ``held_out_every`` rows) with the best twin, ``base``'s
    twin, the energy world of ``hand`` (sticking pads), persistence, the per-action drift and
    the kNN model (both fitted on ``train_recordings``), and the best twin that failed the
    at-rest check, if it replayed better. ``progress``: receives a line per evaluation
    (default: stderr; ``None``: silent).

    Constrained as the energy world's fit is by its static fidelity: a candidate counts only
    if it keeps a held object at rest (:func:`at_rest`, on the training runs' starts every
    :data:`AT_REST_EVERY` rows); each stage goes on from the best such one.

    Everything is checked before the first replay (``ValueError``). Returns the report
    (JSON-ready): ``evaluations`` (each with its stage, parameters, objective, per-horizon
    scores, at-rest check and seconds), ``best`` (the lowest objective among those at rest;
    ``ValueError`` if none is), ``best_not_at_rest`` (the lowest among the others, if lower),
    ``base`` (the evaluation at ``base``'s parameters, if the grid reached them) and
    ``held_out``."""
    t_start = time.perf_counter()
    servo_actuator(hand)  # the twin models the compliant servo only
    if not isinstance(base, TwinParams):
        raise ValueError(f"base must be TwinParams, got {type(base).__name__}")
    for name, n in (("every", every), ("held_out_every", held_out_every)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{name} must be an integer ≥ 1 (recorder rows between window "
                             f"starts), got {n!r}")
    train = list(train_recordings)
    if not train:
        raise ValueError("no training recordings: nothing to replay")
    held = None if held_out is None else list(held_out)
    if held is not None and not held:
        raise ValueError("held_out is empty: give held-out recordings or None")
    for r in train + (held or []):
        if not isinstance(r, Recording):
            raise ValueError(f"recordings must be Recording objects, got {type(r).__name__}")
    stages = validate_grid(grid if grid is not None else default_twin_grid(
        hand, load_based_servo_stiffness(train)))
    start = {"finger_friction": base.finger_friction, "table_friction": base.table_friction,
             "object_mass": base.object_mass,
             "servo_stiffness": (base.servo_stiffness if base.servo_stiffness is not None
                                 else hand.servo_stiffness)}
    # Every candidate the grid can name must build (TwinParams checks its own ranges).
    for stage in stages:
        for name, values in stage.items():
            for v in values:
                _twin_params(base, {**start, name: v})
    windows = _windows(hand, train, every)
    if not windows:
        raise ValueError(f"no replay window in the training recordings at every = {every} "
                         "rows: nothing to score")
    stay = [persistence(w) for w in windows]
    rest_windows = _windows(hand, train, AT_REST_EVERY) or windows  # short runs: their own

    table: list[dict[str, object]] = []
    done: dict[tuple[float, ...], dict[str, object]] = {}
    names = tuple(TWIN_PARAMETERS)

    def evaluate(point: dict[str, float], stage: int) -> dict[str, object]:
        key = tuple(point[n] for n in names)
        if key in done:
            return done[key]
        t0 = time.perf_counter()
        params = _twin_params(base, point)
        rest = at_rest(hand, rest_windows, params)
        twin = TwinReplay(hand, params)
        preds: list[Prediction] = [twin(w) for w in windows]
        scores = replay_scores(windows, {"persistence": stay, "twin": preds})
        row: dict[str, object] = {"stage": stage, **point,
                                  "objective": replay_objective(scores, "twin"),
                                  "horizons": _summary(scores, "twin"),
                                  "at_rest": rest,
                                  "seconds": time.perf_counter() - t0}
        table.append(row)
        done[key] = row
        if progress is not None:
            med = " / ".join(f"{v['median_mm']:.2f}" for v in row["horizons"].values())
            progress(f"twin fit {len(table)} (stage {stage + 1}/{len(stages)}): pad μ "
                     f"{point['finger_friction']:g}, table μ {point['table_friction']:g}, "
                     f"mass {point['object_mass'] * 1e3:g} g, K {point['servo_stiffness']:.3f} "
                     f"N·m/rad: objective {row['objective']:.3f} (median {med} mm at 1 / 3 / "
                     f"10 s), " + ("at rest" if _settled(row) else
                                   f"not at rest ({rest['moving_share']:.0%} of held starts "
                                   "still moving)") + f", {row['seconds']:.0f} s")
        return row

    incumbent = dict(start)
    for s, stage in enumerate(stages):
        keys = list(stage)
        for combo in itertools.product(*(stage[k] for k in keys)):
            evaluate({**incumbent, **dict(zip(keys, combo, strict=True))}, s)
        settled = [r for r in table if _settled(r)]
        if settled:
            incumbent = {n: float(min(settled, key=lambda r: r["objective"])[n])
                         for n in names}
    settled = [r for r in table if _settled(r)]
    if not settled:
        raise ValueError("no twin of the grid keeps a held object at rest (at_rest): nothing "
                         "to choose")
    best = min(settled, key=lambda r: r["objective"])
    free = min(table, key=lambda r: r["objective"])
    base_key = tuple(start[n] for n in names)
    report: dict[str, object] = {
        "objective": "replay_objective of TwinReplay: median error over persistence's, "
                     "mean over 1, 3 and 10 s (lower is better; persistence = 1)",
        "training_recordings": [r.name for r in train],
        "every_rows": every,
        "n_windows": {h: row["n_windows"] for h, row in replay_scores(
            windows, {"persistence": stay})["horizons"].items()},
        "backdrive_rad_per_count": BACKDRIVE_PER_LOAD_COUNT,
        "energy_model_servo_stiffness": float(hand.servo_stiffness),
        "grid": [{k: list(v) for k, v in st.items()} for st in stages],
        "start": start,
        "at_rest_rule": {"every_rows": AT_REST_EVERY, "hold_s": AT_REST_HOLD,
                         "drift_m_per_0.2_s": AT_REST_DRIFT, "max_moving_share":
                         AT_REST_MAX_SHARE},
        "evaluations": table,
        "best": best,
        "best_not_at_rest": free if free is not best else None,
        "base": done.get(base_key),
    }
    if held is not None:
        report["held_out"] = _held_out(
            hand, train, held, held_out_every, base, start, {n: float(best[n]) for n in names},
            None if free is best else {n: float(free[n]) for n in names}, progress)
    report["seconds"] = time.perf_counter() - t_start
    return report


def _settled(row: Mapping[str, object]) -> bool:
    """Whether an evaluation's twin passed :func:`at_rest`."""
    return bool(row["at_rest"]["at_rest"])  # type: ignore[index]


def _held_out(hand: HandParams, train: Sequence[Recording], held: Sequence[Recording],
              every: int, base: TwinParams, start: Mapping[str, float],
              best: Mapping[str, float], free: Mapping[str, float] | None,
              progress: Progress | None) -> dict[str, object]:
    """The held-out comparison of :func:`fit_twin_by_replay` (``free``: the best twin not at
    rest, when it replayed the training runs better)."""
    t0 = time.perf_counter()
    windows = _windows(hand, held, every)
    twins = {"twin": _twin_params(base, best)}
    if dict(best) != dict(start):
        twins["twin_base"] = _twin_params(base, start)
    if free is not None:
        twins["twin_not_at_rest"] = _twin_params(base, free)
    predictors: dict[str, Callable[[ReplayWindows], Prediction]] = {
        name: TwinReplay(hand, params) for name, params in twins.items()}
    predictors.update({"world": WorldReplay(hand), "action_drift": ActionDrift(train),
                       "knn": NearestNeighbours(hand, train)})
    predictors = {"persistence": persistence, **predictors}
    if progress is not None:
        progress(f"held-out replay: {sum(w.n_windows for w in windows)} windows of "
                 f"{len(windows)} runs, predictors {', '.join(predictors)}")
    preds = {name: [p(w) for w in windows] for name, p in predictors.items()}
    scores = replay_scores(windows, preds)
    out = {
        "recordings": [r.name for r in held],
        "every_rows": every,
        "twin_params": dict(best),
        "twin_base_params": dict(start),
        "twin_not_at_rest_params": dict(free) if free is not None else None,
        "summary": {name: _summary(scores, name) for name in predictors},
        "objective": {name: replay_objective(scores, name) for name in predictors},
        "scores": scores,
        "seconds": time.perf_counter() - t0,
    }
    if progress is not None:
        obj = ", ".join(f"{n} {v:.3f}" for n, v in out["objective"].items())
        progress(f"held-out replay done in {out['seconds']:.0f} s: objective {obj}")
    out["start_transient"] = start_transient(hand, held, twins)
    return out


START_TRANSIENT_EVERY = 200
"""Recorder rows (20 s) between the windows :func:`start_transient` measures."""


def start_transient(hand: HandParams, recordings: Sequence[Recording],
                    twins: Mapping[str, TwinParams], *, every: int = START_TRANSIENT_EVERY
                    ) -> dict[str, object]:
    """Why a twin's replay starts off: on the windows of ``recordings`` (every ``every`` rows,
    those with a clean first second whose start the model can place), the fingers' net push
    on the object at the start, |γ| (N, the energy model's at the calibrated actuation), and
    per twin of ``twins`` (name → params) how far (mm, median and p90) it moves the object in
    the first recorder row (0.1 s) and the first second, the share of the first second's
    displacement done in the first row (median), the object's rotation in that row (deg,
    median) and the correlation of the first row's displacement with |γ|; beside the real
    object's displacements (the tracker's ≈ 0.2 mm noise included)."""
    import numpy as np

    from t42_env.energy import hand_equilibrium, hand_force
    from t42_env.twin.backend import TwinHand

    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an integer ≥ 1, got {every!r}")
    first = 10  # rows: the first second
    starts = []
    for w in _windows(hand, recordings, every):
        r = w.recording.object_radius
        for k in np.flatnonzero(w.length >= first):
            eq = hand_equilibrium(hand, r, w.origin[k][None], w.actuation[k])
            if eq.feasible[0]:
                starts.append((w, int(k), r))
    if not starts:
        raise ValueError("no window with a clean first second to measure the start on")
    real_1 = [np.linalg.norm(w.real[k, 1] - w.origin[k]) for w, k, _ in starts]
    real_10 = [np.linalg.norm(w.real[k, first] - w.origin[k]) for w, k, _ in starts]
    push = [float(np.linalg.norm(hand_force(hand, r, w.origin[k], w.actuation[k])))
            for w, k, r in starts]

    def mm(x: Sequence[float]) -> list[float]:
        return [1e3 * float(v) for v in np.percentile(x, [50, 90])]

    out: dict[str, object] = {"every_rows": every, "n_windows": len(starts),
                              "push_n": [float(v) for v in np.percentile(push, [50, 90])],
                              "real_first_row_mm": mm(real_1),
                              "real_first_second_mm": mm(real_10), "twins": {}}
    for name, params in twins.items():
        h = twin_hand(hand, params)
        models: dict[float, TwinHand] = {}
        d1, d10, yaw = [], [], []
        for w, k, r in starts:
            if r not in models:
                models[r] = TwinHand(h, r, params)
            twin = models[r]
            p = w.origin[k]
            eq = hand_equilibrium(h, r, p[None], w.actuation[k])
            twin.set_state(eq.q_left[0], eq.q_right[0], w.actuation[k], p)
            twin.run(w.path[k, 0], 0.1)
            d1.append(float(np.linalg.norm(twin.object_position - p)))
            yaw.append(abs(float(twin.object_yaw)))
            for row in range(1, first):
                twin.run(w.path[k, row], 0.1)
            d10.append(float(np.linalg.norm(twin.object_position - p)))
        out["twins"][name] = {
            "params": {n: getattr(params, n) for n in TWIN_PARAMETERS},
            "first_row_mm": mm(d1), "first_second_mm": mm(d10),
            "first_row_share_of_first_second": float(np.median(
                np.array(d1) / np.maximum(d10, 1e-9))),
            "first_row_rotation_deg": float(np.degrees(np.median(yaw))),
            "first_row_vs_push_correlation": float(np.corrcoef(push, d1)[0, 1]),
        }
    return out


__all__ = [
    "AT_REST_DRIFT",
    "AT_REST_EVERY",
    "AT_REST_HOLD",
    "AT_REST_MAX_SHARE",
    "FRICTION_ALTERNATIVES",
    "OBJECT_MASS_ALTERNATIVES",
    "START_TRANSIENT_EVERY",
    "TABLE_FRICTION_ALTERNATIVES",
    "TWIN_FIT_EVERY",
    "TWIN_PARAMETERS",
    "at_rest",
    "default_twin_grid",
    "fit_twin_by_replay",
    "load_based_servo_stiffness",
    "start_transient",
    "validate_grid",
]
