"""DTW alignment: a time-warped copy of a demonstration recovers the warp."""

from __future__ import annotations

import numpy as np

from visuoteach.learn.align import align, choose_reference


def _curve(u):
    return np.column_stack([np.sin(2 * np.pi * u), np.cos(3 * np.pi * u), u**2, 0.3 * np.sin(5 * u)])


def test_recovers_time_warp():
    u = np.linspace(0, 1, 300)
    x = _curve(u)
    v = np.linspace(0, 1, 400)
    w = v + 0.25 * np.sin(np.pi * v) * (1 - v)  # monotone warp, w(0)=0, w(1)=1
    y = _curve(w)
    al = align([x, y], reference=0)
    np.testing.assert_allclose(al.phases[0], u)
    err = np.abs(al.phases[1] - w)
    assert err.max() < 0.01, err.max()
    assert np.all(np.diff(al.phases[1]) >= 0)


def test_reference_is_the_medoid(rng):
    u = np.linspace(0, 1, 100)
    base = _curve(u)
    series = [base + rng.normal(0, 0.01, base.shape) for _ in range(3)] + [base + 1.0]
    assert choose_reference(series) != 3
    al = align(series)
    assert al.distances[al.reference] == 0.0 and al.distances[3] == al.distances.max()
