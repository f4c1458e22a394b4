"""The dual-rate Kalman filter against filterpy, with latency, across +-pi, and its rejection rules."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from visuoteach.control._so3 import pose_inv, rot_exp, rot_log
from visuoteach.control.kalman import OFFSET_DRIFT, PAPER_Q, PAPER_R, DualRateKalman, noise_from_mm_rad
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.records import ToolPose


def _rotz(a):
    return Rotation.from_rotvec([0.0, 0.0, a]).as_matrix()


# -- the closed-form helpers against the shared (scipy-based) geometry ------------------------------------
@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-2, np.pi - 1e-4, np.pi - 1e-8, np.pi])
def test_rot_exp_log_match_scipy(rng, angle):
    for _ in range(20):
        axis = rng.normal(size=3)
        w = angle * axis / np.linalg.norm(axis)
        R = rot_exp(w)
        np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
        w_back = rot_log(R)
        # At exactly pi the sign is arbitrary; compare rotations there, vectors elsewhere.
        np.testing.assert_allclose(rot_exp(w_back), R, atol=1e-9)
        if angle < np.pi - 1e-6:
            np.testing.assert_allclose(w_back, w, atol=1e-8)
        assert np.linalg.norm(w_back) <= np.pi + 1e-12


def test_pose_inv_matches_se3(rng):
    T = se3.from_rotvec(rng.normal(size=3), rng.normal(size=3))
    np.testing.assert_allclose(pose_inv(T), se3.inv(T), atol=1e-15)


def test_paper_defaults_in_si():
    np.testing.assert_allclose(np.diag(PAPER_Q), [0.25e-6] * 3 + [0.02] * 3)
    np.testing.assert_allclose(np.diag(PAPER_R), [0.35e-6] * 3 + [0.04] * 3)
    with pytest.raises(InvalidInputError):
        noise_from_mm_rad(-1.0, 0.1)


# -- filterpy as the oracle, zero latency ----------------------------------------------------------------
def _filterpy(Q_step, R, x0, P0):
    kf = KalmanFilter(dim_x=6, dim_z=6, dim_u=6)
    kf.F, kf.H, kf.B = np.eye(6), np.eye(6), np.eye(6)
    kf.Q, kf.R = Q_step.copy(), R.copy()
    kf.x, kf.P = x0.reshape(6, 1).astype(float), P0.copy()
    return kf


@pytest.mark.parametrize("mode", ["translation", "rotation"])
def test_matches_filterpy_with_zero_latency(rng, mode):
    """Same Q, R, inputs: same estimates and covariances. The motion is chosen so that the pose filter is
    exactly linear (translation with a fixed orientation, or rotation about one fixed axis), where its
    error-state parametrisation coincides with filterpy's plain vector state."""
    dt, n = 1.0 / 30.0, 150
    Q = noise_from_mm_rad([0.25, 0.1, 0.4], [0.02, 0.01, 0.03])
    R = noise_from_mm_rad([0.35, 0.5, 0.2], [0.04, 0.05, 0.03])
    P0 = np.diag([4e-6, 2e-6, 1e-6, 0.1, 0.05, 0.08])
    t = np.arange(n) * dt
    if mode == "translation":
        Rcb = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
        p_bt = np.stack([0.05 * np.sin(t), 0.03 * t, 0.02 * np.cos(2 * t)], axis=1)
        R_bt = np.broadcast_to(Rotation.from_rotvec([0.1, 0.5, -0.3]).as_matrix(), (n, 3, 3))
    else:
        Rcb = _rotz(0.7)
        p_bt = np.broadcast_to([0.4, -0.1, 0.3], (n, 3))
        R_bt = np.stack([_rotz(a) for a in 0.8 * np.sin(t)])
    T_cam_base = se3.make(Rcb, [0.1, 0.2, 0.9])
    T_bt = se3.make(R_bt, p_bt)
    T_true = T_cam_base @ T_bt
    # Measurements: noise only where the motion keeps the filter linear.
    noise = rng.normal(size=(n, 6)) * np.sqrt(np.diag(R))
    if mode == "translation":
        noise[:, 3:] = 0.0
        rot_noise = np.broadcast_to(np.eye(3), (n, 3, 3))
    else:
        noise[:, 3:5] = 0.0
        rot_noise = np.stack([_rotz(a) for a in noise[:, 5]])
    Z = T_true.copy()
    Z[:, :3, 3] += noise[:, :3]
    Z[:, :3, :3] = Z[:, :3, :3] @ rot_noise
    # A-priori estimate, off in position (and about z in rotation mode).
    x_off = np.array([3e-3, -2e-3, 1e-3, 0.0, 0.0, 0.2 if mode == "rotation" else 0.0])
    T0 = T_true[0].copy()
    T0[:3, 3] += x_off[:3]
    T0[:3, :3] = T0[:3, :3] @ _rotz(x_off[5])

    kf_ours = DualRateKalman(Q, R, q_period_s=dt)
    kf_ours.predict(t[0], T_bt[0])
    kf_ours.reset(T0, P0)
    x0 = np.concatenate([T0[:3, 3], [0.0, 0.0, Rotation.from_matrix(T0[:3, :3]).as_rotvec()[2]]])
    oracle = _filterpy(Q, R, x0, P0)
    theta_kin = Rotation.from_matrix(T_true[:, :3, :3]).as_rotvec()[:, 2]
    for k in range(1, n):
        kf_ours.predict(t[k], T_bt[k])
        u = np.zeros(6)
        u[:3] = Rcb @ (p_bt[k] - p_bt[k - 1])
        u[5] = theta_kin[k] - theta_kin[k - 1]
        oracle.predict(u=u.reshape(6, 1))
        assert kf_ours.update(t[k], Z[k])
        z = np.concatenate([Z[k, :3, 3], [0.0, 0.0, Rotation.from_matrix(Z[k, :3, :3]).as_rotvec()[2]]])
        oracle.update(z.reshape(6, 1))
        est = kf_ours.T_cam_tool
        np.testing.assert_allclose(est[:3, 3], oracle.x[:3, 0], atol=1e-12)
        ang = Rotation.from_matrix(est[:3, :3]).as_rotvec()
        np.testing.assert_allclose(ang, [0.0, 0.0, oracle.x[5, 0]] if mode == "rotation" else ang, atol=1e-10)
        np.testing.assert_allclose(kf_ours.P, oracle.P, rtol=1e-9, atol=1e-18)
    if mode == "translation":
        np.testing.assert_allclose(kf_ours.T_cam_tool[:3, :3], T_true[-1, :3, :3], atol=1e-12)


