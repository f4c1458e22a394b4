"""Marker detection (real photos against cv2.aruco, regions of interest) and ECC corner refinement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision import CameraModel, load_tools
from visuoteach.vision.detect import MarkerDetector, merge_boxes
from visuoteach.vision.refine import EccRefiner, marker_template
from visuoteach.vision.synth import RenderStyle, render_image

REAL = ["singlemarkersoriginal.jpg", "img_00.jpg", "img_01.jpg", "img_02.jpg", "img_03.jpg", "choriginal.jpg"]


@pytest.mark.parametrize("name", REAL)
def test_real_photos_every_cv2_marker_found_with_same_id(data_root, name):
    image = cv2.imread(str(data_root / "aruco_real" / name))
    assert image is not None, name
    oracle = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))
    corners, ids, _ = oracle.detectMarkers(image)
    assert ids is not None and len(ids) >= 6
    ref = {int(i): np.asarray(c).reshape(4, 2) for i, c in zip(np.ravel(ids), corners, strict=True)}
    ours = {o.marker_id: o for o in MarkerDetector("DICT_6X6_250").detect(image)}
    assert set(ref) <= set(ours)
    for i, c in ref.items():
        assert ours[i].source == "detected"
        # Same marker, same corner order; ours are sub-pixel refined, so they differ by less than a pixel.
        assert np.max(np.linalg.norm(ours[i].corners - c, axis=1)) < 1.5


def _scene(rng, n=1):
    cam = CameraModel.ideal(600.0, (640, 480))
    tool = load_tools()["driver_a"]
    out = []
    for _ in range(n):
        T = se3.from_rotvec([1.5 + rng.uniform(-0.3, 0.3), rng.uniform(-0.4, 0.4), 0.2], [0.0, 0.0, 0.3])
        T_cam_tool = T @ se3.inv(tool.T_tool_body)
        out.append((cam, tool, T_cam_tool))
    return out


def test_roi_detection_matches_whole_image(rng):
    cam, tool, T = _scene(rng)[0]
    img = render_image(cam, [(tool, T)], RenderStyle(blur_sigma_px=0.8, noise_sigma=2.0), rng)
    det = MarkerDetector()
    full = {o.marker_id: o.corners for o in det.detect(img)}
    assert full
    px = cam.project(se3.transform_points(T, tool.corners_tool().reshape(-1, 3)))
    lo, hi = px.min(0) - 15, px.max(0) + 15
    roi = {o.marker_id: o.corners for o in det.detect(img, [(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))])}
    assert set(roi) == set(full)
    # The crops use their own threshold windows, so ArUco's corners may differ by its own precision
    # (a pixel); aligned by ECC, as the tracker does, both give the same corners.
    ecc = EccRefiner(blur_sigma_px=0.8)
    for i in full:
        assert np.allclose(roi[i], full[i], atol=1.5)
        np.testing.assert_allclose(ecc.refine(img, i, roi[i])[0], ecc.refine(img, i, full[i])[0], atol=0.05)
    # A region away from the tool finds nothing.
    assert det.detect(img, [(0, 0, 60, 60)]) == []


def test_merge_boxes():
    assert merge_boxes([(0, 0, 10, 10), (5, 5, 20, 20), (30, 30, 40, 40)]) == [(0, 0, 20, 20), (30, 30, 40, 40)]
    assert merge_boxes([(0, 0, 10, 10), (20, 0, 30, 10), (8, 0, 22, 5)]) == [(0, 0, 30, 10)]


def test_unknown_dictionary():
    with pytest.raises(InvalidInputError, match="DICT_9X9"):
        MarkerDetector("DICT_9X9_1")


def test_template_corners_and_symmetry():
    tpl, corners = marker_template("DICT_4X4_50", 3, 4, 0.5, 0.0)
    assert tpl.shape == (28, 28)  # 6 cells of 4 pixels and 2 pixels of margin each side
    assert np.allclose(corners[0], [1.5, 1.5]) and np.allclose(corners[2], [25.5, 25.5])
    # The black border: the ring of cells inside the marker outline is black, the margin white.
    assert tpl[3, 3] == pytest.approx(0.0) and tpl[0, 0] == pytest.approx(1.0)


def test_ecc_removes_the_corner_bias(rng):
    """On blurred, noisy 20-pixel markers, ECC corners are several times closer to the truth than ArUco's."""
    det, ecc = MarkerDetector(), EccRefiner(blur_sigma_px=1.15)
    e_det, e_ecc, scores = [], [], []
    for cam, tool, T in _scene(rng, 12):
        img = render_image(cam, [(tool, T)], RenderStyle(blur_sigma_px=1.15, noise_sigma=5.0), rng)
        truth = {
            m.id: cam.project(se3.transform_points(T, c))
            for m, c in zip(tool.markers, tool.corners_tool(), strict=True)
        }
        for o in det.detect(img):
            r = ecc.refine(img, o.marker_id, o.corners)
            assert r is not None
            e_det += list(np.linalg.norm(o.corners - truth[o.marker_id], axis=1))
            e_ecc += list(np.linalg.norm(r[0] - truth[o.marker_id], axis=1))
            scores.append(r[1])
    assert len(e_ecc) >= 40
    assert np.median(e_ecc) < 0.15
    assert np.median(e_ecc) < 0.3 * np.median(e_det)
    assert min(scores) > 0.85


def test_ecc_refuses_a_wrong_marker(rng):
    cam, tool, T = _scene(rng)[0]
    img = render_image(cam, [(tool, T)], RenderStyle(blur_sigma_px=1.0, noise_sigma=4.0), rng)
    o = MarkerDetector().detect(img)[0]
    ecc = EccRefiner()
    good = ecc.refine(img, o.marker_id, o.corners)
    assert good is not None and good[1] > 0.9
    # The same place, another id's pattern (or the right one rotated): low correlation or failure.
    wrong = ecc.refine(img, (o.marker_id + 17) % 50, o.corners)
    assert wrong is None or wrong[1] < 0.8
    rotated = ecc.refine(img, o.marker_id, np.roll(o.corners, 1, axis=0))
    assert rotated is None or rotated[1] < 0.8


def test_upsampled_detection_finds_more_with_the_same_geometry(rng):
    det, ecc = MarkerDetector(), EccRefiner(blur_sigma_px=1.3)
    plain_n = up_n = 0
    errs, errs_ecc = [], []
    for cam, tool, T in _scene(rng, 10):
        img = render_image(cam, [(tool, T)], RenderStyle(blur_sigma_px=1.3, noise_sigma=6.0), rng)
        truth = {
            m.id: cam.project(se3.transform_points(T, c))
            for m, c in zip(tool.markers, tool.corners_tool(), strict=True)
        }
        plain = {o.marker_id: o.corners for o in det.detect(img)}
        up = {o.marker_id: o.corners for o in det.detect(img, upsample=True)}
        plain_n += len(plain)
        up_n += len(up)
        for i, c in up.items():
            errs.append(np.linalg.norm(c - truth[i], axis=1))
            refined = ecc.refine(img, i, c)
            assert refined is not None
            errs_ecc.append(np.linalg.norm(refined[0] - truth[i], axis=1))
    assert up_n >= plain_n
    # Mapped back to the image's pixels: a rough first guess that ECC makes exact.
    assert np.median(errs) < 1.5  # as rough as ArUco at the image scale (1.2 px median on these renders)
    assert np.median(errs_ecc) < 0.15
