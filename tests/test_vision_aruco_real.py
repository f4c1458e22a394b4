"""The ChArUco board of the OpenCV contrib tutorials on its real photos (aruco_real/img_00..03.jpg, a 5x7
board, 40 mm squares, 20 mm markers, DICT_6X6_250, intrinsics in tutorial_camera_charuco.yml): our board
handling against OpenCV's own ChArUco pose, and against an independent pose from the markers alone."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.boards import detect_board, estimate_board_pose, parse_board
from visuoteach.vision.camera import CameraModel
from visuoteach.vision.rigfile import load_camera

BOARD = "charuco:5x7:0.04:0.02:DICT_6X6_250"
IMAGES = [f"img_{i:02d}.jpg" for i in range(4)]


@pytest.fixture(scope="module")
def camera(data_root: Path) -> CameraModel:
    return load_camera(data_root / "aruco_real" / "tutorial_camera_charuco.yml")


def _opencv_board() -> cv2.aruco.CharucoBoard:
    return cv2.aruco.CharucoBoard((5, 7), 0.04, 0.02, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250))


def _opencv_charuco_pose(image: np.ndarray, cam: CameraModel) -> tuple[np.ndarray, int]:
    """OpenCV 5's equivalent of estimatePoseCharucoBoard: CharucoDetector, matchImagePoints, solvePnP."""
    board = _opencv_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(image)
    obj, img = board.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, cam.dist)
    assert ok
    return se3.from_rotvec(rvec.ravel(), tvec.ravel()), len(ids)


def _opencv_marker_pose(image: np.ndarray, cam: CameraModel) -> np.ndarray:
    """An independent estimate: the board's ArUco marker corners only (no chessboard corners)."""
    board = _opencv_board()
    markers = cv2.aruco.Board(board.getObjPoints(), board.getDictionary(), board.getIds())
    corners, ids, _ = cv2.aruco.ArucoDetector(board.getDictionary()).detectMarkers(image)
    obj, img = markers.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, cam.dist)
    assert ok
    return se3.from_rotvec(rvec.ravel(), tvec.ravel())


def test_camera_file_reads(camera):
    assert camera.image_size == (640, 480)
    assert camera.K[0, 0] == pytest.approx(452.51072219637672) and camera.dist.shape == (5,)


@pytest.mark.parametrize("name", IMAGES)
def test_charuco_pose_agrees_with_opencv(data_root, camera, name):
    image = cv2.imread(str(data_root / "aruco_real" / name))
    spec = parse_board(BOARD)
    view = detect_board(image, spec)
    assert view is not None
    T_cam_board = estimate_board_pose(view, camera)
    T_ref, n_ref = _opencv_charuco_pose(image, camera)
    assert len(view) == n_ref == 24  # all (5-1) x (7-1) inner corners
    assert se3.translation_distance(T_cam_board, T_ref) < 2e-4  # m
    assert np.degrees(se3.rotation_angle(T_cam_board, T_ref)) < 0.1
    # Independent cross-check from the 17 markers alone: within a millimetre and half a degree.
    T_markers = _opencv_marker_pose(image, camera)
    assert se3.translation_distance(T_cam_board, T_markers) < 1e-3
    assert np.degrees(se3.rotation_angle(T_cam_board, T_markers)) < 0.5
    # The pose explains the corners: reprojection RMS well under a pixel; the board is 0.35-0.45 m away.
    proj = camera.project(se3.transform_points(T_cam_board, view.object_points))
    assert np.sqrt(np.mean(np.sum((proj - view.image_points) ** 2, axis=1))) < 0.3
    assert 0.3 < T_cam_board[2, 3] < 0.5


def test_wrong_board_spec_finds_nothing(data_root):
    image = cv2.imread(str(data_root / "aruco_real" / "img_00.jpg"))
    assert detect_board(image, parse_board("charuco:5x7:0.04:0.02:DICT_4X4_50")) is None


def test_camera_file_errors(tmp_path):
    path = tmp_path / "cam.yml"
    path.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(InvalidInputError, match=r"camera file .*cam\.yml: field 'camera_matrix' is missing"):
        load_camera(path)
