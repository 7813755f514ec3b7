"""Object tracking in the hand frame from an overhead camera with ArUco markers (OpenCV 5).

Markers fixed to the hand base, at known positions in the hand frame (:mod:`t42_env.hand`:
origin midway between the base joints, +y along the fingers), give a planar homography image → hand
plane each frame; the object's marker (on top of the cylinder) is mapped through it. With camera
intrinsics the detected corners are undistorted first; without them the homography alone (exact for
a distortion-free camera looking at a plane) is used. The object marker must lie in the plane of the
base markers (or the homography maps it with a parallax error proportional to its height: mount the
base markers at the height of the object's top face).

A frame in which too few base markers or no object marker is found gives an invalid result
(position NaN, quality saying why): a lost marker is reported, never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

Quality = Literal["ok", "no_frame", "base_lost", "object_lost", "bad_fit"]


@dataclass(frozen=True)
class MarkerLayout:
    """Where the markers are, in the hand frame (m), and which dictionary they come from.

    ``base``: marker id → centre (x, y) of a base marker, m; each marker is mounted upright
    (its top edge toward +y). ``base_size`` / ``object_size``: printed black-square side, m.
    Defaults are *estimates* of a practical layout: four 25 mm markers on the base plate under
    the palm and two on the mounting plate beside the fingers (markers spread around the
    workspace: with only the four under the palm, 1 px corner noise gave up to 2.8 mm error by
    extrapolation; with six, < 0.9 mm), and a 20 mm marker on an 18 mm-radius cylinder.
    """

    dictionary: str = "DICT_4X4_50"
    base: dict[int, tuple[float, float]] = field(
        default_factory=lambda: {
            1: (-0.075, -0.020),
            2: (0.075, -0.020),
            3: (-0.075, -0.060),
            4: (0.075, -0.060),
            5: (-0.095, 0.060),
            6: (0.095, 0.060),
        }
    )
    base_size: float = 0.025
    object_id: int = 10
    object_size: float = 0.020

    def __post_init__(self) -> None:
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50)")
        if len(self.base) < 1:
            raise ValueError("the layout needs at least one base marker")
        if self.object_id in self.base:
            raise ValueError(f"object marker id {self.object_id} is also a base marker id")
        if not (self.base_size > 0 and self.object_size > 0):
            raise ValueError("marker sizes must be positive (m)")

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        """The OpenCV dictionary object."""
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def base_corners(self, marker_id: int) -> NDArray[np.float64]:
        """Hand-frame corners (4, 2), m, in ArUco order (top-left, top-right, bottom-right,
        bottom-left of the upright marker)."""
        return square_corners(self.base[marker_id], self.base_size)

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "dictionary": self.dictionary,
            "base": {str(k): list(v) for k, v in self.base.items()},
            "base_size": self.base_size,
            "object_id": self.object_id,
            "object_size": self.object_size,
        }

    @classmethod
    def from_dict(cls, d: dict) -> MarkerLayout:
        """Inverse of :meth:`to_dict`."""
        return cls(
            dictionary=str(d["dictionary"]),
            base={int(k): (float(v[0]), float(v[1])) for k, v in d["base"].items()},
            base_size=float(d["base_size"]),
            object_id=int(d["object_id"]),
            object_size=float(d["object_size"]),
        )


def square_corners(center: ArrayLike, size: float) -> NDArray[np.float64]:
    """Corners (4, 2) of an upright square of side ``size`` (m) centred at ``center``: top-left,
    top-right, bottom-right, bottom-left, "top" being +y."""
    cx, cy = np.asarray(center, dtype=float)
    h = size / 2.0
    return np.array([[cx - h, cy + h], [cx + h, cy + h], [cx + h, cy - h], [cx - h, cy - h]])


@dataclass(frozen=True)
class TrackResult:
    """One frame's estimate of the object's position in the hand frame."""

    position: NDArray[np.float64]
    """Object centre (x, y), m; NaN unless ``valid``."""
    timestamp: float
    """s, the clock of whoever grabbed the frame."""
    quality: Quality
    """``"ok"`` or why not: no frame, base markers lost, object marker lost, poor fit."""
    n_base: int = 0
    """Base markers detected."""
    reprojection_px: float = float("nan")
    """RMS residual of the base-marker homography, px."""

    @property
    def valid(self) -> bool:
        """Whether ``position`` can be trusted."""
        return self.quality == "ok"


class ArucoTracker:
    """Find the object in the hand frame in camera frames (BGR or grayscale uint8 images).

    ``min_base_markers``: base markers needed for a pose (each gives 4 corners; 1 determines
    the homography exactly, 2 or more over-determine it so its residual means something).
    ``max_reprojection_px``: a worse fit is reported as ``"bad_fit"``. ``camera_matrix`` /
    ``dist_coeffs``: optional intrinsics for undistortion.

    ``object_mode="circle"`` finds the object without a marker, as the bright disk of radius
    ``object_radius`` (m): pixels brighter than ``disk_threshold`` (grey level, *estimate* for
    a white cylinder on a grey table), outer contours mapped into the hand plane, kept if their
    area is within ±35 % of πR² and they are round (4πA/P² ≥ 0.85, a square gives 0.79), and
    the centre is a least-squares circle fit to the plane contour (exact under perspective).
    """

    def __init__(
        self,
        layout: MarkerLayout | None = None,
        *,
        min_base_markers: int = 2,
        max_reprojection_px: float = 3.0,
        camera_matrix: ArrayLike | None = None,
        dist_coeffs: ArrayLike | None = None,
        object_mode: Literal["marker", "circle"] = "marker",
        object_radius: float = 0.018,
        disk_threshold: int = 200,
    ) -> None:
        if object_mode not in ("marker", "circle"):
            raise ValueError(f"object_mode must be 'marker' or 'circle', got {object_mode!r}")
        if not object_radius > 0:
            raise ValueError(f"object_radius must be > 0 m, got {object_radius!r}")
        self.object_mode = object_mode
        self.object_radius = float(object_radius)
        self.disk_threshold = int(disk_threshold)
        self.layout = layout if layout is not None else MarkerLayout()
        if not 1 <= min_base_markers <= len(self.layout.base):
            raise ValueError(
                f"min_base_markers must be in [1, {len(self.layout.base)}] (the layout's base "
                f"markers), got {min_base_markers}"
            )
        self.min_base_markers = min_base_markers
        self.max_reprojection_px = float(max_reprojection_px)
        self.camera_matrix = None if camera_matrix is None else np.asarray(camera_matrix, float)
        self.dist_coeffs = None if dist_coeffs is None else np.asarray(dist_coeffs, float)
        if self.camera_matrix is not None and self.camera_matrix.shape != (3, 3):
            raise ValueError(f"camera_matrix must be 3×3, got {self.camera_matrix.shape}")
        params = cv2.aruco.DetectorParameters()
        # Sub-pixel corners: the accuracy target (≤ 1 mm) is about 2–3 px at usual distances.
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(self.layout.aruco_dictionary(), params)
        self.last_homography: NDArray[np.float64] | None = None
        """Image → hand plane (m) homography of the last frame with a base pose."""

    def detect_markers(self, frame: NDArray[np.uint8]) -> dict[int, NDArray[np.float64]]:
        """Marker id → image corners (4, 2), px (undistorted if intrinsics are set).

        OpenCV 5 returns ``corners`` as a tuple of (1, 4, 2) arrays and ``ids`` with shape (N,)
        (an empty (0,) array when nothing is found).
        """
        if frame is None or not isinstance(frame, np.ndarray) or frame.ndim not in (2, 3):
            raise ValueError("frame must be an image array (H, W) or (H, W, 3)")
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        ids = np.asarray(ids).reshape(-1) if ids is not None else np.zeros(0, int)
        out: dict[int, NDArray[np.float64]] = {}
        for marker_id, c in zip(ids.tolist(), corners, strict=True):
            pts = self._undistort(np.asarray(c, dtype=np.float64).reshape(4, 2))
            if marker_id in out:  # the same id twice: ambiguous, drop both
                out[marker_id] = np.full((4, 2), np.nan)
            else:
                out[marker_id] = pts
        return {k: v for k, v in out.items() if np.all(np.isfinite(v))}

    def _undistort(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """Image points (N, 2) → ideal pinhole pixels (unchanged without intrinsics)."""
        if self.camera_matrix is None:
            return pts
        return cv2.undistortPoints(pts.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs,
                                   P=self.camera_matrix).reshape(-1, 2)

    def find_disk(self, frame: NDArray[np.uint8],
                  h_img_to_plane: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Centre (m) of the object's disk in the hand plane, or None (see the class doc)."""
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        _, mask = cv2.threshold(gray, self.disk_threshold, 255, cv2.THRESH_BINARY)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        want = np.pi * self.object_radius**2
        best, best_err = None, np.inf
        for c in contours:
            if len(c) < 12:
                continue
            pts = apply_homography(h_img_to_plane, self._undistort(c.reshape(-1, 2).astype(float)))
            area = abs(cv2.contourArea(pts.astype(np.float32)))
            perimeter = float(np.sum(np.linalg.norm(np.diff(pts, axis=0, append=pts[:1]),
                                                    axis=1)))
            if not (0.65 * want <= area <= 1.35 * want) or perimeter <= 0:
                continue
            if 4 * np.pi * area / perimeter**2 < 0.85:
                continue
            # Kåsa fit: x² + y² = 2ax + 2by + c is linear in (a, b, c).
            a_mat = np.c_[2 * pts, np.ones(len(pts))]
            sol, *_ = np.linalg.lstsq(a_mat, np.sum(pts**2, axis=1), rcond=None)
            err = abs(area - want)
            if err < best_err:
                best, best_err = sol[:2], err
        return best

    def locate(self, frame: NDArray[np.uint8] | None, timestamp: float = 0.0) -> TrackResult:
        """The object's hand-frame position in ``frame`` (None = the camera gave no frame)."""
        nan = np.full(2, np.nan)
        if frame is None:
            return TrackResult(nan, timestamp, "no_frame")
        markers = self.detect_markers(frame)
        base_ids = [i for i in self.layout.base if i in markers]
        if len(base_ids) < self.min_base_markers:
            return TrackResult(nan, timestamp, "base_lost", n_base=len(base_ids))
        img = np.concatenate([markers[i] for i in base_ids])
        plane = np.concatenate([self.layout.base_corners(i) for i in base_ids])
        h_img_to_plane, _ = cv2.findHomography(img, plane, 0)
        if h_img_to_plane is None:
            return TrackResult(nan, timestamp, "bad_fit", n_base=len(base_ids))
        h_plane_to_img = np.linalg.inv(h_img_to_plane)
        residual = apply_homography(h_plane_to_img, plane) - img
        rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
        if not rms <= self.max_reprojection_px:
            return TrackResult(nan, timestamp, "bad_fit", len(base_ids), rms)
        self.last_homography = h_img_to_plane
        if self.object_mode == "circle":
            disk = self.find_disk(frame, h_img_to_plane)
            if disk is None:
                return TrackResult(nan, timestamp, "object_lost", len(base_ids), rms)
            return TrackResult(disk, timestamp, "ok", len(base_ids), rms)
        if self.layout.object_id not in markers:
            return TrackResult(nan, timestamp, "object_lost", len(base_ids), rms)
        # Map the corners, then average in the plane: the mean of image corners is not the
        # projected centre under perspective.
        obj = apply_homography(h_img_to_plane, markers[self.layout.object_id]).mean(axis=0)
        return TrackResult(obj, timestamp, "ok", len(base_ids), rms)


def apply_homography(h: NDArray[np.float64], pts: ArrayLike) -> NDArray[np.float64]:
    """Map points (N, 2) through a 3×3 homography."""
    p = np.asarray(pts, dtype=float).reshape(-1, 2)
    q = np.c_[p, np.ones(len(p))] @ np.asarray(h, float).T
    return q[:, :2] / q[:, 2:3]
