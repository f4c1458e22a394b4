"""Calibration boards: chessboards and ChArUco boards, their spec strings, detection, and board pose.

Spec strings (what ``visuoteach calibrate --board`` takes)
----------------------------------------------------------
``chessboard:COLSxROWS:SQUARE_M``
    A chessboard with ``COLS x ROWS`` *inner* corners (OpenCV's ``patternSize``; the OpenCV sample board
    is ``chessboard:9x6:...``) and squares of side ``SQUARE_M`` metres.
``charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT_NAME[:legacy]``
    A ChArUco board of ``COLS x ROWS`` *squares* (``cv2.aruco.CharucoBoard``'s ``size``), square side
    ``SQUARE_M`` and marker side ``MARKER_M`` metres, markers from the predefined dictionary
    ``DICT_NAME``. Append ``:legacy`` for boards printed by OpenCV before 4.6 (or calib.io) with an even
    number of rows (``CharucoBoard.setLegacyPattern``).

Board frame: OpenCV's (origin at the first corner of the board, ``x`` along the columns, ``y`` along the
rows, ``z`` into the board); points on the board have ``z = 0``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from visuoteach.errors import DegenerateInputError, InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.camera import CameraModel

__all__ = [
    "BoardSpec",
    "BoardView",
    "CharucoSpec",
    "ChessboardSpec",
    "aruco_dictionary",
    "detect_board",
    "estimate_board_pose",
    "parse_board",
]

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The ``cv2.aruco`` predefined dictionary called ``name`` (e.g. ``"DICT_4X4_50"``)."""
    code = getattr(cv2.aruco, name, None) if isinstance(name, str) and name.startswith("DICT_") else None
    if not isinstance(code, int):
        raise InvalidInputError(f"unknown ArUco dictionary {name!r} (expected a cv2.aruco name like DICT_4X4_50)")
    return cv2.aruco.getPredefinedDictionary(code)


