"""The joint stereo pose solve: exactness, agreement with cv2.solvePnP, covariance, planar ambiguity."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from visuoteach.errors import DegenerateInputError
from visuoteach.geometry import se3
from visuoteach.vision import CameraModel, StereoRig, load_tools
from visuoteach.vision.pose import ToolObservations, refine_pose, solve_tool_pose

CAM = CameraModel(
    np.array([[600.0, 0, 321.0], [0, 605.0, 238.0], [0, 0, 1]]), np.array([0.05, -0.1, 0.001, 0.0, 0.0]), (640, 480)
)
RIG = StereoRig(CAM, CAM, se3.from_rotvec([0.0, -0.05, 0.0], [-0.1, 0.002, 0.001]))
TOOL = load_tools()["driver_a"]


def _obs(T_cam_tool, markers=((0, 1), (0, 1)), noise_px=0.0, rng=None):
    P, X, W, M = [], [], [], []
    corners = TOOL.corners_tool()
    T_views = (np.eye(4), RIG.T_right_left)
    for v in (0, 1):
        mi = np.array(markers[v], dtype=np.int64)
        pts = corners[mi].reshape(-1, 3)
        px = CAM.project(se3.transform_points(T_views[v] @ T_cam_tool, pts))
        if noise_px:
            px = px + rng.normal(0, noise_px, px.shape)
        X.append(pts)
        P.append(px)
        W.append(np.ones(len(pts)))
        M.append(np.repeat(mi, 4))
    return ToolObservations(X, P, W, M)


def _pose(rng):
    T_cam_body = se3.from_rotvec([1.4 + rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.3), 0.4], [0.05, 0.0, 0.3])
    return T_cam_body @ se3.inv(TOOL.T_tool_body)


def test_exact_corners_give_the_exact_pose(rng):
    T = _pose(rng)
    obs = _obs(T)
    T0 = T @ se3.from_rotvec([0.05, -0.03, 0.02], [0.002, -0.003, 0.004])
    sol = refine_pose(RIG, obs, T0)
    assert se3.translation_distance(sol.T_cam_tool, T) < 1e-9
    assert se3.rotation_angle(sol.T_cam_tool, T) < 1e-9
    assert sol.rms_px < 1e-6 and sol.n_corners == 16


@pytest.mark.parametrize("distorted", [False, True])
def test_one_view_agrees_with_cv2_solvepnp(rng, distorted):
    """Left view only: the same optimum as OpenCV's LM. With distortion the two weigh residuals slightly
    differently (ours in undistorted, OpenCV's in distorted pixels), so they agree to micrometres."""
    cam = CAM if distorted else CameraModel.ideal(600.0, (640, 480))
    rig = StereoRig(cam, cam, RIG.T_right_left)
    T = _pose(rng)
    obs = _obs(T, markers=((0, 1), ()), noise_px=0.3, rng=rng)
    obs = ToolObservations(obs.points_tool, [cam.project(se3.transform_points(T, obs.points_tool[0]))
                           + rng.normal(0, 0.3, (8, 2)), obs.pixels[1]], obs.weights, obs.marker_index)  # fmt: skip
    T0 = T @ se3.from_rotvec([0.02, 0.0, 0.0], [0.001, 0.0, 0.0])
    sol = refine_pose(rig, obs, T0)
    v0 = se3.to_vec(T0)
    ok, rvec, tvec = cv2.solvePnP(
        obs.points_tool[0], obs.pixels[0], cam.K, cam.dist, v0[3:].copy(), v0[:3].copy(), True, cv2.SOLVEPNP_ITERATIVE
    )
    assert ok
    T_cv = se3.from_rotvec(rvec.ravel(), tvec.ravel())
    tol_m, tol_rad = (5e-5, 1e-3) if distorted else (3e-6, 2e-4)  # a flat optimum: both stop near it
    assert se3.translation_distance(sol.T_cam_tool, T_cv) < tol_m
    assert se3.rotation_angle(sol.T_cam_tool, T_cv) < tol_rad
    if not distorted:  # the same objective: ours is at least as low as OpenCV's
        px_cv, _ = cv2.projectPoints(obs.points_tool[0], rvec, tvec, cam.K, cam.dist)
        cost_cv = float(np.sum((px_cv.reshape(-1, 2) - obs.pixels[0]) ** 2))
        assert sol.cost <= cost_cv * (1 + 1e-6)


def test_covariance_matches_monte_carlo(rng):
    """The reported covariance of the right perturbation agrees with the spread over noisy trials."""
    T = _pose(rng)
    sigma = 0.2
    errs, covs = [], []
    for _ in range(300):
        obs = _obs(T, noise_px=sigma, rng=rng)
        sol = refine_pose(RIG, obs, T)
        errs.append(se3.to_vec(se3.inv(sol.T_cam_tool) @ T))
        covs.append(sol.covariance)
    errs = np.array(errs)
    emp = np.cov(errs.T)
    pred = np.mean(covs, axis=0)
    ratio = np.diag(emp) / np.diag(pred)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio
    assert np.abs(errs.mean(0)).max() < 3 * np.sqrt(np.diag(emp)).max() / np.sqrt(len(errs))


def test_stereo_beats_mono_in_depth(rng):
    T = _pose(rng)
    e_mono, e_stereo = [], []
    for _ in range(100):
        mono = refine_pose(RIG, _obs(T, ((0, 1), ()), 0.2, rng), T)
        stereo = refine_pose(RIG, _obs(T, ((0, 1), (0, 1)), 0.2, rng), T)
        e_mono.append(abs(mono.T_cam_tool[2, 3] - T[2, 3]))
        e_stereo.append(abs(stereo.T_cam_tool[2, 3] - T[2, 3]))
    assert np.median(e_stereo) < 0.5 * np.median(e_mono)


def test_lone_marker_ambiguity_is_kept_and_stereo_settles_it(rng):
    T = _pose(rng)
    # One marker in one view, noisy: IPPE's two solutions both appear as local optima.
    mono = solve_tool_pose(RIG, TOOL, _obs(T, ((1,), ()), 0.3, rng))
    assert len(mono) >= 2
    assert any(se3.rotation_angle(s.T_cam_tool, T) < np.radians(5) for s in mono)
    # The same marker in both views: the best solution is the true one.
    stereo = solve_tool_pose(RIG, TOOL, _obs(T, ((1,), (1,)), 0.1, rng))
    assert se3.rotation_angle(stereo[0].T_cam_tool, T) < np.radians(3)
    assert se3.translation_distance(stereo[0].T_cam_tool @ TOOL.T_tool_body, T @ TOOL.T_tool_body) < 5e-4


def test_too_few_corners():
    obs = ToolObservations([np.zeros((3, 3)), np.zeros((0, 3))], [np.zeros((3, 2)), np.zeros((0, 2))],
                           [np.ones(3), np.zeros(0)], [np.zeros(3, np.int64), np.zeros(0, np.int64)])  # fmt: skip
    with pytest.raises(DegenerateInputError, match="4 corners"):
        solve_tool_pose(RIG, TOOL, obs)
