"""Needle grasp detection: where the curved needle sits in the jaws of the driver holding it.

At the start of each stitch cycle the paper measures the needle's pose relative to the driver
(``T_tool_needle``), since fabric tension shifts it in the jaws. Given the driver's pose and a stereo
pair, this module

1. predicts where the needle should be from the nominal grasp and keeps a band of pixels around that
   arc in each image (wide enough for the grasp to have slipped by a few millimetres);
2. segments the needle in that band with a ridge filter: the needle is a wire about a pixel wide, which
   the largest-magnitude eigenvalue of the image's Hessian (at the scale of the blur, or at two scales:
   a sharp one-pixel wire and a blurred one want different ones) singles out from edges and flat
   regions; its response, thresholded against a robust noise level measured around the band (where the
   crop is flat: marker borders, the jaws and textured backgrounds would inflate a plain spread) and
   against the band's strongest response, weights each pixel;
3. fits the known arc (the :class:`NeedleSpec`'s radius and arc length) in 3-D by robust least squares
   (``scipy.optimize.least_squares``, soft-L1 loss) against both views at once: every needle pixel's
   distance to the projected arc, and every point of the projected arc's distance to the nearest needle
   pixel (so the arc cannot slide along its circle beyond what is seen), from a few starting grasp
   angles.

The result reports the fit's residual; when too few needle pixels are found in either view,
:class:`NeedleNotFoundError` is raised instead of a guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from visuoteach.errors import DegenerateInputError, InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.camera import StereoRig
from visuoteach.vision.sewing import NeedleSpec

__all__ = ["NeedleGrasp", "NeedleNotFoundError", "detect_needle_grasp", "segment_needle"]


class NeedleNotFoundError(DegenerateInputError):
    """The needle was not seen near the driver's jaws (in one view or both)."""


@dataclass(frozen=True)
class NeedleGrasp:
    """The needle's pose in the jaws, as measured.

    Attributes
    ----------
    T_tool_needle : ndarray, shape (4, 4)
        Pose of the needle frame in the holding tool's frame.
    T_cam_needle : ndarray, shape (4, 4)
        The same in ``cam`` (with the tool pose given).
    residual_px : float
        RMS distance of the needle pixels to the fitted arc, over both views (pixels).
    n_pixels : tuple of int
        Needle pixels used in the left and right images.
    """

    T_tool_needle: NDArray[np.float64]
    T_cam_needle: NDArray[np.float64]
    residual_px: float
    n_pixels: tuple[int, int]

    def tip_tool(self, needle: NeedleSpec) -> NDArray[np.float64]:
        """The needle tip in the tool frame (m), shape (3,)."""
        return se3.transform_points(self.T_tool_needle, needle.tip)


