"""How well the MuJoCo twin predicts the recorded motion, next to the energy model.

The same windows as :func:`t42_env.fidelity.score`'s direction-of-motion scores
(:func:`~t42_env.fidelity.motion_windows`: one action held over 3 s, the object clearly moving),
with the same absolute-actuation calibration
(:func:`~t42_env.actuation_calibration.actuation_estimate`) and
the same table (:func:`~t42_env.fidelity._direction_table`). Each window is *replayed* on the
twin: the object at the recorded start position, the fingers at the energy model's equilibrium
for the estimated actuation (as the backend's reset), then the servos follow the recorded
command row by row (10 Hz) for the window; the twin's displacement is the prediction.

Unlike the energy model's scores, this one predicts a displacement, not only a direction, so
the report also gives the median error of the predicted displacement and how often the twin
still cages the object at the window's end (the real one stayed caged in every window).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from t42_env.actuation_calibration import actuation_estimate, command_scale
from t42_env.energy import caged, hand_equilibrium
from t42_env.fidelity import CLEAR_MOTION, MOTION_WINDOW, _direction_table, motion_windows
from t42_env.hand import HandParams
from t42_env.recordings import ACTUATION_PER_STEP, RECORDER_RATE_HZ, Recording
from t42_env.replay import Prediction, ReplayWindows
from t42_env.twin.backend import TwinHand
from t42_env.twin.model import DEFAULT_TWIN, TwinParams, twin_hand


def twin_motion_scores(
    hand: HandParams,
    recordings: Iterable[Recording],
    params: TwinParams = DEFAULT_TWIN,
    *,
    max_windows: int | None = None,
) -> dict[str, object]:
    """Direction-of-motion table of the twin on ``recordings`` (JSON-ready), plus
    ``n_windows``, ``displacement_error_median_mm`` (|predicted − real| over the windows the
    twin could start), ``caged_at_end_share`` and ``unplaceable`` (windows whose start the
    model cannot hold: a miss in the table). ``max_windows``: stop after that many (tests)."""
    hand = twin_hand(hand, params)  # the twin's servo stiffness, where it sets one
    scale = command_scale(hand)
    acts, real, pred = [], [], []
    errors: list[float] = []
    held: list[bool] = []
    unplaceable = 0
    for rec in recordings:
        twin = TwinHand(hand, rec.object_radius, params)
        win = motion_windows(rec, actuation_estimate(hand, rec), scale=scale)
        per_row = ACTUATION_PER_STEP * scale * win.action  # model actuation per recorded row
        for k in range(win.i0.size):
            if max_windows is not None and len(acts) >= max_windows:
                break
            p = win.position[k]
            a0 = np.clip(win.actuation_start[k], 0.0, 1.0)
            eq = hand_equilibrium(hand, rec.object_radius, p[None], a0)
            acts.append(win.action[k])
            real.append(win.displacement[k])
            if not eq.feasible[0]:
                unplaceable += 1
                pred.append(np.full(2, np.nan))
                continue
            twin.set_state(eq.q_left[0], eq.q_right[0], a0, p)
            for row in range(1, MOTION_WINDOW + 1):
                twin.run(a0 + row * per_row[k], 1.0 / RECORDER_RATE_HZ)
            d = twin.object_position - p
            pred.append(d)
            errors.append(float(np.linalg.norm(d - win.displacement[k])))
            held.append(bool(caged(hand, rec.object_radius, twin.object_position, twin.q_left,
                                   twin.q_right)))
    table = _direction_table(np.asarray(acts).reshape(-1, 2), np.asarray(real).reshape(-1, 2),
                             np.asarray(pred).reshape(-1, 2), clear=CLEAR_MOTION)
    return {
        "n_windows": len(acts),
        "direction": table,
        "displacement_error_median_mm": 1e3 * float(np.median(errors)) if errors else None,
        "caged_at_end_share": float(np.mean(held)) if held else None,
        "unplaceable": unplaceable,
    }



class TwinReplay:
    """The MuJoCo twin as a replay predictor (:mod:`t42_env.replay`): each window starts with
    the object at the recorded position and the fingers at the energy model's equilibrium for
    the calibrated actuation (as the backend's reset), the servos at that actuation; then the
    servos follow the recorded commands, one recorder row (0.1 s) at a time. Held: the twin's
    own fingers cage the object (:func:`t42_env.energy.caged`) after each row. A window whose
    start the model cannot hold (the object overlaps an open finger) is dropped from the start.
    """

    def __init__(self, hand: HandParams, params: TwinParams = DEFAULT_TWIN) -> None:
        self.hand = twin_hand(hand, params)  # the twin's servo stiffness, where it sets one
        self.params = params
        self._twins: dict[float, TwinHand] = {}

    def __call__(self, win: ReplayWindows) -> Prediction:
        radius = win.recording.object_radius
        if radius not in self._twins:
            self._twins[radius] = TwinHand(self.hand, radius, self.params)
        twin = self._twins[radius]
        horizon = win.path.shape[1]
        out = np.repeat(win.origin[:, None], horizon + 1, axis=1)
        held = np.zeros(out.shape[:2], dtype=bool)
        period = 1.0 / RECORDER_RATE_HZ
        for k in range(win.n_windows):
            p = win.origin[k]
            eq = hand_equilibrium(self.hand, radius, p[None], win.actuation[k])
            if not eq.feasible[0]:
                continue
            twin.set_state(eq.q_left[0], eq.q_right[0], win.actuation[k], p)
            held[k, 0] = True
            for row in range(int(win.length[k])):
                twin.run(win.path[k, row], period)
                out[k, row + 1] = twin.object_position
                held[k, row + 1] = bool(caged(self.hand, radius, twin.object_position,
                                              twin.q_left, twin.q_right))
                if not held[k, row + 1]:
                    out[k, row + 2 :] = out[k, row + 1]
                    break
        return out, held


__all__ = ["TwinReplay", "twin_motion_scores"]
