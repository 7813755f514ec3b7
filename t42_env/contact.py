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
From the first contact a compass search in the 4-D joint space (single-joint moves, from
:data:`START_STEP` halving to :data:`FINAL_STEP`) slides the pair along its contacts: a move that
cuts into the other finger or the object is pulled back onto the contact by Newton steps on the
violated margins (:func:`_restore`), so the search follows the contact in directions none of its
moves points along. Which finger ends up over the other is a choice a local search cannot make,
so three first contacts are refined — both fingers closing together, the left closed to its own
equilibrium and the right stopping against it, and the reverse — and a fourth start: the
fingers' coupled minimum with no object (a coarse global search over both fingers' joint grids,
once per actuation pair), where it clears the object and each finger reaches it from its own
equilibrium — and a fifth: the least-energy non-interpenetrating pair of a coarse grid of each
finger's configurations that clear the object and are reachable by a straight joint-space path
from that finger's own equilibrium or from open (:func:`_grid_start`, :data:`CELL_GRID`; that
each finger gets there around the object is checked, not that the pair gets there without
passing through each other). The least energy wins. The global starts matter where the
fingers meet curled over the object: on the parallel-finger preset the local starts alone
missed the brute-force minimum by up to 0.9 J. They do not make the search global: it can still
miss a minimum the coarse grid does not see (0.14 J on one checked point of that preset).
Steps are far shorter than the object (≥ 2(R + h)) and the links (2h) are wide, so no move jumps
through an obstacle. The 4-D flood fill of :func:`t42_env.reference.hand_energy_bruteforce` is
the definition it is tested against.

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

