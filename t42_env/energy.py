"""Energy model of the Model T42 caging a disk: equilibrium configuration, energy, caged test.

For an object (disk of radius R) at p and an actuation pair a, each finger settles in the
configuration q of least energy among the configurations it can actually reach
(``docs/design/physics.md``):

    E_finger(q) = ½k1(q1 − q1_rest)² + ½k2(q2 − q2_rest)²  +  U(θ_A − θ(q)),
    θ(q) = (r1·(q1 − q1_t0) + r2·(q2 − q2_t0))/r_s

with U the back-driven actuator's energy (paper Eq. 1–3: U(Δ) = τ·max(Δ, 0)) and θ(q) the spool
angle that an inextensible tendon takes up (zero at the tendon-zero configuration q_t0). The
links are capsules that never penetrate the object, and a finger gets around the object *from
open*: admissible configurations are those connected to the open one (the proximal joint at its
outward limit, the distal link straight) in the finger's free configuration space with the
object present — never a finger that has passed through the object. The outward limit may lie
past parallel (q1 < 0): the object can push a finger open against its spring.

Each finger is solved on its own, depending on its own actuator only: 10 + 10 finger solves
give every finger configuration of the 100 maps, and the right finger is the mirror image of the
left one. Where the two fingers stay clear of each other the hand's energy is the sum of the two
finger energies; where their own equilibria interpenetrate, the coupled equilibrium of
:mod:`t42_env.contact` (finger–finger contact) replaces them. The caged test couples the fingers
too.

The object's geometry comes from its shape component (:mod:`t42_env.objects`; the public
functions take a radius, meaning a :class:`~t42_env.objects.Disk`, or a shape), the actuator's
energy from the hand's actuator component (:mod:`t42_env.actuators`): no function here branches
on either.

How a finger is solved, for all object positions at once. For a fixed proximal angle q1 the
links that collide with a convex object (the shape's ``link_cone``) form one interval of q2, so
the free q2 of that "column" is at most two intervals: ``L = [q2_min, l_hi]`` (the distal link
short of the object) and ``U = [u_lo, q2_max]`` (past it). Sweeping columns from q1_min gives
which intervals are connected to the open configuration (column 0 at q1_min) — a flood fill
that is one-dimensional per column. Within a column the energy is convex in q2 and minimised in
closed form; across columns it is sampled (the columns end exactly where the straight finger
first touches the object) and refined by a golden-section search.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.actions import DEFAULT_ACTUATION_VALUES
from t42_env.contact import couple_grid
from t42_env.geometry import point_in_polygon, segment_segment_closest, wrap_angle
from t42_env.hand import LEFT, RIGHT, HandParams, finger_points
from t42_env.objects import ObjectShape, as_object

Array = NDArray[np.float64]

N_COLUMNS_APPROACH = 96
"""Columns (q1 samples) between the outward limit q1_min and the straight finger's first
contact."""
N_COLUMNS_BEYOND = 48
"""Columns between that first contact and the q1 joint limit (only distal bending gets there)."""
GOLDEN_ITERATIONS = 18
"""Golden-section steps on q1 around the best column (bracket shrinks by 0.618 per step)."""
CHUNK = 1024
#: Cells per chunk of the caged test over a whole library (one ≈ 10 MB of temporaries).
CAGED_CHUNK = 65536
"""Object positions solved together (bounds the temporary arrays to tens of MB)."""
_TOL = 1e-9


@dataclass(frozen=True)
class FingerEquilibrium:
    """Equilibrium of one finger for positions (n,) and actuator values (A,).

    ``q`` (A, n, 2) joint angles, rad; ``energy`` (A, n), J; ``touching`` (A, n): the finger
    touches the object; ``feasible`` (n,): the object can be there at all (the open finger and the
    palm leave room). ``q`` and ``energy`` are NaN where not feasible.
    """

    q: Array
    energy: Array
    touching: NDArray[np.bool_]
    feasible: NDArray[np.bool_]


@dataclass(frozen=True)
class MapsResult:
    """All maps on a grid: ``energy`` (L, nx, ny) J (NaN where not caged), ``caged`` (L, nx, ny),
    ``q_left``/``q_right`` (L, nx, ny, 2) rad (NaN where the object cannot be placed);
    ``finger_contact`` (L, nx, ny): the fingers touch each other (their own equilibria would
    interpenetrate; the coupled one is stored)."""

    energy: Array
    caged: NDArray[np.bool_]
    q_left: Array
    q_right: Array
    finger_contact: NDArray[np.bool_]


@dataclass(frozen=True)
class HandEquilibrium:
    """The whole hand at positions (n,) for one actuation pair; ``finger_contact``: the fingers
    touch each other (the coupled equilibrium of :mod:`t42_env.contact`)."""

    q_left: Array
    q_right: Array
    energy: Array
    caged: NDArray[np.bool_]
    feasible: NDArray[np.bool_]
    finger_contact: NDArray[np.bool_]


# ---------------------------------------------------------------------------- one finger
def _canonical(side: int, xy: Array) -> Array:
    """Positions seen by the left finger: the right finger is the left one mirrored in x."""
    if side == LEFT:
        return xy
    if side == RIGHT:
        return xy * np.array([-1.0, 1.0])
    raise ValueError(f"side must be -1 (left) or +1 (right), got {side}")


def _column_intervals(
    hand: HandParams, obj: ObjectShape, p: Array, q1: Array
) -> tuple[Array, Array]:
    """Free q2 intervals of the left finger at proximal angle(s) q1 for an object at p.

    ``p`` (..., 2) broadcasts against ``q1`` (...). Returns (l_hi, u_lo): the free set is
    [q2_min, l_hi] (empty if l_hi < q2_min) ∪ [u_lo, q2_max] (empty if u_lo > q2_max). A column
    where the proximal link itself collides is empty.
    """
    q2min, q2max = hand.distal_min_angle, hand.distal_max_angle
    h = hand.link_half_thickness
    base = np.array([-hand.base_half_separation, 0.0])
    prox_centre, prox_hw = obj.link_cone(p - base, hand.proximal_length, h)
    prox_hit = np.abs(wrap_angle(q1 - prox_centre)) < prox_hw - _TOL  # NaN → False

    joint = base + hand.proximal_length * np.stack([np.sin(q1), np.cos(q1)], axis=-1)
    dist_centre, hw = obj.link_cone(p - joint, hand.distal_length, h)
    centre = wrap_angle(dist_centre - q1)  # relative to the proximal link: a q2
    lo, hi = centre - hw, centre + hw
    no_blob = np.isnan(hw) | (hi <= q2min) | (lo >= q2max)
    l_hi = np.where(
        no_blob,
        q2max,
        np.where(lo > q2min - _TOL, np.clip(lo, q2min, q2max), -np.inf),
    )
    u_lo = np.where(no_blob | (hi >= q2max), np.inf, np.maximum(hi, q2min))
    blocked = prox_hit | (hw >= np.pi)
    return np.where(blocked, -np.inf, l_hi), np.where(blocked, np.inf, u_lo)


def _best_q2(hand: HandParams, q1: Array, theta_a: Array) -> Array:
    """q2 minimising the finger energy at fixed q1 with no contact (convex in q2, closed form).

    With β = r2/r_s and α = θ_A − r1·(q1 − q1_t0)/r_s + β·q2_t0 (so that the back-drive is
    α − βq2) the energy is ½k2(q2 − q2_rest)² + U(α − βq2), minimised in closed form by the
    actuator (:meth:`t42_env.actuators.Actuator.argmin_with_spring`). Not yet clipped to the
    joint range.
    """
    beta = hand.distal_pulley_radius / hand.spool_radius
    alpha = theta_a - hand.proximal_pulley_radius * (q1 - hand.proximal_tendon_zero) / (
        hand.spool_radius
    ) + beta * hand.distal_tendon_zero
    k2 = hand.distal_spring if hand.joint_springs else 0.0
    return hand.actuator.argmin_with_spring(alpha, beta, k2, hand.distal_rest_angle)


def _finger_energy(hand: HandParams, q1: Array, q2: Array, theta_a: Array) -> Array:
    return hand.spring_energy(q1, q2) + hand.actuator_energy(theta_a - hand.tendon_angle(q1, q2))


def _energy_in(
    hand: HandParams, q1: Array, q2_free: Array, lo: Array, hi: Array, theta_a: Array
) -> tuple[Array, Array]:
    """Energy and q2 of the best configuration of interval [lo, hi] (inf where empty)."""
    q2 = np.clip(q2_free, lo, np.maximum(hi, lo))
    e = _finger_energy(hand, q1, q2, theta_a)
    return np.where(hi >= lo, e, np.inf), q2


def _column_energy(
    hand: HandParams,
    q1: Array,
    l_hi: Array,
    u_lo: Array,
    use_l: NDArray[np.bool_],
    use_u: NDArray[np.bool_],
    theta_a: Array,
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Least energy over the usable intervals of columns. Returns (energy, q2, came_from_u)."""
    q2_free = _best_q2(hand, q1, theta_a)
    q2min = np.full_like(l_hi, hand.distal_min_angle)
    e_l, q2_l = _energy_in(hand, q1, q2_free, q2min, np.where(use_l, l_hi, -np.inf), theta_a)
    e_u, q2_u = _energy_in(
        hand, q1, q2_free, u_lo, np.where(use_u, hand.distal_max_angle, -np.inf), theta_a
    )
    from_u = e_u < e_l
    return np.where(from_u, e_u, e_l), np.where(from_u, q2_u, q2_l), from_u


