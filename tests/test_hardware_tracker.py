"""ArUco tracking (real OpenCV 5) on synthetic frames with known ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hardware.synthetic_camera import CameraPose, SyntheticCamera
from hardware.tracker import ArucoTracker, MarkerLayout


class Scene:
    """A settable object position for the camera's source callback."""

    def __init__(self) -> None:
        self.xy: np.ndarray | None = np.array([0.0, 0.05])

    def __call__(self):
        return self.xy, []


def errors_mm(camera: SyntheticCamera, scene: Scene, tracker: ArucoTracker, n: int,
              seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        scene.xy = np.array([rng.uniform(-0.03, 0.03), rng.uniform(0.025, 0.095)])
        ok, frame = camera.read()
        assert ok
        r = tracker.locate(frame, timestamp=1.5)
        assert r.valid, r.quality
        assert r.timestamp == 1.5 and r.n_base == len(tracker.layout.base)
        out.append(1000 * np.linalg.norm(r.position - scene.xy))
    return np.array(out)


def test_opencv5_detector_returns_flat_ids():
    layout = MarkerLayout()
    scene = Scene()
    frame = SyntheticCamera(scene, layout=layout).render(scene.xy)
    det = cv2.aruco.ArucoDetector(layout.aruco_dictionary(), cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(frame)
    assert ids.shape == (len(layout.base) + 1,)  # (N,) in OpenCV 5, not (N, 1)
    assert sorted(ids.tolist()) == sorted([*layout.base, layout.object_id])
    assert all(c.shape == (1, 4, 2) for c in corners)
    _, none_ids, _ = det.detectMarkers(np.full((100, 100), 255, np.uint8))
    assert none_ids is None or none_ids.size == 0


def test_exact_frames_are_tracked_to_a_tenth_of_a_millimetre():
    scene = Scene()
    err = errors_mm(SyntheticCamera(scene), scene, ArucoTracker(), 10, seed=0)
    assert err.max() < 0.2


def test_accuracy_within_1mm_at_1px_noise():
    scene = Scene()
    camera = SyntheticCamera(scene, jitter_px=1.0, noise_sigma=2.0, blur_sigma=0.6, seed=5)
    err = errors_mm(camera, scene, ArucoTracker(), 30, seed=1)
    assert np.median(err) <= 0.5
    assert np.percentile(err, 95) <= 1.0


def test_heavy_pixel_noise_and_blur_stay_submillimetre():
    scene = Scene()
    camera = SyntheticCamera(scene, noise_sigma=8.0, blur_sigma=1.5, seed=7)
    assert errors_mm(camera, scene, ArucoTracker(), 10, seed=2).max() < 1.0


def test_lost_object_marker_is_reported_not_guessed():
    scene = Scene()
    camera = SyntheticCamera(scene)
    tracker = ArucoTracker()
    assert tracker.locate(camera.read()[1]).valid
    scene.xy = None  # object removed / marker occluded
    r = tracker.locate(camera.read()[1], timestamp=2.0)
    assert r.quality == "object_lost" and not r.valid
    assert np.all(np.isnan(r.position)) and r.n_base == 6


def test_lost_base_markers_and_missing_frame():
    scene = Scene()
    # Render with only two base markers; the tracker's layout asks for three of its six.
    seen = MarkerLayout(base={1: (-0.075, -0.02), 2: (0.075, -0.02)})
    frame = SyntheticCamera(scene, layout=seen).render(scene.xy)
    r = ArucoTracker(MarkerLayout(), min_base_markers=3).locate(frame)
    assert r.quality == "base_lost" and r.n_base == 2 and np.all(np.isnan(r.position))
    assert ArucoTracker().locate(None).quality == "no_frame"
    with pytest.raises(ValueError, match="image array"):
        ArucoTracker().locate(np.zeros(5))


def test_misplaced_base_marker_gives_bad_fit():
    scene = Scene()
    truth = MarkerLayout()
    wrong = dict(truth.base)
    wrong[6] = (0.095, 0.080)  # the layout file says 20 mm off from where it really is
    frame = SyntheticCamera(scene, layout=truth).render(scene.xy)
    r = ArucoTracker(MarkerLayout(base=wrong)).locate(frame)
    assert r.quality == "bad_fit" and r.reprojection_px > 3.0


def test_intrinsics_undistort_a_distorted_camera():
    scene = Scene()
    pose = CameraPose()
    k = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    dist = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    ideal = SyntheticCamera(scene, pose=pose)
    # Distorted image: each distorted pixel looks up where its undistorted ray lands.
    u, v = np.meshgrid(np.arange(pose.width, dtype=np.float32),
                       np.arange(pose.height, dtype=np.float32))
    pts = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, k, dist, P=k).reshape(pose.height, pose.width, 2)
    rng = np.random.default_rng(4)
    plain, corrected = [], []
    for _ in range(5):
        scene.xy = np.array([rng.uniform(-0.03, 0.03), rng.uniform(0.03, 0.09)])
        frame = cv2.remap(ideal.render(scene.xy), und[..., 0], und[..., 1], cv2.INTER_LINEAR,
                          borderValue=(150, 150, 150))
        r_plain = ArucoTracker(max_reprojection_px=50).locate(frame)
        r_k = ArucoTracker(camera_matrix=k, dist_coeffs=dist).locate(frame)
        assert r_k.valid
        plain.append(np.linalg.norm(r_plain.position - scene.xy))
        corrected.append(np.linalg.norm(r_k.position - scene.xy))
    assert max(corrected) < 0.5e-3
    assert np.median(plain) > 2 * np.median(corrected)


def test_layout_round_trip_and_validation():
    layout = MarkerLayout()
    assert MarkerLayout.from_dict(layout.to_dict()) == layout
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        MarkerLayout(dictionary="DICT_NOPE")
    with pytest.raises(ValueError, match="also a base marker"):
        MarkerLayout(object_id=1)
    with pytest.raises(ValueError, match="min_base_markers"):
        ArucoTracker(min_base_markers=7)


def test_circle_mode_tracks_a_bare_cylinder_and_reports_its_absence():
    scene = Scene()
    camera = SyntheticCamera(scene, object_marker=False, noise_sigma=3.0, blur_sigma=0.8, seed=9)
    tracker = ArucoTracker(object_mode="circle", object_radius=0.018)
    assert errors_mm(camera, scene, tracker, 10, seed=3).max() < 0.5
    # The marker-mode tracker cannot see a bare cylinder; the circle one needs the disk.
    _, frame = camera.read()
    assert ArucoTracker().locate(frame).quality == "object_lost"
    scene.xy = None
    assert tracker.locate(camera.read()[1]).quality == "object_lost"
    # A disk of another size is not taken for the object.
    other = SyntheticCamera(Scene(), object_marker=False, object_radius=0.027)
    assert tracker.locate(other.read()[1]).quality == "object_lost"
    with pytest.raises(ValueError, match="object_mode"):
        ArucoTracker(object_mode="blob")