def test_steady_state_matches_the_papers_figure():
    """With the paper's Q (per frame) and R, the steady state is about 0.44 mm per axis, for any robot rate."""
    q, r = 0.25, 0.35
    p_post = (-q + np.sqrt(q * q + 4 * q * r)) / 2.0  # mm^2, the Riccati fixed point
    assert np.sqrt(p_post) == pytest.approx(0.443, abs=1e-3)
    T = se3.from_rotvec([0.1, 0.2, 0.3], [0.1, 0.0, 0.5])
    for q_period_s, rel in ((33e-3, 1e-9), (1.0 / 30.0, 0.02)):
        kf = DualRateKalman(q_period_s=q_period_s)
        for k in range(3000):  # 3 s at 1 kHz, a frame every 33 ticks
            kf.predict(k * 1e-3, T)
            if k % 33 == 0:
                kf.update(k * 1e-3, T)
                P_post = kf.P
        # With a Q period of exactly 33 ticks the fixed point is exact; with 1/30 s it moves by 1 %.
        assert P_post[0, 0] == pytest.approx(p_post * 1e-6, rel=rel)


# -- latency compensation --------------------------------------------------------------------------------
def _moving_scene(rng, latency_s, duration_s=4.0, noise_mm=0.2):
    """A tool moving at up to ~0.16 m/s; the robot's model is off by a base-side error of a few mm."""
    t = np.arange(int(duration_s * 1000)) * 1e-3
    p = np.stack([0.05 * np.sin(np.pi * t), 0.03 * np.cos(np.pi * t), 0.01 * t], axis=1)
    rv = np.stack([0.3 * np.sin(0.5 * np.pi * t), 0.1 + 0 * t, 0.2 * np.cos(0.5 * np.pi * t)], axis=1)
    T_bt = se3.from_rotvec(rv, p + np.array([0.4, 0.0, 0.3]))
    E = se3.from_rotvec([0.004, -0.003, 0.002], [0.003, -0.002, 0.004])
    T_cam_base = se3.from_rotvec([2.0, 0.3, -0.4], [0.1, 0.05, 1.0])
    T_true = T_cam_base @ E @ T_bt
    frames = []
    for k in range(0, len(t), 33):
        tc = t[k]
        if tc + latency_s <= t[-1]:
            Z = T_true[k].copy()
            Z[:3, 3] += rng.normal(scale=noise_mm * 1e-3, size=3)
            Z[:3, :3] = Z[:3, :3] @ rot_exp(rng.normal(scale=1e-3, size=3))
            frames.append((tc + latency_s, tc, Z))
    return t, T_bt, T_true, T_cam_base, frames