def _reachable(
    l_hi: Array, u_lo: Array, start_l: NDArray, start_u: NDArray, q2min: float, q2max: float
) -> tuple[NDArray, NDArray]:
    """Which column intervals connect to the open configuration (in column 0).

    Columns (…, N) are ordered in q1. Neighbouring L intervals always overlap (both contain
    q2_min), neighbouring U intervals too (both contain q2_max); L and U of neighbours overlap iff
    l_hi ≥ u_lo. Forward, backward and forward sweeps settle a single disk obstacle (a new
    shape's solution should be checked against the flood fill of :mod:`t42_env.reference`).
    """
    valid_l = l_hi >= q2min
    valid_u = u_lo <= q2max
    reach_l = np.zeros_like(valid_l)
    reach_u = np.zeros_like(valid_u)
    reach_l[..., 0] = valid_l[..., 0] & start_l
    reach_u[..., 0] = valid_u[..., 0] & start_u
    n = l_hi.shape[-1]
    for order in (range(1, n), range(n - 2, -1, -1), range(1, n)):
        step = 1 if order.step == 1 else -1
        for i in order:
            j = i - step
            from_l = reach_l[..., j]
            from_u = reach_u[..., j]
            reach_l[..., i] |= valid_l[..., i] & (
                from_l | (from_u & (u_lo[..., j] <= l_hi[..., i]))
            )
            reach_u[..., i] |= valid_u[..., i] & (
                from_u | (from_l & (l_hi[..., j] >= u_lo[..., i]))
            )
    return reach_l, reach_u


