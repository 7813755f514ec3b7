"""A synthetic overhead camera: renders the hand plane with its ArUco markers and the object.

Frames are rendered through a known plane → image homography (a pinhole camera looking down,
optionally yawed and slightly tilted), 2× supersampled and area-averaged so marker edges are
anti-aliased like a real sensor's. Options: Gaussian pixel noise, blur, and a geometric jitter
of every marker corner (σ px) standing in for vibration and detection noise. The camera mimics
``cv2.VideoCapture``: ``read() → (ok, frame)``, ``isOpened()``, ``release()``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.tracker import MarkerLayout, apply_homography, square_corners
from t42_env.memory import check_memory

SceneSource = Callable[[], tuple[NDArray[np.float64] | None, Sequence[NDArray[np.float64]]]]
"""Returns (object centre (2,) m or None if absent, finger polylines (k, 2) m) for a frame."""


@dataclass(frozen=True)
class CameraPose:
    """Plane → image mapping of the synthetic camera.

    ``px_per_m``: image scale at the hand plane (2200 px/m ≈ 0.45 mm/px: a 640 px-wide view of
    the 0.29 m around the hand). ``center``: hand-frame point (m) at the image centre.
    ``yaw``: rotation of the camera about its axis, rad. ``tilt``: perspective terms (1/m) of
    a camera slightly off vertical.
    """

    width: int = 640
    height: int = 480
    px_per_m: float = 2200.0
    center: tuple[float, float] = (0.0, 0.02)
    yaw: float = math.radians(3.0)
    tilt: tuple[float, float] = (0.1, -0.2)

    def homography(self) -> NDArray[np.float64]:
        """3×3 homography hand plane (m) → image (px, x right, y down)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        k = self.px_per_m
        # Image y grows downward while hand +y points up in the view: flip y.
        affine = np.array([
            [k * c, k * s, 0.0],
            [k * s, -k * c, 0.0],
            [0.0, 0.0, 1.0],
        ])
        shift = np.array([[1, 0, -self.center[0]], [0, 1, -self.center[1]], [0, 0, 1.0]])
        persp = np.array([[1, 0, 0], [0, 1, 0], [self.tilt[0], self.tilt[1], 1.0]])
        to_pixels = np.array([[1, 0, self.width / 2 - 0.5], [0, 1, self.height / 2 - 0.5],
                              [0, 0, 1.0]])
        return to_pixels @ affine @ persp @ shift


def blur_memory(sigma: float, width: int) -> float:
    """Working memory of OpenCV's Gaussian blur of σ = ``sigma`` px on a float64 frame
    ``width`` px wide, bytes: its kernel spans 8σ + 1 px and the separable filter buffers that
    many rows of the border-padded frame."""
    if sigma <= 0:
        return 0.0
    ksize = 8.0 * sigma + 1.0
    return ksize * (width + ksize) * 8.0


