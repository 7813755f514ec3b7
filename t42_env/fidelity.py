"""How well the energy model predicts what the real T42 did: scores on recorded runs.

Every score compares the model, given what the recording knows at a step (the object's position,
the commanded actuation), with what the real hand did:

- **caged**: the share of real object positions the model cages, under the actuation the hand
  held (and, looser, under any of the 100 maps of the library);
- **finger contact**: the share of those positions where the model's separable fingers would
  pass through each other (with ``HandParams.finger_contact``, the default, the scores there
  use the coupled equilibrium; without, the separable fields, an approximation);
- **finger angles**: the median error of the model's equilibrium joint angles at the real
  position and actuation;
- **direction of motion**: over windows where the object clearly moved under one constant
  action, the share whose x and y direction the model gets right, per action class. Two
  predictions are scored: *flow*, the direction of the model's net force γ at the new actuation
  (what the environment would do from that state), and *action effect*, the direction of the
  change of γ that the action's actuation change causes (what a planner choosing between actions
  relies on). Beside both, on the same windows, the trivial rules of
  :data:`t42_env.replay.TRIVIAL_RULES` (x toward the finger that opens relative to the other,
  y toward the palm).

The absolute actuation at each row comes from :mod:`t42_env.actuation_calibration`
(re-anchored along the run from the taut-tendon rows seen so far). What the model predicts
over time — the recorded commands replayed open loop — is :mod:`t42_env.replay`'s.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from t42_env.actuation_calibration import (
    anchored_actuation,
    command_scale,
)
from t42_env.energy import hand_equilibrium, hand_force
from t42_env.finger_fields import FingerField
from t42_env.hand import HandParams
from t42_env.recordings import ACTUATION_PER_STEP, BACKDRIVE_PER_LOAD_COUNT, Recording
from t42_env.replay import trivial_direction

Array = NDArray[np.float64]

MOTION_WINDOW = 30
"""Rows (3 s) per direction-of-motion window: y moves slowly (a 1 s window sees clear y motion
in under 30 windows of the training runs), and 3 s still spans one action of a test path."""
ACTION_LAG = 6
"""Rows before a window that must carry the window's action too: loads respond 4–6 recorder
rows after an action switch (the actor moves every 4th row), so motion right after a switch
still belongs to the previous action."""
CLEAR_MOTION = 1.0e-3
"""m: a window's displacement component counts as clear motion above 1 mm (the tracker's
≈ 0.2 mm per-frame noise gives ≈ 0.3 mm on a difference of two frames)."""

TARGETS: dict[str, float] = {
    "caged_share": 0.95,
    "finger_angle_median_deg": 5.0,
    "direction_x": 0.85,
    "direction_y": 0.75,
}
"""The fidelity targets of issue 9: real positions caged, median finger-angle error, and the
share of clearly moving steps whose x / y direction the model predicts."""


@dataclass(frozen=True)
class MotionWindows:
    """Clean windows of constant action: start rows ``i0`` (K,) into a recording, the action
    (K, 2) (left, right), the displacement (K, 2) m, the model's actuation at start and end
    (K, 2) and the object's position at the start (K, 2) m."""

    i0: NDArray[np.int64]
    action: Array
    displacement: Array
    actuation_start: Array
    actuation_end: Array
    position: Array


def motion_windows(
    rec: Recording,
    actuation: Array,
    *,
    window: int = MOTION_WINDOW,
    lag: int = ACTION_LAG,
    scale: float = 1.0,
) -> MotionWindows:
    """Non-overlapping ``window``-row windows with no dropped row, one non-zero action held
    over the window and the ``lag`` rows before it. ``actuation`` (N, 2) is the model's
    actuation of every row and ``scale`` the model's actuation per unit of recorded command
    (:func:`command_scale`)."""
    span = window + lag
    starts, _ = rec.transitions(span)
    keep: list[int] = []
    for s in starts.tolist():
        if keep and s < keep[-1] + window:
            continue  # windows do not overlap (their lags may)
        acts = rec.actions[s : s + span]
        if np.all(acts == acts[-1]) and np.any(acts[-1] != 0):
            keep.append(s)
    s0 = np.asarray(keep, dtype=np.int64) + lag  # the window proper starts after the lag
    act = rec.actions[s0]
    return MotionWindows(
        i0=s0,
        action=act,
        displacement=rec.object_xy[s0 + window] - rec.object_xy[s0],
        actuation_start=actuation[s0],
        actuation_end=actuation[s0] + window * ACTUATION_PER_STEP * scale * act,
        position=rec.object_xy[s0],
    )


