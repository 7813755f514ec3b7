"""Finger–finger contact: the two fingers' links never interpenetrate.

Each finger is solved on its own (:func:`t42_env.energy.finger_equilibrium`): the hand's energy
E_L(q_L) + E_R(q_R) is separable as long as the two fingers do not touch each other. With the
identified T42 (base joints 52 mm apart, links 20 mm thick) two closing fingers meet — over a low
object their tips form an arch, around a high one their proximal links cross — and the separable
minimum puts them inside each other. Where that happens (the gap between a left and a right link
axis is below 2h) this module solves the coupled problem

    min E_L(q_L) + E_R(q_R)   subject to   gap(q_L, q_R) ≥ 2h,
                                           each finger clear of the object, within its joint range,

for one object position and one actuation pair at a time.

How. The fingers close from open: the equilibria at the lower actuations of the same position
(the finger solver's per-value results, and the open configuration) form the path they took
before meeting. A start is the best pair on those paths that does not interpenetrate (so it is
admissible: each finger got there around the object from open, and the pair did not pass through
each other); the pair then moves along the straight line toward the separate equilibria until
something blocks it — the first contact. The energy is convex in q, so that line only descends.
From there a local solver (:func:`_descend`) finds the constrained minimum: sequential quadratic
programming on the 4-D joint space. The constraints are point–segment distances with analytic
gradients — each finger's links clear of the disk, and the two fingers' links apart, written as
the distances of each link's endpoints from the other finger's links (two segments that do not
cross are as far apart as that: each is smooth where the segment distance has kinks) — and the
joint limits. Each step minimises the energy's second-order model plus the contacts' curvature
under their forces over the linearised constraints within a trust region (:func:`_qp`, a primal
active-set QP), is put back onto the contacts it slid along (:func:`_restore`), is checked along
its way so that it passes through no obstacle (:func:`_path_clear`) and is taken only if the
pair stays admissible and its energy falls. A torque-limited actuator's energy τ·max(Δθ, 0)
has a kink where the tendon is just taut; the model takes it exactly, one linear piece at a time
with the kink as a constraint (:func:`_kink_rows`). It converges quadratically, to 10⁻¹³ J
(:data:`TOLERANCE`). Which finger ends up over the other is a choice a local solver cannot make,
so three first contacts are solved — both fingers closing together, the left closed to its own
equilibrium and the right stopping against it, and the reverse — and a fourth start: the
fingers' coupled minimum with no object (a coarse global search over both fingers' joint grids,
once per actuation pair), where it clears the object and each finger reaches it from its own
equilibrium — and a fifth: the least-energy non-interpenetrating pair of a coarse grid of each
finger's configurations that clear the object and are reachable by a straight joint-space path
from that finger's own equilibrium or from open (:func:`_grid_start`, :data:`CELL_GRID`; that
each finger gets there around the object is checked, not that the pair gets there without
passing through each other). Each start is solved to 10⁻⁸ J (:data:`COARSE_TOLERANCE`; one
whose descent reaches a minimum an earlier start found, or whose model says it cannot beat the
best so far, stops), the least energy wins and is solved on to 10⁻¹³ J. The global starts
matter where the fingers meet curled over the object, where the local starts alone can miss
the brute-force minimum by far. They do not make the search global: it can still miss a
minimum the coarse grid does not see. The 4-D flood fill of
:func:`t42_env.reference.hand_energy_bruteforce` is the definition it is tested against.
Whether the solve has converged on a given hand — tighter tolerances, shorter steps, a finer
global start — is what ``benchmarks/contact_sensitivity.py`` measures
(``docs/design/contact.md`` has its results: converged on the identified hand, not on the
parallel-finger preset, which therefore keeps the contact off).

A library refines only the cells whose object is caged at the first contact; elsewhere the map
is undefined, and the first contact — non-penetrating, its energy an upper bound of the coupled
minimum — is stored as the configuration.

The kernels are numba-compiled (plain Python without numba: correct, slow). They evaluate the
object clearance of a disk and an actuator of the saturating-quadratic family
(:meth:`t42_env.actuators.Actuator.saturating_quadratic`); a new object shape or actuator family
needs its own clearance / energy here.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from t42_env.hand import HandParams
from t42_env.objects import Disk, ObjectShape

try:  # numba: the coupled search runs per (position, actuation pair) cell, ~10⁵ of them.
    from numba import njit, prange
except ImportError:  # pragma: no cover - exercised only on machines without numba
    warnings.warn(
        "numba is not installed: t42_env.contact (finger–finger contact) runs as plain Python "
        "(very slow library builds). Install numba.",
        stacklevel=2,
    )
    prange = range

    def njit(*args: Any, **kwargs: Any) -> Any:  # the same function, un-compiled
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


Array = NDArray[np.float64]

LINE_SAMPLES = 16
"""Samples of the start → separate-equilibria line that look for its first blocked point
(spaced ≤ 1/16 of the way: far less than the object's and the links' widths for every pair)."""
FREE_GRID = (31, 19)
"""(q1, q2) samples per finger of the object-free coupled search (5° steps on the T42's ranges);
the local solver refines its best pair."""
CELL_GRID = (16, 10)
"""(q1, q2) samples per finger of the per-cell global start (:func:`_grid_start`: ≈ 10° steps on
the T42's ranges)."""
LINE_BISECTIONS = 12
"""Bisections of the blocked interval (to 1/65536 of the line)."""
GAP_TOLERANCE = 1e-7
"""m: a configuration counts as interpenetrating when a link gap is below 2h by more than this
(and as touching the object when its clearance is below −this); far below any physical scale."""

# Indices into the parameter vector the kernels take (see :func:`kernel_parameters`).
_B, _L1, _L2, _RIN, _K1, _K2, _Q1R, _Q2R, _R1, _R2, _Q1T, _Q2T, _KS, _TAU = range(14)
_Q1LO, _Q1HI, _Q2LO, _Q2HI, _GAP_PP, _GAP = range(14, 20)
_N_PARAMS = 20


def kernel_parameters(hand: HandParams, obj: ObjectShape) -> Array:
    """The hand, the object and the actuator as the flat float vector the kernels take (SI)."""
    if not isinstance(obj, Disk):
        raise TypeError(f"finger–finger contact is solved for a disk only, got {type(obj).__name__}"
                        " (a new shape needs its own clearance in t42_env.contact)")
    stiffness, torque = hand.actuator.saturating_quadratic()
    springs = hand.joint_springs
    h = hand.link_half_thickness
    p = np.empty(_N_PARAMS)
    p[_B], p[_L1], p[_L2] = hand.base_half_separation, hand.proximal_length, hand.distal_length
    p[_RIN] = obj.inflated_radius(h)
    p[_K1] = hand.proximal_spring if springs else 0.0
    p[_K2] = hand.distal_spring if springs else 0.0
    p[_Q1R], p[_Q2R] = hand.proximal_rest_angle, hand.distal_rest_angle
    p[_R1] = hand.proximal_pulley_radius / hand.spool_radius
    p[_R2] = hand.distal_pulley_radius / hand.spool_radius
    p[_Q1T], p[_Q2T] = hand.proximal_tendon_zero, hand.distal_tendon_zero
    p[_KS], p[_TAU] = stiffness, torque
    p[_Q1LO], p[_Q1HI] = hand.proximal_min_angle, hand.proximal_max_angle
    p[_Q2LO], p[_Q2HI] = hand.distal_min_angle, hand.distal_max_angle
    # The palm joins the two base joints: proximal links that meet only there (bases closer than
    # 2h) touch nothing, so their gap need not exceed the bases' own distance.
    p[_GAP_PP] = min(2.0 * h, 2.0 * hand.base_half_separation)
    p[_GAP] = 2.0 * h
    return p


def contact_gap_threshold(hand: HandParams) -> tuple[float, float]:
    """(proximal–proximal, any other link pair) gap below which the fingers interpenetrate, m."""
    h = hand.link_half_thickness
    return min(2.0 * h, 2.0 * hand.base_half_separation), 2.0 * h


# ---------------------------------------------------------------------------- scalar kernels
@njit(cache=True)
def _segment_offset(px: float, py: float, ax: float, ay: float, bx: float, by: float
                    ) -> tuple[float, float, float]:
    """The segment's point nearest to a point, as its parameter t ∈ [0, 1] along a → b, and
    the offset (m) from that point to the point."""
    dx, dy = bx - ax, by - ay
    d2 = dx * dx + dy * dy
    t = 0.0
    if d2 > 1e-300:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / d2, 0.0), 1.0)
    return t, px - ax - t * dx, py - ay - t * dy


