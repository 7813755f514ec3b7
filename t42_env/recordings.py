"""Real Yale OpenHand Model T42 recordings: loading, cleaning and the hand frame.

The recordings (Sintov et al., ``avishais/t42_autonomous_system``; format in
``<data dir>/README.md``) are camera-frame ``.npz`` files. This module turns each into per-step
quantities in the hand frame of this project (SI units): the object position, both fingers'
joint angles, the servo loads and the commanded actuator increments.

Conventions (all derived, with evidence, from the recordings and the recording code):

- **Columns** of ``states`` (N, 13): object x, y [mm] and angle [rad] in camera coordinates,
  markers 0..3 (x, y) [m] (0, 1 on the proximal links, 2, 3 on the distal links; 0 and 2 on
  the finger at small camera x, which is the model's *left* finger), ``load0``, ``load1``
  [raw servo counts, signed].
- **Garbage**: a row with any marker coordinate of magnitude > 0.2 m (the tracker writes a
  fixed far-away point, ≈ (0.42, 1.09) m, for a lost marker) or a non-finite marker is dropped;
  ``Recording.row_index`` keeps the file rows that survive.
- **Actions**: ``actions[k]`` is applied between ``states[k]`` and ``states[k + 1]``;
  ``actions[:, 1]`` drives the left finger, ``actions[:, 0]`` the right one, +1 closes. Files
  hold N, N + 1 or more action rows (a planned test path that ended early, e.g. with a drop,
  keeps its whole plan); only the first N are used, so the last state's action is the one
  recorded (or planned) at it. In test paths the actions are the *planned* sequence, published
  by a 10 Hz loop that runs independently of the 10 Hz recorder (alignment ±1 step); the
  actor applies the current action every 4th step (2.5 Hz), and the loads start to respond
  4–6 steps after an action switch.
- **Loads**: ``load0`` belongs to the right finger (the one driven by ``actions[:, 0]``),
  ``load1`` to the left. Returned as (left, right) = (−load1, +load0) so that a finger that
  closes onto the object reads a positive load of order 100 counts.
- **Hand frame**: fitted per *session* (object + run kind: the camera moved between sessions
  by several mm). Markers 0 and 1 move on circles about their finger's base joint; the two
  circle centres give the base joints, their midpoint the origin, the left → right centre
  direction the +x axis, and +y = +x rotated by +90° (out of the palm).
- **Joint angles**, closing positive for both fingers: q1 = angle of (proximal marker − base)
  from +y, positive toward the hand's centre line; q2 = angle of (distal marker − distal joint)
  relative to the proximal direction, the distal joint lying ``joint_distance`` along the
  proximal link from the base.

The module never imports Gymnasium.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.geometry import angle_from_y, wrap_angle

Array = NDArray[np.float64]
JointDistance = float | tuple[float, float]
"""m: base → distal joint distance, one for both fingers or (left, right)."""

# --- file format -------------------------------------------------------------------------------

COLUMNS: tuple[str, ...] = (
    "object_x_mm",
    "object_y_mm",
    "object_angle_rad",
    "marker0_x_m",
    "marker0_y_m",
    "marker1_x_m",
    "marker1_y_m",
    "marker2_x_m",
    "marker2_y_m",
    "marker3_x_m",
    "marker3_y_m",
    "load0",
    "load1",
)
"""The 13 columns of ``states`` (also stored in ``meta["columns"]``)."""

N_COLUMNS = len(COLUMNS)
_OBJECT_COLS = slice(0, 3)
_MARKER_COLS = slice(3, 11)
_LOAD_COLS = slice(11, 13)
_MM = 1e-3

GARBAGE_MARKER_LIMIT = 0.2
"""m: a row with any marker coordinate beyond ±this is tracker garbage."""

RECORDER_RATE_HZ = 10.0
"""Nominal rate of the recorder (``rollout_recorder.py``: ``rospy.Rate(10)``), Hz."""

MOVE_GRIPPER_RATE_HZ = 2.5
"""Rate at which the actor calls ``MoveGripper`` with the current action
(``rollout_actor.py``: ``rospy.Rate(2.5)``), Hz."""

FINGER_MOVE_OFFSET = 0.065
"""Normalized actuator change per unit action per ``MoveGripper`` call, times 100
(``control_{red,blue}.yaml``: ``finger_move_offset: [0.065, 0.065]``; ``hand.py`` divides the
increment by ``f = 100``)."""

ACTUATION_PER_STEP = FINGER_MOVE_OFFSET / 100.0 * MOVE_GRIPPER_RATE_HZ / RECORDER_RATE_HZ
"""Normalized actuator change per recorder step per unit action: 0.065/100 per
``MoveGripper`` call × 2.5 calls/s ÷ 10 recorder steps/s = 1.625·10⁻⁴."""

RECORDED_ACTUATOR_TRAVEL = 0.95 * 2.0 * np.pi
"""Spool rotation (rad) per unit of normalized actuator position on the recording rig: its
openhand ``Model_T42`` maps a ∈ [0, 1] to encoder ``max_encoder·(0.05 + 0.95·a)`` (motorMin
0.05, motorMax 1.0), one encoder revolution being 2π of the XM servo's shaft."""