GOLDEN_RATIO = (np.sqrt(5.0) - 1.0) / 2.0
"""1/φ: each golden-section step keeps this fraction of the bracket."""


def golden_section_min(
    f: Callable[[Array], Array], lo: Array, hi: Array, x0: Array, f0: Array, iterations: int
) -> Array:
    """Elementwise golden-section search for a minimum of ``f`` within [``lo``, ``hi``]:
    the best point ever evaluated, or ``x0`` (value ``f0``, e.g. the grid's best) where no
    probe beats it. ``f`` maps an array of points to their values (same shape); the last
    probe of the last step is not compared (the bracket's interior points are)."""
    g = GOLDEN_RATIO
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1 = f(x1)
    f2 = f(x2)
    best_x, best_f = x0, f0
    for _ in range(iterations):
        for x, fx in ((x1, f1), (x2, f2)):
            better = fx < best_f
            best_x = np.where(better, x, best_x)
            best_f = np.where(better, fx, best_f)
        left = f1 < f2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + g * (hi - lo))
        x1n = np.where(left, hi - g * (hi - lo), x2)
        f_new = f(np.where(left, x1n, x2n))
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
        x1, x2 = x1n, x2n
    return best_x


def _open_finger_clear(hand: HandParams, obj: ObjectShape, p: Array
                       ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """For the left finger and objects at p (n, 2): the cone (direction, half-width; rad) the
    object subtends for the straight finger (q2 = 0: one segment of length L1 + L2, whose first
    contact ends the approach), and whether the object lies above the palm and clear of the
    open finger — where the finger can close on it from open at all."""
    base = np.array([-hand.base_half_separation, 0.0])
    phi, hw = obj.link_cone(p - base, hand.finger_length, hand.link_half_thickness)
    open_hits = np.abs(wrap_angle(hand.proximal_min_angle - phi)) < hw - _TOL
    return phi, hw, (p[:, 1] >= obj.palm_height - _TOL) & ~open_hits


def placeable(hand: HandParams, radius: float | ObjectShape, xy: ArrayLike) -> NDArray[np.bool_]:
    """Whether an object at ``xy`` (n, 2) m can be placed in the open hand: above the palm and
    clear of both open fingers (where the equilibria are defined: their ``feasible``). Cheap
    geometry, no equilibrium solve."""
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    obj = as_object(radius)
    return (_open_finger_clear(hand, obj, _canonical(LEFT, p))[2]
            & _open_finger_clear(hand, obj, _canonical(RIGHT, p))[2])


def placement_margin(hand: HandParams, radius: float | ObjectShape, xy: ArrayLike) -> Array:
    """How far (m) an object at ``xy`` (n, 2) is from touching the palm or either open,
    straight finger (negative: overlapping). A distance, so 1-Lipschitz in the position: a
    square of half-diagonal d around a point of margin > d is :func:`placeable` throughout
    (the two agree in sign; a test checks it)."""
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    obj = as_object(radius)
    q1 = np.full(p.shape[0], hand.proximal_min_angle)
    margin = p[:, 1] - obj.palm_height
    for side in (LEFT, RIGHT):
        base, _, tip = finger_points(hand, side, q1, np.zeros_like(q1))
        margin = np.minimum(margin, obj.capsule_clearance(p, base, tip, hand.link_half_thickness))
    return margin


def _solve_canonical(
    hand: HandParams, obj: ObjectShape, p: Array, theta_a: Array
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Left-finger equilibrium for positions p (n, 2) and spool commands theta_a (A,).

    Returns q (A, n, 2), energy (A, n) and feasible (n,).
    """
    q1o, q1m, q2m = hand.proximal_min_angle, hand.proximal_max_angle, hand.distal_max_angle
    phi, hw, feasible = _open_finger_clear(hand, obj, p)
    ahead = ~np.isnan(hw) & (q1o <= phi - hw + _TOL)
    q1_end = np.where(ahead, np.clip(phi - hw, q1o, q1m), q1m)
    u1 = np.linspace(0.0, 1.0, N_COLUMNS_APPROACH)
    u2 = np.linspace(0.0, 1.0, N_COLUMNS_BEYOND + 1)[1:]
    cols = np.concatenate(
        [q1o + (q1_end - q1o)[:, None] * u1, q1_end[:, None] + (q1m - q1_end)[:, None] * u2],
        axis=1,
    )  # (n, N)
    l_hi, u_lo = _column_intervals(hand, obj, p[:, None, :], cols)
    # The open configuration (q1_min, 0) is free where feasible; it lies in U only when the
    # object blocks the distal link's backward range entirely below 0.
    start_u = feasible & (u_lo[:, 0] <= 0.0) & (l_hi[:, 0] < 0.0)
    start_l = feasible & ~start_u
    l_hi[:, 0] = np.where(start_l, np.maximum(l_hi[:, 0], 0.0), l_hi[:, 0])
    reach_l, reach_u = _reachable(l_hi, u_lo, start_l, start_u, hand.distal_min_angle, q2m)

    ta = theta_a[:, None, None]
    e_col, _, from_u = _column_energy(
        hand, cols[None], l_hi[None], u_lo[None], reach_l[None], reach_u[None], ta
    )  # (A, n, N)
    k = np.argmin(e_col, axis=-1)  # (A, n)
    take = np.take_along_axis
    best_u = take(from_u, k[..., None], axis=-1)[..., 0]
    e_best = take(e_col, k[..., None], axis=-1)[..., 0]
    q1_best = take(np.broadcast_to(cols, e_col.shape), k[..., None], axis=-1)[..., 0]

    # Bracket the best column by its neighbours when they are reachable through the same interval.
    n_cols = cols.shape[1]
    same = np.where(best_u[..., None], reach_u[None], reach_l[None])  # (A, n, N)

    def neighbour(offset: int) -> Array:
        j = np.clip(k + offset, 0, n_cols - 1)
        ok = take(same, j[..., None], axis=-1)[..., 0] & (k + offset >= 0) & (k + offset < n_cols)
        q = take(np.broadcast_to(cols, e_col.shape), j[..., None], axis=-1)[..., 0]
        return np.where(ok, q, q1_best)

    lo, hi = neighbour(-1), neighbour(+1)
    theta = np.broadcast_to(theta_a[:, None], k.shape)
    p_b = np.broadcast_to(p[None], (*k.shape, 2))

    def evaluate(q1: Array) -> tuple[Array, Array]:
        l_hi, u_lo = _column_intervals(hand, obj, p_b, q1)
        e, q2, _ = _column_energy(hand, q1, l_hi, u_lo, ~best_u, best_u, theta)
        return e, q2

    best_q1 = golden_section_min(lambda q1: evaluate(q1)[0], lo, hi, q1_best, e_best,
                                 GOLDEN_ITERATIONS)
    e_final, q2_final = evaluate(best_q1)
    q = np.stack([best_q1, q2_final], axis=-1)
    q = np.where(feasible[None, :, None], q, np.nan)
    energy = np.where(feasible[None], e_final, np.nan)
    return q, energy, feasible


_Chunk = TypeVar("_Chunk")


def worker_threads() -> int:
    """The cores this process may use (the threads :func:`map_chunks` runs on)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def map_chunks(fn: Callable[[slice], _Chunk], n: int, chunk: int, *,
               progress: str | None = None) -> list[_Chunk]:
    """``fn`` over consecutive slices of ``range(n)`` of ``chunk`` items, in order, one thread
    per core: numpy releases the GIL inside its array loops, so the chunks' vectorised work
    runs side by side (the identified hand's 18 mm fingers: 4.4 s → 2.6 s on 2 cores, same
    arrays). ``progress``: a progress bar's label."""
    slices = [slice(start, start + chunk) for start in range(0, n, chunk)]
    if len(slices) <= 1:  # nothing to run side by side: no pool (≈ 0.2 ms per call)
        return [fn(part) for part in slices]
    with ThreadPoolExecutor(max_workers=min(worker_threads(), len(slices))) as pool:
        results = pool.map(fn, slices)
        if progress is not None:
            from tqdm.auto import tqdm

            results = tqdm(results, total=len(slices), desc=progress, unit="chunk")
        return list(results)


def finger_equilibrium(
    hand: HandParams,
    side: int,
    radius: float | ObjectShape,
    xy: ArrayLike,
    actuation: ArrayLike,
    *,
    progress: bool = False,
) -> FingerEquilibrium:
    """Equilibrium of finger ``side`` for object positions ``xy`` (n, 2), m, and actuator
    values ``actuation`` (A,) in [0, 1]; ``radius`` is the disk's radius (m) or a shape."""
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    if p.shape[-1] != 2 or p.ndim != 2:
        raise ValueError(f"xy must have shape (n, 2), got {np.shape(xy)}")
    a = np.atleast_1d(np.asarray(actuation, dtype=float))
    if np.any(~np.isfinite(a)) or a.min() < 0 or a.max() > 1:
        raise ValueError(f"actuation values must lie in [0, 1], got {a.tolist()}")
    obj = as_object(radius)
    canon = _canonical(side, p)
    theta_a = hand.actuator_angle(a)
    parts = map_chunks(lambda rows: _solve_canonical(hand, obj, canon[rows], theta_a),
                       p.shape[0], CHUNK,
                       progress=f"{'left' if side == LEFT else 'right'} finger" if progress
                       else None)
    q = np.concatenate([part[0] for part in parts], axis=1)
    energy = np.concatenate([part[1] for part in parts], axis=1)
    feasible = np.concatenate([part[2] for part in parts])
    touching = finger_clearance(hand, side, obj, p[None], q) <= 1e-6
    return FingerEquilibrium(q=q, energy=energy, touching=touching & feasible, feasible=feasible)


def finger_clearance(
    hand: HandParams, side: int, radius: float | ObjectShape, xy: Array, q: Array
) -> Array:
    """Gap (m) between the object's surface and finger ``side``'s capsules (negative: overlap);
    ``radius`` is the disk's radius (m) or a shape."""
    obj = as_object(radius)
    base, joint, tip = finger_points(hand, side, q[..., 0], q[..., 1])
    h = hand.link_half_thickness
    return np.minimum(
        obj.capsule_clearance(xy, base, joint, h), obj.capsule_clearance(xy, joint, tip, h)
    )


# ---------------------------------------------------------------------------- caged test
def _seal(
    hand: HandParams, q_left: Array, q_right: Array, clearance: float | None = None
) -> tuple[Array, Array]:
    """Where the two fingers close the loop: (gap between link axes, m; loop polygon (..., 6, 2)).

    The four link pairs (left link k // 2 against right link k % 2; 0 proximal, 1 distal) are
    candidate seals at their closest points, except the two base joints themselves: they are
    joined by the palm, so fingers that meet only there close nothing (with b < R + h the bases'
    inflated capsules always overlap). With ``clearance`` (the object's 2(R + h)), the seal is
    the pair farthest out along the fingers among those closer than it — the loop that holds
    the most — else, and without ``clearance``, the closest pair. The loop runs base_L,
    (joint_L), seal point on L, seal point on R, (joint_R), base_R; a joint is replaced by its
    seal point when the seal lies on the proximal link.
    """
    lb, lj, lt = finger_points(hand, LEFT, q_left[..., 0], q_left[..., 1])
    rb, rj, rt = finger_points(hand, RIGHT, q_right[..., 0], q_right[..., 1])
    links_l = ((lb, lj), (lj, lt))
    links_r = ((rb, rj), (rj, rt))
    pairs = [segment_segment_closest(*links_l[k // 2], *links_r[k % 2]) for k in range(4)]
    gaps = np.stack([d for d, _, _ in pairs])
    s_all = np.stack([p[1] for p in pairs])
    t_all = np.stack([p[2] for p in pairs])
    invalid = np.isnan(gaps).any(axis=0)
    at_bases = np.zeros_like(gaps, dtype=bool)
    at_bases[0] = (s_all[0] <= _TOL) & (t_all[0] <= _TOL)
    candidate = np.where(at_bases | np.isnan(gaps), np.inf, gaps)
    k = np.argmin(candidate, axis=0)
    if clearance is not None:
        # How far out along both fingers each seal lies: link index + parameter, summed.
        reach = (np.arange(4) // 2 + np.arange(4) % 2)[(slice(None),) + (None,) * k.ndim]
        reach = reach + s_all + t_all
        sealing = candidate < clearance
        outer = np.argmax(np.where(sealing, reach, -np.inf), axis=0)
        k = np.where(sealing.any(axis=0), outer, k)
    pick = np.arange(4)[(slice(None),) + (None,) * k.ndim] == k  # (4, ...) one-hot
    gap = np.sum(np.where(pick, candidate, 0.0), axis=0)
    gap = np.where(invalid, np.nan, gap)
    s = np.sum(np.where(pick, s_all, 0.0), axis=0)[..., None]
    t = np.sum(np.where(pick, t_all, 0.0), axis=0)[..., None]
    l_distal = (k >= 2)[..., None]
    r_distal = (k % 2 == 1)[..., None]
    la, lz = np.where(l_distal, lj, lb), np.where(l_distal, lt, lj)
    ra, rz = np.where(r_distal, rj, rb), np.where(r_distal, rt, rj)
    xl = la + s * (lz - la)
    xr = ra + t * (rz - ra)
    polygon = np.stack(
        np.broadcast_arrays(lb, np.where(l_distal, lj, xl), xl, xr, np.where(r_distal, rj, xr), rb),
        axis=-2,
    )
    return gap, polygon


def finger_gap(hand: HandParams, q_left: ArrayLike, q_right: ArrayLike) -> Array:
    """Closest distance (m) between the two fingers' link axes, away from the base joints (which
    the palm joins anyway); the object of radius R can pass between them iff it is ≥ 2(R + h)."""
    return _seal(hand, np.asarray(q_left, float), np.asarray(q_right, float))[0]


def caged(
    hand: HandParams,
    radius: float | ObjectShape,
    xy: ArrayLike,
    q_left: ArrayLike,
    q_right: ArrayLike,
) -> NDArray[np.bool_]:
    """Whether the object at ``xy`` is caged by the fingers fixed at ``q_left``/``q_right``.

    All broadcast, (..., 2); ``radius`` is the disk's radius (m) or a shape. The object must
    overlap neither a link nor the palm. It cannot escape iff the gap between the two fingers'
    link axes is below the object's passage width (2(R + h) for a disk: the palm and the fingers
    close a loop) and its position lies inside that loop (see :func:`_seal`). Agrees with the
    flood fill :func:`t42_env.reference.caged_flood_fill`.
    """
    p = np.asarray(xy, dtype=float)
    clearance = as_object(radius).passage_width(hand.link_half_thickness)
    gap, polygon = _seal(hand, np.asarray(q_left, float), np.asarray(q_right, float), clearance)
    sealed = gap < clearance
    inside = point_in_polygon(np.broadcast_to(p, (*polygon.shape[:-2], 2)), polygon)
    return sealed & inside & np.isfinite(gap)


# ---------------------------------------------------------------------------- the whole hand
def closing_path(actuation: float, values: ArrayLike = DEFAULT_ACTUATION_VALUES) -> Array:
    """The actuator values a finger passes through while closing to ``actuation``: the value
    set's values below it, then it (sorted ascending) — the candidate starts of the coupled
    finger–finger solve (:mod:`t42_env.contact`), the same ones a library of ``values`` uses."""
    v = np.asarray(values, dtype=float)
    return np.append(v[v < actuation - 1e-12], actuation)


def hand_equilibrium(
    hand: HandParams, radius: float | ObjectShape, xy: ArrayLike, actuation: ArrayLike
) -> HandEquilibrium:
    """Equilibrium of both fingers, total energy (J) and caged flag for positions ``xy`` (n, 2)
    and one actuation pair ``actuation`` = (a_left, a_right); ``radius`` is the disk's radius
    (m) or a shape. Where the fingers' own equilibria interpenetrate, the coupled one
    (:mod:`t42_env.contact`) replaces them, as in :func:`compute_maps`."""
    a = np.asarray(actuation, dtype=float)
    if a.shape != (2,):
        raise ValueError(f"actuation must be a pair (a_left, a_right), got shape {a.shape}")
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    obj = as_object(radius)
    # With finger–finger contact the coupled solve starts from each finger's closing path.
    path_l, path_r = ((closing_path(float(a[0])), closing_path(float(a[1])))
                      if hand.finger_contact else (a[:1], a[1:]))
    left = finger_equilibrium(hand, LEFT, obj, p, path_l)
    right = finger_equilibrium(hand, RIGHT, obj, p, path_r)
    feasible = left.feasible & right.feasible
    ql, qr = left.q[-1], right.q[-1]
    e_c, contact = np.full(p.shape[0], np.nan), np.zeros(p.shape[0], dtype=bool)
    if hand.finger_contact:
        solve = np.zeros((path_l.size, path_r.size, p.shape[0]), dtype=bool)
        solve[-1, -1] = feasible
        ql, qr, e_c, contact = couple_grid(
            hand, obj, p, left.q, right.q, hand.actuator_angle(path_l),
            hand.actuator_angle(path_r), solve,
        )
        ql, qr, e_c, contact = ql[-1, -1], qr[-1, -1], e_c[-1, -1], contact[-1, -1]
    is_caged = caged(hand, obj, p, ql, qr) & feasible
    energy = np.where(contact, e_c, left.energy[-1] + right.energy[-1])
    energy = np.where(feasible, energy, np.nan)
    return HandEquilibrium(q_left=ql, q_right=qr, energy=energy, caged=is_caged,
                           feasible=feasible, finger_contact=contact)


def hand_force(hand: HandParams, radius: float | ObjectShape, xy: ArrayLike,
               actuation: ArrayLike, *, step: float = 1e-4) -> Array:
    """γ = −∇M (N) of the whole hand at positions ``xy`` ((n, 2) or (2,), m) and one actuation
    pair, by central differences of ``step`` (m) of :func:`hand_equilibrium`'s energy — with
    the coupled fingers where they touch (``hand.finger_contact``), which the separable fields
    of :class:`~t42_env.finger_fields.FingerField` cannot give. NaN where a stencil point is
    not placeable."""
    p = np.asarray(xy, dtype=float)
    pts = np.atleast_2d(p)[:, None, :] + step * np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0],
                                                          [0.0, -1.0]])
    e = hand_equilibrium(hand, radius, pts.reshape(-1, 2), np.asarray(actuation, float)).energy
    e = e.reshape(-1, 4)
    out = -np.stack([e[:, 0] - e[:, 1], e[:, 2] - e[:, 3]], axis=-1) / (2.0 * step)
    return out.reshape(p.shape)


def compute_maps(
    hand: HandParams,
    radius: float | ObjectShape,
    xs: Array,
    ys: Array,
    actuation_values: Array,
    *,
    progress: bool = False,
) -> MapsResult:
    """All n² energy maps on the grid xs × ys (m) for the per-finger value set (n,), for the
    disk of ``radius`` (m) or a shape.

    Map l = n·i + j has the left actuator at values[i] and the right one at values[j]. The left
    finger is solved once per value; on a grid symmetric in x the right finger is its mirror image
    (M_(a,b)(x, y) = M_(b,a)(−x, y)), otherwise it is solved too. Cells whose two finger
    equilibria interpenetrate get the coupled one (:mod:`t42_env.contact`), refined to its
    minimum where the object is caged (elsewhere the map is undefined and the fingers' first
    contact is kept).
    """
    obj = as_object(radius)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    p = np.stack([X.ravel(), Y.ravel()], axis=-1)
    nx, ny = X.shape
    v = np.asarray(actuation_values, dtype=float)
    left = finger_equilibrium(hand, LEFT, obj, p, v, progress=progress)
    symmetric = bool(np.allclose(xs, -xs[::-1], atol=1e-12))
    if symmetric:
        # The right finger at (x, y) is the left finger at (−x, y), same joint angles.
        def mirrored(a: Array) -> Array:
            return a.reshape(a.shape[0], nx, ny, *a.shape[2:])[:, ::-1].reshape(a.shape)

        right = FingerEquilibrium(
            q=mirrored(left.q),
            energy=mirrored(left.energy),
            touching=mirrored(left.touching),
            feasible=left.feasible.reshape(nx, ny)[::-1].ravel(),
        )
    else:
        right = finger_equilibrium(hand, RIGHT, obj, p, v, progress=progress)
    n = v.size
    feasible = left.feasible & right.feasible
    # Finger–finger contact couples the fingers where their own equilibria interpenetrate. On a
    # symmetric grid only half the cells are solved — (i < j), and (i = j) at x ≤ 0 — and the
    # rest are their mirror images, which keeps M_(a,b)(x, y) = M_(b,a)(−x, y) exact.
    solve = np.broadcast_to(feasible, (n, n, p.shape[0])).copy()
    if symmetric:
        upper = np.arange(n)[:, None] < np.arange(n)[None, :]
        diagonal = np.eye(n, dtype=bool)[..., None] & (p[:, 0] <= 0.0)[None, None]
        solve &= upper[..., None] | diagonal
    if hand.finger_contact:
        theta = hand.actuator_angle(v)
        q_left, q_right, e_coupled, contact = couple_grid(
            hand, obj, p, left.q, right.q, theta, theta, solve,
            refine=lambda xy, ql, qr: caged(hand, obj, xy, ql, qr),
        )
    else:  # the fingers touch only the object: the separable maps
        q_left = np.broadcast_to(left.q[:, None], (n, n, *left.q.shape[1:]))
        q_right = np.broadcast_to(right.q[None, :], (n, n, *right.q.shape[1:]))
        e_coupled = np.full((n, n, p.shape[0]), np.nan)
        contact = np.zeros((n, n, p.shape[0]), dtype=bool)
    energy = np.where(contact, e_coupled, left.energy[:, None] + right.energy[None, :])
    # Only where the object can be at all (and, on a symmetric grid, in the solved half: the
    # test is mirror-symmetric too); elsewhere nothing is caged.
    i, j, k = np.nonzero(solve)
    is_caged = np.zeros((n, n, p.shape[0]), dtype=bool)
    is_caged[i, j, k] = np.concatenate(map_chunks(
        lambda c: caged(hand, obj, p[k[c]], q_left[i[c], j[c], k[c]], q_right[i[c], j[c], k[c]]),
        i.size, CAGED_CHUNK)) if i.size else np.zeros(0, dtype=bool)
    if symmetric:
        def mirror(a: Array) -> Array:
            """Cell (i, j, (x, y)) from cell (j, i, (−x, y))."""
            g = a.reshape(n, n, nx, ny, *a.shape[3:])
            return np.swapaxes(g, 0, 1)[:, :, ::-1].reshape(a.shape)

        fill = ~solve
        q_left, q_right = (np.where(fill[..., None], mirror(q_right), q_left),
                           np.where(fill[..., None], mirror(q_left), q_right))
        energy = np.where(fill, mirror(energy), energy)
        contact = np.where(fill, mirror(contact), contact)
        is_caged = np.where(fill, mirror(is_caged), is_caged)
    energy = np.where(is_caged, energy, np.nan)
    shape = (n * n, nx, ny)
    return MapsResult(
        energy=energy.reshape(shape),
        caged=is_caged.reshape(shape),
        q_left=q_left.reshape(*shape, 2),
        q_right=q_right.reshape(*shape, 2),
        finger_contact=(contact & feasible).reshape(shape),
    )