class SyntheticCamera:
    """Renders frames of the scene returned by ``source`` (see :data:`SceneSource`).

    ``noise_sigma``: Gaussian pixel noise, grey levels. ``blur_sigma``: Gaussian blur, px.
    ``jitter_px``: σ of a random shift of every marker corner, px. ``object_radius``: m, the
    disk drawn under the object marker; ``object_marker=False`` draws the bare disk (for
    circle tracking). ``seed`` feeds the camera's own Generator.
    """

    SUPERSAMPLE = 2

    def __init__(
        self,
        source: SceneSource,
        *,
        layout: MarkerLayout | None = None,
        pose: CameraPose | None = None,
        object_radius: float = 0.018,
        noise_sigma: float = 0.0,
        blur_sigma: float = 0.0,
        jitter_px: float = 0.0,
        object_marker: bool = True,
        seed: int | None = 0,
    ) -> None:
        for name, v in (("noise_sigma", noise_sigma), ("blur_sigma", blur_sigma),
                        ("jitter_px", jitter_px)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be ≥ 0, got {v}")
        self.source = source
        self.layout = layout if layout is not None else MarkerLayout()
        self.pose = pose if pose is not None else CameraPose()
        check_memory(blur_memory(blur_sigma, self.pose.width),
                     f"blur_sigma {blur_sigma:g} px: its Gaussian filter",
                     advice="a blur of more than a few px erases the markers")
        self.object_radius = float(object_radius)
        self.noise_sigma = float(noise_sigma)
        self.blur_sigma = float(blur_sigma)
        self.jitter_px = float(jitter_px)
        self.object_marker = bool(object_marker)
        self.rng = np.random.default_rng(seed)
        self.H = self.pose.homography()
        self.frames = 0
        self._open = True
        d = self.layout.aruco_dictionary()
        # Marker bitmaps with a one-cell white quiet zone around them (ArUco needs it).
        self._bitmaps: dict[int, tuple[NDArray[np.uint8], int]] = {}
        for marker_id in (*self.layout.base, self.layout.object_id):
            cells = d.markerSize + 2
            cell = 24
            img = cv2.aruco.generateImageMarker(d, marker_id, cells * cell)
            self._bitmaps[marker_id] = (cv2.copyMakeBorder(img, cell, cell, cell, cell,
                                                           cv2.BORDER_CONSTANT, value=255), cell)

    # ------------------------------------------------------------------ VideoCapture-like
    def isOpened(self) -> bool:
        """Whether the camera can deliver frames."""
        return self._open

    def read(self) -> tuple[bool, NDArray[np.uint8] | None]:
        """Grab one frame of the current scene: (True, BGR image)."""
        if not self._open:
            return False, None
        obj, fingers = self.source()
        return True, self.render(obj, fingers)

    def release(self) -> None:
        """Stop delivering frames."""
        self._open = False

    # ------------------------------------------------------------------ rendering
    def plane_to_image(self, pts: ArrayLike) -> NDArray[np.float64]:
        """Hand-plane points (N, 2), m → image pixels (N, 2)."""
        return apply_homography(self.H, pts)

    def render(
        self,
        object_xy: ArrayLike | None,
        fingers: Sequence[NDArray[np.float64]] = (),
    ) -> NDArray[np.uint8]:
        """One BGR frame with the base plate, fingers, object disk and every marker."""
        ss = self.SUPERSAMPLE
        w, h = self.pose.width * ss, self.pose.height * ss
        # Pixel centres at integer coordinates in both resolutions: x_ss = ss·x + (ss − 1)/2.
        up = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1.0]]) @ self.H
        canvas = np.full((h, w), 150, np.uint8)  # table
        plate = np.array([[-0.11, 0.0], [0.11, 0.0], [0.11, -0.085], [-0.11, -0.085]])
        cv2.fillPoly(canvas, [self._poly(up, plate)], 90, lineType=cv2.LINE_AA, shift=4)
        for line in fingers:
            pts = self._poly(up, np.asarray(line, float))
            cv2.polylines(canvas, [pts], False, 60, thickness=max(1, int(0.02 * self.pose.px_per_m
                                                                       * ss)),
                          lineType=cv2.LINE_AA, shift=4)
        for marker_id, center in self.layout.base.items():
            self._draw_marker(canvas, up, marker_id, square_corners(center, self.layout.base_size))
        if object_xy is not None:
            c = np.asarray(object_xy, float)
            ring = c + self.object_radius * np.stack(
                [np.cos(np.linspace(0, 2 * np.pi, 90)), np.sin(np.linspace(0, 2 * np.pi, 90))], 1)
            cv2.fillPoly(canvas, [self._poly(up, ring)], 235, lineType=cv2.LINE_AA, shift=4)
            if self.object_marker:
                self._draw_marker(canvas, up, self.layout.object_id,
                                  square_corners(c, self.layout.object_size))
        frame = cv2.resize(canvas, (self.pose.width, self.pose.height),
                           interpolation=cv2.INTER_AREA).astype(np.float64)
        if self.blur_sigma > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), self.blur_sigma)
        if self.noise_sigma > 0:
            frame = frame + self.rng.normal(0.0, self.noise_sigma, frame.shape)
        self.frames += 1
        gray = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
        return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)

    @staticmethod
    def _poly(h: NDArray[np.float64], pts: NDArray[np.float64]) -> NDArray[np.int32]:
        return np.rint(apply_homography(h, pts) * 16).astype(np.int32).reshape(-1, 1, 2)

    def _draw_marker(self, canvas: NDArray[np.uint8], up: NDArray[np.float64], marker_id: int,
                     corners_m: NDArray[np.float64]) -> None:
        bitmap, cell = self._bitmaps[marker_id]
        n = bitmap.shape[0]
        ss = self.SUPERSAMPLE
        dst = apply_homography(up, corners_m)
        if self.jitter_px > 0:
            dst = dst + self.rng.normal(0.0, self.jitter_px * ss, dst.shape)
        # Black-square corners in bitmap pixel-edge coordinates (pixel centres at integers).
        lo, hi = cell - 0.5, n - cell - 0.5
        src = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], np.float32)
        # Warp only into the marker's bounding box (with its quiet zone): 10× cheaper.
        quiet = apply_homography(cv2.getPerspectiveTransform(src, dst.astype(np.float32)),
                                 np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5],
                                           [-0.5, n - 0.5]]))
        x0, y0 = np.maximum(np.floor(quiet.min(axis=0)).astype(int) - 1, 0)
        x1 = min(int(np.ceil(quiet[:, 0].max())) + 2, canvas.shape[1])
        y1 = min(int(np.ceil(quiet[:, 1].max())) + 2, canvas.shape[0])
        if x1 <= x0 or y1 <= y0:
            return  # entirely outside the view
        m = cv2.getPerspectiveTransform(src, (dst - [x0, y0]).astype(np.float32))
        size = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(bitmap, m, size, flags=cv2.INTER_AREA,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mask = cv2.warpPerspective(np.full_like(bitmap, 255), m, size, flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        alpha = mask.astype(np.float32) / 255.0
        roi = canvas[y0:y1, x0:x1]
        roi[:] = np.rint(alpha * warped + (1 - alpha) * roi).astype(np.uint8)