@njit(cache=True)
def _point_segment(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from a point to a segment, m (scalar form of geometry.point_segment_distance)."""
    _, ex, ey = _segment_offset(px, py, ax, ay, bx, by)
    return math.sqrt(ex * ex + ey * ey)


@njit(cache=True)
def _segment_segment(
    p1x: float, p1y: float, q1x: float, q1y: float, p2x: float, p2y: float, q2x: float, q2y: float
) -> float:
    """Distance between two segments, m (scalar form of geometry.segment_segment_closest)."""
    d1x, d1y = q1x - p1x, q1y - p1y
    d2x, d2y = q2x - p2x, q2y - p2y
    rx, ry = p1x - p2x, p1y - p2y
    a = d1x * d1x + d1y * d1y
    e = d2x * d2x + d2y * d2y
    f = d2x * rx + d2y * ry
    c = d1x * rx + d1y * ry
    b = d1x * d2x + d1y * d2y
    tiny = 1e-300
    denom = a * e - b * b
    s = 0.0
    if denom > 1e-18 * max(a * e, tiny):
        s = min(max((b * f - c * e) / max(denom, tiny), 0.0), 1.0)
    t_line = (b * s + f) / max(e, tiny)
    t = min(max(t_line, 0.0), 1.0)
    if t != t_line:
        s = min(max((b * t - c) / max(a, tiny), 0.0), 1.0)
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _finger_energy(p: Array, q1: float, q2: float, theta_a: float) -> float:
    """Spring + actuator energy of one finger, J (HandParams.spring_energy + actuator_energy)."""
    d1, d2 = q1 - p[_Q1R], q2 - p[_Q2R]
    e = 0.5 * p[_K1] * d1 * d1 + 0.5 * p[_K2] * d2 * d2
    back = theta_a - (p[_R1] * (q1 - p[_Q1T]) + p[_R2] * (q2 - p[_Q2T]))
    if back > 0.0:
        k, tau = p[_KS], p[_TAU]
        sat = tau / k
        if back <= sat:
            e += 0.5 * k * back * back
        else:
            e += tau * back - 0.5 * tau * sat
    return e


@njit(cache=True)
def _backdrive(p: Array, q: Array, theta_l: float, theta_r: float, f: int) -> float:
    """Finger f's actuator back-drive Δθ at ``q``, rad (> 0: the tendon pulls the servo back)."""
    return (theta_l if f == 0 else theta_r) - (p[_R1] * (q[2 * f] - p[_Q1T])
                                               + p[_R2] * (q[2 * f + 1] - p[_Q2T]))


@njit(cache=True)
def _energy_gradient(p: Array, q: Array, theta_l: float, theta_r: float, out: Array) -> None:
    """∂E/∂q of both fingers' energy (the sum of :func:`_finger_energy`), J/rad, into ``out``."""
    for f in range(2):
        q1, q2 = q[2 * f], q[2 * f + 1]
        back = _backdrive(p, q, theta_l, theta_r, f)
        torque = 0.0  # dU/dΔθ: the actuator's torque at this back-drive
        if back > 0.0:
            torque = min(p[_KS] * back, p[_TAU])
        out[2 * f] = p[_K1] * (q1 - p[_Q1R]) - torque * p[_R1]
        out[2 * f + 1] = p[_K2] * (q2 - p[_Q2R]) - torque * p[_R2]


@njit(cache=True)
def _points(p: Array, side: float, q1: float, q2: float) -> tuple[float, float, float, float,
                                                                  float]:
    """Base x, joint (x, y) and tip (x, y) of finger ``side`` (−1 left, +1 right), m (the base
    is at y = 0; :func:`t42_env.hand.finger_points`)."""
    bx = side * p[_B]
    jx = bx - side * p[_L1] * math.sin(q1)
    jy = p[_L1] * math.cos(q1)
    tx = jx - side * p[_L2] * math.sin(q1 + q2)
    ty = jy + p[_L2] * math.cos(q1 + q2)
    return bx, jx, jy, tx, ty


@njit(cache=True)
def _gap_of_points(p: Array, lbx: float, ljx: float, ljy: float, ltx: float, lty: float,
                   rbx: float, rjx: float, rjy: float, rtx: float, rty: float) -> float:
    g = _segment_segment(lbx, 0.0, ljx, ljy, rbx, 0.0, rjx, rjy) - p[_GAP_PP]
    g = min(g, _segment_segment(lbx, 0.0, ljx, ljy, rjx, rjy, rtx, rty) - p[_GAP])
    g = min(g, _segment_segment(ljx, ljy, ltx, lty, rbx, 0.0, rjx, rjy) - p[_GAP])
    return min(g, _segment_segment(ljx, ljy, ltx, lty, rjx, rjy, rtx, rty) - p[_GAP])


@njit(cache=True)
def _finger_gap(p: Array, q: Array) -> float:
    """Least margin (m) of the four left–right link pairs over their interpenetration gap
    (negative: the fingers overlap). ``q`` = (q1_L, q2_L, q1_R, q2_R), rad."""
    lbx, ljx, ljy, ltx, lty = _points(p, -1.0, q[0], q[1])
    rbx, rjx, rjy, rtx, rty = _points(p, 1.0, q[2], q[3])
    return _gap_of_points(p, lbx, ljx, ljy, ltx, lty, rbx, rjx, rjy, rtx, rty)


@njit(cache=True)
def _in_range(p: Array, q: Array) -> bool:
    return (p[_Q1LO] <= q[0] <= p[_Q1HI] and p[_Q2LO] <= q[1] <= p[_Q2HI]
            and p[_Q1LO] <= q[2] <= p[_Q1HI] and p[_Q2LO] <= q[3] <= p[_Q2HI])


@njit(cache=True)
def _admissible(p: Array, q: Array, ox: float, oy: float) -> bool:
    """Within the joint ranges, each finger clear of the disk at (ox, oy), the fingers clear of
    each other (all up to GAP_TOLERANCE)."""
    if not _in_range(p, q):
        return False
    r = p[_RIN] - GAP_TOLERANCE
    lbx, ljx, ljy, ltx, lty = _points(p, -1.0, q[0], q[1])
    if _point_segment(ox, oy, lbx, 0.0, ljx, ljy) < r or _point_segment(
            ox, oy, ljx, ljy, ltx, lty) < r:
        return False
    rbx, rjx, rjy, rtx, rty = _points(p, 1.0, q[2], q[3])
    if _point_segment(ox, oy, rbx, 0.0, rjx, rjy) < r or _point_segment(
            ox, oy, rjx, rjy, rtx, rty) < r:
        return False
    return _gap_of_points(p, lbx, ljx, ljy, ltx, lty, rbx, rjx, rjy, rtx, rty) >= -GAP_TOLERANCE


@njit(cache=True)
def _first_contact(
    p: Array, ox: float, oy: float, cand_l: Array, cand_r: Array, theta_l: float,
    theta_r: float, q_out: Array,
) -> float:
    """Where the closing fingers meet: writes (q1_L, q2_L, q1_R, q2_R) into ``q_out`` and returns
    its energy, J (NaN, and NaN angles, if no start is admissible).

    ``cand_l`` (K_L, 2) / ``cand_r`` (K_R, 2): each finger's closing path (the open
    configuration, its equilibria at lower actuations, last its own equilibrium at this one).
    The start is the path pair of least energy (under this cell's actuations) that does not
    interpenetrate; then the pair moves toward the separate equilibria as far as it can.
    """
    q = np.empty(4)
    n_l, n_r = cand_l.shape[0], cand_r.shape[0]
    e_pair = np.empty(n_l * n_r)
    for i in range(n_l):
        e_l = _finger_energy(p, cand_l[i, 0], cand_l[i, 1], theta_l)
        for j in range(n_r):
            e_pair[i * n_r + j] = e_l + _finger_energy(p, cand_r[j, 0], cand_r[j, 1], theta_r)
    found = False
    for k in np.argsort(e_pair):  # NaN (an undefined path point) sorts last
        if not e_pair[k] < np.inf:
            break
        i, j = k // n_r, k % n_r
        q[0], q[1], q[2], q[3] = cand_l[i, 0], cand_l[i, 1], cand_r[j, 0], cand_r[j, 1]
        if _finger_gap(p, q) >= -GAP_TOLERANCE:
            found = True
            break
    if not found:
        q_out[:] = np.nan
        return np.nan
    # The energy is convex in q (springs, and a convex actuator energy of the tendon's linear
    # take-up), so along the straight line from the start to the separate equilibria q_sep it
    # falls all the way: go as far along it as the fingers and the object let the pair move.
    q_start = q.copy()
    q_sep = np.empty(4)
    q_sep[0], q_sep[1] = cand_l[n_l - 1, 0], cand_l[n_l - 1, 1]
    q_sep[2], q_sep[3] = cand_r[n_r - 1, 0], cand_r[n_r - 1, 1]
    lo, hi = 0.0, 1.0
    for k in range(1, LINE_SAMPLES + 1):  # the first blocked sample along the line …
        s = k / LINE_SAMPLES
        for m in range(4):
            q[m] = q_start[m] + s * (q_sep[m] - q_start[m])
        if not _admissible(p, q, ox, oy):
            hi = s
            break
        lo = s
    for _ in range(LINE_BISECTIONS):  # … then the blocking point, by bisection
        s = 0.5 * (lo + hi)
        for m in range(4):
            q[m] = q_start[m] + s * (q_sep[m] - q_start[m])
        if _admissible(p, q, ox, oy):
            lo = s
        else:
            hi = s
    for m in range(4):
        q_out[m] = q_start[m] + lo * (q_sep[m] - q_start[m])
    return (_finger_energy(p, q_out[0], q_out[1], theta_l)
            + _finger_energy(p, q_out[2], q_out[3], theta_r))


# ---------------------------------------------------------------------------- the local solver
# The constraints of the coupled problem, as point–segment distances over the points
# 0 B_L, 1 J_L, 2 T_L, 3 B_R, 4 J_R, 5 T_R (base, joint, tip of each finger) and 6 the object's
# centre: (point, segment start, segment end, index of its threshold in the parameter vector).
# Two segments that do not cross are as far apart as the nearest endpoint of one is from the
# other, so the link–link gaps are these endpoint distances: each is smooth (C¹) where the
# segment distance itself has kinks (the nearest features switch). Endpoint distances of the
# proximal pair that a distal pair repeats with the larger threshold 2h are left out.
_CONSTRAINTS = np.array([
    [6, 0, 1, _RIN], [6, 1, 2, _RIN], [6, 3, 4, _RIN], [6, 4, 5, _RIN],  # clear of the object
    [0, 3, 4, _GAP_PP], [3, 0, 1, _GAP_PP],  # the two proximal links
    [0, 4, 5, _GAP], [1, 4, 5, _GAP], [2, 4, 5, _GAP],  # left points, right distal link
    [3, 1, 2, _GAP], [4, 1, 2, _GAP], [5, 1, 2, _GAP],  # right points, left distal link
    [4, 0, 1, _GAP], [5, 0, 1, _GAP],  # right joint and tip, left proximal link
    [1, 3, 4, _GAP], [2, 3, 4, _GAP],  # left joint and tip, right proximal link
], dtype=np.int64)
_N_DIST = _CONSTRAINTS.shape[0]
_N_CON = _N_DIST + 8  # and the eight joint limits
_NONE_KNOWN = np.zeros((1, 4))

TOLERANCE = 1e-13
"""J: the local solver stops when its next step would lower the energy by less than this (it
converges quadratically, so the energy is then that close to the constrained minimum)."""
COARSE_TOLERANCE = 1e-8
"""J: the tolerance every start of a cell is solved to; the best is then solved on to
:data:`TOLERANCE` (choosing among starts on a 10⁻⁸ J tie changes nothing that matters)."""
MAX_STEP = math.radians(8.0)
"""Largest move per joint of one step, rad (the trust region; the slide from a first contact
to the minimum can be a radian long). 16° takes 12 % fewer steps on the 18 mm library (about
10 % of the coupled solve's time) and moves the identified hand's contact cells by ≤ 3 µJ, but
raises 0.4 % of the parallel preset's by more than 1 mJ (up to 21 mJ): not worth it."""
PATH_STEP = math.radians(2.0)
"""A step is checked at points this far apart, rad per joint: none may be deeper inside an
obstacle than :data:`PATH_DEPTH`. Far shorter than the object and the links are wide, so no
step jumps through an obstacle (a linear step cuts a little into a curved contact it slides
along, and is put back onto it)."""
PATH_DEPTH = 0.005
"""m: how deep a point of a step may cut into a contact (a quarter of the links' thickness,
a tenth of the object's inflated radius: far from passing through either)."""
ITERATIONS = 60
"""Steps of the local solver at most (it typically needs 3–10)."""
MERGE_DISTANCE = 1e-4
"""rad: a start whose descent comes this close (every joint) to a minimum another start of the
cell reached, at no lower energy, is on its way there and stops."""
PRUNE = 4.0
"""A start stops when its energy plus this many times the decrease its next (unconstrained by
the trust region) step predicts is still above the best a previous start of the cell
reached."""
FD_STEP = 1e-7
"""rad: the finite difference that gives the constraints' curvature (their gradients are
analytic)."""
REACH = 1.0
"""m/rad: how far a joint move can change a link distance at most (the links are ≤ 0.2 m long
and a tip moves with two joints), so the constraints with less margin than this × the trust
region are the ones a step can reach."""
RESTORE_ROUNDS = 3
"""Gauss–Newton rounds that put a step that cut into a curved contact back onto it."""


@njit(cache=True)
def _kinematics(p: Array, q: Array, ox: float, oy: float, pts: Array, jac: Array) -> None:
    """Points 0–6 (see :data:`_CONSTRAINTS`) into ``pts`` (7, 2), m, and their derivatives in q
    into ``jac`` (7, 2, 4), m/rad (only the entries that are not always zero are written)."""
    for f in range(2):
        side = -1.0 if f == 0 else 1.0
        q1, q2 = q[2 * f], q[2 * f + 1]
        bx, jx, jy, tx, ty = _points(p, side, q1, q2)
        o = 3 * f
        pts[o, 0], pts[o, 1] = bx, 0.0
        pts[o + 1, 0], pts[o + 1, 1] = jx, jy
        pts[o + 2, 0], pts[o + 2, 1] = tx, ty
        c1, s1 = math.cos(q1), math.sin(q1)
        c12, s12 = math.cos(q1 + q2), math.sin(q1 + q2)
        jac[o + 1, 0, 2 * f] = -side * p[_L1] * c1
        jac[o + 1, 1, 2 * f] = -p[_L1] * s1
        dx, dy = -side * p[_L2] * c12, -p[_L2] * s12
        jac[o + 2, 0, 2 * f] = jac[o + 1, 0, 2 * f] + dx
        jac[o + 2, 1, 2 * f] = jac[o + 1, 1, 2 * f] + dy
        jac[o + 2, 0, 2 * f + 1] = dx
        jac[o + 2, 1, 2 * f + 1] = dy
    pts[6, 0], pts[6, 1] = ox, oy


@njit(cache=True)
def _distance(p: Array, pts: Array, jac: Array, m: int, c: Array, g: Array,
              grads: bool) -> None:
    """Distance constraint m of :data:`_CONSTRAINTS` at the points ``pts`` (7, 2): its margin
    (m) into c[m] and, if ``grads``, its gradient in q into g[m] (``jac``: the points'
    derivatives)."""
    a, b, e, thr = _CONSTRAINTS[m, 0], _CONSTRAINTS[m, 1], _CONSTRAINTS[m, 2], _CONSTRAINTS[m, 3]
    px, py = pts[a, 0], pts[a, 1]
    ax, ay, bx, by = pts[b, 0], pts[b, 1], pts[e, 0], pts[e, 1]
    t, ex, ey = _segment_offset(px, py, ax, ay, bx, by)
    dist = math.sqrt(ex * ex + ey * ey)
    c[m] = dist - p[thr]
    if grads:
        nx, ny = (ex / dist, ey / dist) if dist > 1e-300 else (0.0, 0.0)
        # d|P − C|: the nearest point C = A + t(B − A) moves with A and B (t is stationary).
        for k in range(4):
            g[m, k] = (nx * (jac[a, 0, k] - (1.0 - t) * jac[b, 0, k] - t * jac[e, 0, k])
                       + ny * (jac[a, 1, k] - (1.0 - t) * jac[b, 1, k] - t * jac[e, 1, k]))


@njit(cache=True)
def _constraints(p: Array, q: Array, ox: float, oy: float, pts: Array, jac: Array, c: Array,
                 g: Array) -> None:
    """The margins (m; joint limits rad) of all :data:`_N_CON` constraints into ``c`` (an
    admissible pair has every distance margin ≥ −GAP_TOLERANCE, every limit margin ≥ 0) and
    their gradients in q into ``g`` (N, 4)."""
    _kinematics(p, q, ox, oy, pts, jac)
    for m in range(_N_DIST):
        _distance(p, pts, jac, m, c, g, True)
    for k in range(4):
        lo, hi = (p[_Q1LO], p[_Q1HI]) if k % 2 == 0 else (p[_Q2LO], p[_Q2HI])
        c[_N_DIST + 2 * k] = q[k] - lo
        c[_N_DIST + 2 * k + 1] = hi - q[k]
        for m in range(4):
            g[_N_DIST + 2 * k, m] = 0.0
            g[_N_DIST + 2 * k + 1, m] = 0.0
        g[_N_DIST + 2 * k, k] = 1.0
        g[_N_DIST + 2 * k + 1, k] = -1.0


@njit(cache=True)
def _distances(p: Array, q: Array, ox: float, oy: float, pts: Array, jac: Array, c: Array,
               g: Array, which: Array, grads: bool) -> None:
    """:func:`_constraints` for the distance constraints m with which[m] > 0 only (the
    others of ``c``, ``g`` are left as they are)."""
    _kinematics(p, q, ox, oy, pts, jac)
    for m in range(_N_DIST):
        if which[m] > 0.0:
            _distance(p, pts, jac, m, c, g, grads)


@njit(cache=True)
def _energy_hessian(p: Array, q: Array, theta_l: float, theta_r: float, h: Array) -> None:
    """∂²E/∂q² of both fingers' energy, J/rad², into ``h`` (4, 4) (block diagonal; the actuator
    adds K·r rᵀ where its back-drive is on the quadratic part)."""
    h[:, :] = 0.0
    for f in range(2):
        back = _backdrive(p, q, theta_l, theta_r, f)
        k = p[_KS] if 0.0 < back < p[_TAU] / p[_KS] else 0.0
        h[2 * f, 2 * f] = p[_K1] + k * p[_R1] * p[_R1]
        h[2 * f + 1, 2 * f + 1] = p[_K2] + k * p[_R2] * p[_R2]
        h[2 * f, 2 * f + 1] = h[2 * f + 1, 2 * f] = k * p[_R1] * p[_R2]


@njit(cache=True)
def _cholesky(a: Array, n: int, low: Array) -> bool:
    """The Cholesky factor of the symmetric a[:n, :n] into ``low``; False if ``a`` is not
    positive definite."""
    for i in range(n):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                if not s > 1e-300:
                    return False
                low[i, i] = math.sqrt(s)
            else:
                low[i, j] = s / low[j, j]
    return True


@njit(cache=True)
def _cholesky_apply(low: Array, n: int, b: Array, x: Array) -> None:
    """x[:n] = (low lowᵀ)⁻¹ b[:n]."""
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= low[i, k] * x[k]
        x[i] = s / low[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]


@njit(cache=True)
def _cholesky_solve(a: Array, n: int, b: Array, x: Array, low: Array) -> bool:
    """x[:n] = a[:n, :n]⁻¹ b[:n] for a symmetric ``a`` by Cholesky (``low`` scratch); False if it
    is not positive definite."""
    if not _cholesky(a, n, low):
        return False
    _cholesky_apply(low, n, b, x)
    return True


@njit(cache=True)
def _qp(h: Array, g: Array, rows: Array, rhs: Array, n_rows: int, d: Array,
        work: NDArray[np.int64], lam: Array) -> int:
    """min ½dᵀh d + gᵀd subject to rhs_i + rows_i·d ≥ 0 (i < ``n_rows``; rhs ≥ 0, so d = 0 is
    feasible), h positive definite (4 × 4): the primal active-set method (Nocedal & Wright
    §16.3) from d = 0. Writes d, the active rows ``work[:w]`` and their multipliers ``lam[:w]``
    (0 for a row that became active on the last of the iterations); returns w."""
    w = 0
    hinv_r, p, y_col = np.empty(4), np.empty(4), np.empty(4)
    y = np.empty((4, 4))
    s, low, sl, t = np.empty((4, 4)), np.empty((4, 4)), np.empty(4), np.empty(4)
    d[:] = 0.0
    first = -1.0
    h_low = np.empty((4, 4))
    if not _cholesky(h, 4, h_low):
        return 0
    for _ in range(40):
        for k in range(4):  # r = h d + g
            r = g[k]
            for m in range(4):
                r += h[k, m] * d[m]
            t[k] = r
        _cholesky_apply(h_low, 4, t, hinv_r)
        for a in range(w):  # y = h⁻¹ A_Wᵀ, s = A_W y
            _cholesky_apply(h_low, 4, rows[work[a]], y_col)
            y[:, a] = y_col
        for a in range(w):
            for b in range(w):
                v = 0.0
                for k in range(4):
                    v += rows[work[a], k] * y[k, b]
                s[a, b] = v
            v = 0.0
            for k in range(4):
                v += rows[work[a], k] * hinv_r[k]
            sl[a] = v
        if w and not _cholesky_solve(s, w, sl, lam, low):
            lam[:w] = 0.0  # no multipliers known (the caller reads lam[:w])
            return w  # dependent rows: cannot happen for rows added as blocking
        longest = 0.0
        for k in range(4):
            v = -hinv_r[k]
            for a in range(w):
                v += y[k, a] * lam[a]
            p[k] = v
            longest = max(longest, abs(v))
        if first < 0.0:
            first = longest  # the unconstrained step: the scale of this QP's steps
        if longest <= 1e-10 * first:  # zero, up to rounding
            worst, at = 0.0, -1
            for a in range(w):
                if lam[a] < worst:
                    worst, at = lam[a], a
            if at < 0:
                return w
            for a in range(at, w - 1):  # the most negative multiplier leaves
                work[a] = work[a + 1]
            w -= 1
            continue
        beta, block = 1.0, -1
        for i in range(n_rows):
            inside = False
            for a in range(w):
                inside = inside or work[a] == i
            if inside:
                continue
            slope, size = 0.0, 0.0
            room = rhs[i]
            for k in range(4):
                slope += rows[i, k] * p[k]
                size += rows[i, k] * rows[i, k]
                room += rows[i, k] * d[k]
            # A row parallel to one in the working set (two endpoint distances of one contact)
            # has a slope of rounding size only: it does not block.
            if slope < -1e-9 * math.sqrt(size) * longest and max(room, 0.0) < -beta * slope:
                beta, block = max(room, 0.0) / -slope, i
        for k in range(4):
            d[k] += beta * p[k]
        if block >= 0 and w < 4:
            work[w] = block
            # Its multiplier is solved for on the next pass; if the iterations end first, the
            # caller must not read the (uninitialised) memory there: 0, no force known.
            lam[w] = 0.0
            w += 1
    return w


@njit(cache=True)
def _feasible(p: Array, q: Array, ox: float, oy: float, pts: Array, jac: Array, c: Array,
              g: Array) -> bool:
    """Within the joint limits and every margin above −GAP_TOLERANCE (c, g: q's constraints);
    the fingers' true segment gap too (the endpoint distances alone miss two links crossing like
    an X, which no bounded step reaches from an admissible pair — this is the guard)."""
    _constraints(p, q, ox, oy, pts, jac, c, g)
    return _margins_clear(p, q, c)


@njit(cache=True)
def _margins_clear(p: Array, q: Array, c: Array) -> bool:
    """:func:`_feasible` for margins ``c`` already evaluated at ``q``."""
    for m in range(_N_DIST):
        if not c[m] >= -GAP_TOLERANCE:
            return False
    for m in range(_N_DIST, _N_CON):
        if not c[m] >= 0.0:
            return False
    return _finger_gap(p, q) >= -GAP_TOLERANCE


@njit(cache=True)
def _path_clear(p: Array, q: Array, c_q: Array, d: Array, longest: float, ox: float,
                oy: float, pts: Array, jac: Array, c: Array, g: Array) -> bool:
    """The straight step from ``q`` (its margins ``c_q``) by ``d`` (its largest joint move
    ``longest``, rad) cuts no deeper than :data:`PATH_DEPTH` into any obstacle at points
    :data:`PATH_STEP` apart (c, g: scratch). Only the distances the step can reach are looked
    at (:data:`REACH`), and the fingers' segment gap where one of theirs is."""
    n = int(longest / PATH_STEP)
    if n == 0:
        return True
    near = np.zeros(_N_DIST)
    fingers = False
    for m in range(_N_DIST):
        if c_q[m] < REACH * longest:
            near[m] = 1.0
            fingers = fingers or m >= 4
    qs = np.empty(4)
    for s in range(1, n + 1):
        for k in range(4):
            qs[k] = q[k] + d[k] * s / (n + 1)
        _distances(p, qs, ox, oy, pts, jac, c, g, near, False)
        for m in range(_N_DIST):
            if near[m] > 0.0 and c[m] < -PATH_DEPTH:
                return False
        if fingers and _finger_gap(p, qs) < -PATH_DEPTH:
            return False
    return True


@njit(cache=True)
def _restore(p: Array, q: Array, ox: float, oy: float, on: NDArray[np.bool_], pts: Array,
             jac: Array, c: Array, g: Array, low: Array) -> None:
    """Put ``q`` back onto the contacts the step slid along (``on``: the distance constraints
    the step's model held at zero) and onto any distance constraint it cuts into: least-norm
    Gauss–Newton moves onto cᵢ = 0, :data:`RESTORE_ROUNDS` rounds. Leaves the constraints of
    the final ``q`` in ``c``, ``g`` (the feasibility check reuses them). Following the contacts'
    curve, not their tangent, is what makes the steps converge quadratically."""
    idx = np.empty(_N_DIST, np.int64)
    s, rhs, mult = np.empty((_N_DIST, _N_DIST)), np.empty(_N_DIST), np.empty(_N_DIST)
    slow = np.empty((_N_DIST, _N_DIST))
    for rounds in range(RESTORE_ROUNDS + 1):
        _constraints(p, q, ox, oy, pts, jac, c, g)
        if rounds == RESTORE_ROUNDS:
            return
        n = 0
        worst = 0.0
        for m in range(_N_DIST):
            if on[m] or c[m] < 0.0:
                idx[n] = m
                n += 1
                worst = max(worst, abs(c[m]))
        if n == 0 or worst < 1e-13:
            return
        scale = 0.0
        for a in range(n):
            rhs[a] = -c[idx[a]]
            for b in range(n):
                v = 0.0
                for k in range(4):
                    v += g[idx[a], k] * g[idx[b], k]
                s[a, b] = v
            scale = max(scale, s[a, a])
        for a in range(n):  # a small ridge: two endpoint distances of one contact are parallel
            s[a, a] += 1e-10 * scale + 1e-300
        if not _cholesky_solve(s, n, rhs, mult, slow):
            return
        for k in range(4):
            for a in range(n):
                q[k] += g[idx[a], k] * mult[a]
        for k in range(4):  # the limits are exact: stay within them
            lo, hi = (p[_Q1LO], p[_Q1HI]) if k % 2 == 0 else (p[_Q2LO], p[_Q2HI])
            q[k] = min(max(q[k], lo), hi)


@njit(cache=True)
def _kink_rows(p: Array, q: Array, theta_l: float, theta_r: float, piece: Array, rows: Array,
               rhs: Array, row_of: NDArray[np.int64]) -> int:
    """The QP rows that keep a step on each finger's actuator piece (``piece[f]`` +1: Δθ ≥ 0,
    −1: Δθ ≤ 0; Δθ is linear in q) into rows[:2], rhs[:2], row_of[:2] = −2 − f; returns 2. The
    multiplier of a held row is the torque, N·m, the kink exerts: above τ, the other piece
    descends."""
    for f in range(2):
        back = _backdrive(p, q, theta_l, theta_r, f)
        rows[f, :] = 0.0
        rows[f, 2 * f] = -piece[f] * p[_R1]
        rows[f, 2 * f + 1] = -piece[f] * p[_R2]
        rhs[f] = max(piece[f] * back, 0.0)
        row_of[f] = -2 - f
    return 2


@njit(cache=True)
def _descend(p: Array, ox: float, oy: float, theta_l: float, theta_r: float, tol: float,
             q: Array, known: Array, known_e: Array, n_known: int, bound: float) -> float:
    """The constrained minimum the admissible pair ``q`` (4,) leads to (``q`` updated in place),
    by sequential quadratic programming: each step minimises the energy's second-order model —
    its Hessian plus the contacts' curvature under their forces — over the linearised
    constraints within a trust region of :data:`MAX_STEP` (:func:`_qp`), is put back onto the
    contacts it cuts into (:func:`_restore`) and is taken only if the pair stays admissible and
    its energy falls; otherwise the region shrinks. Stops when a step would gain less than
    ``tol`` J. Returns the energy, J (NaN if ``q`` is not admissible; ∞ if the descent comes
    within :data:`MERGE_DISTANCE` of one of the ``n_known`` minima ``known`` (K, 4) of
    energies ``known_e`` that another start reached, not below it — it would end there — or if
    a step within the trust region predicts a decrease that, :data:`PRUNE` times over, would
    not take it below ``bound`` J: near its minimum the model is accurate, so it cannot win)."""
    pts = np.zeros((7, 2))
    jac = np.zeros((7, 2, 4))
    c, g = np.empty(_N_CON), np.empty((_N_CON, 4))
    c1, g1 = np.empty(_N_CON), np.empty((_N_CON, 4))
    c2, g2 = np.empty(_N_CON), np.empty((_N_CON, 4))
    rows, rhs = np.empty((_N_CON + 10, 4)), np.empty(_N_CON + 10)
    hess, hess0, low = np.empty((4, 4)), np.empty((4, 4)), np.empty((4, 4))
    grad, d, trial, qk = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    work, lam = np.empty(4, np.int64), np.empty(4)
    # The constraint of each QP row: −1 the trust region, −2 − f finger f's actuator kink.
    row_of = np.full(_N_CON + 10, -1, np.int64)
    on = np.zeros(_N_DIST, np.bool_)
    held = np.zeros(_N_CON, np.bool_)  # the constraints the last step held at zero
    force = np.zeros(_N_DIST)  # the distance constraints' multipliers, J/m
    if not _feasible(p, q, ox, oy, pts, jac, c, g):
        return np.nan
    e = _finger_energy(p, q[0], q[1], theta_l) + _finger_energy(p, q[2], q[3], theta_r)
    # A rigid (torque-limited) servo stores τ·max(Δθ, 0): a kink where the tendon is just taut,
    # which is where such a finger's minimum usually lies. A model that sees one side of it only
    # stalls there (its steps across are rejected until the trust region collapses, wherever on
    # the kink that happens), so each such finger's actuator is modelled on one piece — taut,
    # τ·Δθ (``piece`` +1), or slack, 0 (−1) — exactly (it is linear in q), with the kink as a
    # linear constraint the step stays behind; on the kink the piece changes when the kink's
    # multiplier says the other side descends (:func:`_kink_rows`).
    piece = np.ones(2)
    kinked = p[_KS] == np.inf
    if kinked:
        for f in range(2):
            piece[f] = 1.0 if _backdrive(p, q, theta_l, theta_r, f) >= 0.0 else -1.0
    radius = MAX_STEP
    for _ in range(ITERATIONS):
        _energy_gradient(p, q, theta_l, theta_r, grad)
        _energy_hessian(p, q, theta_l, theta_r, hess)
        if kinked:
            for f in range(2):  # the piece's actuator torque (τ or 0), also on the kink itself
                extra = ((p[_TAU] if piece[f] > 0.0 else 0.0)
                         - (p[_TAU] if _backdrive(p, q, theta_l, theta_r, f) > 0.0 else 0.0))
                grad[2 * f] -= extra * p[_R1]
                grad[2 * f + 1] -= extra * p[_R2]
        # The contacts' curvature under their forces, −Σ λᵢ ∇²cᵢ, by differences of their
        # analytic gradients (the joint limits are linear).
        busy = False
        for m in range(_N_DIST):
            busy = busy or force[m] > 0.0
        if busy:
            for k in range(4):
                qk[:] = q
                qk[k] += FD_STEP
                _distances(p, qk, ox, oy, pts, jac, c1, g1, force, True)
                for j in range(4):
                    s = 0.0
                    for m in range(_N_DIST):
                        if force[m] > 0.0:
                            s += force[m] * (g1[m, j] - g[m, j])
                    hess[j, k] -= s / FD_STEP
            for k in range(4):
                for j in range(k):
                    hess[k, j] = hess[j, k] = 0.5 * (hess[k, j] + hess[j, k])
        # The model must be convex where the step can go: along the contacts. Their curvature
        # can make it indefinite across them, where the linearised contacts hold the step
        # anyway, so first add ρ Σ ∇cᵢ∇cᵢᵀ over the constraints the last step held (it
        # changes nothing along them),
        # and only if that is not enough (no springs, or a contact curving away along the
        # contact) the least multiple of the identity that makes it positive definite.
        curv, across = 0.0, 0.0
        for k in range(4):
            curv = max(curv, abs(hess[k, k]))
        for m in range(_N_CON):
            if held[m]:
                s = 0.0
                for k in range(4):
                    s += g[m, k] * g[m, k]
                across = max(across, s)
        rho = curv / across if across > 0.0 else 0.0
        hess0[:, :] = hess
        attempt = 0
        while not _cholesky_solve(hess, 4, grad, d, low):
            if across > 0.0 and attempt < 4:
                hess[:, :] = hess0
                rho *= 10.0 if attempt else 1.0
                for m in range(_N_CON):
                    if held[m]:
                        for k in range(4):
                            for j in range(4):
                                hess[k, j] += rho * g[m, k] * g[m, j]
            else:
                # Not convex along the contacts either: drop their curvature (the energy's
                # own Hessian, convex), then, if even that is singular, add the identity.
                _energy_hessian(p, q, theta_l, theta_r, hess)
                shift = 0.0 if attempt < 5 else max(curv, 1e-6) * 10.0 ** (attempt - 14)
                for k in range(4):
                    hess[k, k] += shift
            attempt += 1
        repiece = False
        while True:
            n_rows = 0
            if kinked:
                n_rows = _kink_rows(p, q, theta_l, theta_r, piece, rows, rhs, row_of)
            for m in range(_N_CON):  # the constraints a step within the region can reach
                if c[m] < (REACH if m < _N_DIST else 1.0) * radius:
                    rows[n_rows] = g[m]
                    rhs[n_rows] = max(c[m], 0.0)  # aim at the contact, not its tolerance
                    row_of[n_rows] = m
                    n_rows += 1
            for k in range(4):  # the trust region
                row_of[n_rows] = row_of[n_rows + 1] = -1
                rows[n_rows, :] = 0.0
                rows[n_rows, k] = 1.0
                rhs[n_rows] = radius
                rows[n_rows + 1, :] = 0.0
                rows[n_rows + 1, k] = -1.0
                rhs[n_rows + 1] = radius
                n_rows += 2
            w = _qp(hess, grad, rows, rhs, n_rows, d, work, lam)
            pred = 0.0  # the model's change of energy, J (negative)
            longest = 0.0
            for k in range(4):
                v = grad[k]
                for j in range(4):
                    v += 0.5 * hess[k, j] * d[j]
                pred += v * d[k]
                longest = max(longest, abs(d[k]))
            if -pred < tol:
                # Held on a kink that the other piece would descend from: change piece.
                for a in range(w):
                    if row_of[work[a]] <= -2 and lam[a] > p[_TAU]:
                        piece[-2 - row_of[work[a]]] *= -1.0
                        repiece = True
                if not repiece:
                    return e
                break
            if e + PRUNE * pred > bound and attempt < 5:  # the (unshifted) model says it
                # cannot get below ``bound`` …
                interior = True
                for a in range(w):
                    interior = interior and row_of[work[a]] != -1
                if interior:  # … and it is not held back by the trust region: give up
                    return np.inf
            for k in range(4):
                lo, hi = (p[_Q1LO], p[_Q1HI]) if k % 2 == 0 else (p[_Q2LO], p[_Q2HI])
                trial[k] = min(max(q[k] + d[k], lo), hi)
            on[:] = False
            for a in range(w):
                if 0 <= row_of[work[a]] < _N_DIST:
                    on[row_of[work[a]]] = True
            _restore(p, trial, ox, oy, on, pts, jac, c1, g1, low)  # c1, g1: at trial
            if (_margins_clear(p, trial, c1)
                    and _path_clear(p, q, c, d, longest, ox, oy, pts, jac, c2, g2)):
                e_t = (_finger_energy(p, trial[0], trial[1], theta_l)
                       + _finger_energy(p, trial[2], trial[3], theta_r))
                if e_t < e + 1e-4 * pred:
                    break
            radius = 0.25 * longest
            if radius < 1e-12:
                return e
        if repiece:
            continue
        # The forces of the distance constraints the step ended on (the next curvature term).
        force[:] = 0.0
        held[:] = False
        for a in range(w):
            m = row_of[work[a]]
            if m >= 0:
                held[m] = True
            if 0 <= m < _N_DIST:
                force[m] = max(lam[a], 0.0)
            if m <= -2 and lam[a] > p[_TAU]:  # on the kink, and the other side descends
                piece[-2 - m] *= -1.0
        if longest >= 0.99 * radius:
            radius = min(2.0 * radius, MAX_STEP)
        q[:] = trial
        e = e_t
        c[:] = c1
        g[:, :] = g1
        for s in range(n_known):  # on its way to a minimum another start already found
            near = True
            for k in range(4):
                near = near and abs(q[k] - known[s, k]) < MERGE_DISTANCE
            if near and e >= known_e[s] - 1e-9:
                return np.inf
    return e

@njit(cache=True)
def _refine(p: Array, ox: float, oy: float, theta_l: float, theta_r: float, tol: float,
            q: Array) -> float:
    """The constrained minimum the admissible pair ``q`` (4,) leads to, to ``tol`` J (``q``
    updated in place): its energy, J (NaN if ``q`` is not admissible)."""
    return _descend(p, ox, oy, theta_l, theta_r, tol, q, _NONE_KNOWN, _NONE_KNOWN[:, 0], 0,
                    np.inf)


@njit(cache=True, parallel=True)
def _first_contact_grid(
    p: Array, xy: Array, q_l: Array, q_r: Array, theta_l: Array, theta_r: Array,
    solve: NDArray[np.bool_], open_q: Array, q_out: Array, e_out: Array,
    contact: NDArray[np.bool_],
) -> None:
    """For every node n and pair (i, j) with ``solve[i, j, n]`` where the separate equilibria
    q_l[i, n], q_r[j, n] interpenetrate: the first contact (:func:`_first_contact`) into
    q_out[i, j, n] (4 angles) and e_out[i, j, n], and contact[i, j, n] = True. The closing path
    of finger L in cell (i, j) is ``open_q``, then q_l[:i + 1, n] (values sorted ascending)."""
    n_l, n_nodes = q_l.shape[0], q_l.shape[1]
    n_r = q_r.shape[0]
    for n in prange(n_nodes):
        q = np.empty(4)
        cand_l = np.empty((n_l + 1, 2))
        cand_r = np.empty((n_r + 1, 2))
        _closing_paths(q_l, q_r, open_q, n_l - 1, n_r - 1, n, cand_l, cand_r)
        for i in range(n_l):
            for j in range(n_r):
                if not solve[i, j, n]:
                    continue
                q[0], q[1], q[2], q[3] = q_l[i, n, 0], q_l[i, n, 1], q_r[j, n, 0], q_r[j, n, 1]
                if not (q[0] == q[0] and q[2] == q[2]):
                    continue
                if _finger_gap(p, q) >= -GAP_TOLERANCE:
                    continue
                e_out[i, j, n] = _first_contact(p, xy[n, 0], xy[n, 1], cand_l[: i + 2],
                                                cand_r[: j + 2], theta_l[i], theta_r[j],
                                                q_out[i, j, n])
                contact[i, j, n] = True


@njit(cache=True)
def _closing_paths(q_l: Array, q_r: Array, open_q: Array, i: int, j: int, n: int,
                   cand_l: Array, cand_r: Array) -> None:
    """Fill cand_l (i + 2, 2) / cand_r (j + 2, 2) with each finger's closing path at node n:
    the open configuration, then its equilibria at values 0 … i (resp. j)."""
    cand_l[0, 0], cand_l[0, 1] = open_q[0], open_q[1]
    cand_r[0, 0], cand_r[0, 1] = open_q[0], open_q[1]
    for k in range(i + 1):
        cand_l[k + 1, 0], cand_l[k + 1, 1] = q_l[k, n, 0], q_l[k, n, 1]
    for k in range(j + 1):
        cand_r[k + 1, 0], cand_r[k + 1, 1] = q_r[k, n, 0], q_r[k, n, 1]


@njit(cache=True)
def _free_pair(p: Array, theta_l: float, theta_r: float, grid: Array,
               apart: NDArray[np.bool_], tol: float, q_out: Array) -> float:
    """The two fingers' coupled minimum with no object (so it is the same at every position):
    the least-energy non-interpenetrating pair of configurations on ``grid`` (G, 2) rad for
    each finger (``apart``: :func:`_grid_apart` of ``grid``; the search of
    :func:`_grid_start`) refined by the local solver (:func:`_refine`, to ``tol`` J). Returns
    its energy, J, and writes its angles into ``q_out``."""
    far = 1e3  # an object a kilometre away touches nothing
    g = grid.shape[0]
    e_l = np.empty(g)
    e_r = np.empty(g)
    for k in range(g):
        e_l[k] = _finger_energy(p, grid[k, 0], grid[k, 1], theta_l)
        e_r[k] = _finger_energy(p, grid[k, 0], grid[k, 1], theta_r)
    if not _grid_start(grid, e_l, np.argsort(e_l), e_r, np.argsort(e_r), apart, q_out):
        q_out[:] = np.nan
        return np.nan
    return _refine(p, far, far, theta_l, theta_r, tol, q_out)


@njit(cache=True, parallel=True)
def _free_pairs(p: Array, theta_l: Array, theta_r: Array, grid: Array,
                apart: NDArray[np.bool_], need: NDArray[np.bool_], tol: float, q_out: Array,
                e_out: Array) -> None:
    """:func:`_free_pair` for every pair of commands (i, j) with ``need[i, j]`` into
    q_out[i, j], e_out[i, j] (NaN elsewhere: a library's cells use only some pairs)."""
    n_r = theta_r.shape[0]
    for k in prange(theta_l.shape[0] * n_r):
        i, j = k // n_r, k % n_r
        if need[i, j]:
            e_out[i, j] = _free_pair(p, theta_l[i], theta_r[j], grid, apart, tol, q_out[i, j])
        else:
            q_out[i, j, :] = np.nan
            e_out[i, j] = np.nan


@njit(cache=True)
def _reachable_from(p: Array, side: float, q_from: Array, q1: float, q2: float, ox: float,
                    oy: float) -> bool:
    """The straight joint-space path of finger ``side`` from the admissible ``q_from`` (2,) to
    (q1, q2) stays clear of the disk at (ox, oy) (sampled as the line search samples): then
    (q1, q2) is connected to the open configuration too."""
    for k in range(LINE_SAMPLES + 1):
        s = k / LINE_SAMPLES
        if not _object_clear(p, side, q_from[0] + s * (q1 - q_from[0]),
                             q_from[1] + s * (q2 - q_from[1]), ox, oy):
            return False
    return True


@njit(cache=True)
def _object_clear(p: Array, side: float, q1: float, q2: float, ox: float, oy: float) -> bool:
    bx, jx, jy, tx, ty = _points(p, side, q1, q2)
    r = p[_RIN] - GAP_TOLERANCE
    return (_point_segment(ox, oy, bx, 0.0, jx, jy) >= r
            and _point_segment(ox, oy, jx, jy, tx, ty) >= r)


@njit(cache=True)
def _grid_from_open(p: Array, side: float, ox: float, oy: float, grid: Array, open_q: Array,
                    state: NDArray[np.int8]) -> None:
    """Per ``grid`` (G, 2) configuration of finger ``side``: 1 if a straight, object-clear
    joint-space path from open reaches it, 2 if it is clear of the disk at (ox, oy) but no such
    path does, 3 if it is not clear (into ``state``)."""
    for k in range(grid.shape[0]):
        if not _object_clear(p, side, grid[k, 0], grid[k, 1], ox, oy):
            state[k] = 3
        elif _reachable_from(p, side, open_q, grid[k, 0], grid[k, 1], ox, oy):
            state[k] = 1
        else:
            state[k] = 2


@njit(cache=True)
def _grid_finger(p: Array, side: float, ox: float, oy: float, grid: Array, q_from: Array,
                 theta: float, from_open: NDArray[np.int8], energy: Array,
                 order: NDArray[np.int64]) -> int:
    """One finger's share of the global start: its energy (J) under command ``theta`` at each
    ``grid`` configuration into ``energy``, and into ``order`` the configurations reachable from
    open (``from_open``, :func:`_grid_from_open`) or from the finger's own equilibrium
    ``q_from``, ascending in energy; returns how many there are."""
    for k in range(grid.shape[0]):
        energy[k] = _finger_energy(p, grid[k, 0], grid[k, 1], theta)
    n = 0
    for k in np.argsort(energy):
        if from_open[k] == 1 or (from_open[k] == 2 and _reachable_from(
                p, side, q_from, grid[k, 0], grid[k, 1], ox, oy)):
            order[n] = k
            n += 1
    return n


@njit(cache=True)
def _grid_start(grid: Array, e_l: Array, order_l: NDArray[np.int64], e_r: Array,
                order_r: NDArray[np.int64], apart: NDArray[np.bool_], q_out: Array) -> bool:
    """A global start: the least-energy pair of coarse ``grid`` (G, 2) configurations, each
    reachable by its finger (``order_l`` / ``order_r``: those, ascending in the fingers'
    energies ``e_l`` / ``e_r``, J; :func:`_grid_finger`), that does not interpenetrate
    (``apart[a, b]``: left ``grid[a]`` and right ``grid[b]`` do not, :func:`_grid_apart`).
    Pairs are visited in ascending energy and pruned once they cannot win. Writes it into
    ``q_out``; False if there is none."""
    if order_l.size == 0 or order_r.size == 0:
        return False
    best = np.inf
    for a in order_l:
        if not e_l[a] + e_r[order_r[0]] < best:
            break
        for b in order_r:
            if not e_l[a] + e_r[b] < best:
                break
            if apart[a, b]:
                best = e_l[a] + e_r[b]
                q_out[0], q_out[1] = grid[a, 0], grid[a, 1]
                q_out[2], q_out[3] = grid[b, 0], grid[b, 1]
                break
    return best < np.inf


@njit(cache=True, parallel=True)
def _refine_cells(
    p: Array, xy: Array, q_l: Array, q_r: Array, theta_l: Array, theta_r: Array,
    open_q: Array, cells: NDArray[np.int64], groups: NDArray[np.int64], q_first: Array,
    q_free: Array, grid: Array, apart: NDArray[np.bool_], coarse_tol: float, tol: float,
    q_out: Array, e_out: Array,
) -> None:
    """The coupled minimum of cells (i, j, n) = ``cells[k]`` (sorted by node; the cells of one
    node are ``groups[g]:groups[g + 1]``): the local solver from each of three first contacts —
    both fingers closing together (``q_first[k]``), the left finger closed to its own
    equilibrium and the right one stopping against it, and the reverse (which finger ends up
    over the other is a choice the local solver cannot make) — from the object-free coupled
    minimum q_free[i, j] where that is clear of the object and each finger reaches it from its
    own equilibrium, and from the coarse grid's best pair (:func:`_grid_start`; ``apart``:
    :func:`_grid_apart` of ``grid``). Each start is solved to ``coarse_tol`` J (a start whose
    descent reaches a minimum an earlier one found stops there), the least energy of them on to
    ``tol`` J (q_out[k] (4,), e_out[k])."""
    n_l, n_r, n_grid = q_l.shape[0], q_r.shape[0], grid.shape[0]
    for grp in prange(groups.shape[0] - 1):
        n = cells[groups[grp], 2]
        ox, oy = xy[n, 0], xy[n, 1]
        # Each finger's share of the grid start depends on its own command only: once per
        # node and command, when a cell first asks for it.
        open_l, open_r = np.empty(n_grid, np.int8), np.empty(n_grid, np.int8)
        _grid_from_open(p, -1.0, ox, oy, grid, open_q, open_l)
        _grid_from_open(p, 1.0, ox, oy, grid, open_q, open_r)
        e_gl, e_gr = np.empty((n_l, n_grid)), np.empty((n_r, n_grid))
        ord_gl = np.empty((n_l, n_grid), np.int64)
        ord_gr = np.empty((n_r, n_grid), np.int64)
        n_gl, n_gr = np.full(n_l, -1, np.int64), np.full(n_r, -1, np.int64)
        cand_l = np.empty((n_l + 1, 2))
        cand_r = np.empty((n_r + 1, 2))
        q, best_q = np.empty(4), np.empty(4)
        seen = np.empty((5, 4))  # the starts so far: a repeated one is solved once
        known, known_e = np.empty((5, 4)), np.empty(5)  # the minima they reached
        for k in range(groups[grp], groups[grp + 1]):
            i, j = cells[k, 0], cells[k, 1]
            _closing_paths(q_l, q_r, open_q, i, j, n, cand_l, cand_r)
            best = np.inf
            seen[:, :] = np.nan
            n_known = 0
            for start in range(5):
                if start == 0:
                    q[:] = q_first[k]
                elif start < 3:
                    cl = cand_l[i + 1 : i + 2] if start == 1 else cand_l[: i + 2]
                    cr = cand_r[j + 1 : j + 2] if start == 2 else cand_r[: j + 2]
                    if np.isnan(_first_contact(p, ox, oy, cl, cr, theta_l[i], theta_r[j], q)):
                        continue
                elif start == 3:
                    q[:] = q_free[i, j]
                    if not (q[0] == q[0] and _admissible(p, q, ox, oy)
                            and _reachable_from(p, -1.0, cand_l[i + 1], q[0], q[1], ox, oy)
                            and _reachable_from(p, 1.0, cand_r[j + 1], q[2], q[3], ox, oy)):
                        continue
                else:
                    if n_gl[i] < 0:
                        n_gl[i] = _grid_finger(p, -1.0, ox, oy, grid, cand_l[i + 1], theta_l[i],
                                               open_l, e_gl[i], ord_gl[i])
                    if n_gr[j] < 0:
                        n_gr[j] = _grid_finger(p, 1.0, ox, oy, grid, cand_r[j + 1], theta_r[j],
                                               open_r, e_gr[j], ord_gr[j])
                    if not _grid_start(grid, e_gl[i], ord_gl[i, : n_gl[i]], e_gr[j],
                                       ord_gr[j, : n_gr[j]], apart, q):
                        continue
                repeated = False
                for m in range(start):
                    if (abs(seen[m, 0] - q[0]) < 1e-12 and abs(seen[m, 1] - q[1]) < 1e-12
                            and abs(seen[m, 2] - q[2]) < 1e-12
                            and abs(seen[m, 3] - q[3]) < 1e-12):
                        repeated = True
                seen[start] = q
                if repeated:
                    continue
                e = _descend(p, ox, oy, theta_l[i], theta_r[j], coarse_tol, q, known, known_e,
                             n_known, best)
                if e < np.inf:
                    known[n_known] = q
                    known_e[n_known] = e
                    n_known += 1
                if e < best:
                    best = e
                    best_q[:] = q
            if best < np.inf:
                e_out[k] = _refine(p, ox, oy, theta_l[i], theta_r[j], tol, best_q)
                q_out[k, :] = best_q
            else:
                e_out[k] = np.nan


@njit(cache=True, parallel=True)
def _grid_apart(p: Array, grid: Array, out: NDArray[np.bool_]) -> None:
    """out[a, b]: the left finger at ``grid[a]`` and the right one at ``grid[b]`` do not
    interpenetrate (kinematics only: the same at every position and command)."""
    for a in prange(grid.shape[0]):
        q = np.empty(4)
        q[0], q[1] = grid[a, 0], grid[a, 1]
        for b in range(grid.shape[0]):
            q[2], q[3] = grid[b, 0], grid[b, 1]
            out[a, b] = _finger_gap(p, q) >= -GAP_TOLERANCE


@njit(cache=True)
def _gaps(p: Array, q: Array, out: Array) -> None:
    for k in range(q.shape[0]):
        out[k] = _finger_gap(p, q[k]) if q[k, 0] == q[k, 0] and q[k, 2] == q[k, 2] else np.nan


def _free_grid(hand: HandParams, shape: tuple[int, int] | None = None) -> Array:
    """One finger's configurations on a coarse grid over its joint ranges (G, 2), rad: the
    global searches of the coupled minimum (:func:`_free_pair`, :func:`_grid_start`);
    ``shape`` (q1, q2 samples) defaults to :data:`FREE_GRID`."""
    n1, n2 = FREE_GRID if shape is None else shape
    q1 = np.linspace(hand.proximal_min_angle, hand.proximal_max_angle, n1)
    q2 = np.linspace(hand.distal_min_angle, hand.distal_max_angle, n2)
    return np.stack(np.meshgrid(q1, q2, indexing="ij"), axis=-1).reshape(-1, 2)


def _grid_and_apart(p: Array, hand: HandParams, shape: tuple[int, int] | None = None
                    ) -> tuple[Array, NDArray[np.bool_]]:
    """:func:`_free_grid` and which of its left–right pairs do not interpenetrate
    (:func:`_grid_apart`; kinematics only, so computed once for all positions and commands)."""
    grid = _free_grid(hand, shape)
    apart = np.empty((grid.shape[0], grid.shape[0]), dtype=bool)
    _grid_apart(p, grid, apart)
    return grid, apart


# ---------------------------------------------------------------------------- public API
def interpenetration(hand: HandParams, q_left: Array, q_right: Array) -> Array:
    """How far the fingers at ``q_left``/``q_right`` (..., 2) rad stay clear of each other, m:
    the least link gap over the four left–right link pairs minus 2h (negative: they overlap;
    for the two proximal links min(2h, 2b), the palm joining the bases). NaN where undefined."""
    ql, qr = np.broadcast_arrays(np.asarray(q_left, float), np.asarray(q_right, float))
    q = np.concatenate([ql, qr], axis=-1).reshape(-1, 4)
    out = np.empty(q.shape[0])
    p = kernel_parameters(hand, Disk(1e-3))  # the object plays no part in the fingers' gap
    _gaps(p, np.ascontiguousarray(q), out)
    return out.reshape(ql.shape[:-1])


def couple_grid(
    hand: HandParams,
    obj: ObjectShape,
    xy: Array,
    q_left: Array,
    q_right: Array,
    theta_left: Array,
    theta_right: Array,
    solve: NDArray[np.bool_] | None = None,
    refine: Callable[[Array, Array, Array], NDArray[np.bool_]] | None = None,
) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """Resolve finger–finger contact on a grid of cells (left value i, right value j, node n).

    ``xy`` (n, 2) m; ``q_left`` (A_L, n, 2) / ``q_right`` (A_R, n, 2) rad: each finger's own
    equilibrium for commands ``theta_left`` (A_L,) / ``theta_right`` (A_R,) rad, both sorted
    ascending (lower commands are the closing path). ``solve`` (A_L, A_R, n) restricts the
    cells looked at (default all). ``refine(xy, q_left, q_right)`` (each (m, 2)) says which
    contact cells to refine from the first contact to the coupled minimum (default all): a
    library refines only where the object is caged at the first contact, because elsewhere its
    energy is undefined and the first contact is already a non-penetrating configuration.
    Returns (q_left, q_right) (A_L, A_R, n, 2), the coupled energy (A_L, A_R, n) J (NaN where
    no contact) and the contact flag (A_L, A_R, n): where the separate equilibria interpenetrate
    and the coupled configuration replaces them.
    """
    for name, t in (("theta_left", theta_left), ("theta_right", theta_right)):
        if np.any(np.diff(t) < 0):
            raise ValueError(f"{name} must be sorted ascending (the closing path)")
    p = kernel_parameters(hand, obj)
    n_l, n_r, n = q_left.shape[0], q_right.shape[0], xy.shape[0]
    xy = np.ascontiguousarray(xy, float)
    theta_left = np.asarray(theta_left, float)
    theta_right = np.asarray(theta_right, float)
    if solve is None:
        solve = np.ones((n_l, n_r, n), dtype=bool)
    q_out = np.full((n_l, n_r, n, 4), np.nan)
    e_out = np.full((n_l, n_r, n), np.nan)
    contact = np.zeros((n_l, n_r, n), dtype=bool)
    open_q = np.asarray(hand.open_configuration, dtype=float)
    _first_contact_grid(p, xy, np.ascontiguousarray(q_left, float),
                        np.ascontiguousarray(q_right, float), theta_left, theta_right,
                        np.ascontiguousarray(solve), open_q, q_out, e_out, contact)
    i, j, k = np.nonzero(contact & np.isfinite(e_out))
    if refine is not None and i.size:
        q = q_out[i, j, k]
        keep = np.asarray(refine(xy[k], q[:, :2], q[:, 2:]), dtype=bool)
        i, j, k = i[keep], j[keep], k[keep]
    # Grouped by node: the grid start's per-finger share is computed once per node. The nodes
    # go in a fixed shuffled order because prange hands each thread one contiguous block of
    # groups, and contact nodes cluster in space: in grid order one thread got most of the work
    # (1.5 of 2 cores busy; shuffled, 2). Each group is solved on its own, so the order changes
    # no result.
    shuffled = np.random.default_rng(0).permutation(n)
    order = np.lexsort((j, i, shuffled[k]))
    i, j, k = i[order], j[order], k[order]
    cells = np.stack([i, j, k], axis=-1).astype(np.int64)
    groups = np.flatnonzero(np.r_[True, np.diff(k) != 0, True]).astype(np.int64)
    q = np.empty((cells.shape[0], 4))
    e = np.empty(cells.shape[0])
    if cells.shape[0]:
        q_free = np.empty((n_l, n_r, 4))
        need = np.zeros((n_l, n_r), dtype=bool)
        need[i, j] = True  # the object-free minimum of the command pairs some cell refines
        _free_pairs(p, theta_left, theta_right, *_grid_and_apart(p, hand), need, TOLERANCE,
                    q_free, np.empty((n_l, n_r)))
        grid, apart = _grid_and_apart(p, hand, CELL_GRID)
        _refine_cells(p, xy, np.ascontiguousarray(q_left, float),
                      np.ascontiguousarray(q_right, float), theta_left, theta_right, open_q,
                      cells, groups, np.ascontiguousarray(q_out[i, j, k]), q_free, grid, apart,
                      COARSE_TOLERANCE, TOLERANCE, q, e)
    q_out[i, j, k] = q
    e_out[i, j, k] = e
    ql = np.where(contact[..., None], q_out[..., :2], q_left[:, None])
    qr = np.where(contact[..., None], q_out[..., 2:], q_right[None, :])
    return ql, qr, e_out, contact


def free_fingers(hand: HandParams, actuation: Array) -> tuple[Array, Array]:
    """Both fingers' equilibrium (q_left, q_right), rad, with nothing between them, for the
    pair ``actuation`` (2,): the free-finger closed form clipped to the joint ranges where the
    two stay apart, else their coupled minimum (:func:`_free_pair`: they touch)."""
    lo = np.array([hand.proximal_min_angle, hand.distal_min_angle])
    hi = np.array([hand.proximal_max_angle, hand.distal_max_angle])
    a = np.asarray(actuation, dtype=float)
    q = np.clip(hand.free_finger_configuration(a), lo, hi)  # (2 fingers, 2 joints)
    if interpenetration(hand, q[0], q[1]) >= -GAP_TOLERANCE:
        return q[0], q[1]
    p = kernel_parameters(hand, Disk(1e-3))
    theta = hand.actuator_angle(a)
    out = np.empty(4)
    _free_pair(p, float(theta[0]), float(theta[1]), *_grid_and_apart(p, hand), TOLERANCE, out)
    return out[:2], out[2:]


__all__ = ["contact_gap_threshold", "couple_grid", "free_fingers", "interpenetration",
           "kernel_parameters"]
