"""Object shapes: the geometry of the caged object, one class per shape.

The energy model (:mod:`t42_env.energy`), the brute-force references (:mod:`t42_env.reference`)
and the map grid (:func:`t42_env.maps.workspace_axes`) ask the object only what
:class:`ObjectShape` declares; :class:`Disk` (the paper's cylinder seen from above) is the one
implementation. Positions are the object's reference point (the disk's centre) in the hand frame,
m; link directions are angles from +y toward +x, rad; links are capsules (axis segment +
half-thickness h).

What a new shape (e.g. a convex polygon) implements:

* :meth:`~ObjectShape.capsule_clearance` — the gap between the object's surface and a capsule
  (negative: overlap); the caged flood fill, the brute-force finger and the contact test use it;
* :meth:`~ObjectShape.link_cone` — the directions in which a link pivoting at a point overlaps
  the object, as one interval (centre, half-width). The finger solver's column sweep rests on
  this being *one* interval, which holds for any convex object (the directions of the convex
  set object ⊕ h-ball ∩ reach-ball seen from a point outside it);
* :meth:`~ObjectShape.passage_width` — the narrowest gap between two link axes the object slips
  through: the caged test's seal;
* :attr:`~ObjectShape.palm_height` — the lowest reference-point height (the palm is a wall at
  y = 0); :attr:`~ObjectShape.bounding_radius` — the farthest surface point from the reference
  point (raster extents);
* :meth:`~ObjectShape.check_fits` — ``ValueError`` unless the object fits between the fingers
  opened as far as they go.

What assumes a rotation-invariant (round) shape and must grow with a non-round one: the object's
pose is its position only — its energy does not depend on its orientation, so maps, gradients,
the graph and the dynamics are over (x, y), and an object that can turn needs a θ axis in the
maps (or a fixed orientation, which then is part of the shape). The right finger is solved as the
mirror image of the left one (:func:`t42_env.energy.compute_maps` and ``_canonical``), which
needs a shape symmetric about its vertical axis. Outside the solver, the library stores and keys
the object by ``object_radius`` (:class:`t42_env.maps.EnergyMapLibrary`, its cache key), and
the flow dynamics' palm wall, the renderer and the figures draw or use a disk of that radius.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from t42_env.geometry import angle_from_y, contact_half_width, point_segment_distance

if TYPE_CHECKING:
    from t42_env.hand import HandParams

Array = NDArray[np.float64]


class ObjectShape(ABC):
    """The caged object's geometry as the solver needs it (SI; see the module docstring)."""

    @property
    @abstractmethod
    def palm_height(self) -> float:
        """Height (m) of the reference point when the object rests on the palm: y ≥ this."""

    @property
    @abstractmethod
    def bounding_radius(self) -> float:
        """Distance (m) from the reference point to the object's farthest surface point."""

    @abstractmethod
    def capsule_clearance(
        self, position: ArrayLike, a: ArrayLike, b: ArrayLike, half_thickness: float
    ) -> Array:
        """Gap (m) between the object at ``position`` and the capsule of axis [a, b] and
        half-thickness ``half_thickness`` (m); negative where they overlap. All broadcast
        (..., 2)."""

    @abstractmethod
    def link_cone(
        self, offset: ArrayLike, length: float, half_thickness: float
    ) -> tuple[Array, Array]:
        """Directions in which a link pivoting at a point overlaps the object.

        ``offset`` (..., 2) is the object's position relative to the pivot, m; the link has
        axis ``length`` and half-thickness ``half_thickness``, m. Returns (centre, half_width),
        rad: the link pointing at angle φ (from +y) overlaps the object iff |φ − centre| <
        half_width (wrapped). half_width is π where the pivot itself is inside the object's
        reach and NaN where no direction reaches it.
        """

    @abstractmethod
    def passage_width(self, half_thickness: float) -> float:
        """Narrowest gap (m) between two link axes (links of half-thickness h) that the object
        can pass through."""

    @abstractmethod
    def check_fits(self, hand: HandParams) -> None:
        """Raise ``ValueError`` unless the object fits between ``hand``'s fingers opened to
        their outward limit (else there is no valid position for it)."""


@dataclass(frozen=True)
class Disk(ObjectShape):
    """A disk of ``radius`` R (m) — the cylinder of the paper, seen from above — centred at its
    position. Round, so its energy does not depend on its orientation."""

    radius: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(
                f"object radius must be a positive finite number of metres, got {self.radius!r}"
            )

    @classmethod
    def fitting(cls, hand: HandParams, radius: float) -> Disk:
        """The disk of ``radius`` (m) if it fits ``hand`` (0 < R < max_object_radius), else
        ``ValueError`` naming the allowed range."""
        r_max = hand.max_object_radius()
        if not (np.isfinite(radius) and 0.0 < radius < r_max):
            raise ValueError(
                f"object_radius must be in (0, {r_max:.4f}) m — it has to fit between the "
                f"fingers opened to their outward limit — got {radius!r} m"
            )
        return cls(radius)

    def check_fits(self, hand: HandParams) -> None:
        """See :meth:`fitting`: R < :meth:`HandParams.max_object_radius`."""
        self.fitting(hand, self.radius)

    @property
    def palm_height(self) -> float:
        """R: the centre stays a radius above the palm."""
        return self.radius

    @property
    def bounding_radius(self) -> float:
        """R."""
        return self.radius

    def inflated_radius(self, half_thickness: float) -> float:
        """R + h, m: a capsule of half-thickness h touches the disk iff its axis comes within
        R + h of the centre, so contact reduces to distances to the link axes."""
        return self.radius + half_thickness

    def capsule_clearance(
        self, position: ArrayLike, a: ArrayLike, b: ArrayLike, half_thickness: float
    ) -> Array:
        """Distance from the centre to the axis [a, b], less R and h, m."""
        p, a, b = (np.asarray(v, dtype=float) for v in (position, a, b))
        return point_segment_distance(p, a, b) - self.radius - half_thickness

    def link_cone(
        self, offset: ArrayLike, length: float, half_thickness: float
    ) -> tuple[Array, Array]:
        """Centred on the direction to the disk's centre, of the half-width at which the link
        axis comes within R + h of it (:func:`t42_env.geometry.contact_half_width`)."""
        d = np.asarray(offset, dtype=float)
        distance = np.linalg.norm(d, axis=-1)
        half_width = contact_half_width(distance, length, self.inflated_radius(half_thickness))
        return angle_from_y(d), half_width

    def passage_width(self, half_thickness: float) -> float:
        """2(R + h): the disk slips between two capsules iff their axes are that far apart."""
        return 2.0 * self.inflated_radius(half_thickness)


def as_object(shape: float | ObjectShape) -> ObjectShape:
    """``shape`` itself, or a :class:`Disk` of that radius (m): the public physics functions take
    either, so callers that pass a radius keep working."""
    if isinstance(shape, ObjectShape):
        return shape
    return Disk(shape)


__all__ = ["Disk", "ObjectShape", "as_object"]
