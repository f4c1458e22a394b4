"""Records the vision pipeline emits: one :class:`ToolPose` per tool per stereo frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["PoseStatus", "ToolPose"]

PoseStatus = Literal["detected", "tracked", "lost"]


@dataclass(frozen=True)
class ToolPose:
    """A tool's pose in the camera frame at a capture time.

    Attributes
    ----------
    t : float
        Capture time of the frame the pose comes from (s).
    tool : str
        Tool name, as in the tool file.
    T_cam_tool : ndarray, shape (4, 4), or None
        Pose of the tool frame in ``cam``; None when ``status == "lost"``.
    status : {"detected", "tracked", "lost"}
        ``detected``: at least one marker was detected in this frame; ``tracked``: only corners carried
        forward by optical flow were used; ``lost``: no pose.
    covariance : ndarray, shape (6, 6), or None
        Covariance of the error ``to_vec(inv(T_est) @ T_true)`` (translation m, rotation rad, in the tool
        frame), if estimated.
    reprojection_rms_px : float
        RMS reprojection error of the corners used (pixels); NaN when lost.
    n_corners : int
        Number of corner observations used (over both cameras).
    """

    t: float
    tool: str
    T_cam_tool: NDArray[np.float64] | None
    status: PoseStatus
    covariance: NDArray[np.float64] | None = None
    reprojection_rms_px: float = float("nan")
    n_corners: int = 0

    @property
    def ok(self) -> bool:
        """Whether the record carries a pose."""
        return self.status != "lost" and self.T_cam_tool is not None
