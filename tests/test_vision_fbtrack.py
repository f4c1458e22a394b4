"""The forward-backward corner tracker: accuracy where the detector fails, drop on corrupted frames."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision import CameraModel, load_tools
from visuoteach.vision.detect import MarkerDetector, MarkerObservation
from visuoteach.vision.fbtrack import CornerTracker, forward_backward
from visuoteach.vision.refine import EccRefiner
from visuoteach.vision.synth import RenderStyle, render_image

CAM = CameraModel.ideal(600.0, (640, 480))
TOOL = load_tools()["driver_a"]


def _truth(T):
    return {
        m.id: CAM.project(se3.transform_points(T, c)) for m, c in zip(TOOL.markers, TOOL.corners_tool(), strict=True)
    }


def _pair(rng):
    """Two frames of a moving tool where the detector misses, in the second, a marker found in the first."""
    sharp = RenderStyle(blur_sigma_px=1.4, noise_sigma=4.0)
    soft = RenderStyle(blur_sigma_px=1.9, noise_sigma=4.0)
    det = MarkerDetector()
    for _ in range(40):
        T1 = se3.from_rotvec([1.5 + rng.uniform(-0.3, 0.3), rng.uniform(-0.4, 0.4), 0.2], [0.0, 0.0, 0.3])
        T1 = T1 @ se3.inv(TOOL.T_tool_body)
        T2 = se3.from_rotvec(rng.normal(0, 0.02, 3), rng.normal(0, 0.001, 3)) @ T1
        im1, im2 = render_image(CAM, [(TOOL, T1)], sharp, rng), render_image(CAM, [(TOOL, T2)], soft, rng)
        first = det.detect(im1)
        missed = {o.marker_id for o in first} - {o.marker_id for o in det.detect(im2)}
        if missed:
            return im1, im2, T1, T2, first, missed
    pytest.fail("no frame pair with a missed marker")


def test_tracked_corners_within_half_a_pixel_where_detection_fails(rng):
    ecc = EccRefiner(blur_sigma_px=1.4)
    n_checked = 0
    for _ in range(3):
        im1, im2, _, T2, first, missed = _pair(rng)
        start = [MarkerObservation(o.marker_id, ecc.refine(im1, o.marker_id, o.corners)[0], "detected") for o in first]
        tracker = CornerTracker()
        tracker.update(im1, start)
        out = {t.observation.marker_id: t for t in tracker.track(im2, sorted(missed))}
        truth = _truth(T2)
        for i in missed:
            assert i in out, f"marker {i} dropped"
            t = out[i]
            assert t.observation.source == "tracked" and t.age == 1
            assert np.all(t.inliers), t.fb_error_px
            err = np.linalg.norm(t.observation.corners - truth[i], axis=1)
            assert np.max(err) < 0.5, err
            n_checked += 1
    assert n_checked >= 3


@pytest.mark.parametrize("corruption", ["jump", "occlusion"])
def test_corrupted_frame_drops_the_track(rng, corruption):
    im1, im2, _, T2, first, _ = _pair(rng)
    tracker = CornerTracker()
    tracker.update(im1, first)
    bad = im2.copy()
    if corruption == "jump":
        bad = np.roll(bad, (37, -45), axis=(0, 1))  # the camera knocked: 60 px
    else:
        c = np.concatenate([o.corners for o in first])
        x0, y0 = np.floor(c.min(0)).astype(int) - 6
        x1, y1 = np.ceil(c.max(0)).astype(int) + 6
        bad[y0:y1, x0:x1] = 110  # a hand over the tool
    out = tracker.track(bad, [o.marker_id for o in first])
    truth = _truth(T2)
    for t in out:  # whatever survives must not have drifted
        assert np.max(np.linalg.norm(t.observation.corners - truth[t.observation.marker_id], axis=1)) < 5.0
    assert len(out) == 0
    assert tracker.ids == []  # dropped tracks are forgotten


def test_track_age_is_bounded(rng):
    im1, *_ = _pair(rng)
    first = MarkerDetector().detect(im1)
    tracker = CornerTracker(max_age=3)
    tracker.update(im1, first)
    ages = []
    for _ in range(6):
        out = tracker.track(im1)  # a still image: the flow is perfect, only the age can end the track
        ages.append(len(out))
        tracker.update(im1, [t.observation for t in out])
    assert ages == [len(first)] * 3 + [0] * 3


def test_forward_backward_error_of_a_pure_shift(rng):
    img = (rng.random((120, 160)) * 255).astype(np.uint8)
    import cv2

    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    shifted = np.roll(img, (2, 3), axis=(0, 1))
    pts = np.array([[60.0, 50.0], [80.0, 70.0], [100.0, 60.0]])
    tracked, err = forward_backward(img, shifted, pts)
    assert np.allclose(tracked, pts + np.array([3, 2]), atol=0.1)
    assert np.all(err < 0.1)


def test_bad_thresholds():
    with pytest.raises(InvalidInputError):
        CornerTracker(tau_px=6.0, drop_px=5.0)