START_STEP = math.radians(2.0)
"""First compass step, rad (the line search leaves the pair touching, a few degrees from the
answer; a successful move is repeated, so longer slides cost no more polls)."""
LINE_SAMPLES = 16
"""Samples of the start → separate-equilibria line that look for its first blocked point
(spaced ≤ 1/16 of the way: far less than the object's and the links' widths for every pair)."""
FREE_GRID = (31, 19)
"""(q1, q2) samples per finger of the object-free coupled search (5° steps on the T42's ranges);
the compass refines its best pair."""
CELL_GRID = (16, 10)
"""(q1, q2) samples per finger of the per-cell global start (:func:`_grid_start`: ≈ 10° steps on
the T42's ranges)."""
RESTORE_ROUNDS = 3
"""Newton rounds that bring a compass move that cut into a contact back onto it."""
LINE_BISECTIONS = 12
"""Bisections of the blocked interval (to 1/65536 of the line)."""
FINAL_STEP = math.radians(0.25)
"""Last compass step, rad. Each move is pulled back onto the contacts it cuts into, so the
search slides along them and its error is second order in the step: against the 4-D brute
force it is within that reference's own 2° resolution (tests/test_contact.py)."""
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
def _point_segment(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from a point to a segment, m (scalar form of geometry.point_segment_distance)."""
    dx, dy = bx - ax, by - ay
    d2 = dx * dx + dy * dy
    t = 0.0
    if d2 > 1e-300:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / d2, 0.0), 1.0)
    ex, ey = px - ax - t * dx, py - ay - t * dy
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
def _energy_gradient(p: Array, q: Array, theta_l: float, theta_r: float, out: Array) -> None:
    """∂E/∂q of both fingers' energy (the sum of :func:`_finger_energy`), J/rad, into ``out``."""
    for f in range(2):
        q1, q2 = q[2 * f], q[2 * f + 1]
        back = (theta_l if f == 0 else theta_r) - (p[_R1] * (q1 - p[_Q1T])
                                                   + p[_R2] * (q2 - p[_Q2T]))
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


_DIRECTIONS = np.vstack([np.eye(4), -np.eye(4)])
"""The compass moves: ±1 on one joint (pulled back onto the contacts, they span every sliding
direction). Adding the 24 moves of two joints at once lowers the energy further in a few cells
(on 60 random contact cells: median 2.6 mJ, 99th percentile 0.07 J) at three to five times the
cost — beyond the build-time budget."""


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


@njit(cache=True)
def _margins(p: Array, q: Array, ox: float, oy: float, out: Array) -> None:
    """The three contact margins of a pair (m, negative: overlap): the fingers' gap over its
    threshold, and each finger's clearance from the disk at (ox, oy)."""
    lbx, ljx, ljy, ltx, lty = _points(p, -1.0, q[0], q[1])
    rbx, rjx, rjy, rtx, rty = _points(p, 1.0, q[2], q[3])
    out[0] = _gap_of_points(p, lbx, ljx, ljy, ltx, lty, rbx, rjx, rjy, rtx, rty)
    out[1] = min(_point_segment(ox, oy, lbx, 0.0, ljx, ljy),
                 _point_segment(ox, oy, ljx, ljy, ltx, lty)) - p[_RIN]
    out[2] = min(_point_segment(ox, oy, rbx, 0.0, rjx, rjy),
                 _point_segment(ox, oy, rjx, rjy, rtx, rty)) - p[_RIN]


@njit(cache=True)
def _restore(p: Array, q: Array, ox: float, oy: float, max_move: float, q0: Array, c: Array,
             c1: Array, jac: Array) -> bool:
    """Move the pair ``q`` (in place) back onto its contacts: Newton steps along the gradients
    of the violated margins (forward differences), at most ``max_move`` rad per joint in all.
    Returns whether the result is admissible. This lets the compass slide along a contact in
    directions none of its moves points along. ``q0`` (4,), ``c``, ``c1`` (3,) and ``jac``
    (3, 4) are scratch space (no allocation on this hot path)."""
    q0[:] = q
    delta = 1e-7
    for _ in range(RESTORE_ROUNDS):
        _margins(p, q, ox, oy, c)
        if c[0] >= -GAP_TOLERANCE and c[1] >= -GAP_TOLERANCE and c[2] >= -GAP_TOLERANCE:
            break
        for k in range(4):
            q[k] += delta
            _margins(p, q, ox, oy, c1)
            q[k] -= delta
            for m in range(3):
                jac[m, k] = (c1[m] - c[m]) / delta
        for m in range(3):
            if c[m] < -GAP_TOLERANCE:
                norm2 = 0.0
                for k in range(4):
                    norm2 += jac[m, k] * jac[m, k]
                if norm2 < 1e-18:
                    return False
                lam = (-c[m] + 0.5 * GAP_TOLERANCE) / norm2
                for k in range(4):
                    q[k] += lam * jac[m, k]
    for k in range(4):
        if abs(q[k] - q0[k]) > max_move:
            return False
    return _admissible(p, q, ox, oy)


@njit(cache=True)
def _refine(p: Array, ox: float, oy: float, theta_l: float, theta_r: float,
            directions: Array, q: Array) -> float:
    """Compass search from the admissible pair ``q`` (4,) (updated in place); returns the
    energy, J. Polls only the moves that go downhill to first order (the energy is convex)."""
    e = _finger_energy(p, q[0], q[1], theta_l) + _finger_energy(p, q[2], q[3], theta_r)
    if np.isnan(e):
        return e
    cand = np.empty(4)
    grad = np.empty(4)
    q0, c, c1, jac = np.empty(4), np.empty(3), np.empty(3), np.empty((3, 4))
    step = START_STEP
    while step >= FINAL_STEP * 0.999:
        improved = True
        while improved:
            improved = False
            _energy_gradient(p, q, theta_l, theta_r, grad)
            for d in range(directions.shape[0]):
                slope = 0.0
                for k in range(4):
                    slope += grad[k] * directions[d, k]
                if slope >= 0.0:
                    continue
                while True:  # ride a successful move until it stops paying
                    for k in range(4):
                        cand[k] = q[k] + step * directions[d, k]
                    if not _in_range(p, cand):
                        break
                    e_c = (_finger_energy(p, cand[0], cand[1], theta_l)
                           + _finger_energy(p, cand[2], cand[3], theta_r))
                    if not e_c < e - 1e-13:
                        break
                    if not _admissible(p, cand, ox, oy):
                        if not _restore(p, cand, ox, oy, step, q0, c, c1, jac):
                            break
                        e_c = (_finger_energy(p, cand[0], cand[1], theta_l)
                               + _finger_energy(p, cand[2], cand[3], theta_r))
                        if not e_c < e - 1e-13:
                            break
                    q[:] = cand
                    e = e_c
                    improved = True
        step *= 0.5
    return e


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
def _free_pair(p: Array, theta_l: float, theta_r: float, grid: Array, directions: Array,
               q_out: Array) -> float:
    """The two fingers' coupled minimum with no object (so it is the same at every position):
    the least-energy non-interpenetrating pair of configurations on ``grid`` (G, 2) rad for
    each finger — pairs in ascending energy, pruned once they cannot win — refined by the
    compass search. Returns its energy, J, and writes its angles into ``q_out``."""
    far = 1e3  # an object a kilometre away touches nothing
    g = grid.shape[0]
    e_l = np.empty(g)
    e_r = np.empty(g)
    for k in range(g):
        e_l[k] = _finger_energy(p, grid[k, 0], grid[k, 1], theta_l)
        e_r[k] = _finger_energy(p, grid[k, 0], grid[k, 1], theta_r)
    order_l, order_r = np.argsort(e_l), np.argsort(e_r)
    best = np.inf
    q = np.empty(4)
    for a in order_l:
        if e_l[a] + e_r[order_r[0]] >= best:
            break
        for b in order_r:
            if e_l[a] + e_r[b] >= best:
                break
            q[0], q[1], q[2], q[3] = grid[a, 0], grid[a, 1], grid[b, 0], grid[b, 1]
            if _finger_gap(p, q) >= -GAP_TOLERANCE:
                best = e_l[a] + e_r[b]
                q_out[:] = q
                break
    if best == np.inf:
        q_out[:] = np.nan
        return np.nan
    return _refine(p, far, far, theta_l, theta_r, directions, q_out)


@njit(cache=True, parallel=True)
def _free_pairs(p: Array, theta_l: Array, theta_r: Array, grid: Array, directions: Array,
                q_out: Array, e_out: Array) -> None:
    """:func:`_free_pair` for every pair of commands (i, j) into q_out[i, j], e_out[i, j]."""
    n_r = theta_r.shape[0]
    for k in prange(theta_l.shape[0] * n_r):
        i, j = k // n_r, k % n_r
        e_out[i, j] = _free_pair(p, theta_l[i], theta_r[j], grid, directions, q_out[i, j])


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
def _grid_start(p: Array, ox: float, oy: float, grid: Array, from_l: Array, from_r: Array,
                open_q: Array, theta_l: float, theta_r: float, q_out: Array) -> bool:
    """A global start: the least-energy pair of coarse ``grid`` (G, 2) configurations, each clear
    of the disk at (ox, oy) and reachable (a straight, object-clear joint-space path) from that
    finger's own equilibrium ``from_l`` / ``from_r`` or from open, that does not
    interpenetrate. Writes it into ``q_out``; False if there is none."""
    g = grid.shape[0]
    e_l = np.full(g, np.inf)
    e_r = np.full(g, np.inf)
    for k in range(g):
        q1, q2 = grid[k, 0], grid[k, 1]
        if _object_clear(p, -1.0, q1, q2, ox, oy) and (
                _reachable_from(p, -1.0, from_l, q1, q2, ox, oy)
                or _reachable_from(p, -1.0, open_q, q1, q2, ox, oy)):
            e_l[k] = _finger_energy(p, q1, q2, theta_l)
        if _object_clear(p, 1.0, q1, q2, ox, oy) and (
                _reachable_from(p, 1.0, from_r, q1, q2, ox, oy)
                or _reachable_from(p, 1.0, open_q, q1, q2, ox, oy)):
            e_r[k] = _finger_energy(p, q1, q2, theta_r)
    order_l, order_r = np.argsort(e_l), np.argsort(e_r)
    best = np.inf
    q = np.empty(4)
    for a in order_l:
        if not e_l[a] + e_r[order_r[0]] < best:
            break
        for b in order_r:
            if not e_l[a] + e_r[b] < best:
                break
            q[0], q[1], q[2], q[3] = grid[a, 0], grid[a, 1], grid[b, 0], grid[b, 1]
            if _finger_gap(p, q) >= -GAP_TOLERANCE:
                best = e_l[a] + e_r[b]
                q_out[:] = q
                break
    return best < np.inf


@njit(cache=True, parallel=True)
def _refine_cells(
    p: Array, xy: Array, q_l: Array, q_r: Array, theta_l: Array, theta_r: Array,
    open_q: Array, cells: NDArray[np.int64], directions: Array, q_free: Array, grid: Array,
    q_out: Array, e_out: Array,
) -> None:
    """The coupled minimum of cells (i, j, n) = ``cells[k]``: a compass search from each of
    three first contacts — both fingers closing together, the left finger closed to its own
    equilibrium and the right one stopping against it, and the reverse (which finger ends up
    over the other is a choice the local search cannot make) — and from the object-free coupled
    minimum q_free[i, j] where that is clear of the object and each finger reaches it from its
    own equilibrium; the least energy wins (q_out[k] (4,), e_out[k])."""
    for k in prange(cells.shape[0]):
        i, j, n = cells[k, 0], cells[k, 1], cells[k, 2]
        ox, oy = xy[n, 0], xy[n, 1]
        cand_l = np.empty((i + 2, 2))
        cand_r = np.empty((j + 2, 2))
        _closing_paths(q_l, q_r, open_q, i, j, n, cand_l, cand_r)
        q = np.empty(4)
        seen = np.full((5, 4), np.nan)  # the starts so far: a repeated one is refined once
        e_out[k] = np.inf
        for start in range(5):
            if start < 3:
                cl = cand_l[i + 1 :] if start == 1 else cand_l
                cr = cand_r[j + 1 :] if start == 2 else cand_r
                e = _first_contact(p, ox, oy, cl, cr, theta_l[i], theta_r[j], q)
                if np.isnan(e):
                    continue
            elif start == 3:
                q[:] = q_free[i, j]
                if not (q[0] == q[0] and _admissible(p, q, ox, oy)
                        and _reachable_from(p, -1.0, cand_l[i + 1], q[0], q[1], ox, oy)
                        and _reachable_from(p, 1.0, cand_r[j + 1], q[2], q[3], ox, oy)):
                    continue
            elif not _grid_start(p, ox, oy, grid, cand_l[i + 1], cand_r[j + 1], open_q,
                                 theta_l[i], theta_r[j], q):
                continue
            repeated = False
            for m in range(start):
                if (abs(seen[m, 0] - q[0]) < 1e-12 and abs(seen[m, 1] - q[1]) < 1e-12
                        and abs(seen[m, 2] - q[2]) < 1e-12 and abs(seen[m, 3] - q[3]) < 1e-12):
                    repeated = True
            seen[start] = q
            if repeated:
                continue
            e = _refine(p, ox, oy, theta_l[i], theta_r[j], directions, q)
            if e < e_out[k]:
                e_out[k] = e
                q_out[k, :] = q
        if e_out[k] == np.inf:
            e_out[k] = np.nan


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
    cells = np.stack([i, j, k], axis=-1).astype(np.int64)
    q = np.empty((cells.shape[0], 4))
    e = np.empty(cells.shape[0])
    q_free = np.empty((n_l, n_r, 4))
    _free_pairs(p, theta_left, theta_right, _free_grid(hand), _DIRECTIONS, q_free,
                np.empty((n_l, n_r)))
    _refine_cells(p, xy, np.ascontiguousarray(q_left, float), np.ascontiguousarray(q_right, float),
                  theta_left, theta_right, open_q, cells, _DIRECTIONS, q_free,
                  _free_grid(hand, CELL_GRID), q, e)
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
    _free_pair(p, float(theta[0]), float(theta[1]), _free_grid(hand), _DIRECTIONS, out)
    return out[:2], out[2:]


__all__ = ["contact_gap_threshold", "couple_grid", "free_fingers", "interpenetration",
           "kernel_parameters"]