def _run(kf, t, T_bt, frames, T_init):
    est = np.empty((len(t), 4, 4))
    j = 0
    kf.predict(t[0], T_bt[0])
    kf.reset(T_init)
    for k in range(len(t)):
        kf.predict(t[k], T_bt[k])
        while j < len(frames) and frames[j][0] <= t[k] + 1e-12:
            kf.update(frames[j][1], frames[j][2])
            j += 1
        est[k] = kf.T_cam_tool
    return est


def test_latency_compensation_cuts_the_lag_error_5x(rng):
    t, T_bt, T_true, T_cam_base, frames = _moving_scene(rng, latency_s=0.1)
    R = noise_from_mm_rad(0.04, 1e-6)
    T_init = T_cam_base @ T_bt[0]
    err = {}
    for comp in (True, False):
        kf = DualRateKalman(PAPER_Q, R, compensate_latency=comp)
        est = _run(kf, t, T_bt, frames, T_init)
        e = se3.translation_distance(est, T_true)[1000:]  # after the first second
        err[comp] = float(e.mean())
    assert err[False] > 3e-3  # the uncompensated filter lags by millimetres at this speed
    assert err[True] < 0.5e-3
    assert err[False] >= 5 * err[True]


def test_rotations_cross_pi_without_jumps(rng):
    """The tool turns steadily through a half turn; the estimate follows it without a jump."""
    n = 2000
    t = np.arange(n) * 1e-3
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    ang = np.pi - 0.5 + 1.0 * t / t[-1]  # from pi - 0.5 through pi to pi + 0.5
    T_bt = se3.from_rotvec(ang[:, None] * axis, np.broadcast_to([0.3, 0.1, 0.2], (n, 3)))
    T_true = T_bt.copy()
    frames = []
    for k in range(0, n, 33):
        Z = T_true[k].copy()
        Z[:3, :3] = Z[:3, :3] @ rot_exp(rng.normal(scale=0.01, size=3))
        Z[:3, 3] += rng.normal(scale=3e-4, size=3)
        frames.append((t[k] + 0.05, t[k], Z))
    kf = DualRateKalman()
    est = _run(kf, t, T_bt, frames, T_true[0])
    step = se3.rotation_angle(est[:-1], est[1:])
    assert step.max() < 0.03  # rad: motion of 0.5 mrad per tick plus corrections of a few mrad
    assert se3.rotation_angle(est, T_true).max() < 0.03
    assert kf.rejected == {"too_old": 0, "out_of_order": 0, "future": 0}


# -- rejection and bookkeeping ---------------------------------------------------------------------------
def test_rejects_old_out_of_order_and_future_frames():
    kf = DualRateKalman(history_s=0.2)
    T = se3.from_rotvec([0.0, 0.0, 0.1], [0.1, 0.2, 0.3])
    for k in range(1001):
        kf.predict(k * 1e-3, T)
    assert kf.robot_pose_at(0.5) is None  # dropped from the 0.2 s history
    assert kf.update(1.0 - 0.1, T)
    assert not kf.update(1.0 - 0.1, T)  # same capture time again
    assert not kf.update(1.0 - 0.15, T)  # earlier than the last accepted
    assert not kf.update(1.0 + 0.01, T)  # after the latest robot pose
    kf.predict(1.5, T)
    assert not kf.update(1.0, T)  # in order, but older than the history now
    assert kf.rejected == {"too_old": 1, "out_of_order": 2, "future": 1}
    assert kf.n_updates == 1
    with pytest.raises(InvalidInputError, match="NaN"):
        kf.update(1.4, np.full((4, 4), np.nan))
    with pytest.raises(InvalidInputError, match="back"):
        kf.predict(1.0, T)