def _share(hits: NDArray[np.bool_]) -> float | None:
    return float(np.mean(hits)) if hits.size else None


@dataclass
class FidelityScores:
    """Scores of one model on a set of recordings (see the module docstring)."""

    n_positions: int
    caged_share: float
    finger_angle_median_deg: dict[str, float]
    finger_angle_median_all_deg: float
    motion: dict[str, dict[str, object]] = field(default_factory=dict)
    finger_contact_share: float = float("nan")
    """Share of the scored positions where the fingers touch each other in the model (their
    separable equilibria interpenetrate): there the scores use the separable approximation of
    :class:`~t42_env.finger_fields.FingerField`, unless the hand has ``finger_contact`` (then
    the caged share and the finger angles use the coupled equilibrium)."""
    coupled_contact: bool = False
    """Whether the caged share and finger angles used the coupled equilibrium where the
    fingers touch (``HandParams.finger_contact``)."""

    def as_dict(self) -> dict[str, object]:
        """A JSON-ready dict."""
        return {
            "n_positions": self.n_positions,
            "caged_share": self.caged_share,
            "finger_angle_median_deg": self.finger_angle_median_deg,
            "finger_angle_median_all_deg": self.finger_angle_median_all_deg,
            "motion": self.motion,
            "finger_contact_share": self.finger_contact_share,
            "coupled_contact": self.coupled_contact,
        }


def _direction_table(
    actions: Array, disp: Array, predicted: Array, *, clear: float
) -> dict[str, object]:
    """Shares of windows whose x / y direction ``predicted`` gets right, overall and per action
    class, counting a component only where it moved clearly (|Δ| > ``clear``). A window where
    the model predicts nothing (NaN: the position is not caged in the model) counts as a miss,
    so a model is not scored only where it is easy."""
    table: dict[str, object] = {}
    classes = [("all", np.ones(len(actions), dtype=bool))]
    for c in np.unique(actions, axis=0) if len(actions) else []:
        classes.append((f"({c[0]:+g}, {c[1]:+g})", np.all(actions == c, axis=1)))
    for name, m in classes:
        row: dict[str, object] = {}
        for ax, label in ((0, "x"), (1, "y")):
            use = m & (np.abs(disp[:, ax]) > clear)
            with np.errstate(invalid="ignore"):
                hits = np.sign(predicted[use, ax]) == np.sign(disp[use, ax])  # NaN: a miss
            row[label] = _share(hits)
            row[f"n_{label}"] = int(use.sum())
            row[f"undefined_{label}"] = int(np.sum(~np.isfinite(predicted[use, ax])))
        table[name] = row
    return table


def couple_where_touching(hand: HandParams, radius: float, xy: Array, actuation: Array,
                          touching: NDArray[np.bool_], q: Array, hits: NDArray[np.bool_]) -> None:
    """In place: at the positions ``xy`` (N, 2) m where the separable fingers interpenetrate
    (``touching``), the coupled equilibrium of :mod:`t42_env.contact` at that row's
    ``actuation`` (:func:`~t42_env.energy.hand_equilibrium`, one position at a time: every
    recorded row has its own pair) replaces the configuration ``q`` (N, 2, 2) rad and the caged
    flag ``hits`` (N,)."""
    for k in np.flatnonzero(touching):
        eq = hand_equilibrium(hand, radius, xy[k][None], np.clip(actuation[k], 0.0, 1.0))
        q[k, 0], q[k, 1] = eq.q_left[0], eq.q_right[0]
        hits[k] = bool(eq.caged[0])


def couple_forces_where_touching(hand: HandParams, radius: float, ff: FingerField,
                                 win: MotionWindows, g_start: Array, g_end: Array) -> None:
    """In place: in the windows ``win`` where the separable fingers interpenetrate at the
    start or the end actuation, γ at both (``g_start``, ``g_end`` (K, 2), N) from the coupled
    equilibrium (:func:`~t42_env.energy.hand_force`, each window at its own pairs) instead of
    the separable fields."""
    touching = (ff.finger_contact(win.position, win.actuation_start)
                | ff.finger_contact(win.position, win.actuation_end))
    for k in np.flatnonzero(touching):
        # The fields clamp a command past the range (a window's end can overshoot it): so here.
        for g, a in ((g_start, win.actuation_start[k]), (g_end, win.actuation_end[k])):
            g[k] = hand_force(hand, radius, win.position[k], np.clip(a, 0.0, 1.0))


