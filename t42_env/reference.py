"""Brute-force references for the energy model: slow, simple, independent of its shortcuts.

Used by the tests and the benchmark to check :mod:`t42_env.energy`:

* :func:`caged_flood_fill` rasterises the object centre's free space (palm, four capsules) and
  flood-fills it from the object: caged iff the fill never reaches the raster's outer edge.
* :func:`finger_energy_bruteforce` rasterises one finger's configuration space with the object
  present, flood-fills it from the open configuration (admissible = connected to open) and takes
  the least energy over that component — the definition, evaluated on a grid.
* :func:`hand_energy_bruteforce` does the same for both fingers together in their 4-D
  configuration space, where the fingers must also stay clear of each other (finger–finger
  contact, :mod:`t42_env.contact`).
* :class:`StuckChain` writes out the closed chain of two pads rolling on the object and finds
  its energy minimum with a general-purpose constrained optimiser, to check the analytic carry
  of :mod:`t42_env.grip` against finite differences of real minima.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from t42_env.geometry import node_index, segment_segment_closest
from t42_env.hand import LEFT, RIGHT, HandParams, finger_points
from t42_env.objects import ObjectShape, as_object


def caged_flood_fill(
    hand: HandParams,
    radius: float | ObjectShape,
    xy: ArrayLike,
    q_left: ArrayLike,
    q_right: ArrayLike,
    *,
    cell: float = 2.5e-4,
) -> bool:
    """Flood-fill caged test for one object position ``xy`` (2,) and finger configurations (2,).

    ``radius`` is the disk's radius (m) or a shape; ``cell`` is the raster spacing, m. The
    object's free space is y ≥ R (its palm height) and clearance ≥ 0 from every link capsule
    (less one cell, so that an object wedged between two links — touching both, as splayed
    fingers hold it — keeps its own raster cell; only gaps within a cell of the object's size
    change topology, and those are ambiguous on a raster anyway); the object is caged iff its
    component never touches the raster border (which lies beyond the fingers' reach).
    """
    p = np.asarray(xy, dtype=float)
    obj = as_object(radius)
    h = hand.link_half_thickness
    segs = []
    for side, q in ((LEFT, np.asarray(q_left, float)), (RIGHT, np.asarray(q_right, float))):
        base, joint, tip = finger_points(hand, side, q[0], q[1])
        segs += [(base, joint), (joint, tip)]
    reach = hand.finger_length + (obj.bounding_radius + h) + 4 * cell
    xs = np.arange(-hand.base_half_separation - reach, hand.base_half_separation + reach, cell)
    ys = np.arange(obj.palm_height, reach + 4 * cell, cell)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X, Y], axis=-1)
    free = np.ones(X.shape, dtype=bool)
    for a, b in segs:
        free &= obj.capsule_clearance(pts, a, b, h) >= -cell
    labels, _ = ndimage.label(free)
    # The object touches a link, so its own cell may be blocked: use the nearest free cell.
    i = int(node_index(p[0], xs[0], cell, xs.size))
    j = int(node_index(p[1], ys[0], cell, ys.size))
    win = labels[max(i - 2, 0) : i + 3, max(j - 2, 0) : j + 3]
    if not np.any(win):
        return False
    wi, wj = np.nonzero(win)
    k = np.argmin((wi + max(i - 2, 0) - i) ** 2 + (wj + max(j - 2, 0) - j) ** 2)
    lab = win[wi[k], wj[k]]
    # Escape = reaching the left, right or top border (the bottom row is the palm, y = R).
    border = np.concatenate([labels[0, :], labels[-1, :], labels[:, -1]])
    return bool(lab not in set(border.tolist()))


@dataclass(frozen=True)
class BruteForceFinger:
    """Result of :func:`finger_energy_bruteforce`: least energy (J) and its configuration (rad)
    over the admissible component, and over the whole free space (ignoring reachability)."""

    energy: float
    q: NDArray[np.float64]
    energy_any_free: float
    q_any_free: NDArray[np.float64]
    feasible: bool


def finger_energy_bruteforce(
    hand: HandParams,
    side: int,
    radius: float | ObjectShape,
    xy: ArrayLike,
    actuation: float,
    *,
    step: float = np.radians(0.25),
) -> BruteForceFinger:
    """Least energy of finger ``side`` over its admissible configurations, on a q-grid of
    ``step`` rad, for the object (a disk's radius, m, or a shape) at ``xy`` (2,) and actuator
    value ``actuation`` ∈ [0, 1]."""
    p = np.asarray(xy, dtype=float)
    obj = as_object(radius)
    h = hand.link_half_thickness
    q1 = np.arange(hand.proximal_min_angle, hand.proximal_max_angle + step / 2, step)
    # Integer multiples of the step, so that q2 = 0 (the open finger) is a grid value.
    q2 = np.arange(np.ceil(hand.distal_min_angle / step), hand.distal_max_angle / step + 0.5) * step
    open_j = int(np.argmin(np.abs(q2)))
    Q1, Q2 = np.meshgrid(q1, q2, indexing="ij")
    base, joint, tip = finger_points(hand, side, Q1, Q2)
    clear = np.minimum(
        obj.capsule_clearance(p, base, joint, h), obj.capsule_clearance(p, joint, tip, h)
    )
    free = clear >= 0.0
    theta_a = float(hand.actuator_angle(actuation))
    energy = hand.spring_energy(Q1, Q2) + hand.actuator_energy(theta_a - hand.tendon_angle(Q1, Q2))
    nan = np.array([np.nan, np.nan])
    if not free[0, open_j] or p[1] < obj.palm_height:
        return BruteForceFinger(np.nan, nan, np.nan, nan, False)
    labels, _ = ndimage.label(free)
    admissible = labels == labels[0, open_j]
    e_adm = np.where(admissible, energy, np.inf)
    e_free = np.where(free, energy, np.inf)
    k = np.unravel_index(np.argmin(e_adm), e_adm.shape)
    kf = np.unravel_index(np.argmin(e_free), e_free.shape)
    return BruteForceFinger(
        energy=float(e_adm[k]),
        q=np.array([Q1[k], Q2[k]]),
        energy_any_free=float(e_free[kf]),
        q_any_free=np.array([Q1[kf], Q2[kf]]),
        feasible=True,
    )


@dataclass(frozen=True)
class BruteForceHand:
    """Result of :func:`hand_energy_bruteforce`: the least energy (J) of both fingers over the
    admissible hand configurations, its configurations (rad), the largest energy change (J) to a
    grid neighbour there (the reference's own resolution), and the separable minimum (J) that
    ignores finger–finger contact."""

    energy: float
    q_left: NDArray[np.float64]
    q_right: NDArray[np.float64]
    resolution: float
    energy_separable: float
    feasible: bool


def hand_energy_bruteforce(
    hand: HandParams,
    radius: float | ObjectShape,
    xy: ArrayLike,
    actuation: ArrayLike,
    *,
    step: float = np.radians(2.0),
) -> BruteForceHand:
    """Least energy of the whole hand with finger–finger contact, by definition, on a 4-D
    q-grid of ``step`` rad: the configurations (q_L, q_R) where each finger is clear of the
    object (a disk's radius, m, or a shape) at ``xy`` (2,) and the two fingers' links are at
    least 2h apart (for the two proximal links min(2h, 2b): the palm joins the bases), flood
    filled in 4-D from both fingers open; the minimum of E_L + E_R over that component, for
    ``actuation`` = (a_left, a_right)."""
    p = np.asarray(xy, dtype=float)
    a = np.asarray(actuation, dtype=float)
    obj = as_object(radius)
    h = hand.link_half_thickness
    q1 = np.arange(hand.proximal_min_angle, hand.proximal_max_angle + step / 2, step)
    q2 = np.arange(np.ceil(hand.distal_min_angle / step), hand.distal_max_angle / step + 0.5) * step
    open_j = int(np.argmin(np.abs(q2)))
    Q1, Q2 = np.meshgrid(q1, q2, indexing="ij")
    nan2 = np.array([np.nan, np.nan])
    if p[1] < obj.palm_height:
        return BruteForceHand(np.nan, nan2, nan2, np.nan, np.nan, False)
    fingers = []
    for side, act in ((LEFT, a[0]), (RIGHT, a[1])):
        base, joint, tip = finger_points(hand, side, Q1, Q2)
        clear = np.minimum(obj.capsule_clearance(p, base, joint, h),
                           obj.capsule_clearance(p, joint, tip, h))
        theta = float(hand.actuator_angle(act))
        e = hand.spring_energy(Q1, Q2) + hand.actuator_energy(theta - hand.tendon_angle(Q1, Q2))
        fingers.append((clear >= 0.0, e, base, joint, tip))
    (free_l, e_l, *pts_l), (free_r, e_r, *pts_r) = fingers
    if not (free_l[0, open_j] and free_r[0, open_j]):
        return BruteForceHand(np.nan, nan2, nan2, np.nan, np.nan, False)
    # The fingers' mutual clearance, for every pair of configurations each clear of the object.
    il, ir = np.flatnonzero(free_l), np.flatnonzero(free_r)
    gap_pp = min(2.0 * h, 2.0 * hand.base_half_separation)
    flat_l = [v.reshape(-1, 2) for v in pts_l]
    flat_r = [v.reshape(-1, 2) for v in pts_r]
    apart = np.zeros((free_l.size, free_r.size), dtype=bool)
    for start in range(0, il.size, 256):
        rows = il[start : start + 256]
        lb, lj, lt = (v[rows][:, None] for v in flat_l)
        rb, rj, rt = (v[ir][None] for v in flat_r)
        ok = segment_segment_closest(lb, lj, rb, rj)[0] >= gap_pp
        for a1, b1, a2, b2 in ((lb, lj, rj, rt), (lj, lt, rb, rj), (lj, lt, rj, rt)):
            ok &= segment_segment_closest(a1, b1, a2, b2)[0] >= 2.0 * h
        apart[np.ix_(rows, ir)] = ok
    free = apart.reshape(*free_l.shape, *free_r.shape)
    labels, _ = ndimage.label(free)
    component = labels == labels[0, open_j, 0, open_j]
    total = e_l[:, :, None, None] + e_r[None, None]
    e_adm = np.where(component, total, np.inf)
    k = np.unravel_index(np.argmin(e_adm), e_adm.shape)
    # The reference's resolution: the largest energy change to a face neighbour of its minimum.
    steps = []
    for axis in range(4):
        for d in (-1, 1):
            m = list(k)
            m[axis] += d
            if 0 <= m[axis] < total.shape[axis]:
                steps.append(abs(float(total[tuple(m)] - total[k])))
    e_sep = sum(finger_energy_bruteforce(hand, side, obj, p, act, step=step).energy
                for side, act in ((LEFT, a[0]), (RIGHT, a[1])))
    return BruteForceHand(
        energy=float(e_adm[k]),
        q_left=np.array([Q1[k[0], k[1]], Q2[k[0], k[1]]]),
        q_right=np.array([Q1[k[2], k[3]], Q2[k[2], k[3]]]),
        resolution=max(steps),
        energy_separable=e_sep,
        feasible=True,
    )



@dataclass(frozen=True)
class StuckChain:
    """The closed chain of two fingers rolling without slipping on a disk, written out plainly
    (no derivatives): the reference for :mod:`t42_env.grip`.

    Reference configuration ``z0`` = (q_left (2), q_right (2), θ = 0) with the object's centre
    ``c0`` touching link ``links[f]`` (1 proximal, 2 distal) of each finger. Each contact's
    distance along its link follows the rolling: s = s₀ + R·(α − α₀) − σR·θ.
    """

    hand: HandParams
    radius: float
    z0: NDArray[np.float64]
    c0: NDArray[np.float64]
    links: tuple[int, int]

    def centre(self, z: NDArray[np.float64], finger: int) -> NDArray[np.float64]:
        """The object centre (2,) m that finger ``finger``'s contact places in configuration
        ``z`` (5,)."""
        side = (LEFT, RIGHT)[finger]
        h = self.hand
        q1, q2 = z[2 * finger], z[2 * finger + 1]
        base, joint, _ = finger_points(h, side, q1, q2)
        distal = self.links[finger] == 2
        start = joint if distal else base

        def link_angle(zz: NDArray[np.float64]) -> float:
            return float(zz[2 * finger] + (zz[2 * finger + 1] if distal else 0.0))

        alpha = link_angle(z)
        u = np.array([-side * np.sin(alpha), np.cos(alpha)])
        n = np.array([-side * np.cos(alpha), -np.sin(alpha)])
        b0, j0, _ = finger_points(h, side, self.z0[2 * finger], self.z0[2 * finger + 1])
        a0 = link_angle(self.z0)
        u0 = np.array([-side * np.sin(a0), np.cos(a0)])
        s0 = float(np.dot(self.c0 - (j0 if distal else b0), u0))
        s = s0 + self.radius * (alpha - a0) - side * self.radius * (z[4] - self.z0[4])
        return np.asarray(start + s * u + (self.radius + h.link_half_thickness) * n)

    def energy(self, z: NDArray[np.float64], actuation: ArrayLike) -> float:
        """The hand's energy (J): joint springs and back-driven servos of both fingers."""
        h = self.hand
        a = np.asarray(actuation, dtype=float)
        e = 0.0
        for f in range(2):
            q1, q2 = z[2 * f], z[2 * f + 1]
            e += float(h.spring_energy(q1, q2)
                       + h.actuator_energy(h.actuator_travel * a[f] - h.tendon_angle(q1, q2)))
        return e

    def minimum(self, actuation: ArrayLike, start: ArrayLike) -> NDArray[np.float64]:
        """The configuration (5,) of least energy on the chain near ``start`` (SLSQP with the
        closure c_left = c_right as the equality constraint, tight tolerance)."""
        from scipy.optimize import minimize

        res = minimize(self.energy, np.asarray(start, dtype=float), args=(actuation,),
                       method="SLSQP",
                       constraints=[{"type": "eq",
                                     "fun": lambda z: self.centre(z, 0) - self.centre(z, 1)}],
                       options={"ftol": 1e-15, "maxiter": 500})
        if not res.success:
            raise RuntimeError(f"stuck-chain minimum not found: {res.message}")
        return np.asarray(res.x)