def test_history_stays_bounded_and_interpolates():
    kf = DualRateKalman(history_s=0.1)
    for k in range(20000):
        t = k * 1e-3
        kf.predict(t, se3.from_rotvec([0.0, 0.0, t], [t, 0.0, 0.0]))
    assert kf._h1 - kf._h0 <= 102
    T = kf.robot_pose_at(19.9505)
    np.testing.assert_allclose(T, se3.from_rotvec([0.0, 0.0, 19.9505], [19.9505, 0.0, 0.0]), atol=1e-12)


def test_first_frame_initialises_and_tool_pose_records():
    kf = DualRateKalman()
    T = se3.from_rotvec([0.2, 0.0, 0.0], [0.0, 0.1, 0.5])
    kf.predict(0.0, se3.identity())
    assert not kf.initialised
    assert not kf.update_tool_pose(ToolPose(t=0.0, tool="A", T_cam_tool=None, status="lost"))
    cov = np.diag([1e-6, 4e-6, 9e-6, 1e-3, 1e-3, 1e-3])
    kf.predict(0.01, se3.identity())
    assert kf.update_tool_pose(ToolPose(0.0, "A", T, "detected", covariance=cov), use_covariance=True)
    np.testing.assert_allclose(kf.T_cam_tool, T, atol=1e-15)
    R = T[:3, :3]
    np.testing.assert_allclose(kf.P[:3, :3], R @ cov[:3, :3] @ R.T, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.floats(0.0, np.pi - 1e-6))
def test_rot_log_inverts_rot_exp(axis, angle):
    a = np.array(axis)
    assume(np.linalg.norm(a) > 1e-3)
    w = angle * a / np.linalg.norm(a)
    np.testing.assert_allclose(rot_log(rot_exp(w)), w, atol=1e-7)


def test_prediction_carries_the_estimate_by_the_robot_motion(rng):
    """Many small predictions compose to T_est(t0) @ inv(T_bt(t0)) @ T_bt(t), and P grows by Q per period."""
    kf = DualRateKalman(q_period_s=0.01)
    T_bt = se3.from_rotvec(rng.normal(scale=0.3, size=(50, 3)), rng.normal(scale=0.1, size=(50, 3)))
    T0 = se3.from_rotvec([0.5, -0.2, 0.1], [0.2, 0.3, 1.0])
    kf.predict(0.0, T_bt[0])
    kf.reset(T0)
    for k in range(1, 50):
        kf.predict(k * 1e-3, T_bt[k])
    np.testing.assert_allclose(kf.T_cam_tool, T0 @ se3.inv(T_bt[0]) @ T_bt[-1], atol=1e-12)
    np.testing.assert_allclose(kf.P, PAPER_R + PAPER_Q * 4.9, rtol=1e-12)


# -- the drifting offset -----------------------------------------------------------------------------------
def _drifting_scene(rng, latency_s=0.1, duration_s=4.0, noise_mm=0.05):
    """The robot's kinematic offset drifts as the arm moves (its error is a function of its posture): here a
    base-side error whose translation moves 3 mm/s one way, then the other; frames 100 ms late."""
    t = np.arange(int(duration_s * 1000)) * 1e-3
    p = np.stack([0.05 * np.sin(np.pi * t / 2), 0.02 * t, 0.01 * np.cos(np.pi * t / 2)], axis=1)
    T_bt = se3.from_rotvec(np.tile([0.1, 0.2, -0.1], (len(t), 1)), p + np.array([0.4, 0.0, 0.3]))
    T_cam_base = se3.from_rotvec([2.0, 0.3, -0.4], [0.1, 0.05, 1.0])
    drift = np.stack([3e-3 * (duration_s / np.pi) * np.sin(np.pi * t / duration_s), -1e-3 * t, 0 * t], axis=1)
    T_true = se3.make(T_cam_base[:3, :3] @ T_bt[:, :3, :3], (T_cam_base @ T_bt)[:, :3, 3] + drift)
    frames = []
    for k in range(0, len(t), 33):
        if t[k] + latency_s <= t[-1]:
            Z = T_true[k].copy()
            Z[:3, 3] += rng.normal(scale=noise_mm * 1e-3, size=3)
            frames.append((t[k] + latency_s, t[k], Z))
    return t, T_bt, T_true, T_cam_base, frames