@dataclass(frozen=True)
class ChessboardSpec:
    """A chessboard with ``cols x rows`` inner corners and squares of side ``square_m`` (m)."""

    cols: int
    rows: int
    square_m: float

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2 or self.cols == self.rows:
            raise InvalidInputError(
                f"chessboard: need at least 2x2 inner corners and cols != rows (a square board's corner order "
                f"is ambiguous), got {self.cols}x{self.rows}"
            )
        if not np.isfinite(self.square_m) or self.square_m <= 0:
            raise InvalidInputError(f"chessboard: square size must be a positive number of metres, got {self.square_m}")

    @property
    def n_corners(self) -> int:
        """Number of inner corners."""
        return self.cols * self.rows

    def object_points(self) -> NDArray[np.float64]:
        """Inner corners in the board frame (m), OpenCV's order (row by row), shape (cols*rows, 3)."""
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        return np.column_stack([grid * self.square_m, np.zeros(len(grid))])

    def __str__(self) -> str:
        return f"chessboard:{self.cols}x{self.rows}:{self.square_m:g}"


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board of ``cols x rows`` squares (see the module docstring for the fields)."""

    cols: int
    rows: int
    square_m: float
    marker_m: float
    dictionary: str
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise InvalidInputError(f"charuco: need at least 2x2 squares, got {self.cols}x{self.rows}")
        if not (np.isfinite(self.square_m) and np.isfinite(self.marker_m) and 0 < self.marker_m < self.square_m):
            raise InvalidInputError(
                f"charuco: need 0 < marker size < square size (m), got square {self.square_m}, marker {self.marker_m}"
            )
        dictionary = aruco_dictionary(self.dictionary)
        n_markers = (self.cols * self.rows) // 2
        if n_markers > dictionary.bytesList.shape[0]:
            raise InvalidInputError(
                f"charuco: a {self.cols}x{self.rows} board needs {n_markers} markers, {self.dictionary} has "
                f"{dictionary.bytesList.shape[0]}"
            )

    @property
    def n_corners(self) -> int:
        """Number of inner chessboard corners (ChArUco corner ids run from 0 to this minus 1)."""
        return (self.cols - 1) * (self.rows - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The ``cv2.aruco.CharucoBoard``."""
        board = cv2.aruco.CharucoBoard(
            (self.cols, self.rows), self.square_m, self.marker_m, aruco_dictionary(self.dictionary)
        )
        board.setLegacyPattern(self.legacy)
        return board

    def object_points(self) -> NDArray[np.float64]:
        """Inner corners in the board frame (m), indexed by ChArUco corner id, shape (n_corners, 3)."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=float).reshape(-1, 3)

    def __str__(self) -> str:
        tail = ":legacy" if self.legacy else ""
        return f"charuco:{self.cols}x{self.rows}:{self.square_m:g}:{self.marker_m:g}:{self.dictionary}{tail}"


BoardSpec = ChessboardSpec | CharucoSpec

_NUMBER = r"([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)"
_CHESS = re.compile(rf"chessboard:(\d+)x(\d+):{_NUMBER}")
_CHARUCO = re.compile(rf"charuco:(\d+)x(\d+):{_NUMBER}:{_NUMBER}:(DICT_\w+?)(:legacy)?")


def parse_board(text: str) -> BoardSpec:
    """A board from its spec string (module docstring), e.g. ``"chessboard:9x6:0.025"``.

    Raises
    ------
    InvalidInputError
        If the string does not match either form, or its numbers are not a valid board.
    """
    s = str(text).strip()
    if m := _CHESS.fullmatch(s):
        return ChessboardSpec(int(m[1]), int(m[2]), float(m[3]))
    if m := _CHARUCO.fullmatch(s):
        return CharucoSpec(int(m[1]), int(m[2]), float(m[3]), float(m[4]), m[5], legacy=bool(m[6]))
    raise InvalidInputError(
        f"board {text!r}: expected 'chessboard:COLSxROWS:SQUARE_M' (inner corners) or "
        "'charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT_NAME[:legacy]' (squares), sizes in metres"
    )


@dataclass(frozen=True)
class BoardView:
    """The board corners found in one image.

    Attributes
    ----------
    ids : ndarray, shape (n,), int
        Corner ids (index into the board's :meth:`object_points`), ascending.
    object_points : ndarray, shape (n, 3)
        The corners in the board frame (m).
    image_points : ndarray, shape (n, 2)
        The corners in the image (pixels).
    """

    ids: NDArray[np.int64]
    object_points: NDArray[np.float64]
    image_points: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, ids: NDArray[np.int64]) -> BoardView:
        """The view restricted to the corners whose ids are in ``ids`` (kept in ascending id order)."""
        keep = np.isin(self.ids, ids)
        return BoardView(self.ids[keep], self.object_points[keep], self.image_points[keep])


def _grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    image = np.asarray(image)
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim != 2:
        raise InvalidInputError(f"board detection: expected a grey or BGR image, got shape {image.shape}")
    return image


def _detect_chessboard(grey: NDArray[np.uint8], spec: ChessboardSpec, method: str) -> NDArray[np.float64] | None:
    size = (spec.cols, spec.rows)
    if method in ("sb", "auto"):
        # The sector-based detector fits the camera model better than the classic one + cornerSubPix on the
        # OpenCV sample pairs (stereo RMS 0.28 vs 0.44 px) and has no outlier pair held out (left-to-right
        # transfer RMS, leave-one-out: mean 0.34 vs 0.42 px, worst 0.52 vs 1.26 px; medians 0.35 vs 0.30 px).
        # CALIB_CB_ACCURACY upsamples; NORMALIZE_IMAGE helps dim images.
        ok, corners = cv2.findChessboardCornersSB(
            grey, size, flags=cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok:
            return corners.reshape(-1, 2).astype(float)
        if method == "sb":
            return None
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, size, flags=flags)
    if not ok:
        return None
    corners = cv2.cornerSubPix(grey, corners.astype(np.float32), (11, 11), (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(float)


def detect_board(image: NDArray[np.uint8], spec: BoardSpec, *, method: str = "auto") -> BoardView | None:
    """Find the board's corners in an image.

    Parameters
    ----------
    image : ndarray, shape (h, w) or (h, w, 3), uint8
        Grey or BGR image.
    spec : ChessboardSpec or CharucoSpec
    method : {"auto", "sb", "classic"}
        Chessboards only: ``"sb"`` is ``cv2.findChessboardCornersSB`` (accuracy mode), ``"classic"`` is
        ``cv2.findChessboardCorners`` then ``cv2.cornerSubPix`` (11x11 window), ``"auto"`` tries ``"sb"``
        then ``"classic"``. ChArUco boards always use ``cv2.aruco.CharucoDetector``.

    Returns
    -------
    BoardView or None
        ``None`` when the board is not found (a chessboard must be seen whole; a ChArUco board needs at least
        6 corners, not all on one line).
    """
    grey = _grey(image)
    if isinstance(spec, ChessboardSpec):
        if method not in ("auto", "sb", "classic"):
            raise InvalidInputError(f"board detection: method must be auto, sb or classic, got {method!r}")
        corners = _detect_chessboard(grey, spec, method)
        if corners is None:
            return None
        return BoardView(np.arange(spec.n_corners), spec.object_points(), corners)
    board = spec.cv_board()
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.CharucoDetector(board, cv2.aruco.CharucoParameters(), params)
    corners, ids, _, _ = detector.detectBoard(grey)
    if ids is None or len(ids) < 6:
        return None
    ids = np.asarray(ids).ravel().astype(np.int64)
    if board.checkCharucoCornersCollinear(ids.astype(np.int32)):
        return None
    order = np.argsort(ids)
    obj = spec.object_points()
    return BoardView(ids[order], obj[ids[order]], np.asarray(corners, dtype=float).reshape(-1, 2)[order])


def estimate_board_pose(view: BoardView, camera: CameraModel) -> NDArray[np.float64]:
    """Pose of the board in the camera, ``T_cam_board`` (4x4, m), from one view.

    ``cv2.solvePnP`` with IPPE (exact for a plane) then Levenberg-Marquardt refinement over all corners.

    Raises
    ------
    DegenerateInputError
        If the view has fewer than 4 corners.
    """
    if len(view) < 4:
        raise DegenerateInputError(f"board pose: need at least 4 corners, got {len(view)}")
    obj = np.ascontiguousarray(view.object_points, dtype=np.float64)
    img = np.ascontiguousarray(view.image_points, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise DegenerateInputError("board pose: solvePnP found no solution")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)
    return se3.from_rotvec(rvec.ravel(), tvec.ravel())
