"""Speed schedule: the paper's ratios, the slowest applicable, smooth playback."""

from __future__ import annotations

import numpy as np
import pytest

from sim_demos import ground_truth_demos
from visuoteach.errors import InvalidInputError
from visuoteach.learn.schedule import SpeedThresholds, sampling_ratio, speed_schedule, spread


def test_spread_is_sqrt_of_largest_eigenvalue():
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag([1e-6, 4e-4, 9e-6])
    cov[3:, 3:] = np.diag([0.01, 0.0, 0.04])
    vt, vr = spread(cov)
    assert vt == pytest.approx(0.02) and vr == pytest.approx(0.2)


def test_ratio_rules_and_overlap():
    mm = 1e-3
    v_t = np.array([20, 20, 7, 7, 3, 3, 20]) * mm
    v_r = np.array([0.15, 0.3, 0.15, 0.3, 0.15, 0.3, 0.05])
    # 20 mm: fast; 0.3 rad: fast; 7 mm & 0.15: between; 3 mm with 0.15 rad: the rotation did not agree ->
    # between; a spread above a fast threshold -> fast, whatever the other (the default, "agreement")...
    np.testing.assert_array_equal(sampling_ratio(v_t, v_r), [0.5, 0.5, 1, 0.5, 1, 0.5, 0.5])
    np.testing.assert_array_equal(sampling_ratio([3 * mm], [0.05]), [2.0])  # agreed in both: slow
    # ... or, reading the paper's "or" for the slow case, the slowest that applies.
    slowest = SpeedThresholds(overlap="slowest")
    np.testing.assert_array_equal(sampling_ratio(v_t, v_r, slowest), [0.5, 0.5, 1, 0.5, 2, 2, 2])
    with pytest.raises(InvalidInputError, match="overlap"):
        SpeedThresholds(overlap="fastest")
    th = SpeedThresholds(
        fast_translation_m=0.03, fast_rotation_rad=0.5, slow_translation_m=0.001, slow_rotation_rad=0.01
    )
    np.testing.assert_array_equal(sampling_ratio(v_t, v_r, th), [1, 1, 1, 1, 1, 1, 1])
    with pytest.raises(InvalidInputError):
        SpeedThresholds(slow_translation_m=0.02)


def test_schedule_slowest_over_tools_and_smooth():
    s = np.linspace(0, 1, 401)
    fast = (np.full_like(s, 0.02), np.full_like(s, 0.3))
    vt_b = np.where(s < 0.5, 0.02, 0.002)
    vr_b = np.where(s < 0.5, 0.3, 0.05)
    sched = speed_schedule(s, [fast, (vt_b, vr_b)], demo_duration_s=4.0)
    np.testing.assert_array_equal(sched.ratio, np.where(s < 0.5, 0.5, 2.0))
    # Duration: half at 0.5, half at 2 (up to the smoothing) of 4 s.
    assert sched.duration_s == pytest.approx(4.0 * (0.5 * 0.5 + 0.5 * 2.0), rel=0.01)
    # Playback speed ds/dtau = 1 / (r T) changes continuously: no jump between consecutive samples.
    rate = np.diff(s) / np.diff(sched.tau_s)
    jump = np.abs(np.diff(rate)).max()
    assert jump < 0.15 * (rate.max() - rate.min())  # a step would be the whole change
    s2 = np.linspace(0, 1, 801)
    vt2 = np.where(s2 < 0.5, 0.02, 0.002)
    f2 = (np.full_like(s2, 0.02), np.full_like(s2, 0.3))
    sched2 = speed_schedule(s2, [f2, (vt2, np.where(s2 < 0.5, 0.3, 0.05))], demo_duration_s=4.0)
    jump2 = np.abs(np.diff(np.diff(s2) / np.diff(sched2.tau_s))).max()
    assert jump2 < 0.6 * jump  # halves with the step: continuous, not a jump
    assert np.abs(np.diff(sched.ratio)).max() == 1.5  # while the raw ratio steps
    t, ph = sched.playback_phases(0.01)
    assert ph[0] == 0 and ph[-1] == 1 and np.all(np.diff(ph) >= 0)
    np.testing.assert_allclose(np.diff(t)[:-1], 0.01)


def test_schedule_learnt_from_the_simulated_person_speeds_up_free_moves_and_slows_the_piercing():
    # Five cycles of the simulated person, ground truth at the camera rate: where the hands move freely they
    # vary by centimetres (fast, 0.5), where the needle is in the mandrel by a fraction of a millimetre
    # (slow, 2): in primitive 1 (A's approach, then the insert) and primitive 3 (B's pull-through, then
    # the free hands' moves to the handover).
    from visuoteach.learn.task import fit_task

    model = fit_task(ground_truth_demos(5))
    for k in (0, 2):
        ratio = model.primitives[k].schedule.ratio
        assert np.mean(ratio == 0.5) > 0.1, k
        assert np.mean(ratio == 2.0) > 0.3, k
