"""Recordings made from known quantities, for the tests of the calibration, the fidelity
scores and the replay (hand frame = camera frame)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from t42_env.recordings import ACTUATION_PER_STEP, HandFrame, Recording


def identity_frame(b: float = 0.026) -> HandFrame:
    """A hand frame equal to the camera frame, base joints 2b apart."""
    return HandFrame(origin=np.zeros(2), x_axis=np.array([1.0, 0.0]), base_half_separation=b,
                     marker_radius=np.array([0.058, 0.058]), residual_rms=np.zeros(2), n_rows=0)


def synthetic_recording(name: str, xy, q_left, q_right, loads, actions, *,
                        radius: float = 0.0175, b: float = 0.026,
                        row_index=None) -> Recording:
    """A recording of the given per-row quantities (SI; actions (left, right) per row) whose
    kept rows are ``row_index`` (default: every row, no garbage)."""
    n = len(xy)
    actions = np.asarray(actions, dtype=float)
    rows = np.arange(n) if row_index is None else np.asarray(row_index, dtype=np.int64)
    n_file = int(rows[-1]) + 1 if rows.size else 0
    # The commanded change accumulates over every file row, the garbage ones too; here the
    # dropped rows carry the kept row's command before them.
    per_file = np.zeros((n_file, 2))
    per_file[rows] = actions
    for k in range(1, n_file):
        if k not in set(rows.tolist()):
            per_file[k] = per_file[k - 1]
    change = np.zeros((n_file, 2))
    change[1:] = ACTUATION_PER_STEP * np.cumsum(per_file[:-1], axis=0)
    return Recording(
        name=name, path=Path(name + ".npz"), session="synthetic", object_name="cyl35",
        object_radius=radius, kind="test path", meta={}, object_xy=np.asarray(xy, float),
        object_angle=np.zeros(n), q_left=np.asarray(q_left, float),
        q_right=np.asarray(q_right, float), loads=np.asarray(loads, float), actions=actions,
        actuation_change=change[rows], row_index=rows, markers=np.zeros((n, 4, 2)),
        frame=identity_frame(b), n_file_rows=n_file,
    )
