"""Identify the T42's model parameters on real recordings (``t42 identify``).

Three fits, each on the quantities that determine it (the recordings: ``t42_env.recordings``):

1. **Geometry from marker kinematics.** The base half-separation b is the mean over sessions of
   the proximal-marker circle fits (the hand frame); the proximal length is checked by fitting
   the left distal marker's circle in the proximal link's frame (its centre is the distal
   joint); the proximal joint's outward limit is the most splayed angle the recordings show.
2. **Transmission from the commanded increments.** An inextensible tendon on a position
   servo takes up what the servo winds in: travel·a = (r1·q1 + r2·q2)/r_s + c + back-drive.
   Regressing the commanded spool change on the observed joint angles (and the load, for the
   servo's compliance) over taut-tendon rows, with one intercept per recording (the absolute
   servo position is not recorded), gives r1/r_s, r2/r_s and the back-drive per load count,
   hence the servo stiffness K (with the load-to-torque estimate
   :data:`t42_env.recordings.TORQUE_PER_LOAD_COUNT`).
3. **Compliance by the model's predictions.** The joint springs' stiffness ratio and rest
   angles cannot be read off the markers (the contact forces are unknown); they are chosen on a
   grid by how well the energy model then predicts the training runs: the caged share, the
   finger angles and the direction of motion, each against its fidelity target
   (:func:`compliance_objective`, :mod:`t42_env.fidelity`).

The result is a :class:`HandParams` plus a JSON-ready report with every fit's residuals. What
the recordings cannot determine (absolute spring stiffness vs. the servo torque, the tendon's
zero) stays an estimate, and the report says so.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from t42_env.actuation_calibration import TAUT_LOAD
from t42_env.fidelity import TARGETS, score
from t42_env.hand import HandParams
from t42_env.recordings import (
    RECORDED_ACTUATOR_TRAVEL,
    TORQUE_PER_LOAD_COUNT,
    Recording,
    fit_circle,
    frames_by_session,
)
from t42_env.replay import WorldReplay, replay, replay_objective

Array = NDArray[np.float64]

ANGLE_PERCENTILE = 0.1
"""Percentile (and 100 − it) taken as a joint's observed extreme: robust to single tracker
glitches (the right distal marker jumps by tens of degrees in up to 3 % of manual-run rows)."""

COMPLIANCE_GRID: dict[str, tuple[float, ...]] = {
    "spring_ratio": (3.0, 6.0, 12.0),
    "distal_rest_deg": (10.0, 20.0, 30.0),
    "proximal_rest_deg": (0.0, -10.0, -20.0),
}
"""The compliance candidates: k2/k1 (k1 kept at its estimate), q2_rest and q1_rest (deg)."""


@dataclass(frozen=True)
class Identification:
    """The identified hand and the report of every fit (JSON-ready)."""

    hand: HandParams
    report: dict[str, object]


# ---------------------------------------------------------------------------- geometry
def _distal_marker_in_proximal_frame(rec: Recording, side: int) -> Array:
    """(N, 2) m: the distal marker of finger ``side`` (0 left, 1 right) in its proximal link's
    frame (origin at the base joint, +y along the link, +x toward the hand's centre line)."""
    b = rec.frame.base_half_separation
    mirror = np.array([1.0, 1.0]) if side == 0 else np.array([-1.0, 1.0])
    base = np.array([-b, 0.0])
    prox = rec.markers[:, side] * mirror - base
    dist = rec.markers[:, 2 + side] * mirror - base
    u = prox / np.linalg.norm(prox, axis=1, keepdims=True)
    return np.column_stack([dist[:, 0] * u[:, 1] - dist[:, 1] * u[:, 0],
                            dist[:, 0] * u[:, 0] + dist[:, 1] * u[:, 1]])


def fit_geometry(recordings: Sequence[Recording]) -> dict[str, object]:
    """Geometry from marker kinematics (see the module docstring), SI units."""
    frames = frames_by_session(recordings)
    b = np.array([f.base_half_separation for f in frames.values()])
    report: dict[str, object] = {
        "base_half_separation_m": float(b.mean()),
        "base_half_separation_by_session_m": {k: float(f.base_half_separation)
                                              for k, f in frames.items()},
        "proximal_marker_residual_rms_m": {k: f.residual_rms.tolist() for k, f in frames.items()},
    }
    for side, name in ((0, "left"), (1, "right")):
        pts = np.concatenate([_distal_marker_in_proximal_frame(r, side) for r in recordings])
        fit = fit_circle(pts)
        if fit is not None:
            report[f"distal_joint_{name}"] = {
                "along_link_m": float(fit.centre[1]), "lateral_m": float(fit.centre[0]),
                "marker_radius_m": fit.radius, "residual_rms_m": fit.residual_rms,
            }
    q = np.concatenate([r.q for r in recordings])  # (N, 2 fingers, 2 joints)
    lo, hi = ANGLE_PERCENTILE, 100.0 - ANGLE_PERCENTILE
    report["observed_angles_rad"] = {
        f"{finger}_{joint}": [float(np.percentile(q[:, i, j], lo)),
                              float(np.percentile(q[:, i, j], hi))]
        for i, finger in enumerate(("left", "right")) for j, joint in enumerate(("q1", "q2"))
    }
    report["proximal_min_angle_rad"] = float(min(np.percentile(q[:, 0, 0], lo),
                                                 np.percentile(q[:, 1, 0], lo)))
    return report


# ---------------------------------------------------------------------------- transmission
def fit_transmission(
    recordings: Sequence[Recording], hand: HandParams, *, taut: float = TAUT_LOAD
) -> dict[str, object]:
    """Pulley-to-spool ratios r_i/r_s and the servo's compliance per load count, per finger.

    Least squares of travel·Δa (rad of spool, from the commanded increments) on
    [q1, q2, load, one intercept per recording] over rows whose load exceeds ``taut``.
    """
    out: dict[str, object] = {}
    for k, name in ((0, "left"), (1, "right")):
        rows_x, rows_y, rec_id = [], [], []
        for n, rec in enumerate(recordings):
            q = rec.q_left if k == 0 else rec.q_right
            use = rec.loads[:, k] > taut
            if use.sum() < 20:
                continue
            rows_x.append(np.column_stack([q[use], rec.loads[use, k]]))
            rows_y.append(hand.actuator_travel * rec.actuation_change[use, k])
            rec_id.append(np.full(int(use.sum()), n))
        if not rows_x:
            continue
        x, y, ids = np.concatenate(rows_x), np.concatenate(rows_y), np.concatenate(rec_id)
        _, inv = np.unique(ids, return_inverse=True)
        dummies = np.zeros((len(y), inv.max() + 1))
        dummies[np.arange(len(y)), inv] = 1.0
        design = np.column_stack([x, dummies])
        coef, *_ = np.linalg.lstsq(design, y, rcond=None)
        res = y - design @ coef
        out[name] = {
            "proximal_pulley_over_spool": float(coef[0]),
            "distal_pulley_over_spool": float(coef[1]),
            "backdrive_rad_per_load_count": float(coef[2]),
            "residual_rms_rad": float(np.sqrt(np.mean(res**2))),
            "n_rows": len(y),
            "n_recordings": int(inv.max() + 1),
        }
    return out


# ---------------------------------------------------------------------------- compliance
def with_compliance(hand: HandParams, spring_ratio: float, distal_rest_deg: float,
                    proximal_rest_deg: float) -> HandParams:
    """``hand`` with k2 = ratio·k1 and the springs' rest angles (deg). The tendon's zero follows
    the distal rest angle (a = 0 stays "just taut at the open finger"), and the command's
    travel stays "a = 1 takes the tendon up to both joint limits" (:func:`full_range_travel`)."""
    h = hand.replace(distal_spring=hand.proximal_spring * spring_ratio,
                     distal_rest_angle=math.radians(distal_rest_deg),
                     distal_tendon_zero=math.radians(distal_rest_deg),
                     proximal_rest_angle=math.radians(proximal_rest_deg))
    return h.replace(actuator_travel=full_range_travel(h))


def full_range_travel(hand: HandParams) -> float:
    """Spool rotation (rad) that takes the tendon from its zero to both joint limits: the
    command travel for which a ∈ [0, 1] spans the finger from just taut at the open finger to
    fully closed."""
    return float(hand.tendon_angle(hand.proximal_max_angle, hand.distal_max_angle))


def compliance_candidates(hand: HandParams) -> list[tuple[dict[str, float], HandParams]]:
    """Every hand of :data:`COMPLIANCE_GRID` around ``hand`` (k1 fixed; see
    :func:`with_compliance`)."""
    grid = COMPLIANCE_GRID
    out = []
    for ratio, q2r, q1r in itertools.product(grid["spring_ratio"], grid["distal_rest_deg"],
                                             grid["proximal_rest_deg"]):
        change = {"spring_ratio": ratio, "distal_rest_deg": q2r, "proximal_rest_deg": q1r}
        out.append((change, with_compliance(hand, ratio, q2r, q1r)))
    return out


def _target_ratios(scores: dict[str, object]) -> list[float]:
    """How much of each fidelity target (:data:`t42_env.fidelity.TARGETS`) the scores reach: a
    share over its target; for the finger angles, the target error over the error. Both
    direction predictions count, x and y each."""
    motion = scores["motion"] if isinstance(scores["motion"], dict) else {}
    ratios = [float(scores["caged_share"]) / TARGETS["caged_share"],
              TARGETS["finger_angle_median_deg"]
              / max(float(scores["finger_angle_median_all_deg"]), 1e-9)]
    for pred in ("action_effect", "flow"):
        row = motion.get(pred, {}).get("all", {})
        for axis in ("x", "y"):
            ratios.append((row.get(axis) or 0.0) / TARGETS[f"direction_{axis}"])
    return ratios


def compliance_objective(scores: dict[str, object]) -> tuple[float, float]:
    """Higher is better: (the mean of the target ratios capped at 1 — 1 when every target is
    met —, their uncapped mean — the margin, which breaks ties among hands meeting all)."""
    ratios = np.array(_target_ratios(scores))
    return float(np.mean(np.minimum(ratios, 1.0))), float(np.mean(ratios))


def fit_compliance(
    recordings: Sequence[Recording],
    hand: HandParams,
    *,
    backdrive: float,
    grid_spacing: float = 0.002,
    every: int = 5,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> dict[str, object]:
    """Score every candidate of :func:`compliance_candidates` on ``recordings`` (their actuation
    calibrated with ``backdrive`` rad per load count) and pick the best by
    :func:`compliance_objective`. Returns the table and the choice."""
    cands = compliance_candidates(hand)
    it = progress(cands) if progress is not None else cands
    table = []
    for change, h in it:
        s = score(h, recordings, grid_spacing=grid_spacing, every=every,
                  backdrive=backdrive).as_dict()
        table.append({**change, "objective": list(compliance_objective(s)), "scores": s})
    best = max(range(len(table)), key=lambda i: tuple(table[i]["objective"]))
    return {"candidates": table, "best": {k: table[best][k] for k in COMPLIANCE_GRID},
            "best_index": best}


# ---------------------------------------------------------------------------- replay
REPLAY_STIFFNESS_BOUNDS = (0.1, 1.5)
"""The servo stiffness searched by :func:`fit_by_replay`, as factors of the load-based one."""
REPLAY_BACKDRIVE_BOUNDS = (0.5, 16.0)
"""The calibration's back-drive per load count searched, as factors of the transmission
regression's (:data:`t42_env.recordings.BACKDRIVE_PER_LOAD_COUNT`'s lower bound)."""
REPLAY_XTOL = 0.05
"""Tolerance of each search in log of the parameter (5 %)."""
CAP_SCAN = 7
"""Back-drives per load count :func:`backdrive_range` scans, log-spaced over
:data:`REPLAY_BACKDRIVE_BOUNDS` (a factor 1.6 apart)."""
CAP_BISECTIONS = 4
"""Bisections of the largest one that holds, in its log: to 3 %."""


def static_targets_met(scores: dict[str, object]) -> bool:
    """Whether fidelity scores (:meth:`t42_env.fidelity.FidelityScores.as_dict`) meet the
    static targets: real positions caged and finger angles at their targets
    (:data:`t42_env.fidelity.TARGETS`), and the action effect's x and y directions at or above
    the trivial rules' on the same windows (none scored: not met)."""
    motion = scores["motion"] if isinstance(scores["motion"], dict) else {}
    effect, rules = motion.get("action_effect", {}).get("all", {}), \
        motion.get("trivial_rules", {}).get("all", {})
    directions = all(effect.get(ax) is not None and rules.get(ax) is not None
                     and effect[ax] >= rules[ax] for ax in ("x", "y"))
    return (float(scores["caged_share"]) >= TARGETS["caged_share"]
            and float(scores["finger_angle_median_all_deg"]) <= TARGETS["finger_angle_median_deg"]
            and directions)


def backdrive_range(recordings: Sequence[Recording], hand: HandParams, low: float, high: float,
                    *, every: int = 5) -> tuple[float, float] | None:
    """The back-drives per load count in [``low``, ``high``] (rad per count) at which ``hand``
    meets the static targets on ``recordings`` (:func:`static_targets_met`): ``(smallest,
    largest)`` of a log-spaced scan of :data:`CAP_SCAN` values, the largest refined by
    bisection up to the next one that fails; ``None`` where none does. Too small a back-drive
    calibrates too loose a grip (the model then cages too few real positions), too large a
    one too tight (the finger angles and the action effect's direction go wrong); the replay
    favours the largest that still holds."""
    from t42_env.finger_fields import FingerField

    fields: dict[float, FingerField] = {}

    def met(c: float) -> bool:
        return static_targets_met(score(hand, recordings, fields=fields, every=every,
                                        backdrive=c).as_dict())

    scan = np.geomspace(low, high, CAP_SCAN)
    ok = [bool(met(float(c))) for c in scan]
    if not any(ok):
        return None
    first = ok.index(True)
    last = len(ok) - 1 - ok[::-1].index(True)
    if last == len(ok) - 1:
        return float(scan[first]), float(scan[last])
    lo, hi = math.log(scan[last]), math.log(scan[last + 1])
    for _ in range(CAP_BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if met(math.exp(mid)) else (lo, mid)
    return float(scan[first]), math.exp(lo)


def fit_by_replay(
    recordings: Sequence[Recording], hand: HandParams, *, backdrive: float,
    params: object = None, progress: Callable[[str], None] | None = None,
) -> dict[str, object]:
    """The servo stiffness K (N·m/rad) and the recordings' back-drive per load count (rad of
    spool per count: how the absolute actuation is calibrated,
    :mod:`t42_env.actuation_calibration`) whose sticking-pad world best replays ``recordings``
    open loop (:func:`t42_env.replay.replay_objective`: the median error over persistence's,
    averaged over 1, 3 and 10 s), among the back-drives at which the static fidelity holds
    (:func:`backdrive_range`).

    Both are what the replay exposes: the pads carry the object as far as the servos' give lets
    the closed chain move (:mod:`t42_env.grip`), and the load-based K rests on a torque-per-
    count estimate; the back-drive per count sets how tightly the calibrated hand grips, and
    its regression on noisy loads (``backdrive``, the transmission fit's) is a lower bound.
    Profile search: for each K (bounded Brent in log K, :data:`REPLAY_STIFFNESS_BOUNDS` ×
    ``hand``'s), the best back-drive (bounded Brent in its log, from
    the range that K's static fidelity allows; a K that allows none is out) — a K costs a
    library per object, a back-drive only a replay. ``params``: the world's
    :class:`~t42_env.dynamics.FlowParams` (default: the sticking pads). Returns every
    evaluation (with each K's range) and the best."""
    from scipy.optimize import minimize_scalar

    from t42_env.dynamics import FlowParams

    flow = params if params is not None else FlowParams()
    k0 = hand.servo_stiffness
    table: list[dict[str, object]] = []

    def evaluate(h: HandParams, world: WorldReplay, log_c: float) -> float:
        c = backdrive * math.exp(log_c)
        _, _, scores = replay(h, recordings, {"world": world}, backdrive=c)
        value = replay_objective(scores)
        table.append({"servo_stiffness": h.servo_stiffness, "backdrive_rad_per_count": c,
                      "objective": value,
                      "horizons": {k: {n: row["world"][n] for n in
                                       ("median_mm", "ratio_to_persistence", "beats_persistence",
                                        "false_drops")}
                                   for k, row in scores["horizons"].items()}})
        if progress is not None:
            progress(f"K = {h.servo_stiffness:.3f} N·m/rad, back-drive {c:.3g} rad/count: "
                     f"replay objective {value:.4f}")
        return value

    ranges: dict[float, tuple[float, float] | None] = {}

    def profile(log_k: float) -> float:
        h = hand.replace(servo_stiffness=k0 * math.exp(log_k))
        world = WorldReplay(h, flow)
        low, high = (backdrive * b for b in REPLAY_BACKDRIVE_BOUNDS)
        allowed = backdrive_range(recordings, h, low, high)
        ranges[h.servo_stiffness] = allowed
        if progress is not None:
            progress(f"K = {h.servo_stiffness:.3f} N·m/rad: the static targets hold at "
                     + (f"back-drives {allowed[0]:.3g} … {allowed[1]:.3g} rad/count" if allowed
                        else "no back-drive"))
        if allowed is None:
            return math.inf  # no calibration keeps this K's static fidelity: out
        lo, hi = (math.log(c / backdrive) for c in allowed)
        if hi - lo < REPLAY_XTOL:
            return evaluate(h, world, hi)
        res = minimize_scalar(lambda lc: evaluate(h, world, lc), bounds=(lo, hi),
                              method="bounded", options={"xatol": REPLAY_XTOL})
        return float(res.fun)

    minimize_scalar(profile, bounds=tuple(math.log(b) for b in REPLAY_STIFFNESS_BOUNDS),
                    method="bounded", options={"xatol": REPLAY_XTOL})
    if not table:
        raise ValueError("no servo stiffness searched keeps the static fidelity targets at any "
                         "back-drive per load count: nothing to fit by replay")
    best = min(table, key=lambda r: r["objective"])
    return {"evaluations": table, "best": best, "load_based_servo_stiffness": k0,
            "backdrive_ranges": [{"servo_stiffness": k, "backdrive_rad_per_count": r}
                                 for k, r in sorted(ranges.items())],
            "regressed_backdrive_rad_per_count": backdrive,
            "implied_torque_per_count_nm": best["servo_stiffness"]
            * best["backdrive_rad_per_count"]}


# ---------------------------------------------------------------------------- all of it
def identify(
    recordings: Sequence[Recording],
    *,
    base: HandParams | None = None,
    compliance: bool = True,
    replay_fit: bool = True,
    progress: Callable[[Iterable], Iterable] | None = None,
    status: Callable[[str], None] | None = None,
) -> Identification:
    """Fit geometry, transmission, (optionally) compliance and (optionally) the servo stiffness
    and the calibration's back-drive per load count by open-loop replay
    (:func:`fit_by_replay`) on ``recordings``; the other fields of
    ``base`` (default :meth:`HandParams.t42_parallel_estimate`, the pre-data estimate, so
    nothing identified leaks in) are kept. ``status`` receives a line per replay evaluation."""
    base = base if base is not None else HandParams.t42_parallel_estimate()
    geometry = fit_geometry(recordings)
    q1_min = float(geometry["proximal_min_angle_rad"])
    # The transmission is fitted in the recording rig's command units (its code says them).
    hand = base.replace(base_half_separation=float(geometry["base_half_separation_m"]),
                        proximal_min_angle=q1_min, proximal_tendon_zero=q1_min,
                        actuator_travel=RECORDED_ACTUATOR_TRAVEL)
    transmission = fit_transmission(recordings, hand)
    # The left finger's distal marker is clean; the right one's noise (≈ ±10°) biases its
    # regression (errors in the regressor attenuate r2 and inflate r1), so the left is used.
    left = transmission.get("left")
    if left is not None:
        rs = hand.spool_radius
        change: dict[str, object] = {
            "proximal_pulley_radius": left["proximal_pulley_over_spool"] * rs,
            "distal_pulley_radius": left["distal_pulley_over_spool"] * rs,
        }
        # The back-drive grows with the load: a compliant position servo, not a rigid one
        # that gives way only at its torque limit (the paper's Eq. 1).
        if left["backdrive_rad_per_load_count"] > 0:
            change["actuator_model"] = "servo_spring"
            change["servo_stiffness"] = TORQUE_PER_LOAD_COUNT / left["backdrive_rad_per_load_count"]
        hand = hand.replace(**change)
    hand = hand.replace(actuator_travel=full_range_travel(hand))
    report: dict[str, object] = {"geometry": geometry, "transmission": transmission,
                                 "recordings": [r.name for r in recordings]}
    regressed = left["backdrive_rad_per_load_count"] if left is not None else None
    if compliance and regressed is not None:
        comp = fit_compliance(recordings, hand, backdrive=regressed, progress=progress)
        best = comp["best"]
        hand = with_compliance(hand, best["spring_ratio"], best["distal_rest_deg"],
                               best["proximal_rest_deg"])
        report["compliance"] = comp
    # A model choice, not a fit: the identified hand's fingers stop against each other (the
    # compliance grid above is scored as the base scores, with the fingers touching only the
    # object — the coupled solve per candidate would multiply its cost).
    hand = hand.replace(finger_contact=True)
    if replay_fit and regressed is not None:
        fit = fit_by_replay(recordings, hand, backdrive=regressed, progress=status)
        hand = hand.replace(servo_stiffness=float(fit["best"]["servo_stiffness"]))
        report["replay"] = fit
    report["hand"] = dataclasses.asdict(hand)
    return Identification(hand=hand, report=report)