TORQUE_PER_LOAD_COUNT = 2.69e-3 * 4.1 / 2.3
"""N·m of servo torque per recorded load count. *Estimate*: on X-series servos the rig's
openhand ``read_load`` returns Present Current (2.69 mA per count, XM430 control table), and the
XM430-W350 datasheet gives 4.1 N·m stall torque at 2.3 A (12 V); torque ∝ current, no-load
current neglected."""

BACKDRIVE_PER_LOAD_COUNT = 2.7843e-3
"""rad of spool per recorded load count: how far the commanded spool angle runs ahead of the
one the finger's configuration takes up, per count of servo load (the servo's and the
tendon's give together); the calibration of the recordings' absolute actuation
(:mod:`t42_env.actuation_calibration`) rests on it. *Identified by open-loop replay* with the
servo stiffness (``t42 identify``, :func:`t42_env.identification.fit_by_replay`): the value whose
calibrated starts the sticking-pad world best replays from, among those whose static fidelity
still meets its targets (:func:`t42_env.identification.backdrive_range`). The transmission
fit's regression of the same quantity on the loads gives 7.79·10⁻⁴ (13 574 taut rows of the
clean left finger): a lower bound, since the servo's current reading is noisy and noise in a
regressor shrinks its slope."""

DEFAULT_JOINT_DISTANCE = 0.0625
"""m: distance from the base joint to the distal joint along the proximal link (a pooled
circle fit of the left distal marker in the proximal link's frame puts the distal joint at
(−0.26, 62.58) mm)."""

MIN_FRAME_ROWS = 50
"""Fewest good rows :func:`fit_hand_frame` accepts."""

MIN_ARC = np.deg2rad(10.0)
"""rad: shortest marker arc that locates a base joint; shorter arcs are ill-conditioned."""

DEFAULT_HELD_OUT: tuple[str, ...] = (
    "testpath_cyl20_1",
    "testpath_cyl30_2",
    "testpath_cyl35_5",
    "manual_cyl35_0",
    "manual_cyl35_3",
)
"""File stems kept out of fitting for scoring (9382 of 29584 good rows, 32 %).

One test path per object, each a different planned action sequence (paths 1, 2, 5), so every
plan stays in the training part for the other two objects: cyl20_1 (1220 good rows, object
x −64…−12 mm; the only long clean cyl20 file, so 54 % of that session), cyl30_2 (1198 rows,
x −8…26 mm), cyl35_5 (1518 rows, x 6…59 mm, 5 action classes). Plus two of the seven manual
cyl35 runs: manual_cyl35_0 (1328 rows) and manual_cyl35_3 (4118 rows, 8 action classes, x
−13…54 mm). Chosen so that the held-out rows span the object's sideways range (−64…59 mm) and
every moving action class has ≥ 178 held-out steps while ≤ 37 % of its steps are held out (the
single-finger classes are scarce)."""


def default_data_dir() -> Path:
    """The recordings directory: ``$T42_DATA_DIR`` if set, else
    ``<repo root>/../shared/data/t42-real`` (repo root = parent of the ``t42_env`` package)."""
    env = os.environ.get("T42_DATA_DIR")
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "t42-real"


DEFAULT_DATA_DIR: Path = default_data_dir()
""":func:`default_data_dir` at import time (call the function to honour later changes)."""


