"""Task 1's measurement: DTW-aligned errors, and the demonstrated reference."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from visuoteach.control.executor import ExecutionResult, Measurements
from visuoteach.errors import DegenerateInputError, InvalidInputError
from visuoteach.experiments.trajectory import (
    demonstrated_reference,
    dtw_errors,
    measured_filter_noise,
    registration_prior,
)
from visuoteach.geometry import se3


def _path(n: int, warp=lambda s: s) -> np.ndarray:
    s = warp(np.linspace(0.0, 1.0, n))
    return se3.from_rotvec(np.outer(s, [0.0, 0.0, 0.8]), np.c_[0.05 * s, 0.01 * np.sin(2 * s), 0.0 * s])


def test_dtw_errors_ignore_timing_and_measure_offsets():
    ref = _path(200)
    warped = _path(350, lambda s: s**1.7)  # same path, other timing and a pause-like slow start
    et, er, emax = dtw_errors(ref, warped)
    assert et < 2e-4 and er < 5e-3
    # An offset across the path is measured in full (one along it is absorbed by the warp, by design).
    shifted = se3.make(None, [0.0, 0.0, 0.001]) @ warped
    et, _, emax = dtw_errors(ref, shifted)
    assert et == pytest.approx(1e-3, abs=1e-4) and emax == pytest.approx(1e-3, abs=2e-4)
    turned = warped @ se3.from_rotvec([0.0, 0.01, 0.0])
    _, er, _ = dtw_errors(ref, turned)
    assert er == pytest.approx(0.01, abs=3e-3)
    with pytest.raises(InvalidInputError):
        dtw_errors(ref[:1], warped)


def test_demonstrated_reference_is_the_seeded_approach():
    t, T = demonstrated_reference(seed=0)
    _, T2 = demonstrated_reference(seed=0)
    np.testing.assert_array_equal(T, T2)
    assert t[0] == 0.0 and 1.0 < t[-1] < 4.0 and np.all(np.diff(t) > 0)
    # It ends at the entry slot: much closer to the mandrel axis than it starts.
    r = np.hypot(T[:, 0, 3], T[:, 1, 3])
    assert r[-1] < r[0]
    assert se3.translation_distance(T[0], T[-1]) > 0.005


def test_dtw_rotation_error_on_its_own_warp():
    # The executed position lags the reference along the path while the orientation keeps time (the
    # reference turns back and forth): on the positions' warp the lag shows up as a rotation error.
    s = np.linspace(0.0, 1.0, 200)
    ref = se3.from_rotvec(
        np.outer(0.3 * np.sin(6 * np.pi * s), [0.0, 0.0, 1.0]), np.c_[0.05 * s, 0.01 * np.sin(2 * s), 0 * s]
    )
    lagged = ref.copy()
    sl = np.clip(s - 0.03, 0.0, 1.0)
    lagged[:, :3, 3] = np.c_[0.05 * sl, 0.01 * np.sin(2 * sl), 0 * s]
    et, er, _ = dtw_errors(ref, lagged)
    et_p, er_p, _ = dtw_errors(ref, lagged, rotation_alignment="position")
    assert et == et_p and et < 1e-4
    assert er < 1e-6 and er_p > 0.05
    with pytest.raises(InvalidInputError, match="rotation_alignment"):
        dtw_errors(ref, lagged, rotation_alignment="time")


def _measurements_run(n, seed=0):
    """An executor result whose robot fused ``n`` vision poses: the tool moves along a line, vision sees
    it with 0.05 mm noise, and the kinematics' error drifts by a random walk of 0.1 mm per frame."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    T_true = se3.from_rotvec(np.outer(t, [0.0, 0.0, 0.2]), np.c_[0.02 * t, 0 * t, 0.3 + 0 * t])
    drift = np.cumsum(rng.normal(scale=1e-4, size=(n, 3)), axis=0)
    T_base = T_true.copy()
    T_base[:, :3, 3] += drift
    T_cam = T_true.copy()
    T_cam[:, :3, 3] += rng.normal(scale=5e-5, size=(n, 3))
    return ExecutionResult((), {}, (), {"A": Measurements(t, T_cam, T_base)})


def test_measured_filter_noise_from_a_servo_run():
    fn = measured_filter_noise(_measurements_run(300), "A")
    q, r = np.sqrt(np.diag(fn.Q)), np.sqrt(np.diag(fn.R))
    np.testing.assert_allclose(q[:3], 1e-4, rtol=0.35)  # the drift per frame
    np.testing.assert_allclose(r[:3], 5e-5, rtol=0.5)  # vision's noise
    assert np.all(q[3:] >= 1e-5 * 0.99) and np.all(r[3:] >= np.sqrt(3e-8) * 0.99)  # floored (no rotation noise)
    assert fn.period_s == pytest.approx(1 / 30)
    with pytest.raises(DegenerateInputError, match="25 needed"):
        measured_filter_noise(_measurements_run(20), "A")
    with pytest.raises(DegenerateInputError):
        measured_filter_noise(_measurements_run(300), "B")


def test_registration_prior_from_the_residuals():
    fit = SimpleNamespace(rms_translation_m=6e-3, rms_rotation_rad=0.03)
    P = registration_prior(SimpleNamespace(fit=fit))
    assert P.shape == (6, 6)
    assert np.trace(P[:3, :3]) == pytest.approx(36e-6) and np.trace(P[3:, 3:]) == pytest.approx(9e-4)