def score(
    hand: HandParams,
    recordings: Iterable[Recording],
    *,
    fields: dict[float, FingerField] | None = None,
    grid_spacing: float = 0.002,
    every: int = 1,
    backdrive: float = BACKDRIVE_PER_LOAD_COUNT,
) -> FidelityScores:
    """All scores of ``hand`` on ``recordings`` (each with the object radius in its name).

    ``fields`` caches the :class:`FingerField` per object radius (built here if missing, on a
    ``grid_spacing`` m grid); ``every`` subsamples the rows scored for caging and angles;
    ``backdrive`` (rad per load count) calibrates the absolute actuation
    (:func:`anchored_actuation`). With
    ``hand.finger_contact`` the caged flags and finger angles where the separable fingers
    interpenetrate come from the coupled equilibrium (:func:`couple_where_touching`), and so do
    the forces of the motion windows where they do (:func:`couple_forces_where_touching`).
    """
    fields = {} if fields is None else fields
    caged_hits: list[Array] = []
    contact: list[Array] = []
    errors: list[Array] = []
    w_act: list[Array] = []
    w_disp: list[Array] = []
    w_flow: list[Array] = []
    w_effect: list[Array] = []
    w_rule: list[Array] = []
    for rec in recordings:
        radius = rec.object_radius
        if radius not in fields:
            fields[radius] = FingerField.build(hand, radius, grid_spacing=grid_spacing)
        ff = fields[radius]
        act = anchored_actuation(hand, rec, backdrive=backdrive)
        rows = np.arange(0, rec.n_steps, max(1, every))
        p = rec.object_xy[rows]
        a = act[rows]
        q_model = ff.hand_configuration(p, a)
        hits = ff.is_caged(p, a, configuration=q_model)
        touching = ff.finger_contact(p, a, configuration=q_model)
        if hand.finger_contact:
            couple_where_touching(hand, radius, p, a, touching, q_model, hits)
        caged_hits.append(hits)
        contact.append(touching)
        q_real = rec.q[rows]
        errors.append(np.abs(q_model - q_real))
        win = motion_windows(rec, act, scale=command_scale(hand))
        if win.i0.size:
            g_end = ff.hand_force(win.position, win.actuation_end)
            g_start = ff.hand_force(win.position, win.actuation_start)
            if hand.finger_contact:
                couple_forces_where_touching(hand, radius, ff, win, g_start, g_end)
            w_act.append(win.action)
            w_disp.append(win.displacement)
            w_flow.append(g_end)
            w_effect.append(g_end - g_start)
            w_rule.append(trivial_direction(win.action[:, None, :]))
    hits = np.concatenate(caged_hits) if caged_hits else np.zeros(0, bool)
    err = np.concatenate(errors) if errors else np.zeros((0, 2, 2))
    names = ("left_q1", "left_q2", "right_q1", "right_q2")
    med = {n: float(np.degrees(np.nanmedian(err[:, k // 2, k % 2]))) if len(err) else float("nan")
           for k, n in enumerate(names)}
    motion: dict[str, dict[str, object]] = {}
    if w_act:
        acts, disp = np.concatenate(w_act), np.concatenate(w_disp)
        motion["flow"] = _direction_table(acts, disp, np.concatenate(w_flow), clear=CLEAR_MOTION)
        motion["action_effect"] = _direction_table(acts, disp, np.concatenate(w_effect),
                                                   clear=CLEAR_MOTION)
        motion["trivial_rules"] = _direction_table(acts, disp, np.concatenate(w_rule),
                                                   clear=CLEAR_MOTION)
    return FidelityScores(
        n_positions=int(hits.size),
        caged_share=float(hits.mean()) if hits.size else float("nan"),
        finger_angle_median_deg=med,
        finger_angle_median_all_deg=float(np.degrees(np.nanmedian(err))) if len(err)
        else float("nan"),
        motion=motion,
        finger_contact_share=float(np.concatenate(contact).mean()) if contact else float("nan"),
        coupled_contact=bool(hand.finger_contact),
    )


def usable(recordings: Sequence[Recording], *, min_rows: int = 100) -> list[Recording]:
    """Recordings long enough to score (at least ``min_rows`` kept rows)."""
    return [r for r in recordings if r.n_steps >= min_rows]
