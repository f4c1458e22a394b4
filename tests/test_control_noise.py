"""The noise experiments: R from a slow straight line, Q and R from any motion log, on the fake cell."""

from __future__ import annotations

import numpy as np
import pytest

from control_fakes import ArmModel, FakeArm, FakeCamera, FakeCell, make_cell
from visuoteach.control._so3 import rot_exp
from visuoteach.control.noise import estimate_filter_noise, estimate_measurement_noise, run_noise_experiment
from visuoteach.errors import DegenerateInputError
from visuoteach.geometry import se3


def _exact_cell(camera):
    cell = FakeCell(camera=camera)
    model = ArmModel()
    arm = FakeArm("A", cell, model, model, np.array([0.3, 0.0, 0.2, 0.2, np.pi / 2, 0.1]))
    cell.add_arm(arm, "tool_A", se3.from_rotvec([2.7, 0.2, 0.3], [-0.2, 0.1, 0.9]))
    return cell, arm


def test_noise_estimate_from_synthetic_line(rng):
    n = 600
    t = np.arange(n) / 30.0
    std_p = np.array([0.3e-3, 0.5e-3, 0.2e-3])
    std_r = np.array([2e-3, 1e-3, 4e-3])
    R0 = se3.from_rotvec([0.3, -0.2, 1.0])[:3, :3]
    p = np.array([0.1, 0.0, 0.8]) + t[:, None] * np.array([0.002, -0.001, 0.0005])
    rv_noise = rng.normal(size=(n, 3)) * std_r
    T = se3.make(R0 @ se3.from_rotvec(rv_noise)[:, :3, :3], p + rng.normal(size=(n, 3)) * std_p)
    est = estimate_measurement_noise(t, T)
    np.testing.assert_allclose(est.std_position_m, std_p, rtol=0.1)
    np.testing.assert_allclose(est.std_rotation_rad, std_r, rtol=0.1)
    np.testing.assert_allclose(est.velocity_m_s, [0.002, -0.001, 0.0005], atol=2e-5)
    with pytest.raises(DegenerateInputError):
        estimate_measurement_noise(t[:5], T[:5])


def test_noise_experiment_on_the_fake_cell():
    cam = FakeCamera(noise_m=0.4e-3, noise_rad=3e-3, seed=11)
    cell, arm = _exact_cell(cam)
    est = run_noise_experiment(arm, cell, cell, "tool_A", direction=(1.0, 0.5, 0.0), length_m=0.05, speed_m_s=0.005)
    assert est.n_samples >= 290
    np.testing.assert_allclose(est.std_position_m, 0.4e-3, rtol=0.15)
    np.testing.assert_allclose(est.std_rotation_rad, 3e-3, rtol=0.15)
    # The line's speed in the camera frame is the commanded one.
    assert np.linalg.norm(est.velocity_m_s) == pytest.approx(0.005, rel=0.02)


def test_filter_noise_recovers_a_random_walk_and_white_noise(rng):
    """Kinematic error doing a random walk (Q per frame) seen through white measurement noise (R)."""
    n = 3000
    t = np.arange(n) / 30.0
    r_std = np.array([0.3e-3, 0.2e-3, 0.4e-3, 2e-3, 3e-3, 1e-3])
    q_std = 0.3 * r_std  # identifiable: over the 10 lags, h Q grows to about R
    a = 2 * np.pi * t / 10.0
    B = se3.from_rotvec(
        np.stack([0.3 * np.sin(a), 0.2 * np.cos(a), 0 * a], 1),
        np.stack([0.1 * np.sin(a), 0.05 * a / a.max(), 0 * a], 1),
    )
    T_cam_base = se3.from_rotvec([2.5, 0.1, 0.3], [0.1, 0.0, 0.9])
    # The filter's process model: the tool moves with the robot's motion, plus a random step per frame.
    T_true = np.empty((n, 4, 4))
    T_true[0] = T_cam_base @ B[0]
    w = rng.normal(size=(n, 6)) * q_std
    for k in range(1, n):
        T = T_true[k - 1] @ se3.inv(B[k - 1]) @ B[k]
        T[:3, 3] += w[k, :3]
        T[:3, :3] = T[:3, :3] @ rot_exp(w[k, 3:])
        T_true[k] = T
    Z = T_true.copy()
    noise = rng.normal(size=(n, 6)) * r_std
    Z[:, :3, 3] += noise[:, :3]
    Z[:, :3, :3] = Z[:, :3, :3] @ np.stack([rot_exp(w) for w in noise[:, 3:]])
    est = estimate_filter_noise(t, Z, B, max_lag=10)
    np.testing.assert_allclose(np.sqrt(np.diag(est.R)), r_std, rtol=0.1)
    np.testing.assert_allclose(np.sqrt(np.diag(est.Q)), q_std, rtol=0.25)
    assert est.period_s == pytest.approx(1 / 30)
    with pytest.raises(DegenerateInputError):
        estimate_filter_noise(t[:20], Z[:20], B[:20])


def test_filter_noise_on_the_fake_cell_finds_a_small_process_noise():
    """On the fake arm moving around, vision's noise is R and the kinematic error hardly changes frame to frame."""
    cell = make_cell(3, error_m=3e-3, error_rad=5e-3, camera=FakeCamera(noise_m=0.3e-3, noise_rad=2e-3, seed=5))
    arm = cell.arms["A"]
    T0 = arm.state().T_base_ee
    ticks, kin, ts, Ts = [0.0], [T0 @ arm.T_ee_tool], [], []
    for k in range(1, 12000):
        tk = k * 1e-3
        a = 2 * np.pi * tk / 5.0
        arm.command_flange(
            T0 @ se3.from_rotvec([0.0, 0.0, 0.2 * np.sin(a)], [0.03 * np.sin(a), 0.02 * np.cos(a) - 0.02, 0.0])
        )
        ticks.append(tk)
        kin.append(arm.state().T_base_ee @ arm.T_ee_tool)
        cell.sleep_until(tk)
        for p in cell.poll():
            ts.append(p.t)
            Ts.append(p.T_cam_tool)
    # A frame captured between ticks saw the arm at the next tick's set-point (the fake arm jumps to it).
    Bs = np.stack(kin)[np.searchsorted(np.array(ticks), np.array(ts) - 1e-9)]
    est = estimate_filter_noise(np.array(ts), np.stack(Ts), Bs)
    np.testing.assert_allclose(np.sqrt(np.diag(est.R))[:3], 0.3e-3, rtol=0.15)
    np.testing.assert_allclose(np.sqrt(np.diag(est.R))[3:], 2e-3, rtol=0.15)
    # The kinematic error changes by far less per frame than the paper's assumed 0.5 mm (0.25 mm^2).
    assert np.sqrt(np.diag(est.Q))[:3].max() < 0.1e-3
