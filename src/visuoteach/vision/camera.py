"""Camera models: a pinhole camera with OpenCV distortion, and a calibrated stereo rig.

The world of vision is ``cam``, the left camera's optical frame (x right, y down, z forward, OpenCV's
convention). The rig's extrinsics are OpenCV's ``R, T`` from ``cv2.stereoCalibrate``: a point ``p_left``
in the left camera frame is ``R @ p_left + T`` in the right one, i.e. ``T_right_left = [R | T]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

__all__ = ["CameraModel", "StereoRig"]


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with OpenCV's distortion model.

    Attributes
    ----------
    K : ndarray, shape (3, 3)
        Intrinsic matrix (pixels).
    dist : ndarray, shape (n,)
        OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3, ...])``; zeros for none.
    image_size : tuple of int
        ``(width, height)`` in pixels.
    """

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        dist = np.asarray(self.dist, dtype=float).ravel()
        if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InvalidInputError(f"camera: K must be a finite 3x3 intrinsic matrix, got {K.tolist()}")
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.isfinite(dist).all():
            raise InvalidInputError(f"camera: {dist.size} distortion coefficients (OpenCV takes 4, 5, 8, 12 or 14)")
        w, h = (int(v) for v in self.image_size)
        if w <= 0 or h <= 0:
            raise InvalidInputError(f"camera: image size must be positive, got {self.image_size}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist if dist.size else np.zeros(5))
        object.__setattr__(self, "image_size", (w, h))

    @classmethod
    def ideal(cls, fx: float, image_size: tuple[int, int], fy: float | None = None) -> CameraModel:
        """A distortion-free camera with the principal point at the image centre."""
        w, h = image_size
        K = np.array([[fx, 0.0, (w - 1) / 2.0], [0.0, fy or fx, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(K, np.zeros(5), image_size)

    def project(self, points_cam: ArrayLike) -> NDArray[np.float64]:
        """Project points in this camera's frame (m), shape (n, 3), to pixels, shape (n, 2)."""
        p = np.ascontiguousarray(np.asarray(points_cam, dtype=float).reshape(-1, 3))
        px, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), self.K, self.dist)
        return px.reshape(-1, 2)

    def undistort_pixels(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Remove lens distortion from pixel coordinates, shape (n, 2) in and out (still in pixels)."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 1, 2)
        return cv2.undistortPoints(px, self.K, self.dist, P=self.K).reshape(-1, 2)


@dataclass(frozen=True)
class StereoRig:
    """Two calibrated cameras; the left one's optical frame is ``cam``.

    Attributes
    ----------
    left, right : CameraModel
    T_right_left : ndarray, shape (4, 4)
        Pose of the left camera frame in the right camera frame (OpenCV's stereo ``R, T``).
    rms_px : float or None
        Stereo calibration RMS reprojection error (pixels), if calibrated.
    meta : dict
        Free-form provenance (date, board, number of pairs, ...).
    """

    left: CameraModel
    right: CameraModel
    T_right_left: NDArray[np.float64]
    rms_px: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_right_left", se3.as_pose(self.T_right_left, "stereo rig T_right_left"))

    @property
    def T_cam_right(self) -> NDArray[np.float64]:
        """Pose of the right camera in ``cam`` (the left camera frame)."""
        return se3.inv(self.T_right_left)

    @property
    def baseline_m(self) -> float:
        """Distance between the two optical centres (m)."""
        return float(np.linalg.norm(self.T_right_left[:3, 3]))

    def project(self, points_cam: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Project points in ``cam`` (m), shape (n, 3), into both images: two arrays of shape (n, 2)."""
        p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        return self.left.project(p), self.right.project(se3.transform_points(self.T_right_left, p))