class RecordingError(ValueError):
    """A recording file (or directory) is missing or malformed; the message names the file."""

    def __init__(self, source: str | os.PathLike[str], problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


# --- reading -----------------------------------------------------------------------------------


def object_radius_from_name(name: str) -> float:
    """Object radius (m) from its name: ``cyl<D>`` is most likely a cylinder of diameter D mm
    (cyl35 → 17.5 mm), with or without a suffix naming the rig's hand or the object's colour
    (``cyl35_red``, ``cyl35-blue``). Raises :class:`ValueError` for any other name: an object
    whose size is unknown cannot be scored."""
    m = re.fullmatch(r"cyl(\d+(?:\.\d+)?)(?:[_\-][A-Za-z0-9_\-]*)?", name.strip())
    if m is None or float(m.group(1)) <= 0:
        raise ValueError(f"object name {name!r} does not give its size: expected 'cyl<diameter "
                         f"in mm>' with an optional '_suffix' (e.g. 'cyl35' or 'cyl35_red')")
    return float(m.group(1)) * 0.5 * _MM


def _array(archive: Any, key: str, path: Path) -> np.ndarray:
    if key not in archive.files:
        raise RecordingError(path, f"lacks array {key!r} (has {sorted(archive.files)})")
    try:
        return archive[key]
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise RecordingError(path, f"array {key!r} is unreadable ({exc})") from exc


def _numeric(a: np.ndarray, key: str, path: Path) -> Array:
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise RecordingError(path, f"array {key!r} has non-numeric dtype {a.dtype}")
    return np.asarray(a, dtype=np.float64)


def read_raw(path: str | os.PathLike[str]) -> tuple[Array, Array, dict[str, Any]]:
    """Read and validate one recording file.

    Returns ``(states (N, 13), actions (N, 2) or longer, meta)`` exactly as stored (camera frame,
    object in mm, markers in m, raw loads; actions in the file's column order). Raises
    :class:`RecordingError` naming the file for: a missing file, a file that is not a readable
    ``.npz`` archive, missing arrays, wrong shapes (``states`` must be (N, 13) with N ≥ 1,
    ``actions`` (M, 2) with M ≥ N), non-finite object, load or action values, a ``meta`` that
    is not a JSON object with a string ``"object"``, or ``meta["columns"]`` different from
    :data:`COLUMNS`. Garbage rows are *not* removed here.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(p, "file does not exist")
    if not p.is_file():
        raise RecordingError(p, "is not a regular file")
    try:
        archive = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise RecordingError(p, f"is not a readable .npz archive ({exc})") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise RecordingError(p, "is a single .npy array, not an .npz archive")
    with archive:
        states = _numeric(_array(archive, "states", p), "states", p)
        actions = _numeric(_array(archive, "actions", p), "actions", p)
        meta_raw = _array(archive, "meta", p)

    if states.ndim != 2 or states.shape[1] != N_COLUMNS:
        raise RecordingError(p, f"'states' must have shape (N, {N_COLUMNS}), got {states.shape}")
    n = states.shape[0]
    if n == 0:
        raise RecordingError(p, "'states' has no rows")
    if actions.ndim != 2 or actions.shape[1] != 2:
        raise RecordingError(p, f"'actions' must have shape (M, 2), got {actions.shape}")
    if actions.shape[0] < n:
        raise RecordingError(p, f"'actions' has {actions.shape[0]} rows, fewer than the {n} states")
    for cols, what in ((_OBJECT_COLS, "object"), (_LOAD_COLS, "load")):
        bad = ~np.isfinite(states[:, cols]).all(axis=1)
        if bad.any():
            raise RecordingError(
                p, f"non-finite {what} values in {int(bad.sum())} rows (first row {bad.argmax()})"
            )
    if not np.isfinite(actions).all():
        raise RecordingError(p, "non-finite values in 'actions'")

    meta = _parse_meta(meta_raw, p)
    return states, actions, meta


def _parse_meta(raw: np.ndarray, path: Path) -> dict[str, Any]:
    if raw.dtype.kind not in "US" or raw.size != 1:
        raise RecordingError(path, f"'meta' must be one JSON string, got {raw.dtype} {raw.shape}")
    text = raw.item()
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecordingError(path, f"'meta' is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise RecordingError(path, f"'meta' must be a JSON object, got {type(meta).__name__}")
    if not isinstance(meta.get("object"), str) or not meta["object"]:
        raise RecordingError(path, "'meta' lacks the object name (key 'object')")
    columns = meta.get("columns", list(COLUMNS))
    if not isinstance(columns, list) or tuple(columns) != COLUMNS:
        raise RecordingError(path, f"'meta' columns {meta['columns']} differ from {list(COLUMNS)}")
    return meta


def good_rows(states: ArrayLike) -> NDArray[np.bool_]:
    """Mask (N,) of rows whose markers are all finite and within ±0.2 m (not tracker garbage)."""
    markers = np.asarray(states, dtype=float)[:, _MARKER_COLS]
    return np.isfinite(markers).all(axis=1) & (np.abs(markers) <= GARBAGE_MARKER_LIMIT).all(axis=1)


# --- the hand frame ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CircleFit:
    """A geometric least-squares circle: centre (2,) m, radius m, rms radial residual m,
    standard error of the centre (largest principal axis) m, angular span of the points rad."""

    centre: Array
    radius: float
    residual_rms: float
    centre_std_error: float
    arc: float


def _kasa(points: Array) -> tuple[Array, float] | None:
    """Algebraic (Kasa) circle fit on centred coordinates; None if degenerate."""
    mean = points.mean(axis=0)
    p = points - mean
    a = np.column_stack([2.0 * p, np.ones(len(p))])
    b = np.sum(p * p, axis=1)
    sol, _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    if rank < 3:
        return None
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if not np.isfinite(r2) or r2 <= 0.0:
        return None
    return mean + sol[:2], float(np.sqrt(r2))


def fit_circle(points: ArrayLike) -> CircleFit | None:
    """Geometric circle fit (radial residuals, ``scipy.optimize.least_squares``) initialised by
    the algebraic Kasa fit. None if the points do not define a circle."""
    from scipy.optimize import least_squares  # lazy: keeps ``import t42_env`` free of SciPy

    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        return None
    init = _kasa(p)
    if init is None:
        return None
    c0, r0 = init

    def residual(z: Array) -> Array:
        return np.hypot(p[:, 0] - z[0], p[:, 1] - z[1]) - z[2]

    def jacobian(z: Array) -> Array:
        d = np.hypot(p[:, 0] - z[0], p[:, 1] - z[1])
        d = np.maximum(d, 1e-12)
        return np.column_stack([(z[0] - p[:, 0]) / d, (z[1] - p[:, 1]) / d, -np.ones(len(p))])

    sol = least_squares(residual, np.r_[c0, r0], jac=jacobian, method="lm", xtol=1e-12)
    z = sol.x
    if not np.all(np.isfinite(z)) or z[2] <= 0.0:
        return None
    res = residual(z)
    dof = max(len(p) - 3, 1)
    s2 = float(res @ res) / dof
    try:
        cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
        se = float(np.sqrt(np.max(np.linalg.eigvalsh(cov[:2, :2]))))
    except np.linalg.LinAlgError:
        se = float("inf")
    ang = np.sort(np.arctan2(p[:, 1] - z[1], p[:, 0] - z[0]))
    gaps = np.diff(np.r_[ang, ang[0] + 2.0 * np.pi])
    arc = float(2.0 * np.pi - gaps.max())
    return CircleFit(z[:2].copy(), float(z[2]), float(np.sqrt(np.mean(res**2))), se, arc)


def _readonly(a: ArrayLike) -> Array:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class HandFrame:
    """The hand frame in camera coordinates, fitted from the proximal markers.

    ``origin`` (2,) m: midpoint of the two base joints (camera frame). ``x_axis`` (2,): unit
    vector from the left base joint to the right one; +y is +x rotated by +90°.
    ``base_half_separation`` m: half the distance between the base joints.
    ``marker_radius`` (2,) m and ``residual_rms`` (2,) m: circle radius and rms radial residual
    of the left (marker 0) and right (marker 1) proximal markers. ``n_rows``: good rows pooled.
    ``base_std_error`` (2,) m: standard error of each fitted base joint (largest axis).
    """

    origin: Array
    x_axis: Array
    base_half_separation: float
    marker_radius: Array
    residual_rms: Array
    n_rows: int
    base_std_error: Array = field(default_factory=lambda: _readonly([np.nan, np.nan]))
    name: str = ""

    @property
    def y_axis(self) -> Array:
        """Unit +y of the hand frame in camera coordinates (x rotated by +90°)."""
        return np.array([-self.x_axis[1], self.x_axis[0]])

    @property
    def rotation(self) -> float:
        """rad: angle of the hand's +x axis in the camera frame."""
        return float(np.arctan2(self.x_axis[1], self.x_axis[0]))

    @property
    def base_joints(self) -> Array:
        """(2, 2) m: left and right base joints in the hand frame, (∓b, 0)."""
        b = self.base_half_separation
        return np.array([[-b, 0.0], [b, 0.0]])

    def to_hand(self, xy_camera_m: ArrayLike) -> Array:
        """Camera-frame points (..., 2) m → hand-frame points (..., 2) m."""
        d = np.asarray(xy_camera_m, dtype=float) - self.origin
        return np.stack([d @ self.x_axis, d @ self.y_axis], axis=-1)

    def to_camera(self, xy_hand_m: ArrayLike) -> Array:
        """Hand-frame points (..., 2) m → camera-frame points (..., 2) m."""
        h = np.asarray(xy_hand_m, dtype=float)
        return self.origin + h[..., :1] * self.x_axis + h[..., 1:2] * self.y_axis


def fit_hand_frame(states_list: Iterable[ArrayLike], *, name: str = "hand frame") -> HandFrame:
    """Fit one hand frame to the pooled good rows of ``states_list`` (arrays (N_i, 13)).

    Marker 0 (left) and marker 1 (right) are each fitted with a circle; the centres are the
    base joints. Raises :class:`RecordingError` (naming ``name``) with fewer than
    :data:`MIN_FRAME_ROWS` good rows, or a degenerate fit: no circle, an arc shorter than
    :data:`MIN_ARC`, base joints closer than 5 mm, or the markers not on the +y side.
    """
    pooled = [np.asarray(s, dtype=float) for s in states_list]
    pooled = [s[good_rows(s)] for s in pooled if s.ndim == 2 and s.shape[1] == N_COLUMNS]
    rows = np.concatenate(pooled) if pooled else np.empty((0, N_COLUMNS))
    if len(rows) < MIN_FRAME_ROWS:
        raise RecordingError(
            name, f"only {len(rows)} good rows to fit the hand frame (need {MIN_FRAME_ROWS})"
        )
    fits: list[CircleFit] = []
    for side, cols in (("left (marker 0)", slice(3, 5)), ("right (marker 1)", slice(5, 7))):
        fit = fit_circle(rows[:, cols])
        if fit is None:
            raise RecordingError(name, f"degenerate hand frame: the {side} marker fits no circle")
        if fit.arc < MIN_ARC:
            raise RecordingError(
                name,
                f"degenerate hand frame: the {side} marker spans {np.degrees(fit.arc):.1f}° "
                f"(need {np.degrees(MIN_ARC):.0f}°), too short to locate its base joint",
            )
        fits.append(fit)
    left, right = fits
    sep = right.centre - left.centre
    dist = float(np.hypot(*sep))
    if dist < 5e-3:
        raise RecordingError(name, f"degenerate hand frame: base joints {dist * 1e3:.2f} mm apart")
    frame = HandFrame(
        origin=_readonly(0.5 * (left.centre + right.centre)),
        x_axis=_readonly(sep / dist),
        base_half_separation=0.5 * dist,
        marker_radius=_readonly([left.radius, right.radius]),
        residual_rms=_readonly([left.residual_rms, right.residual_rms]),
        n_rows=len(rows),
        base_std_error=_readonly([left.centre_std_error, right.centre_std_error]),
        name=name,
    )
    marker_y = frame.to_hand(rows[:, 3:7].reshape(-1, 2, 2))[..., 1]
    if np.median(marker_y) <= 0.0:
        raise RecordingError(
            name,
            "degenerate hand frame: the proximal markers lie below the base line "
            "(mirrored camera or swapped markers?)",
        )
    return frame


# --- which servo drives which finger -----------------------------------------------------------


@dataclass(frozen=True)
class ServoMapping:
    """How a session's recorded columns belong to the hand's fingers.

    ``action_columns`` (left, right): the column of ``actions`` that commands each finger;
    ``load_columns`` (left, right): the column of the loads (0 = ``load0``, 1 = ``load1``) that
    each finger's servo reports (a servo reports its own load, so these follow the action
    columns); ``load_signs`` (left, right): the sign that makes a finger's load positive when it
    presses closed. ``evidence``: the statistics the mapping was read from (empty when given).
    """

    action_columns: tuple[int, int] = (1, 0)
    load_columns: tuple[int, int] = (1, 0)
    load_signs: tuple[float, float] = (-1.0, 1.0)
    evidence: Mapping[str, float] = field(default_factory=dict, compare=False)

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready dict."""
        return {"action_columns": list(self.action_columns),
                "load_columns": list(self.load_columns), "load_signs": list(self.load_signs),
                "evidence": dict(self.evidence)}


RIG_MAPPING = ServoMapping()
"""The recording rig's wiring (data README): ``actions[:, 1]`` and ``load1`` belong to the left
finger (the one at small camera x), ``actions[:, 0]`` and ``load0`` to the right one, +1
closes; ``load1`` reads negative while its finger presses closed."""

MAPPING_WINDOW = 20
"""Clean rows (2 s) per window of :func:`detect_servo_mapping`'s regression."""
MIN_MAPPING_T = 4.0
"""t-statistic a mapping decision needs (below it the session is refused as ambiguous)."""
LOAD_SIGN_AGREEMENT = 0.8
"""Share of a load's rows that must read one sign for that to be its closing sign (the rig's
loads agree in 97–100 % of their rows)."""


def detect_servo_mapping(
    items: Sequence[tuple[ArrayLike, ArrayLike]], frame: HandFrame, *, name: str = "session",
    joint_distance: JointDistance = DEFAULT_JOINT_DISTANCE,
) -> ServoMapping:
    """Read from the data which action column drives which finger, and each load's sign.

    ``items``: (states, actions) of the session's files, raw (:func:`read_raw`). Over clean
    windows of :data:`MAPPING_WINDOW` rows, the change of each finger's proximal angle and of
    each load is regressed on the change of the two commanded columns. A servo that closes its
    finger (+1 closes) raises that finger's angle: the statistic
    d = (β_left,1 − β_left,0) + (β_right,0 − β_right,1) is positive for the rig's wiring
    (column 1 drives the left finger) and negative for the swapped one — and stays
    identifiable when the two columns are mostly commanded in opposite directions. Each load
    goes with its servo's own column; its closing sign is the one most of its rows read
    (:data:`LOAD_SIGN_AGREEMENT`), or else that of its response to the command. Raises
    :class:`RecordingError` (naming ``name``) where either decision falls short of
    :data:`MIN_MAPPING_T` — a session that cannot tell is refused, never scored with a guess.
    """
    w = MAPPING_WINDOW
    ys, xs = [], []
    for states, actions in items:
        st = np.asarray(states, dtype=float)
        act = np.asarray(actions, dtype=float)[: len(st)]
        keep = np.flatnonzero(good_rows(st))
        if keep.size <= w:
            continue
        markers = frame.to_hand(st[keep, _MARKER_COLS].reshape(-1, 4, 2))
        q_left, q_right = joint_angles(markers, frame.base_half_separation, joint_distance)
        loads = st[keep][:, _LOAD_COLS]
        command = np.vstack([np.zeros((1, 2)), np.cumsum(act[:-1], axis=0)])[keep]
        i0 = np.flatnonzero(keep[w:] - keep[:-w] == w)[:: w // 2]
        i1 = i0 + w
        ys.append(np.column_stack([q_left[i1, 0] - q_left[i0, 0],
                                   q_right[i1, 0] - q_right[i0, 0], loads[i1] - loads[i0]]))
        xs.append(command[i1] - command[i0])
    if not xs or sum(len(x) for x in xs) < 10:
        raise RecordingError(name, "too few clean rows to tell which servo drives which finger "
                                   f"(need ≥ 10 windows of {w} rows); pass mapping=")
    y, x = np.concatenate(ys), np.concatenate(xs)
    if np.linalg.matrix_rank(x) < 2 and not np.any(x):
        raise RecordingError(name, "no commands recorded: cannot tell which servo drives which "
                                   "finger; pass mapping=")
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    resid = y - x @ beta
    dof = max(len(y) - 2, 1)
    var = np.sum(resid**2, axis=0) / dof
    cov = np.linalg.pinv(x.T @ x)
    c = np.array([-1.0, 1.0])
    d = (beta[1, 0] - beta[0, 0]) + (beta[0, 1] - beta[1, 1])
    t_finger = d / np.sqrt(max((var[0] + var[1]) * float(c @ cov @ c), 1e-300))
    if abs(t_finger) < MIN_MAPPING_T:
        raise RecordingError(
            name, f"cannot tell which servo drives which finger (t = {t_finger:.1f}, need "
                  f"|t| ≥ {MIN_MAPPING_T:g}): the fingers' angles do not follow the commands; "
                  "pass mapping=")
    left, right = (1, 0) if t_finger > 0 else (0, 1)
    raw = np.concatenate([np.asarray(st, dtype=float)[:, _LOAD_COLS] for st, _ in items])
    signs, t_loads = [], []
    for col in (left, right):
        # A servo that holds a grip pulls one way: the sign most of its rows read is its
        # closing sign; where the rows do not agree, its response to its own command decides.
        positive = float(np.mean(raw[:, col] > 0.0))
        b = beta[col, 2 + col]
        t = b / np.sqrt(max(var[2 + col] * cov[col, col], 1e-300))
        if max(positive, 1.0 - positive) >= LOAD_SIGN_AGREEMENT:
            sign = 1.0 if positive > 0.5 else -1.0
        elif abs(t) >= MIN_MAPPING_T:
            sign = float(np.sign(b))
        else:
            raise RecordingError(
                name, f"load{col}'s sign is unknown: {positive:.0%} of its rows are positive and "
                      f"its response to its servo's command has t = {t:.1f} (need "
                      f"|t| ≥ {MIN_MAPPING_T:g}); pass mapping=")
        signs.append(sign)
        t_loads.append(float(t))
    return ServoMapping(
        action_columns=(left, right), load_columns=(left, right),
        load_signs=(signs[0], signs[1]),
        evidence={"t_finger": float(t_finger), "t_load_left": t_loads[0],
                  "t_load_right": t_loads[1], "n_windows": len(y)})


# --- recordings --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Recording:
    """One recording in the hand frame, garbage rows removed (N kept rows, SI units).

    ``object_xy`` (N, 2) m and ``object_angle`` (N,) rad (camera angle minus the frame's
    rotation); ``q_left``, ``q_right`` (N, 2) rad: (q1, q2) per finger, closing positive;
    ``loads`` (N, 2): (left, right) raw servo counts, positive when a finger presses closed;
    ``actions`` (N, 2): the (left, right) increments applied after each kept state;
    ``actuation_change`` (N, 2): cumulative commanded normalized actuator change since the first
    file row, *before* each step's action (0 at row 0; absolute actuation is unknown);
    ``row_index`` (N,): the kept rows' indices in the file; ``markers`` (N, 4, 2) m hand frame;
    ``frame``: the session's :class:`HandFrame`.
    """

    name: str
    path: Path
    session: str
    object_name: str
    object_radius: float
    kind: str
    meta: Mapping[str, Any]
    object_xy: Array
    object_angle: Array
    q_left: Array
    q_right: Array
    loads: Array
    actions: Array
    actuation_change: Array
    row_index: NDArray[np.int64]
    markers: Array
    frame: HandFrame
    n_file_rows: int = 0
    mapping: ServoMapping = RIG_MAPPING

    def __repr__(self) -> str:
        return (
            f"Recording(name={self.name!r}, session={self.session!r}, "
            f"n_steps={self.n_steps}, n_file_rows={self.n_file_rows})"
        )

    @property
    def n_steps(self) -> int:
        """Number of kept rows N."""
        return len(self.row_index)

    @property
    def time(self) -> Array:
        """(N,) s: nominal time of each kept row (file row / 10 Hz)."""
        return self.row_index / RECORDER_RATE_HZ

    @property
    def q(self) -> Array:
        """(N, 2, 2) rad: joint angles [finger (left, right), joint (q1, q2)]."""
        return np.stack([self.q_left, self.q_right], axis=1)

    def transitions(self, stride: int = 1) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Index pairs (i0, i1 = i0 + stride) into the kept rows whose file rows are exactly
        ``stride`` apart, i.e. no garbage row lies between them."""
        if stride < 1:
            raise ValueError(f"stride must be ≥ 1, got {stride}")
        i0 = np.flatnonzero(self.row_index[stride:] - self.row_index[:-stride] == stride)
        return i0, i0 + stride

    def displacement(self, stride: int = 1) -> tuple[NDArray[np.int64], Array]:
        """(i0, Δxy (K, 2) m): object motion over each clean ``stride``-row window starting at
        kept row i0; the actions over the window are ``actions[i0 : i0 + stride]``."""
        i0, i1 = self.transitions(stride)
        return i0, self.object_xy[i1] - self.object_xy[i0]


def _session_key(meta: Mapping[str, Any]) -> str:
    """Object, hand (where the file names one: a rig may record with several) and run kind:
    the files that share a camera placement and a wiring."""
    hand = meta.get("hand")
    return ":".join([str(meta["object"]), *([str(hand)] if hand else []),
                     str(meta.get("kind", "unknown"))])


def _session_label(key: str, paths: Iterable[str | os.PathLike[str]]) -> str:
    """Name of a session for error messages: its key and its files."""
    return f"session {key!r} ({', '.join(str(p) for p in paths)})"


def joint_angles(
    markers_hand: ArrayLike, base_half_separation: float, joint_distance: JointDistance
) -> tuple[Array, Array]:
    """(q_left, q_right), each (N, 2) rad, from hand-frame markers (N, 4, 2) m.

    Each finger is mapped to the left finger's frame (the right one mirrored in x), so for both
    x points toward the hand's centre line: q1 = angle of (proximal marker − base) from +y,
    q2 = angle of (distal marker − distal joint) minus q1, wrapped to (−π, π]. ``joint_distance``
    (m) is one value for both fingers or a (left, right) pair.
    """
    m = np.asarray(markers_hand, dtype=float)
    lengths = np.broadcast_to(np.asarray(joint_distance, dtype=float), (2,))
    out = []
    for prox, dist, sign, length in ((0, 2, 1.0, lengths[0]), (1, 3, -1.0, lengths[1])):
        base = np.array([-sign * base_half_separation, 0.0])
        mirror = np.array([sign, 1.0])
        u = (m[:, prox] - base) * mirror
        d = (m[:, dist] - base) * mirror
        q1 = angle_from_y(u)
        joint = length * np.stack([np.sin(q1), np.cos(q1)], axis=-1)
        q2 = wrap_angle(angle_from_y(d - joint) - q1)
        out.append(np.stack([q1, q2], axis=-1))
    return out[0], out[1]


def make_recording(
    path: str | os.PathLike[str],
    states: ArrayLike,
    actions: ArrayLike,
    meta: Mapping[str, Any],
    frame: HandFrame,
    *,
    joint_distance: JointDistance = DEFAULT_JOINT_DISTANCE,
    mapping: ServoMapping = RIG_MAPPING,
) -> Recording:
    """A :class:`Recording` from raw arrays (as returned by :func:`read_raw`), a frame and the
    session's servo ``mapping``."""
    p = Path(path)
    s = np.asarray(states, dtype=float)
    n = len(s)
    # (left, right); extra rows dropped
    a_lr = np.asarray(actions, dtype=float)[:n, list(mapping.action_columns)]
    change = np.zeros((n, 2))
    change[1:] = ACTUATION_PER_STEP * np.cumsum(a_lr[:-1], axis=0)
    keep = np.flatnonzero(good_rows(s))
    g = s[keep]
    markers = frame.to_hand(g[:, _MARKER_COLS].reshape(-1, 4, 2))
    q_left, q_right = joint_angles(markers, frame.base_half_separation, joint_distance)
    obj_name = str(meta["object"])
    try:
        radius = object_radius_from_name(obj_name)
    except ValueError as exc:
        raise RecordingError(p, str(exc)) from None
    loads = g[:, _LOAD_COLS][:, list(mapping.load_columns)] * np.array(mapping.load_signs)
    return Recording(
        name=p.stem,
        path=p,
        session=_session_key(meta),
        object_name=obj_name,
        object_radius=radius,
        kind=str(meta.get("kind", "unknown")),
        meta=dict(meta),
        object_xy=_readonly(frame.to_hand(g[:, 0:2] * _MM)),
        object_angle=_readonly(wrap_angle(g[:, 2] - frame.rotation)),
        q_left=_readonly(q_left),
        q_right=_readonly(q_right),
        loads=_readonly(loads),
        actions=_readonly(a_lr[keep]),
        actuation_change=_readonly(change[keep]),
        row_index=_readonly_int(keep),
        markers=_readonly(markers),
        frame=frame,
        n_file_rows=n,
        mapping=mapping,
    )


def _readonly_int(a: ArrayLike) -> NDArray[np.int64]:
    out = np.array(a, dtype=np.int64)
    out.setflags(write=False)
    return out


def _session_recordings(
    key: str, items: Sequence[tuple[Path, Array, Array, dict[str, Any]]],
    joint_distance: JointDistance, frame: HandFrame | None, mapping: ServoMapping | None,
) -> list[Recording]:
    """The recordings of one session: its frame (fitted unless given) and servo mapping
    (detected unless given), then each file."""
    label = _session_label(key, [f for f, _, _, _ in items])
    if frame is None:
        frame = fit_hand_frame([s for _, s, _, _ in items], name=label)
    if mapping is None:
        mapping = detect_servo_mapping([(s, a) for _, s, a, _ in items], frame, name=label,
                                       joint_distance=joint_distance)
    return [make_recording(f, s, a, m, frame, joint_distance=joint_distance, mapping=mapping)
            for f, s, a, m in items]


def load_session(
    paths: Sequence[str | os.PathLike[str]],
    *,
    joint_distance: JointDistance = DEFAULT_JOINT_DISTANCE,
    frame: HandFrame | None = None,
    mapping: ServoMapping | None = None,
) -> list[Recording]:
    """Load files of one session with one hand frame pooled over all of them (or ``frame``)
    and one servo mapping read from them (:func:`detect_servo_mapping`, or ``mapping``).

    Raises :class:`RecordingError` for a bad file, files from different sessions, a frame that
    cannot be fitted or a mapping that cannot be told. Sorted by name.
    """
    if not paths:
        raise RecordingError("<no files>", "load_session needs at least one file")
    raw = [(Path(p), *read_raw(p)) for p in paths]
    keys = {_session_key(meta) for _, _, _, meta in raw}
    if len(keys) > 1:
        raise RecordingError(raw[0][0], f"files belong to different sessions {sorted(keys)}")
    recs = _session_recordings(keys.pop(), raw, joint_distance, frame, mapping)
    return sorted(recs, key=lambda r: r.name)


def load_recordings(
    directory: str | os.PathLike[str] | None = None,
    *,
    pattern: str = "*.npz",
    joint_distance: JointDistance = DEFAULT_JOINT_DISTANCE,
    mapping: ServoMapping | None = None,
) -> list[Recording]:
    """Load every ``pattern`` file of ``directory`` (default :func:`default_data_dir`); per
    session (object, hand if named, kind) fit one hand frame from its pooled good rows and read
    which servo drives which finger (:func:`detect_servo_mapping`; ``mapping`` imposes one on
    every session instead). Sorted by name.

    Raises :class:`RecordingError` for a missing or empty directory, any bad file, or a session
    whose frame or mapping cannot be told.
    """
    d = Path(directory) if directory is not None else default_data_dir()
    if not d.exists():
        raise RecordingError(d, "recordings directory does not exist")
    if not d.is_dir():
        raise RecordingError(d, "is not a directory")
    files = sorted(f for f in d.glob(pattern) if f.is_file())
    if not files:
        raise RecordingError(d, f"no recording files matching {pattern!r}")
    sessions: dict[str, list[tuple[Path, Array, Array, dict[str, Any]]]] = {}
    for f in files:
        states, actions, meta = read_raw(f)
        sessions.setdefault(_session_key(meta), []).append((f, states, actions, meta))
    recs: list[Recording] = []
    for key, items in sessions.items():
        recs += _session_recordings(key, items, joint_distance, None, mapping)
    return sorted(recs, key=lambda r: r.name)


def split_recordings(
    recordings: Iterable[Recording],
    held_out_names: Iterable[str] = DEFAULT_HELD_OUT,
    *,
    strict: bool = True,
) -> tuple[list[Recording], list[Recording]]:
    """(train, held_out): recordings whose name is in ``held_out_names`` go to held_out.

    With ``strict``, a held-out name matching no recording raises ``ValueError``.
    """
    recs = list(recordings)
    held = set(held_out_names)
    missing = held - {r.name for r in recs}
    if strict and missing:
        raise ValueError(f"held-out recordings not found: {sorted(missing)}")
    return [r for r in recs if r.name not in held], [r for r in recs if r.name in held]


def frames_by_session(recordings: Iterable[Recording]) -> dict[str, HandFrame]:
    """The hand frame of each session among ``recordings``."""
    return {r.session: r.frame for r in recordings}
