"""Tangent-space pose features: a chart about the mean rotation, continuous through +-pi."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from visuoteach.geometry import se3
from visuoteach.learn.features import TangentChart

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