def _ridge(
    gray: NDArray[np.uint8], sigma_px: float, polarity: str, with_noise: bool = False
) -> NDArray[np.float32] | tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Ridge strength: the Hessian eigenvalue of largest magnitude, signed for the wanted polarity.

    With ``with_noise`` also the unclipped response and the gradient's magnitude (to measure the noise
    level where the image is flat)."""
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), sigma_px)
    dxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    dyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    dxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    half_tr = 0.5 * (dxx + dyy)
    disc = np.sqrt(0.25 * (dxx - dyy) ** 2 + dxy**2)
    lo, hi = half_tr - disc, half_tr + disc  # eigenvalues, lo <= hi
    bright = np.maximum(-lo, 0.0) - np.maximum(hi, 0.0)  # strongly curved down across, flat along
    dark = np.maximum(hi, 0.0) - np.maximum(-lo, 0.0)
    r = {"bright": bright, "dark": dark, "any": np.maximum(bright, dark)}[polarity] * np.float32(sigma_px**2)
    if not with_noise:
        return np.maximum(r, 0.0)  # scale-normalised
    grad = np.abs(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)) + np.abs(cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
    return np.maximum(r, 0.0), r, grad


def segment_needle(
    gray: NDArray[np.uint8],
    band: NDArray[np.bool_],
    *,
    sigma_px: float | tuple[float, ...] = 1.0,
    polarity: Literal["bright", "dark", "any"] = "bright",
    threshold_sigmas: float = 6.0,
    relative_threshold: float = 0.45,
    grow_threshold: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels of a thin wire inside a band of an image, and their ridge strengths (signal to noise).

    Parameters
    ----------
    gray : ndarray, shape (h, w), uint8
    band : ndarray of bool, shape (h, w)
        Where to look.
    sigma_px : float or tuple of float
        Scale(s) of the ridge filter (pixels), about the image blur; with several, each pixel keeps its
        best signal to noise over them (a sharp one-pixel wire wants a finer scale than a blurred one).
    polarity : {"bright", "dark", "any"}
        A wire brighter or darker than its surroundings.
    threshold_sigmas : float
        Pixels are kept whose strength exceeds this many noise levels (and ``relative_threshold`` of
        the band's strongest). The noise level is a robust spread (1.4826 MAD) of the unclipped response outside
        the band, in the same crop, where the image is flattest (gradient below its median): the crop
        may hold marker borders, the jaws or a textured background, whose strong responses would swamp
        a standard deviation or a percentile.
    relative_threshold : float
        Fraction of the band's strongest response a pixel needs: the wire's flanks and faint clutter
        fall below it (0.45 measured best on renders, against 0.25 and 0.35: tip error p95 0.41 mm
        against 0.66 and 0.50 on 30 of the benchmark's grasps).
    grow_threshold : float, optional
        Hysteresis: also keep the pixels above this fraction of the band's strongest response (and half
        ``threshold_sigmas``) that are 8-connected to a kept one. A wire's ridge response fades over its
        last pixels, where the filter sees it end; without growing, the wire seems to stop a few pixels
        short of the needle's tip, which the fit then reads as slip. None: no growing.

    Returns
    -------
    pixels : ndarray, shape (n, 2)
        ``(x, y)`` pixel coordinates.
    strength : ndarray, shape (n,)
        In noise levels.
    """
    ys, xs = np.nonzero(band)
    if len(xs) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    x0, x1, y0, y1 = max(xs.min() - 12, 0), xs.max() + 13, max(ys.min() - 12, 0), ys.max() + 13
    outside, snr = None, None
    for sg in np.atleast_1d(np.asarray(sigma_px, dtype=float)):
        r, raw, grad = _ridge(gray[y0:y1, x0:x1], float(sg), polarity, with_noise=True)
        if outside is None:
            outside = np.ones(r.shape, bool)
            outside[ys - y0, xs - x0] = False
        spread = 0.0
        if np.count_nonzero(outside) > 100:
            flat = outside & (grad <= np.median(grad[outside]))
            noise = raw[flat]
            spread = 1.4826 * float(np.median(np.abs(noise - np.median(noise))))
        v = r[ys - y0, xs - x0] / max(spread, 1e-3)
        snr = v if snr is None else np.maximum(snr, v)
    thr = max(threshold_sigmas, relative_threshold * float(snr.max()))
    keep = snr > thr
    if grow_threshold is not None and np.any(keep):
        low = snr > max(0.5 * threshold_sigmas, grow_threshold * float(snr.max()))
        img = np.zeros((y1 - y0 + 2, x1 - x0 + 2), np.uint8)
        img[ys[low] - y0 + 1, xs[low] - x0 + 1] = 1
        _, labels = cv2.connectedComponents(img, connectivity=8)
        lab = labels[ys - y0 + 1, xs - x0 + 1]
        seeds = np.unique(lab[keep & low])
        keep |= low & np.isin(lab, seeds[seeds > 0])
    return np.column_stack([xs[keep], ys[keep]]).astype(float), snr[keep].astype(float)


def _arc_band(rig: StereoRig, v: int, T_cam_needle_list, needle: NeedleSpec, width_px: float):
    cam = (rig.left, rig.right)[v]
    T_v = (np.eye(4), rig.T_right_left)[v]
    w, h = cam.image_size
    mask = np.zeros((h, w), np.uint8)
    for T in T_cam_needle_list:
        p = cam.project(se3.transform_points(T_v @ T, needle.points(60)))
        if not np.all(np.isfinite(p)):
            continue
        cv2.polylines(mask, [np.round(p).astype(np.int32).reshape(-1, 1, 2)], False, 255, 1)
    mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(width_px) + 1,) * 2))
    return mask > 0


