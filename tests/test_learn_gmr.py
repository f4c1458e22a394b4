"""GMR against the gmr library (oracle) and the closed form of a single Gaussian."""

from __future__ import annotations

import numpy as np
from gmr import GMM as OracleGMM

from visuoteach.learn.gmm import GMM
from visuoteach.learn.gmr import GMR


def _random_gmm(rng, k, d):
    A = rng.normal(size=(k, d, d))
    S = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(d)
    return GMM(rng.dirichlet(np.ones(k)), rng.normal(size=(k, d)), S)


def test_matches_gmr_library(rng):
    for k in (1, 3, 7):
        g = _random_gmm(rng, k, 7)
        oracle = OracleGMM(k, priors=g.weights, means=g.means, covariances=g.covariances)
        t = np.linspace(-2.5, 2.5, 23)
        mean, cov = GMR(g).predict(t)
        for i, ti in enumerate(t):
            mvn = oracle.condition([0], np.array([ti])).to_mvn()
            np.testing.assert_allclose(mean[i], mvn.mean, atol=1e-8, rtol=0)
            np.testing.assert_allclose(cov[i], mvn.covariance, atol=1e-8, rtol=0)
            # The single-step fast path gives the same numbers.
            qm, qc = GMR(g).query(float(ti))
            np.testing.assert_allclose(qm, mean[i], atol=1e-12)
            np.testing.assert_allclose(qc, cov[i], atol=1e-12)
        np.testing.assert_allclose(mean, oracle.predict([0], t[:, None]), atol=1e-8)


def test_single_gaussian_closed_form(rng):
    g = _random_gmm(rng, 1, 4)
    mu, S = g.means[0], g.covariances[0]
    t = np.array([-1.0, 0.3, 2.0])
    mean, cov = GMR(g).predict(t)
    for i, ti in enumerate(t):
        np.testing.assert_allclose(mean[i], mu[1:] + S[1:, 0] / S[0, 0] * (ti - mu[0]), atol=1e-12)
        np.testing.assert_allclose(cov[i], S[1:, 1:] - np.outer(S[1:, 0], S[0, 1:]) / S[0, 0], atol=1e-12)


def test_far_from_every_component_is_finite(rng):
    g = _random_gmm(rng, 4, 3)
    mean, cov = GMR(g).predict([1e3, -1e3])
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    qm, qc = GMR(g).query(1e3)  # the fast path falls back to the shifted weights
    np.testing.assert_allclose(qm, mean[0], atol=1e-9)
    np.testing.assert_allclose(qc, cov[0], atol=1e-9)