def test_modelling_the_offsets_drift_removes_the_latency_lag(rng):
    """The paper's filter carries the offset a frame measured 100 ms ago to now, so an offset that moves
    3 mm/s is estimated ~0.3 mm behind; with the drift's rate in the state the lag is gone."""
    t, T_bt, T_true, T_cam_base, frames = _drifting_scene(rng)
    R = noise_from_mm_rad(0.0025, 1e-6)
    err = {}
    for drift in (None, OFFSET_DRIFT):
        kf = DualRateKalman(noise_from_mm_rad(0.001, 1e-8), R, drift=drift)
        est = _run(kf, t, T_bt, frames, T_cam_base @ T_bt[0])
        err[drift is not None] = float(se3.translation_distance(est, T_true)[1000:].mean())
    assert err[False] > 0.25e-3
    # What is left is vision's noise (0.09 mm per frame) through the rate's extrapolation over the latency.
    assert err[True] < 0.15e-3 and err[True] < err[False] / 2
    assert kf.drift_rate.shape == (6,) and np.all(np.isfinite(kf.drift_rate))


def test_the_drifting_filter_matches_filterpy_with_zero_latency(rng):
    """Translation with a fixed orientation and frames without latency: the 12-state filter (offset and its
    rate) is linear, and equals filterpy's with F = [[I, dt I], [0, I]] and the white-noise-acceleration Q."""
    dt, n = 1.0 / 30.0, 120
    Q = noise_from_mm_rad([0.01, 0.02, 0.01], [1e-6, 1e-6, 1e-6])
    R = noise_from_mm_rad([0.04, 0.03, 0.05], [1e-6, 1e-6, 1e-6])
    D = np.diag([2e-5, 1e-5, 3e-5, 1e-4, 1e-4, 1e-4])
    t = np.arange(n) * dt
    p_bt = np.stack([0.05 * np.sin(t), 0.03 * t, 0.02 * np.cos(2 * t)], axis=1)
    R_bt = np.broadcast_to(Rotation.from_rotvec([0.1, 0.5, -0.3]).as_matrix(), (n, 3, 3))
    Rcb = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    T_bt = se3.make(R_bt, p_bt)
    T_kin = se3.make(Rcb, [0.1, 0.2, 0.9]) @ T_bt
    Z = T_kin.copy()
    Z[:, :3, 3] += np.outer(t, [2e-3, -1e-3, 0.5e-3]) + rng.normal(size=(n, 3)) * np.sqrt(np.diag(R)[:3])
    kf = DualRateKalman(Q, R, q_period_s=dt, drift=D)
    kf.predict(t[0], T_bt[0])
    kf.reset(T_kin[0], R)
    oracle = KalmanFilter(dim_x=12, dim_z=6, dim_u=12)
    oracle.F = np.block([[np.eye(6), dt * np.eye(6)], [np.zeros((6, 6)), np.eye(6)]])
    oracle.H = np.hstack([np.eye(6), np.zeros((6, 6))])
    oracle.B = np.eye(12)
    oracle.Q = np.block([[Q + D * dt**3 / 3, D * dt**2 / 2], [D * dt**2 / 2, D * dt]])
    oracle.R = R.copy()
    oracle.x = np.concatenate([T_kin[0, :3, 3], np.zeros(9)]).reshape(12, 1)
    oracle.P = np.block([[R, np.zeros((6, 6))], [np.zeros((6, 6)), 0.5 * D]])
    for k in range(1, n):
        kf.predict(t[k], T_bt[k])
        u = np.zeros(12)
        u[:3] = Rcb @ (p_bt[k] - p_bt[k - 1])
        oracle.predict(u=u.reshape(12, 1))
        assert kf.update(t[k], Z[k])
        oracle.update(np.concatenate([Z[k, :3, 3], np.zeros(3)]).reshape(6, 1))
        np.testing.assert_allclose(kf.T_cam_tool[:3, 3], oracle.x[:3, 0], atol=1e-12)
        np.testing.assert_allclose(kf.drift_rate[:3], oracle.x[6:9, 0], atol=1e-10)
        np.testing.assert_allclose(kf.P, oracle.P[:6, :6], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(kf.T_cam_tool[:3, :3], T_kin[-1, :3, :3], atol=1e-12)
    assert abs(kf.drift_rate[0] - 2e-3) < 1e-3  # it found the offset's 2 mm/s