def _jaws_mask(
    rig: StereoRig,
    v: int,
    T_cam_tool: NDArray[np.float64],
    radius_m: float,
    length_m: float,
    margin_px: float,
    near_m: float = 0.0,
) -> NDArray[np.bool_]:
    """Pixels within ``radius_m`` (and ``margin_px``) of the driver's axis from ``near_m`` to ``length_m``
    behind its origin (along its ``-z``): the jaws and the shaft's end, whose edges a ridge filter takes for
    wire, or the marker body's faces."""
    cam = (rig.left, rig.right)[v]
    T = (np.eye(4), rig.T_right_left)[v] @ T_cam_tool
    w, h = cam.image_size
    axis = se3.transform_points(T, np.column_stack([np.zeros((12, 2)), np.linspace(-near_m, -length_m, 12)]))
    mask = np.zeros((h, w), np.uint8)
    if np.any(axis[:, 2] <= 1e-3):
        return mask > 0
    p = cam.project(axis)
    if not np.all(np.isfinite(p)):
        return mask > 0
    r_px = float(cam.K[0, 0]) * radius_m / float(axis[:, 2].min()) + margin_px
    cv2.polylines(mask, [np.round(p).astype(np.int32).reshape(-1, 1, 2)], False, 255, 2 * int(np.ceil(r_px)) + 1)
    return mask > 0


