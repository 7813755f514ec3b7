"""One finger's energy, force and configuration over the workspace, for a fine range of commands.

Where the fingers do not touch each other, the hand's energy is the sum of two finger energies,
each depending on its own actuator only (:mod:`t42_env.energy`):
M_(aL, aR)(p) = E_L(p; aL) + E_R(p; aR). A :class:`FingerField` holds the
left finger's E, γ = −∇E and equilibrium configuration q on a grid of object positions × a grid
of actuator values; the right finger is its mirror image (E_R(x, y; a) = E_L(−x, y; a), same
joint angles). Interpolated (bilinear in position, linear in the command) it answers what the
100-map library cannot: the force and the finger configuration at *any* actuation pair, such
as the ones a real servo passes through, or the ones the recorded hand held.

**Only where the fingers do not touch each other.** The fields are separable by construction:
where the two fingers' own equilibria would interpenetrate, the hand's true equilibrium is the
coupled one of :mod:`t42_env.contact` (what the library stores), and this module's energy, force,
configuration and caged test are the separable approximation — the fingers drawn inside each
other. :meth:`FingerField.finger_contact` says where that is, so a caller can tell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.contact import GAP_TOLERANCE, interpenetration
from t42_env.energy import caged, finger_equilibrium
from t42_env.hand import LEFT, RIGHT, HandParams
from t42_env.maps import (
    DEFAULT_GRID_SPACING,
    blend_defined,
    energy_gradient,
    normalize_inputs,
    workspace_axes,
)

Array = NDArray[np.float64]

DEFAULT_FIELD_ACTUATIONS: tuple[float, ...] = tuple(round(0.02 * k, 10) for k in range(36))
"""Actuator values 0, 0.02, …, 0.70 (a finger is fully closed or back-driven well before 0.7
with the identified transmission, so the range covers every distinct physical state)."""


@dataclass(frozen=True, eq=False)
class FingerField:
    """The left finger's fields on ``xs`` × ``ys`` (m) for actuator values ``values`` (A,).

    ``energy`` (A, nx, ny) J and ``q`` (A, nx, ny, 2) rad, NaN where the object cannot be placed
    (it overlaps the palm or the open finger); ``gradient`` (A, 2, nx, ny) γ = −∇E, N.
    """

    hand: HandParams
    object_radius: float
    xs: Array
    ys: Array
    values: Array
    energy: Array
    gradient: Array
    q: Array

    @classmethod
    def build(
        cls,
        hand: HandParams,
        object_radius: float,
        *,
        grid_spacing: float = DEFAULT_GRID_SPACING,
        values: ArrayLike = DEFAULT_FIELD_ACTUATIONS,
    ) -> FingerField:
        """Solve the left finger on the library's workspace grid for every value (m, [0, 1])."""
        # The library's own normalisation and checks, so a field and a library built for the
        # same parameters share their grid exactly.
        object_radius, grid_spacing, v = normalize_inputs(object_radius, grid_spacing, values)
        if v.size < 2:
            raise ValueError(f"a field interpolates between ≥ 2 actuator values, got {values!r}")
        xs, ys = workspace_axes(hand, object_radius, grid_spacing)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        p = np.stack([X.ravel(), Y.ravel()], axis=-1)
        eq = finger_equilibrium(hand, LEFT, object_radius, p, v)
        shape = (v.size, xs.size, ys.size)
        energy = eq.energy.reshape(shape)
        return cls(
            hand=hand,
            object_radius=float(object_radius),
            xs=xs,
            ys=ys,
            values=v,
            energy=energy,
            gradient=energy_gradient(energy, xs, ys),
            q=eq.q.reshape(*shape, 2),
        )

    # ------------------------------------------------------------------ interpolation
    def _weights(self, side: int, xy: Array, a: Array) -> tuple[tuple[Array, ...], Array]:
        """Indices (k, i, j) of the lower corner and the 8 trilinear weights (..., 2, 2, 2)
        [dk, di, dj] for finger ``side`` at positions xy (..., 2) and commands a (...)."""
        p = np.asarray(xy, dtype=float)
        x = p[..., 0] if side == LEFT else -p[..., 0]
        h = self.xs[1] - self.xs[0]
        fx = (x - self.xs[0]) / h
        fy = (p[..., 1] - self.ys[0]) / (self.ys[1] - self.ys[0])
        av = np.asarray(a, dtype=float)
        kf = np.interp(av, self.values, np.arange(self.values.size))
        i0 = np.clip(np.floor(fx).astype(int), 0, self.xs.size - 2)
        j0 = np.clip(np.floor(fy).astype(int), 0, self.ys.size - 2)
        k0 = np.clip(np.floor(kf).astype(int), 0, self.values.size - 2)
        tx = np.clip(fx - i0, 0.0, 1.0)[..., None, None, None]
        ty = np.clip(fy - j0, 0.0, 1.0)[..., None, None, None]
        tk = np.clip(kf - k0, 0.0, 1.0)[..., None, None, None]
        d = np.array([0.0, 1.0])
        w = ((1 - tk) + (2 * tk - 1) * d[:, None, None]) * ((1 - tx) + (2 * tx - 1) * d[:, None])
        w = w * ((1 - ty) + (2 * ty - 1) * d)
        return (k0, i0, j0), w

    def _blend(self, field: Array, side: int, xy: Array, a: Array) -> Array:
        """Trilinear interpolation of ``field`` (A, nx, ny, ...) skipping NaN corners."""
        (k0, i0, j0), w = self._weights(side, xy, a)
        dk = np.array([0, 1])[:, None, None]
        di = np.array([0, 1])[:, None]
        dj = np.array([0, 1])
        corners = field[k0[..., None, None, None] + dk, i0[..., None, None, None] + di,
                        j0[..., None, None, None] + dj]  # (..., 2, 2, 2, *rest)
        return blend_defined(corners, w, corner_axes=3, value_axes=field.ndim - 3)

    def finger_energy(self, side: int, xy: ArrayLike, a: ArrayLike) -> Array:
        """Energy (J) of finger ``side`` at object positions xy (..., 2) m, commands a (...)."""
        return self._blend(self.energy, side, np.asarray(xy, float), np.asarray(a, float))

    def finger_force(self, side: int, xy: ArrayLike, a: ArrayLike) -> Array:
        """γ (..., 2), N, that finger ``side`` pushes the object with."""
        g = np.moveaxis(self.gradient, 1, -1)  # (A, nx, ny, 2)
        out = self._blend(g, side, np.asarray(xy, float), np.asarray(a, float))
        if side == RIGHT:
            out = out * np.array([-1.0, 1.0])
        return out

    def finger_configuration(self, side: int, xy: ArrayLike, a: ArrayLike) -> Array:
        """Equilibrium (q1, q2) (..., 2), rad, of finger ``side`` (mirror: same joint angles)."""
        return self._blend(self.q, side, np.asarray(xy, float), np.asarray(a, float))

    def hand_force(self, xy: ArrayLike, actuation: ArrayLike) -> Array:
        """γ (..., 2), N, of the whole hand at positions xy (..., 2) and pairs (..., 2)."""
        act = np.asarray(actuation, dtype=float)
        return (self.finger_force(LEFT, xy, act[..., 0])
                + self.finger_force(RIGHT, xy, act[..., 1]))

    def hand_configuration(self, xy: ArrayLike, actuation: ArrayLike) -> Array:
        """Both fingers' equilibrium (..., 2 fingers (left, right), 2 joints), rad, at positions
        xy (..., 2) and pairs (..., 2)."""
        p = np.asarray(xy, dtype=float)
        act = np.asarray(actuation, dtype=float)
        return np.stack([self.finger_configuration(LEFT, p, act[..., 0]),
                         self.finger_configuration(RIGHT, p, act[..., 1])], axis=-2)

    def finger_contact(self, xy: ArrayLike, actuation: ArrayLike, *,
                       configuration: Array | None = None) -> NDArray[np.bool_]:
        """Where the fingers' own equilibria interpenetrate at positions xy (..., 2) and pairs
        (..., 2): there the hand's equilibrium couples the fingers (:mod:`t42_env.contact`) and
        this field's separable answers are approximations."""
        p = np.asarray(xy, dtype=float)
        q = self.hand_configuration(p, actuation) if configuration is None else configuration
        gap = interpenetration(self.hand, q[..., 0, :], q[..., 1, :])
        return np.isfinite(gap) & (gap < -GAP_TOLERANCE)

    def is_caged(self, xy: ArrayLike, actuation: ArrayLike, *,
                 configuration: Array | None = None) -> NDArray[np.bool_]:
        """Whether the object at xy (..., 2) is caged by the hand holding pairs (..., 2);
        ``configuration`` is :meth:`hand_configuration` there, if the caller has it already.
        Separable: where :meth:`finger_contact`, the fingers tested may overlap."""
        p = np.asarray(xy, dtype=float)
        q = self.hand_configuration(p, actuation) if configuration is None else configuration
        ql, qr = q[..., 0, :], q[..., 1, :]
        ok = np.isfinite(ql).all(-1) & np.isfinite(qr).all(-1)
        out = np.zeros(ok.shape, dtype=bool)
        out[ok] = caged(self.hand, self.object_radius, p[ok], ql[ok], qr[ok])
        return out
