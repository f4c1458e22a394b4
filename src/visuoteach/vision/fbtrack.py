"""The paper's forward-backward corner tracker, for markers seen before but missed by the detector now.

Each marker's four corners from the previous image are followed into the current one by pyramidal
Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``), then back again; the forward-backward error of a corner is
how far the round trip lands from where it started (Kalal et al. 2010). As in the paper, a corner is an
inlier when that error is at most ``tau`` (1 px), and a marker's track is dropped when any corner's error
exceeds ``drop_px`` (5 px) or the flow fails; a track also ends after ``max_age`` frames without a
detection, so a tracked marker cannot drift on for ever. Written here because the paper's rule (this
check on marker corners, these thresholds) is its own; OpenCV gives the flow.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from visuoteach.errors import InvalidInputError
from visuoteach.vision.detect import MarkerObservation

__all__ = ["CornerTracker", "TrackedMarker", "forward_backward"]


@dataclass(frozen=True)
class TrackedMarker:
    """A marker followed by optical flow into the current image.

    Attributes
    ----------
    observation : MarkerObservation
        Its corners now, ``source == "tracked"``.
    fb_error_px : ndarray, shape (4,)
        Forward-backward error of each corner (pixels).
    inliers : ndarray of bool, shape (4,)
        Corners whose error is at most ``tau``.
    age : int
        Frames since the marker was last detected.
    """

    observation: MarkerObservation
    fb_error_px: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    age: int


def forward_backward(
    prev: NDArray[np.uint8],
    cur: NDArray[np.uint8],
    points: NDArray[np.float64],
    *,
    win_size: int = 15,
    max_level: int = 2,
    search_px: float = 40.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points tracked from ``prev`` to ``cur`` and their forward-backward errors.

    Parameters
    ----------
    prev, cur : ndarray, shape (h, w), uint8
    points : ndarray, shape (n, 2)
        Pixels in ``prev``.
    win_size, max_level : int
        Lucas-Kanade window side (pixels) and pyramid levels.
    search_px : float
        Largest motion looked for (pixels): the images are cropped to the points' box grown by it
        (and by the pyramid's reach).

    Returns
    -------
    tracked : ndarray, shape (n, 2)
        Positions in ``cur``.
    fb_error_px : ndarray, shape (n,)
        Forward-backward error (pixels); ``inf`` where the flow failed either way.
    """
    # Only a crop around the points is needed: the pyramids of two whole images cost more than the flow.
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    h, w = prev.shape[:2]
    reach = (win_size + 2) * 2**max_level + int(search_px)
    x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - reach, 0)
    x1, y1 = np.minimum(np.ceil(pts.max(0)).astype(int) + reach + 1, [w, h])
    prev, cur = prev[y0:y1, x0:x1], cur[y0:y1, x0:x1]
    p0 = np.ascontiguousarray(pts - [x0, y0], dtype=np.float32).reshape(-1, 1, 2)
    lk = dict(
        winSize=(win_size, win_size),
        maxLevel=max_level,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
    )
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
    err = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1).astype(float)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & np.isfinite(err)
    err[~ok] = np.inf
    return p1.reshape(-1, 2).astype(float) + np.array([x0, y0]), err


class CornerTracker:
    """Forward-backward tracks of the markers of one camera.

    Call :meth:`track` with the new image and the ids the detector missed, then :meth:`update` with the
    image and the frame's final observations (detected, tracked and predicted), which become the starting
    points of the next frame's tracks.

    Parameters
    ----------
    tau_px : float
        Inlier forward-backward error (the paper's tau, 1 px).
    drop_px : float
        A track is dropped when any corner's error exceeds this (5 px).
    max_age : int
        Frames a marker may be carried without being detected.
    win_size, max_level : int
        Lucas-Kanade window and pyramid depth.
    """

    def __init__(
        self, tau_px: float = 1.0, drop_px: float = 5.0, max_age: int = 15, win_size: int = 15, max_level: int = 2
    ) -> None:
        if not 0 < tau_px <= drop_px:
            raise InvalidInputError(f"corner tracker: need 0 < tau_px <= drop_px, got {tau_px}, {drop_px}")
        self.tau_px, self.drop_px, self.max_age = float(tau_px), float(drop_px), int(max_age)
        self.win_size, self.max_level = int(win_size), int(max_level)
        self.reset()

    def reset(self) -> None:
        """Forget every track."""
        self._prev: NDArray[np.uint8] | None = None
        self._corners: dict[int, NDArray[np.float64]] = {}
        self._age: dict[int, int] = {}

    @property
    def ids(self) -> list[int]:
        """Markers with a live track."""
        return sorted(self._corners)

    def track(self, image: NDArray[np.uint8], ids: list[int] | None = None) -> list[TrackedMarker]:
        """Follow the tracked markers (all, or those in ``ids``) into ``image``.

        Returns the markers whose track survived the forward-backward check; the dropped ones are
        forgotten.
        """
        if self._prev is None:
            return []
        want = [i for i in (self._corners if ids is None else ids) if i in self._corners]
        want = [i for i in want if self._age[i] < self.max_age]
        if not want:
            return []
        pts = np.concatenate([self._corners[i] for i in want])
        tracked, err = forward_backward(self._prev, image, pts, win_size=self.win_size, max_level=self.max_level)
        out = []
        for k, i in enumerate(want):
            e = err[4 * k : 4 * k + 4]
            if not np.all(e <= self.drop_px):
                self._forget(i)
                continue
            obs = MarkerObservation(i, tracked[4 * k : 4 * k + 4], "tracked")
            out.append(TrackedMarker(obs, e, e <= self.tau_px, self._age[i] + 1))
        return out

    def update(self, image: NDArray[np.uint8], observations: list[MarkerObservation]) -> None:
        """Store this frame: its image and the final corners of every marker observed in it.

        A detected marker's age returns to 0; tracked and predicted ones age by one; markers not in
        ``observations`` are forgotten.
        """
        self._prev = image
        ages = {}
        corners = {}
        for o in observations:
            age = 0 if o.source == "detected" else self._age.get(o.marker_id, 0) + 1
            if age <= self.max_age:
                ages[o.marker_id] = age
                corners[o.marker_id] = np.asarray(o.corners, float).reshape(4, 2)
        self._corners, self._age = corners, ages

    def _forget(self, i: int) -> None:
        self._corners.pop(i, None)
        self._age.pop(i, None)
