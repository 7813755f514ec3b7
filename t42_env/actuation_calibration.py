"""The recordings' absolute actuation: what the rig's servos were commanded, in the model's units.

The recordings do not contain the servos' absolute positions, only the commanded increments
(:data:`t42_env.recordings.ACTUATION_PER_STEP`, in the rig's units: :func:`command_scale`
converts them). The absolute actuation of a finger follows from the inextensible-tendon
relation the energy model uses: on rows where its tendon is taut, the command a equals
(θ(q_observed) + back-drive)/travel, the back-drive being what the rig's servo and tendon give
way under the recorded load (:data:`t42_env.recordings.BACKDRIVE_PER_LOAD_COUNT` rad per count).
:func:`actuation_estimate` calibrates one offset per finger from a run's first taut rows;
:func:`anchored_actuation` re-anchors it along the run from the taut rows seen so far. Both are
bounded to the command's range [0, 1]: a command below 0 leaves the tendon as slack as 0 does.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from t42_env.hand import HandParams
from t42_env.recordings import BACKDRIVE_PER_LOAD_COUNT, RECORDED_ACTUATOR_TRAVEL, Recording

Array = NDArray[np.float64]

CALIBRATION_ROWS = 50
"""Rows (5 s at 10 Hz) at the start of a recording that calibrate its absolute actuation."""
TAUT_LOAD = 30.0
"""Servo load (raw counts, closing positive) above which a finger's tendon counts as taut: the
open-command median load in the recordings is 14–20, the closing one 92–116."""
ANCHOR_ROWS = 300
"""Rows (30 s) before a row whose taut-tendon rows re-anchor the absolute actuation there
(:func:`anchored_actuation`): long hand-driven runs drift by up to 0.1 (the right tendon's
take-up creeps), so one calibration at the start does not hold for minutes."""
MIN_ANCHOR_ROWS = 20
"""Fewest taut rows in the look-back that re-anchor the actuation; with fewer the run's
calibration (:func:`actuation_estimate`) holds."""


def _offset_samples(hand: HandParams, rec: Recording, taut: float, backdrive: float
                    ) -> tuple[Array, Array]:
    """Per row and finger, the absolute actuation the observed configuration implies minus the
    commanded change so far — (θ(q) + back-drive)/travel − change, the back-drive ``backdrive``
    rad per load count — and whether that finger's tendon is taut there (load above
    ``taut``): (N, 2) each."""
    change = rec.actuation_change * command_scale(hand)
    samples = np.empty((rec.n_steps, 2))
    for k, q in enumerate((rec.q_left, rec.q_right)):
        servo = backdrive * np.maximum(rec.loads[:, k], 0.0)
        take_up = (hand.tendon_angle(q[:, 0], q[:, 1]) + servo) / hand.actuator_travel
        samples[:, k] = take_up - change[:, k]
    return samples, rec.loads > taut


def actuation_estimate(
    hand: HandParams, rec: Recording, *, rows: int = CALIBRATION_ROWS, taut: float = TAUT_LOAD,
    backdrive: float = BACKDRIVE_PER_LOAD_COUNT,
) -> Array:
    """(N, 2) absolute actuation (left, right) of a recording: calibrated offset + commands,
    within the command's range [0, 1] (a command below 0 leaves the tendon as slack as 0 does).

    The offset of each finger is the median, over its first ``rows`` rows with a taut tendon
    (load above ``taut``), of (θ(q_observed) + back-drive)/travel − the commanded change so far;
    the back-drive is what the rig's servo and tendon give way under the recorded load,
    ``backdrive`` rad per count (:data:`~t42_env.recordings.BACKDRIVE_PER_LOAD_COUNT`). A
    finger whose tendon is never
    taut uses its first ``rows`` rows: a slack tendon's command lies at or below that take-up.
    """
    samples, is_taut = _offset_samples(hand, rec, taut, backdrive)
    change = rec.actuation_change * command_scale(hand)
    return np.clip(_run_offsets(samples, is_taut, rows) + change, 0.0, 1.0)


def _run_offsets(samples: Array, is_taut: NDArray[np.bool_], rows: int) -> Array:
    """(2,) each finger's offset: the median of its first ``rows`` taut samples (of its first
    ``rows`` samples if it is never taut)."""
    out = np.empty(2)
    for k in range(2):
        use = np.flatnonzero(is_taut[:, k])[:rows]
        if use.size == 0:
            use = np.arange(min(rows, samples.shape[0]))
        out[k] = float(np.median(samples[use, k]))
    return out


def anchored_actuation(
    hand: HandParams, rec: Recording, *, lookback: int = ANCHOR_ROWS, taut: float = TAUT_LOAD,
    backdrive: float = BACKDRIVE_PER_LOAD_COUNT,
) -> Array:
    """(N, 2) absolute actuation re-anchored along the run: at each row, the offset is the
    median over the taut rows among the ``lookback`` rows up to it (only what the rig had seen
    by then), or, with fewer than :data:`MIN_ANCHOR_ROWS`, :func:`actuation_estimate`'s; within
    [0, 1]."""
    samples, is_taut = _offset_samples(hand, rec, taut, backdrive)
    change = rec.actuation_change * command_scale(hand)
    offset = np.broadcast_to(_run_offsets(samples, is_taut, CALIBRATION_ROWS),
                             samples.shape).copy()
    for k in range(2):
        count = np.cumsum(is_taut[:, k])
        for i in range(rec.n_steps):
            lo = max(0, i - lookback + 1)
            if count[i] - (count[lo - 1] if lo else 0) >= MIN_ANCHOR_ROWS:
                window = samples[lo : i + 1, k][is_taut[lo : i + 1, k]]
                offset[i, k] = float(np.median(window))
    return np.clip(offset + change, 0.0, 1.0)


def command_scale(hand: HandParams) -> float:
    """The model's actuation per unit of the recording rig's normalized command: both are
    spool rotation over their travel, so a_model = a_rig · travel_rig / travel_model."""
    return RECORDED_ACTUATOR_TRAVEL / hand.actuator_travel
