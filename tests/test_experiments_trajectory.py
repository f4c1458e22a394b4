"""Task 1's measurement: DTW-aligned errors, and the demonstrated reference."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.experiments.trajectory import demonstrated_reference, dtw_errors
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
