"""DTW alignment: a time-warped copy of a demonstration recovers the warp; block standardisation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visuoteach.learn.align import align, choose_reference, standardisation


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


def test_block_standardisation_weighs_a_block_as_n_dimensions(rng):
    X = np.column_stack([rng.normal(0, 2.0, 500), rng.normal(0, 0.1, (500, 9)) * np.arange(1, 10)])
    mu, sd = standardisation(X, [(1, 10, 3.0)])
    Z = (X - mu) / sd
    assert np.var(Z[:, 0]) == pytest.approx(1.0)
    assert np.sum(np.var(Z[:, 1:], axis=0)) == pytest.approx(3.0)
    assert np.all(sd[1:] == sd[1])  # one scale: the block's shape is kept
    # Without blocks: every dimension standardised alone (the default, as before).
    _, sd1 = standardisation(X)
    np.testing.assert_allclose(sd1, X.std(axis=0))


def test_warp_over_a_whole_turn_on_rotation_matrices():
    """A tool turning 400 degrees, warped in time: aligned on its rotation matrices (no chart to wrap)."""
    u = np.linspace(0, 1, 300)
    v = np.linspace(0, 1, 350)
    w = v + 0.25 * np.sin(np.pi * v) * (1 - v)

    def series(s):
        R = Rotation.from_rotvec(np.outer(np.radians(400.0) * s, [0.0, 0.0, 1.0])).as_matrix()
        return np.column_stack([0.01 * s, R.reshape(-1, 9)])

    al = align([series(u), series(w)], reference=0, blocks=[(1, 10, 3.0)])
    assert np.abs(al.phases[1] - w).max() < 0.01
