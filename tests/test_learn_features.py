"""Pose features: a chart about the mean rotation, continuous through +-pi; a reference chart along the
phase for turns past pi; the time warp's rotation-matrix features."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.learn.features import ReferenceChart, TangentChart, alignment_features

vec3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(base=vec3, offset=vec3, t=vec3)
def test_round_trip(base, offset, t):
    R0 = Rotation.from_rotvec(3.0 * base).as_matrix()
    # Rotations within pi of R0 (offset norm < pi) map to features and back exactly.
    T = se3.make(R0 @ Rotation.from_rotvec(1.7 * offset).as_matrix(), t)
    chart = TangentChart(R0)
    x = chart.to_features(T[None])[0]
    np.testing.assert_allclose(x[3:], 1.7 * offset, atol=1e-9)
    np.testing.assert_allclose(chart.to_poses(x[None])[0], T, atol=1e-12)


def test_yaw_through_pi_is_continuous():
    yaw = np.linspace(2.9, 3.4, 50)
    T = se3.make(Rotation.from_euler("z", yaw[:, None]).as_matrix())
    x = TangentChart.about_mean(T).to_features(T)
    assert np.abs(np.diff(x[:, 5])).max() < 0.011  # 0.5 rad over 49 steps, no 2 pi jump
    np.testing.assert_allclose(np.diff(x[:, 5]), np.diff(yaw), atol=1e-9)


# -- the reference chart along the phase ----------------------------------------------------------------


def _turn(n, turn_rad, axis=(0.0, 0.0, 1.0)):
    s = np.linspace(0.0, 1.0, n)
    R = Rotation.from_rotvec(np.outer(s * turn_rad, axis)).as_matrix()
    return s, se3.make(R, np.column_stack([s, s**2, np.zeros(n)]))


def test_reference_chart_round_trip_and_small_residuals_on_a_400_degree_turn(rng):
    turn = np.radians(400.0)
    phases, poses = [], []
    for _ in range(4):
        s, T = _turn(120, turn)
        noise = Rotation.from_rotvec(rng.normal(0.0, 0.01, (len(s), 3))).as_matrix()
        T[:, :3, :3] = T[:, :3, :3] @ noise
        phases.append(s)
        poses.append(T)
    chart = ReferenceChart.from_aligned(phases, poses, n_knots=21)
    assert chart.knot_steps_rad.max() < np.radians(25.0)
    for s, T in zip(phases, poses, strict=True):
        x = chart.to_features(T, s)
        assert np.linalg.norm(x[:, 3:], axis=1).max() < 0.06  # residuals: the noise, not the turn
        np.testing.assert_allclose(chart.to_poses(x, s), T, atol=1e-10)
    # The reference itself turns the whole way: 400 degrees of steps, none large.
    steps = se3.rotation_angle(
        se3.make(chart.R_at(np.linspace(0, 1, 401)[:-1])), se3.make(chart.R_at(np.linspace(0, 1, 401)[1:]))
    )
    assert np.sum(steps) == pytest.approx(turn, rel=0.01) and steps.max() < 0.02
    # A fixed chart about the mean cannot: the same rotations wrap (a jump of about 2 pi in the features).
    fixed = TangentChart.about_mean(np.concatenate(poses))
    assert np.abs(np.diff(fixed.to_features(poses[0])[:, 5])).max() > 5.0


def test_reference_chart_knots_from_samples_with_jumping_or_flat_phases():
    s, T = _turn(60, np.radians(300.0))
    # A demonstration whose phase jumps over several knots, and one that stalls (repeated phases).
    jump = np.concatenate([s[:20], s[40:]])
    stall = np.concatenate([s[:30], np.full(10, s[30]), s[30:]])
    T_jump = np.concatenate([T[:20], T[40:]])
    T_stall = np.concatenate([T[:30], np.repeat(T[30:31], 10, axis=0), T[30:]])
    chart = ReferenceChart.from_aligned([jump, stall], [T_jump, T_stall], n_knots=31)
    truth = Rotation.from_rotvec(np.outer(chart.s * np.radians(300.0), [0, 0, 1])).as_matrix()
    assert se3.rotation_angle(se3.make(chart.R), se3.make(truth)).max() < 1e-6


def test_reference_chart_rejects_bad_knots():
    R = np.stack([np.eye(3), se3.from_rotvec([0.0, 0.0, 3.0])[:3, :3]])
    with pytest.raises(InvalidInputError, match="172 deg apart"):
        ReferenceChart(np.array([0.0, 1.0]), R)
    with pytest.raises(InvalidInputError, match="strictly increasing"):
        ReferenceChart(np.array([0.0, 0.0]), np.stack([np.eye(3)] * 2))
    with pytest.raises(InvalidInputError, match="n_knots must be >= 2"):
        ReferenceChart.from_aligned([np.linspace(0, 1, 5)], [np.stack([np.eye(4)] * 5)], n_knots=1)


def test_alignment_features_are_continuous_through_any_turn():
    _, T = _turn(361, 2 * np.pi)
    f = alignment_features(T)
    assert f.shape == (361, 12)
    assert np.abs(np.diff(f, axis=0)).max() < 0.02
    np.testing.assert_allclose(f[:, 3:].reshape(-1, 3, 3), T[:, :3, :3])