def detect_needle_grasp(
    rig: StereoRig,
    images: tuple[NDArray[np.uint8], NDArray[np.uint8]],
    T_cam_tool: NDArray[np.float64],
    needle: NeedleSpec,
    T_tool_needle_nominal: NDArray[np.float64] | None = None,
    *,
    slip_rad: float = 0.5,
    tilt_rad: float = 0.35,
    band_px: float = 4.0,
    sigma_px: float | tuple[float, ...] = (0.7, 1.3),
    polarity: Literal["bright", "dark", "any"] = "bright",
    min_pixels: int = 8,
    grasp_sigma_m: float = 3e-4,
    min_inlier_share: float = 0.9,
    tool_covariance: NDArray[np.float64] | None = None,
    jaws_m: tuple[float, float] | None = None,
    body_m: tuple[float, float, float] | None = None,
    grow_threshold: float | None = None,
) -> NeedleGrasp:
    """Measure ``T_tool_needle`` from a stereo pair and the holding tool's pose.

    Parameters
    ----------
    rig : StereoRig
    images : (left, right) ndarrays, shape (h, w) or (h, w, 3), uint8
    T_cam_tool : ndarray, shape (4, 4)
        Pose of the holding driver (from the tracker).
    needle : NeedleSpec
        Radius and arc length of the needle.
    T_tool_needle_nominal : ndarray, shape (4, 4), optional
        The expected grasp; ``needle.T_tool_needle()`` by default.
    slip_rad, tilt_rad : float
        How far the needle may have turned along its arc in the jaws, and about the jaws' axis (tool
        ``y``), from the nominal grasp: the search band covers these.
    band_px : float
        Half-width of the search band around the predicted arcs (pixels).
    sigma_px : float or tuple of float
        Ridge filter scale(s) (pixels), see :func:`segment_needle`: 1.3 suits renders blurred by 1.0-1.3 px
        (measured best against 1.0 and 1.5), 0.7 the simulated cell's sharp one-pixel wire.
    polarity : {"bright", "dark", "any"}
        The needle is brighter (polished steel under light) or darker than what is behind it.
    min_pixels : int
        Needle pixels needed in each view.
    grasp_sigma_m : float
        How far (1 sigma, m) the wire may sit from the nominal grasp point other than by sliding along
        its arc or tilting: the jaws clamp it. A prior in the fit, worth one pixel of residual per sigma;
        it anchors the needle's depth, which stereo alone measures poorly on an 8 mm needle.
    min_inlier_share : float
        Share of each view's needle pixels the fitted arc must pass within 2 px of; below it, the
        segmentation took clutter for wire and no grasp is reported.
    tool_covariance : ndarray, shape (6, 6), optional
        Covariance of ``T_cam_tool`` (:attr:`~visuoteach.vision.records.ToolPose.covariance`: translation
        first, in the tool frame, i.e. at the jaws). The needle is measured in the images, so where the
        tool pose is uncertain the grasp prior widens by it (per tool axis, in quadrature): the needle
        then follows its pixels rather than a jaw position that is itself off. Without it the tool pose
        is taken as exact.
    jaws_m : (float, float), optional
        ``(radius, length)`` (m) of the driver's jaws about its axis, from the tool origin back along its
        ``-z``: their image (and 2 px around it) is left out of the search, and the arc owes no pixels
        there (the jaws hide or clutter the wire). For views where the jaws' flat, bright faces sit
        beside the wire (the simulated cell's ``(0.0018, 0.012)``); None, the default, masks nothing:
        where the shaft points at the camera the mask would cover the whole needle (the synthetic
        benchmark's grasps: 11 of 20 lost).
    body_m : (float, float, float), optional
        ``(radius, near, far)`` (m): the marker body about the driver's axis from ``near`` to ``far`` behind
        the tool origin, left out like the jaws. Where the body sits close behind the jaws its faces' edges
        appear beside the needle in views from behind the shaft (the simulated drivers' prisms 35 mm back:
        16-20 % of the needle pixels were left off the arc without it, and every grasp was refused).
    grow_threshold : float, optional
        Hysteresis in the segmentation (:func:`segment_needle`): the wire's last pixels at the tip, where
        the ridge response fades, are kept, so the fit does not read a short wire as slip. For sharp,
        unblurred renders (the simulated cell: 0.15; with the needle 0.14 m away, slip error median 0.18
        rad without it, 0.02 with it, over 8 grasps); on blurred ones it grows into the flanks and the
        noise (the synthetic benchmark's tip error median 0.38 mm with it, 0.32 without: None, the
        default).

    Returns
    -------
    NeedleGrasp

    Raises
    ------
    NeedleNotFoundError
        Fewer than ``min_pixels`` needle pixels in a view, or the fitted arc leaves more than
        ``1 - min_inlier_share`` of a view's needle pixels (clutter, or no convergence onto them).
    InvalidInputError
        Images of the wrong size.
    """
    T_nom = needle.T_tool_needle() if T_tool_needle_nominal is None else se3.as_pose(T_tool_needle_nominal)
    T_cam_tool = se3.as_pose(T_cam_tool, "needle grasp: T_cam_tool")
    prior_sigma_m = np.full(3, float(grasp_sigma_m))
    if tool_covariance is not None:
        cov = np.asarray(tool_covariance, dtype=float)
        if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
            raise InvalidInputError(f"needle grasp: tool_covariance must be a finite 6x6 matrix, got {cov.shape}")
        prior_sigma_m = np.sqrt(grasp_sigma_m**2 + np.clip(np.diag(cov)[:3], 0.0, None))
    grays = []
    for v, im in enumerate(images):
        w, h = (rig.left, rig.right)[v].image_size
        if im.shape[:2] != (h, w):
            raise InvalidInputError(f"needle grasp: image {v} is {im.shape[1]}x{im.shape[0]}, rig says {w}x{h}")
        grays.append(im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY))

    # The grasp as a perturbation of the nominal one, in the tool frame: T_tool_needle = G(x) T_nom, with
    # x = (slip about the needle axis through the jaws, tilt about tool y, yaw about tool x, offset).
    def grasp(x: NDArray[np.float64]) -> NDArray[np.float64]:
        # Turning the needle about its own axis slides the arc through the jaws (slip); then the whole
        # needle is tilted about the jaws (the tool origin) and shifted.
        return se3.from_rotvec([x[2], x[1], 0.0], x[3:6]) @ T_nom @ se3.from_rotvec([0.0, 0.0, x[0]])

    # Several starts: a circle seen obliquely has two nearly equally good orientations (the conic's
    # ambiguity), and the slip may be large.
    starts = [
        np.array([s, t, u, 0.0, 0.0, 0.0])
        for s in (-0.5 * slip_rad, 0.0, 0.5 * slip_rad)
        for t, u in (
            (0.0, 0.0),
            (0.5 * tilt_rad, 0.0),
            (-0.5 * tilt_rad, 0.0),
            (0.0, 0.5 * tilt_rad),
            (0.0, -0.5 * tilt_rad),
        )
    ]
    band_poses = [T_cam_tool @ grasp(np.array([s, t, 0, 0, 0, 0])) for s in np.linspace(-slip_rad, slip_rad, 5)
                  for t in np.linspace(-tilt_rad, tilt_rad, 3)]  # fmt: skip
    px, wt, dts = [], [], []
    for v in (0, 1):
        band = _arc_band(rig, v, band_poses, needle, band_px)
        hidden = None
        if jaws_m is not None:
            hidden = _jaws_mask(rig, v, T_cam_tool, jaws_m[0], jaws_m[1], 2.0)
        if body_m is not None:
            body = _jaws_mask(rig, v, T_cam_tool, body_m[0], body_m[2], 2.0, near_m=body_m[1])
            hidden = body if hidden is None else hidden | body
        if hidden is not None:
            band &= ~hidden
        p, s = segment_needle(grays[v], band, sigma_px=sigma_px, polarity=polarity, grow_threshold=grow_threshold)
        if len(p) < min_pixels:
            side = "left" if v == 0 else "right"
            raise NeedleNotFoundError(
                f"needle grasp: only {len(p)} needle pixels near the jaws in the {side} image (need {min_pixels})"
            )
        px.append(p)
        wt.append(np.sqrt(s / np.median(s)).clip(0.3, 2.0))
        mask = np.full(grays[v].shape, 255, np.uint8)
        mask[p[:, 1].astype(int), p[:, 0].astype(int)] = 0
        dt = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        if hidden is not None:
            dt[hidden] = 0.0  # where the jaws hide or clutter the wire, the arc owes no pixels
        dts.append(dt)
    cams = (rig.left, rig.right)
    T_views = (np.eye(4), rig.T_right_left)
    arc = needle.points(48)
    dense = needle.points(100)

    def residuals(x: NDArray[np.float64]) -> NDArray[np.float64]:
        T = T_cam_tool @ grasp(x)
        out = []
        for v in (0, 1):
            q = cams[v].project(se3.transform_points(T_views[v] @ T, dense))
            # Pixel to arc: distance to the nearest of the densely sampled arc points (about 0.3 px apart).
            d2 = ((px[v][:, None, :] - q[None, :, :]) ** 2).sum(-1)
            out.append(np.sqrt(d2.min(1) + 1e-12) * wt[v])
            # Arc to pixels: the distance map of the needle pixels along the arc, bilinear.
            qa = cams[v].project(se3.transform_points(T_views[v] @ T, arc)).astype(np.float32)
            d = cv2.remap(dts[v], qa[:, 0:1], qa[:, 1:2], cv2.INTER_LINEAR, borderValue=50.0).ravel()
            out.append(0.5 * d.astype(float))
        # The jaws clamp the wire: the needle cannot move far from them other than along its arc.
        out.append(np.asarray(x[3:6]) / prior_sigma_m)
        return np.concatenate(out)

    opts = dict(loss="soft_l1", f_scale=1.0, x_scale=[0.1, 0.1, 0.1, 1e-3, 1e-3, 1e-3])
    # A few steps from every start, then the most promising two to convergence.
    rough = sorted((least_squares(residuals, x0, max_nfev=8, **opts) for x0 in starts), key=lambda r: r.cost)
    best = min((least_squares(residuals, r.x, max_nfev=100, **opts) for r in rough[:2]), key=lambda r: r.cost)
    T_tool_needle = grasp(best.x)
    T = T_cam_tool @ T_tool_needle
    res = []
    for v in (0, 1):
        q = cams[v].project(se3.transform_points(T_views[v] @ T, dense))
        res.append(np.sqrt(((px[v][:, None, :] - q[None, :, :]) ** 2).sum(-1).min(1)))
        # The arc must account for (nearly) every needle pixel of each view: pixels it leaves are clutter
        # the segmentation took for wire (a textured background's bright strips, the jaws), which may
        # have pulled the fit; then the grasp is not reported. (On renders every pixel is within 2 px.)
        share = float(np.mean(res[-1] < 2.0))
        if share < min_inlier_share:
            side = "left" if v == 0 else "right"
            raise NeedleNotFoundError(
                f"needle grasp: the arc fit leaves {100 * (1 - share):.0f} % of the needle pixels in the {side}"
                f" image more than 2 px off (clutter near the jaws); need at most {100 * (1 - min_inlier_share):.0f} %"
            )
    res = np.concatenate(res)
    inl = res < 2.0
    return NeedleGrasp(
        T_tool_needle=T_tool_needle,
        T_cam_needle=T,
        residual_px=float(np.sqrt(np.mean(res[inl] ** 2))),
        n_pixels=(len(px[0]), len(px[1])),
    )
