"""Pad carry: how an object held between two sticking finger pads moves when the servos turn.

The energy maps say where the object would go if nothing held it but the fingers' normal
forces (the paper's frictionless premise). On the real T42 the object sits squeezed between two
rubber pads and goes where the pads take it: it moves when the actuation changes and stays put
when it does not. This module is that physics, inside the energy framework.

**The stuck grasp.** With both fingers touching the object and friction keeping the pads from
slipping, the fingers and the object form one closed chain. Each contact rolls without
slipping: the object's centre stays at R + h from the touching link's axis, and the contact
point moves along the link by R times the object's rotation relative to the link. The unknowns
z = (q_left, q_right, θ) — four joint angles and the object's rotation — are tied by the
closure c_left(z) = c_right(z) (both contacts place the same centre), so the chain has three
degrees of freedom, and it settles where the hand's energy E(q; a) (joint springs and the
back-driven servos, :mod:`t42_env.energy`'s finger energy) is least on that manifold.

**The carry.** When the actuation changes by Δa, the chain's minimum moves. To first order
(the chain's stiffness at the current configuration, including the geometric stiffness of the
constraint under its force), the object's centre moves by Δc = C Δa: the *carry matrix*
C = ∂c/∂a (m per unit of normalized actuation, column f for finger f), evaluated at the hand's
frictionless equilibrium for the object's position (the configuration the maps store; the
finger angles it predicts are the recorded ones within a few degrees). The carry is
rate-independent: no actuation change, no motion.

**Where it holds** (``gripped``): both fingers touch the object (within
:data:`CONTACT_TOLERANCE`), the closure's Jacobian has full rank, and the chain's reduced
Hessian is positive definite (a stuck grasp that is unstable rolls out of it). Elsewhere — one
finger pushing alone, or no stable grasp — the pads cannot hold the object, and the dynamics
let it slide down the energy landscape (:mod:`t42_env.dynamics`).

Approximations, each a model choice: one contact per finger (the distal link where it
touches, else the proximal one); the fingers' contact with each other and the joint limits do
not enter the chain; the pads never slip while both touch (their friction cone is not checked);
a rigid (torque-limited) servo enters as a very stiff one (:data:`RIGID_SERVO_STIFFNESS`).
The object is a disk (its radius is all the chain needs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.energy import map_chunks
from t42_env.geometry import point_segment_distance
from t42_env.hand import LEFT, RIGHT, HandParams, finger_points
from t42_env.objects import ObjectShape, as_object

Array = NDArray[np.float64]

CONTACT_TOLERANCE = 1e-4
"""m: a link touches the object where its axis is within R + h + this of the object's centre
(the equilibrium solver puts touching links at exactly R + h)."""
RIGID_SERVO_STIFFNESS = 1.0e4
"""N·m/rad: the stiffness a rigid (torque-limited, holding) servo enters the chain with — a
penalty on the tendon constraint, four orders of magnitude above the joint springs."""
CHUNK = 65536
"""Cells per chunk of :func:`carry_maps` (bounds the temporaries to tens of MB)."""
STABLE_CURVATURE = 1e-9
"""The stuck chain's least curvature must exceed this share of its largest: a chain some
direction does not resist is not a stable grasp."""
NOT_TOUCHING, PROXIMAL, DISTAL = 0, 1, 2
"""Which link of a finger touches the object (:func:`touching_links`)."""


@dataclass(frozen=True)
class GripResponse:
    """The stuck grasp's first-order response at N object positions.

    ``carry`` (N, 2, 2) m per unit actuation: column f is ∂c/∂a_f, the object centre's motion
    per unit of finger f's command (0 where not gripped); ``roll`` (N, 2) rad per unit
    actuation: the object's rotation ∂θ/∂a_f (counter-clockwise positive); ``gripped`` (N,).
    """

    carry: Array
    roll: Array
    gripped: NDArray[np.bool_]


def touching_links(hand: HandParams, radius: float | ObjectShape, xy: ArrayLike,
                   q_left: ArrayLike, q_right: ArrayLike) -> NDArray[np.int8]:
    """(N, 2) which link of each finger (left, right) touches the object at ``xy`` (N, 2) m in
    configurations ``q_left``/``q_right`` (N, 2) rad: :data:`DISTAL` where the distal link does,
    else :data:`PROXIMAL` where the proximal one does, else :data:`NOT_TOUCHING`."""
    obj = as_object(radius)
    p = np.asarray(xy, dtype=float)
    reach = obj.radius + hand.link_half_thickness + CONTACT_TOLERANCE
    out = []
    for side, q in ((LEFT, q_left), (RIGHT, q_right)):
        q = np.asarray(q, dtype=float)
        base, joint, tip = finger_points(hand, side, q[..., 0], q[..., 1])
        with np.errstate(invalid="ignore"):
            distal = point_segment_distance(p, joint, tip) <= reach
            proximal = point_segment_distance(p, base, joint) <= reach
        out.append(np.where(distal, DISTAL, np.where(proximal, PROXIMAL, NOT_TOUCHING)))
    return np.stack(out, axis=-1).astype(np.int8)


def _actuator_curvature(hand: HandParams, backdrive: Array) -> tuple[Array, Array]:
    """U'(Δθ) (N·m) and U''(Δθ) (N·m/rad) of the hand's actuator (saturating quadratic form:
    ½KΔθ² up to τ/K, then linear; 0 for a slack tendon)."""
    k, tau = hand.actuator.saturating_quadratic()
    if not np.isfinite(k):  # a rigid servo: holding at Δθ = 0, slipping at τ beyond
        holding = np.abs(backdrive) <= 1e-9
        return (np.where(backdrive > 1e-9, tau, 0.0),
                np.where(holding, RIGID_SERVO_STIFFNESS, 0.0))
    d_sat = tau / k
    slope = np.where(backdrive <= 0.0, 0.0, np.where(backdrive <= d_sat, k * backdrive, tau))
    curvature = np.where((backdrive > 0.0) & (backdrive <= d_sat), k, 0.0)
    return slope, curvature


def _contact_kinematics(hand: HandParams, radius: float, side: int, c: Array, q: Array,
                        link: NDArray[np.int8]) -> tuple[Array, Array]:
    """The centre the rolling contact of finger ``side`` places, differentiated at the current
    configuration: Jacobian (N, 2, 3) and Hessian (N, 2, 3, 3) of c with respect to
    (q1, q2, θ). ``link`` (N,) is 1 (proximal) or 2 (distal).

    With α the touching link's angle (q1, or q1 + q2), u its direction, n its inward normal and
    s the contact's distance along it from the link's start S: c = S + s·u + (R + h)·n, where
    rolling makes s = s₀ + R·(α − α₀) − σR·(θ − θ₀) (σ = −1 left, +1 right). Since ∂u/∂α = n
    and ∂n/∂α = −u: ∂c/∂α = s·n − h·u, ∂²c/∂α² = (R − h)·n − s·u, ∂²c/∂α∂θ = −σR·n,
    ∂c/∂θ = −σR·u; the distal link's start moves with q1 (∂S/∂q1 = L1·n₁, ∂²S/∂q1² = −L1·u₁).
    """
    sg = float(side)
    h, b, l1 = hand.link_half_thickness, hand.base_half_separation, hand.proximal_length
    q1, q2 = q[:, 0], q[:, 1]
    distal = link == DISTAL
    alpha = np.where(distal, q1 + q2, q1)
    u = np.stack([-sg * np.sin(alpha), np.cos(alpha)], axis=-1)
    n = np.stack([-sg * np.cos(alpha), -np.sin(alpha)], axis=-1)
    u1 = np.stack([-sg * np.sin(q1), np.cos(q1)], axis=-1)
    n1 = np.stack([-sg * np.cos(q1), -np.sin(q1)], axis=-1)
    start = np.array([sg * b, 0.0]) + np.where(distal[:, None], l1 * u1, 0.0)
    s = np.sum((c - start) * u, axis=-1)
    e_alpha = np.stack([np.ones(q1.shape), distal.astype(float)], axis=-1)  # ∂α/∂(q1, q2)
    dc_alpha = s[:, None] * n - h * u
    jac = np.empty((c.shape[0], 2, 3))
    jac[:, :, 0] = dc_alpha + np.where(distal[:, None], l1 * n1, 0.0)
    jac[:, :, 1] = dc_alpha * e_alpha[:, 1:]
    jac[:, :, 2] = -sg * radius * u
    d2_alpha = (radius - h) * n - s[:, None] * u
    hess = np.zeros((c.shape[0], 2, 3, 3))
    for i in range(2):
        for j in range(2):
            hess[:, :, i, j] = d2_alpha * (e_alpha[:, i] * e_alpha[:, j])[:, None]
        hess[:, :, i, 2] = hess[:, :, 2, i] = -sg * radius * n * e_alpha[:, i : i + 1]
    hess[:, :, 0, 0] += np.where(distal[:, None], -l1 * u1, 0.0)
    return jac, hess


def pad_carry(hand: HandParams, radius: float | ObjectShape, xy: ArrayLike, q_left: ArrayLike,
              q_right: ArrayLike, actuation: ArrayLike) -> GripResponse:
    """The stuck grasp's response (:class:`GripResponse`) at object positions ``xy`` (N, 2) m,
    with the fingers in ``q_left``/``q_right`` (N, 2) rad (the frictionless equilibria) under
    actuation pairs ``actuation`` (N, 2) or (2,). See the module docstring."""
    obj = as_object(radius)
    r = obj.radius
    c = np.asarray(xy, dtype=float).reshape(-1, 2)
    ql = np.asarray(q_left, dtype=float).reshape(-1, 2)
    qr = np.asarray(q_right, dtype=float).reshape(-1, 2)
    a = np.broadcast_to(np.asarray(actuation, dtype=float), c.shape)
    n_cells = c.shape[0]
    carry = np.zeros((n_cells, 2, 2))
    roll = np.zeros((n_cells, 2))
    links = touching_links(hand, obj, c, ql, qr)
    ok = np.all(links != NOT_TOUCHING, axis=1) & np.isfinite(ql).all(1) & np.isfinite(qr).all(1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return GripResponse(carry, roll, ok)
    c, ql, qr, a, links = c[idx], ql[idx], qr[idx], a[idx], links[idx]
    n = idx.size
    pulleys = np.array([hand.proximal_pulley_radius, hand.distal_pulley_radius]) / hand.spool_radius
    springs = (np.array([hand.proximal_spring, hand.distal_spring]) if hand.joint_springs
               else np.zeros(2))
    rest = hand.rest_configuration
    # z = (qL1, qL2, qR1, qR2, θ); the closure g = c_left − c_right.
    jac_g = np.zeros((n, 2, 5))
    hess_e = np.zeros((n, 5, 5))
    grad_e = np.zeros((n, 5))
    e_za = np.zeros((n, 5, 2))  # ∂(∇E)/∂a_f
    hess_c = []
    jac_left = None
    for f, (side, q) in enumerate(((LEFT, ql), (RIGHT, qr))):
        jac, hess = _contact_kinematics(hand, r, side, c, q, links[:, f])
        sign = 1.0 if f == 0 else -1.0
        jac_g[:, :, 2 * f : 2 * f + 2] = sign * jac[:, :, :2]
        jac_g[:, :, 4] += sign * jac[:, :, 2]
        hess_c.append(sign * hess)
        if f == 0:
            jac_left = jac
        backdrive = hand.actuator_travel * a[:, f] - hand.tendon_angle(q[:, 0], q[:, 1])
        slope, curvature = _actuator_curvature(hand, backdrive)
        grad_e[:, 2 * f : 2 * f + 2] = springs * (q - rest) - slope[:, None] * pulleys
        hess_e[:, 2 * f : 2 * f + 2, 2 * f : 2 * f + 2] = (
            np.diag(springs) + curvature[:, None, None] * np.outer(pulleys, pulleys))
        e_za[:, 2 * f : 2 * f + 2, f] = -curvature[:, None] * hand.actuator_travel * pulleys
    # The closure's force λ (N): the least-squares multiplier of ∇E + Aᵀλ = 0 (the frictionless
    # equilibrium is not the stuck chain's, the pads' friction holds the difference).
    jjt = jac_g @ np.transpose(jac_g, (0, 2, 1))
    rank_ok = np.linalg.det(jjt) > 1e-14 * np.einsum("nii->n", jjt) ** 2
    jjt[~rank_ok] = np.eye(2)
    lam = -np.linalg.solve(jjt, (jac_g @ grad_e[..., None]))[..., 0]
    hess = hess_e.copy()
    for f in range(2):
        geo = np.einsum("nc,ncij->nij", lam, hess_c[f])
        block = [2 * f, 2 * f + 1, 4]
        hess[:, np.ix_(block, block)[0], np.ix_(block, block)[1]] += geo
    # Reduced to the chain's three degrees of freedom: the null space of the closure.
    _, _, vt = np.linalg.svd(jac_g)
    basis = np.transpose(vt[:, 2:, :], (0, 2, 1))  # (n, 5, 3)
    reduced = np.transpose(basis, (0, 2, 1)) @ hess @ basis
    reduced = 0.5 * (reduced + np.transpose(reduced, (0, 2, 1)))
    finite = np.isfinite(reduced).all(axis=(1, 2))
    reduced[~finite] = np.eye(3)
    eig = np.linalg.eigvalsh(reduced)
    # Positive definite, not merely semi-definite: a chain that some direction does not resist
    # (no springs, a slack or saturated servo) has no unique minimum to carry the object to.
    stable = rank_ok & finite & (eig[:, 0] > STABLE_CURVATURE * np.maximum(eig[:, -1], 1e-300))
    reduced[~stable] = np.eye(3)
    force = np.transpose(basis, (0, 2, 1)) @ e_za  # (n, 3, 2)
    dz = -basis @ np.linalg.solve(reduced, force)  # (n, 5, 2)
    dz_left = dz[:, [0, 1, 4], :]
    carry[idx] = np.where(stable[:, None, None], jac_left @ dz_left, 0.0)
    roll[idx] = np.where(stable[:, None], dz[:, 4, :], 0.0)
    gripped = np.zeros(n_cells, dtype=bool)
    gripped[idx] = stable
    return GripResponse(carry, roll, gripped)


def carry_maps(hand: HandParams, radius: float | ObjectShape, xs: Array, ys: Array,
               actuations: Array, caged: NDArray[np.bool_], q_left: Array, q_right: Array
               ) -> tuple[Array, NDArray[np.bool_]]:
    """:func:`pad_carry` at every caged cell of a library's grid: ``carry`` (L, nx, ny, 2, 2)
    m per unit actuation (0 where not gripped) and ``gripped`` (L, nx, ny), from the stored
    equilibria ``q_left``/``q_right`` (L, nx, ny, 2) rad under pairs ``actuations`` (L, 2).
    Made exactly mirror symmetric (:func:`mirror_symmetric`) where the grid and the pairs are."""
    n_maps, nx, ny = caged.shape
    carry = np.zeros((n_maps, nx, ny, 2, 2))
    gripped = np.zeros((n_maps, nx, ny), dtype=bool)
    cells = np.argwhere(caged)  # (K, 3): map, i, j

    def chunk(part: slice) -> None:  # numpy's batched solves release the GIL: one per core
        l, i, j = cells[part].T
        xy = np.column_stack([xs[i], ys[j]])
        res = pad_carry(hand, radius, xy, q_left[l, i, j], q_right[l, i, j], actuations[l])
        carry[l, i, j] = res.carry
        gripped[l, i, j] = res.gripped

    map_chunks(chunk, cells.shape[0], CHUNK)
    return mirror_symmetric(carry, gripped, xs, actuations)


def mirror_symmetric(carry: Array, gripped: NDArray[np.bool_], xs: Array, actuations: Array
                     ) -> tuple[Array, NDArray[np.bool_]]:
    """The carry and grip of a hand whose right finger is its left one mirrored, made exactly
    so: each cell's carry is the mean of its own and its mirror cell's mirrored (x negated, the
    fingers' columns swapped), gripped where both are. They differ only where the coupled
    fingers break the symmetry themselves — on the centre line under (a, a) the arch chooses
    one of two mirror-image configurations, whose carries are mirror images: their mean is the
    symmetric response. Unchanged where the grid or the pairs are not mirror symmetric."""
    from t42_env.actions import actuation_pairs, mirror_action

    values = np.unique(actuations[:, 0])
    if not (np.allclose(xs, -xs[::-1], rtol=0.0, atol=1e-12)
            and values.size ** 2 == actuations.shape[0]
            and np.array_equal(actuations, actuation_pairs(values))):
        return carry, gripped
    m = mirror_action(np.arange(actuations.shape[0]), values)
    flip = np.array([[-1.0], [1.0]])  # negate the x row of each carry matrix
    mirrored = carry[m, ::-1][..., ::-1] * flip
    return 0.5 * (carry + mirrored), gripped & gripped[m, ::-1]
