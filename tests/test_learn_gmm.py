"""EM against scikit-learn; cross-validated K on synthetic mixtures; grouping by demonstration."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.mixture import GaussianMixture

from visuoteach.errors import InvalidInputError
from visuoteach.learn.gmm import GMM, em, fit_gmm


def test_em_matches_sklearn_from_same_start(rng):
    X = np.vstack([rng.normal(m, s, (200, 3)) for m, s in ((0, 1), (4, 0.5), (-3, 0.8))])
    X[:, 0] = np.sort(X[:, 0])  # a time-like first dimension, as em's time-based start assumes
    W = np.ones((1, len(X)))
    w0, m0, c0, _ = em(X, W, 3, reg_covar=1e-4, max_iter=1, tol=np.inf)  # the parameters after one step
    w, m, c, lse = em(X, W, 3, reg_covar=1e-4, tol=1e-12, max_iter=2000)
    sk = GaussianMixture(
        3,
        reg_covar=1e-4,
        tol=1e-12,
        max_iter=2000,
        weights_init=w0[0],
        means_init=m0[0],
        precisions_init=np.linalg.inv(c0[0]),
    ).fit(X)
    order = np.argsort(sk.means_[:, 0])
    mine = np.argsort(m[0][:, 0])
    np.testing.assert_allclose(m[0][mine], sk.means_[order], atol=1e-5)
    np.testing.assert_allclose(c[0][mine], sk.covariances_[order], atol=1e-5)
    np.testing.assert_allclose(lse[0].mean(), sk.score(X), atol=1e-8)
    # The mixture's own density agrees with the per-sample log-likelihood em returns.
    np.testing.assert_allclose(GMM(w[0], m[0], c[0]).log_likelihood(X), lse[0], atol=1e-8)


def test_batched_folds_equal_separate_fits(rng):
    X = rng.normal(size=(300, 2))
    X[:, 0] = np.linspace(0, 1, 300)
    W = (rng.random((3, 300)) > 0.3).astype(float)
    wb, mb, cb, _ = em(X, W, 2)
    assert wb.shape == (3, 2)
    for f in range(3):
        w1, m1, c1, _ = em(X, W[f : f + 1], 2)
        np.testing.assert_allclose(wb[f], w1[0], atol=1e-12)
        np.testing.assert_allclose(mb[f], m1[0], atol=1e-12)
        np.testing.assert_allclose(cb[f], c1[0], atol=1e-12)


@pytest.mark.parametrize("true_k", [2, 4])
def test_cv_recovers_true_k(true_k):
    rng = np.random.default_rng(true_k)
    centres = np.column_stack([np.linspace(0, 1, true_k), rng.uniform(-3, 3, (true_k, 2))])
    X, groups = [], []
    for demo in range(6):
        lab = rng.integers(true_k, size=150)
        X.append(centres[lab] + rng.normal(0, 0.05, (150, 3)))
        groups.append(np.full(150, demo))
    fit = fit_gmm(np.vstack(X), np.concatenate(groups), k_values=range(1, 9))
    assert fit.k == true_k, fit.cv_scores


def test_grouping_by_demonstration_is_honoured():
    # Each demonstration is a tight, demo-specific blob: a model that memorised the other demos cannot
    # predict a new one, so grouped folds pick few components; sample-wise folds see every blob in
    # training and reward one component per demonstration.
    rng = np.random.default_rng(3)
    X, groups = [], []
    for demo in range(8):
        c = np.array([rng.uniform(0, 1), *rng.normal(0, 1, 2)])
        X.append(c + rng.normal(0, 0.02, (100, 3)))
        groups.append(np.full(100, demo))
    X, groups = np.vstack(X), np.concatenate(groups)
    grouped = fit_gmm(X, groups, k_values=range(1, 11))
    samplewise = fit_gmm(X, rng.permutation(len(X)) % 5, k_values=range(1, 11))
    assert grouped.k <= 2 and samplewise.k >= 7, (grouped.k, samplewise.k)


def test_bad_input(rng):
    X = rng.normal(size=(50, 3))
    with pytest.raises(InvalidInputError, match="at least 2 demonstrations"):
        fit_gmm(X, np.zeros(50))
    X[3, 1] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        fit_gmm(X, np.arange(50) % 2)
