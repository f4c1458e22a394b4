"""Marker corner refinement by aligning the known marker pattern to the image (ECC on a homography).

ArUco's sub-pixel corners sit 0.3-0.45 px inside the true corners on 20-pixel markers (its refinement
window is 3x3 pixels there), which turns into millimetres of depth bias. Instead, the whole marker,
whose pattern is known exactly from its id, is aligned to the image: ``cv2.findTransformECC`` with a
homography between a template of the marker (with a strip of its white quiet zone, rendered at about the
image's scale and blurred like the image) and a crop of the image around the first guess. The corners
are the template's corners mapped by the found homography, every pixel of the marker contributing. The
correlation coefficient ECC returns is a quality score: a template aligned to the wrong face, to a
wrongly rotated marker or to clutter scores low, which is how faces predicted from a pose are accepted
or refused.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["EccRefiner", "marker_template"]


@lru_cache(maxsize=512)
def marker_template(
    dictionary: str, marker_id: int, px_per_cell: int, margin_cells: float, blur_sigma_px: float
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """A marker's image for ECC: the marker plus a white margin, area-sampled and blurred.

    Parameters
    ----------
    dictionary : str
        ``cv2.aruco`` dictionary name.
    marker_id : int
    px_per_cell : int
        Template pixels per marker cell.
    margin_cells : float
        Width of the white margin around the black border, in cells.
    blur_sigma_px : float
        Gaussian blur (template pixels).

    Returns
    -------
    template : ndarray, shape (n, n), float32
        Grey levels 0 (black) to 1 (white).
    corners : ndarray, shape (4, 2)
        The marker's outer corners in template pixel coordinates, OpenCV order.
    """
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    ss = 8  # supersampling of the template: edges at exact fractional positions
    m_hi = cells * px_per_cell * ss
    margin = round(margin_cells * px_per_cell)
    n = cells * px_per_cell + 2 * margin
    hi = np.full((n * ss, n * ss), 255, np.uint8)
    hi[margin * ss : margin * ss + m_hi, margin * ss : margin * ss + m_hi] = cv2.aruco.generateImageMarker(
        d, int(marker_id), m_hi
    )
    tpl = cv2.resize(hi.astype(np.float32) / 255.0, (n, n), interpolation=cv2.INTER_AREA)
    if blur_sigma_px > 0:
        tpl = cv2.GaussianBlur(tpl, (0, 0), blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
    a, b = margin - 0.5, margin + cells * px_per_cell - 0.5
    corners = np.array([[a, a], [b, a], [b, b], [a, b]])
    return tpl, corners


class EccRefiner:
    """Refine a marker's four corners by ECC alignment of its pattern.

    Parameters
    ----------
    dictionary : str
        The markers' ``cv2.aruco`` dictionary.
    blur_sigma_px : float
        The image's blur (pixels), to blur the template alike (pixel integration is added to it).
    margin_cells : float
        White margin around the marker included in the template (cells); keep it within the quiet zone.
    max_iterations : int
    eps : float
        ECC's convergence threshold on the warp's change.
    """

    def __init__(
        self,
        dictionary: str = "DICT_4X4_50",
        *,
        blur_sigma_px: float = 1.1,
        margin_cells: float = 0.5,
        max_iterations: int = 30,
        eps: float = 1e-3,
    ) -> None:
        self.dictionary = dictionary
        self.cells = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).markerSize + 2
        self.blur_sigma_px = float(blur_sigma_px)
        self.margin_cells = float(margin_cells)
        self.criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(max_iterations), float(eps))

    def refine(
        self, gray: NDArray[np.uint8], marker_id: int, corners: NDArray[np.float64], *, coarse: bool = False
    ) -> tuple[NDArray[np.float64], float] | None:
        """Align marker ``marker_id``'s pattern starting from ``corners``.

        Parameters
        ----------
        gray : ndarray, shape (h, w), uint8
        marker_id : int
        corners : ndarray, shape (4, 2)
            First guess of the corners (pixels, OpenCV order), within a few pixels of the truth.
        coarse : bool
            First align both images blurred further (a wider basin, for guesses from a pose that may be
            several pixels off), then refine unblurred.

        Returns
        -------
        (corners, correlation) or None
            Refined corners, shape (4, 2), and ECC's correlation coefficient; None if ECC failed or the
            result is not a plausible marker (moved far, folded).
        """
        c0 = np.asarray(corners, float).reshape(4, 2)
        d = c0[[1, 2, 3, 0]] - c0
        side = float(np.sqrt((d * d).sum(1)).mean())
        if not side >= 6:  # also NaN
            return None
        img_ppc = side / self.cells
        ppc = min(max(int(np.ceil(img_ppc)), 3), 8)
        scale = ppc / img_ppc  # template pixels per image pixel
        sigma = float(np.hypot(self.blur_sigma_px, np.sqrt(1.0 / 12.0)) * scale)
        tpl, tc = marker_template(self.dictionary, int(marker_id), ppc, self.margin_cells, round(sigma, 1))
        h, w = gray.shape
        pad = int(0.3 * side) + 5
        lo, hi = c0.min(0), c0.max(0)
        x0, y0 = max(0, int(lo[0]) - pad), max(0, int(lo[1]) - pad)
        x1, y1 = min(w, int(hi[0]) + pad + 1), min(h, int(hi[1]) + pad + 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        crop = gray[y0:y1, x0:x1].astype(np.float32) * np.float32(1.0 / 255.0)
        off = np.array([x0, y0], float)
        H0 = cv2.getPerspectiveTransform(tc.astype(np.float32), (c0 - off).astype(np.float32))
        H0 = (H0 / H0[2, 2]).astype(np.float32)
        try:
            if coarse:
                _, H0 = cv2.findTransformECC(tpl, crop, H0, cv2.MOTION_HOMOGRAPHY, self.criteria, None, 9)
            rho, H = cv2.findTransformECC(tpl, crop, H0, cv2.MOTION_HOMOGRAPHY, self.criteria, None, 1)
        except cv2.error:
            return None
        p = tc @ H[:2, :2].T.astype(float) + H[:2, 2]
        q = tc @ H[2, :2].astype(float) + H[2, 2]
        if np.any(q <= 0):
            return None
        c1 = p / q[:, None] + off
        moved = c1 - c0
        if not np.all(np.isfinite(c1)) or float((moved * moved).sum(1).max()) > (0.35 * side) ** 2:
            return None
        if not _convex(c1):
            return None
        return c1, float(rho)


def _convex(c: NDArray[np.float64]) -> bool:
    d = c[[1, 2, 3, 0]] - c
    e = d[[1, 2, 3, 0]]
    cross = d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]
    return bool((cross > 0).all() or (cross < 0).all())
