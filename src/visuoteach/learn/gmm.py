"""Gaussian mixture models with the number of components chosen by grouped cross-validation.

EM runs on features standardised per dimension (so ``reg_covar``, added to every covariance's diagonal
as scikit-learn does, means the same for seconds, metres and radians) and the parameters are mapped
back to the original units. It starts from a time-based initialisation: the samples are split into K
equal bins of the first dimension (the phase) and each bin gives a component, the usual start for
trajectory GMMs (Calinon's pbdlib), deterministic and close to the optimum. The number of components K
is chosen on the mean held-out log-likelihood per sample over folds that keep each demonstration whole
(``GroupKFold``; sample-wise folds leak a demonstration into its own test set and pick the largest K),
taking the smallest K whose score is within ``k_tolerance`` (0.01 per sample) of the best: components
that do not raise the held-out likelihood are only cost. (The one-standard-error rule was tried and
rejected: with 9 demonstrations in 5 folds the standard error is large, it picked K = 3 instead of 5 on
RoboTasks ``openbox`` and raised the leave-one-out RMSE from 25 to 37 mm.)

The EM is written here rather than taken from :class:`sklearn.mixture.GaussianMixture` because the
cross-validation needs 5 folds x 10 values of K per tool and primitive: scikit-learn fits one model at a
time with a Python loop over components, while :func:`em` runs all folds of one K as one batch of array
operations (about 20x faster here; ``benchmarks/learning.py``). It is the same algorithm: from the same
start, scikit-learn reaches the same parameters (``tests/test_learn_gmm.py``). BLAS runs on one thread
(``threadpoolctl``): these small matrices fit twice as slowly on two.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import logsumexp
from sklearn.model_selection import GroupKFold
from threadpoolctl import threadpool_limits

from visuoteach.errors import InvalidInputError

__all__ = ["GMM", "GMMFit", "em", "fit_gmm", "time_based_init"]


@dataclass(frozen=True)
class GMM:
    """A Gaussian mixture: ``weights`` (K,), ``means`` (K, D), ``covariances`` (K, D, D)."""

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    covariances: NDArray[np.float64]

    @property
    def n_components(self) -> int:
        return len(self.weights)

    def log_likelihood(self, X: ArrayLike) -> NDArray[np.float64]:
        """Log density of each sample, shape ``(n,)``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        L = np.linalg.cholesky(self.covariances)
        diff = X[None, :, :] - self.means[:, None, :]
        z = np.linalg.solve(L, np.swapaxes(diff, 1, 2))  # (K, D, n)
        maha = np.sum(z * z, axis=1)
        logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        d = X.shape[1]
        comp = np.log(self.weights)[:, None] - 0.5 * (maha + logdet[:, None] + d * np.log(2 * np.pi))
        return logsumexp(comp, axis=0)


@dataclass(frozen=True)
class GMMFit:
    """Result of :func:`fit_gmm`.

    Attributes
    ----------
    gmm : GMM
        Fitted on all samples with the chosen K.
    k : int
        The chosen number of components.
    k_values : ndarray of int
        The K tried.
    cv_scores : ndarray, shape (len(k_values),)
        Mean held-out log-likelihood per sample (in standardised units) for each K.
    cv_se : ndarray, shape (len(k_values),)
        Its standard error over the folds.
    n_folds : int
        Folds used.
    """

    gmm: GMM
    k: int
    k_values: NDArray[np.int64]
    cv_scores: NDArray[np.float64]
    n_folds: int
    cv_se: NDArray[np.float64] | None = None


def time_based_init(Z: NDArray[np.float64], W: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    """Hard responsibilities ``(F, n, k)``: per fold, the weighted samples split into k equal bins of ``Z[:, 0]``."""
    order = np.argsort(Z[:, 0], kind="stable")
    R = np.zeros((W.shape[0], len(Z), k))
    for f in range(W.shape[0]):
        idx = order[W[f, order] > 0]
        lab = (np.arange(len(idx)) * k) // max(len(idx), 1)
        R[f, idx, lab] = 1.0
    return R


class _Stats:
    """Per-sample features ``[z_i z_j (i <= j), z, 1]`` so that both EM steps are single matrix products:
    the M-step's weighted sums are ``R^T A`` and the E-step's Mahalanobis distances are ``A c`` with ``c``
    the coefficients of each component's quadratic form."""

    def __init__(self, Z: NDArray[np.float64]) -> None:
        n, d = Z.shape
        self.d = d
        self.iu = np.triu_indices(d)
        self.A = np.hstack([Z[:, self.iu[0]] * Z[:, self.iu[1]], Z, np.ones((n, 1))])
        self.mult = np.where(self.iu[0] == self.iu[1], 1.0, 2.0)
        self.m = len(self.iu[0])

    def m_step(self, WR: NDArray[np.float64], reg_covar: float):
        """From weighted responsibilities ``(F, K, n)``."""
        st = WR @ self.A  # (F, K, m + d + 1)
        nk = st[..., -1] + 10 * np.finfo(float).eps
        means = st[..., self.m : self.m + self.d] / nk[..., None]
        S = np.zeros((*nk.shape, self.d, self.d))
        S[..., self.iu[0], self.iu[1]] = st[..., : self.m] / nk[..., None]
        S = S + np.swapaxes(np.triu(S, 1), -1, -2)
        cov = S - means[..., :, None] * means[..., None, :] + reg_covar * np.eye(self.d)
        return nk / nk.sum(axis=1, keepdims=True), means, cov

    def log_prob(self, weights, means, cov):
        """log(pi_k N(z_n; mu_k, S_k)), shape (F, K, n)."""
        L = np.linalg.cholesky(cov)
        Li = np.linalg.inv(L)
        P = np.swapaxes(Li, -1, -2) @ Li  # precision
        Pm = (P @ means[..., None])[..., 0]
        coef = np.concatenate(
            [P[..., self.iu[0], self.iu[1]] * self.mult, -2.0 * Pm, np.sum(means * Pm, axis=-1, keepdims=True)], -1
        )
        F, K, a = coef.shape
        maha = np.maximum((coef.reshape(F * K, a) @ self.A.T).reshape(F, K, -1), 0.0)
        logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)  # (F, K)
        return np.log(weights)[..., None] - 0.5 * (maha + logdet[..., None] + self.d * np.log(2 * np.pi))


def em(
    Z: NDArray[np.float64],
    W: NDArray[np.float64],
    k: int,
    *,
    reg_covar: float = 1e-2,
    max_iter: int = 100,
    tol: float = 1e-3,
    resp: NDArray[np.float64] | None = None,
    stats: _Stats | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """EM for F mixtures at once, each on a weighted subset of the same samples.

    Parameters
    ----------
    Z : ndarray, shape (n, D)
        Samples.
    W : ndarray, shape (F, n)
        Per fit, the weight of each sample (1 for training samples, 0 for the others).
    k : int
        Components.
    reg_covar : float
        Added to the diagonal of every covariance.
    max_iter, tol
        Stop when every fit's mean log-likelihood changes by less than ``tol`` (scikit-learn's rule).
    resp : ndarray, shape (F, n, k), optional
        Initial responsibilities (:func:`time_based_init` when omitted).

    Returns
    -------
    weights (F, k), means (F, k, D), covariances (F, k, D, D), and the log-likelihood ``(F, n)`` of every
    sample under each fit's final parameters.
    """
    st = _Stats(Z) if stats is None else stats
    R = np.swapaxes(time_based_init(Z, W, k), 1, 2) if resp is None else np.swapaxes(resp, 1, 2)
    Wb = W[:, None, :]
    w_sum = W.sum(axis=1)
    params = list(st.m_step(Wb * R, reg_covar))
    prev = np.full(W.shape[0], -np.inf)
    done = np.zeros(W.shape[0], dtype=bool)
    for _ in range(max_iter):
        # Each fit stops on its own (as it would alone); the converged ones leave the batch.
        act = np.flatnonzero(~done)
        lse, R = _e_step(st.log_prob(*(p[act] for p in params)))
        ll = np.sum(W[act] * lse, axis=1) / w_sum[act]
        for p, q in zip(params, st.m_step(Wb[act] * R, reg_covar), strict=True):
            p[act] = q
        done[act[np.abs(ll - prev[act]) < tol]] = True
        prev[act] = ll
        if done.all():
            break
    lse, _ = _e_step(st.log_prob(*params))
    return (*params, lse)


def _e_step(lp: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-sample log-likelihood ``(F, n)`` and responsibilities ``(F, K, n)`` from ``lp`` ``(F, K, n)``."""
    mx = lp.max(axis=1)
    e = np.exp(lp - mx[:, None, :])
    tot = e.sum(axis=1)
    return np.log(tot) + mx, e / tot[:, None, :]


def fit_gmm(
    X: ArrayLike,
    groups: ArrayLike,
    *,
    k_values: Iterable[int] = range(1, 11),
    n_folds: int = 5,
    reg_covar: float = 1e-2,
    max_iter: int = 100,
    tol: float = 1e-3,
    k_patience: int | None = None,
    k_tolerance: float = 0.01,
) -> GMMFit:
    """Fit a GMM, choosing K by cross-validation with folds grouped by demonstration.

    Parameters
    ----------
    X : ndarray, shape (n, D)
        Samples, e.g. ``[s, x, y, z, rx, ry, rz]``.
    groups : ndarray, shape (n,)
        Demonstration of each sample; no demonstration is split across folds.
    k_values : iterable of int
        Numbers of components to try.
    n_folds : int
        Folds (at most the number of demonstrations).
    reg_covar : float
        Added to the diagonal of every covariance, in standardised units (variance 1 per dimension): the
        default 0.01 floors each component's spread at 10 % of the feature's overall standard deviation.
        With few demonstrations a component sees only a few trajectories and would otherwise be
        confident in the directions they happen not to vary in; measured on RoboTasks ``openbox``
        (9 demos, leave-one-out), 1e-3 gives 35 mm held-out RMSE, 1e-2 gives 25 mm.
    max_iter, tol
        EM stopping rule (:func:`em`).
    k_tolerance : float
        Take the smallest K whose mean held-out log-likelihood per sample is within this of the best.
    k_patience : int, optional
        Stop trying larger K once the score has not improved for this many K in a row (untried K score
        -inf); None tries every K.

    Raises
    ------
    InvalidInputError
        Fewer than two demonstrations, NaN samples, or no K that the folds can fit.
    """
    X = np.asarray(X, dtype=float)
    groups = np.asarray(groups)
    if X.ndim != 2 or len(X) != len(groups):
        raise InvalidInputError(f"fit_gmm: X must be (n, D) with n groups, got {X.shape} and {groups.shape}")
    if not np.all(np.isfinite(X)):
        raise InvalidInputError("fit_gmm: samples contain NaN or infinite values")
    n_groups = len(np.unique(groups))
    if n_groups < 2:
        raise InvalidInputError("fit_gmm: cross-validation needs at least 2 demonstrations, got 1")
    mu, sd = X.mean(axis=0), X.std(axis=0)
    # A constant dimension (a static tool) keeps a tiny scale, so its regularised variance stays tiny.
    sd = np.maximum(sd, 1e-9)
    Z = (X - mu) / sd
    folds = list(GroupKFold(n_splits=min(n_folds, n_groups)).split(Z, groups=groups))
    ks = np.array(sorted({int(k) for k in k_values}))
    W = np.zeros((len(folds), len(Z)))
    for f, (train, _) in enumerate(folds):
        W[f, train] = 1.0
    scores = np.full(len(ks), -np.inf)
    ses = np.zeros(len(ks))
    stats = _Stats(Z)
    with threadpool_limits(1):
        for i, k in enumerate(ks):
            if k > W.sum(axis=1).min() / 2:
                continue
            *_, lse = em(Z, W, int(k), reg_covar=reg_covar, max_iter=max_iter, tol=tol, stats=stats)
            per_fold = [np.mean(lse[f, W[f] == 0]) for f in range(len(folds))]
            scores[i] = float(np.mean(per_fold))
            ses[i] = float(np.std(per_fold) / np.sqrt(len(folds)))
            best = int(np.argmax(scores[: i + 1]))
            if k_patience is not None and i - best >= k_patience:
                break
        if not np.any(np.isfinite(scores)):
            raise InvalidInputError(f"fit_gmm: no K in {ks.tolist()} can be fitted to {len(X)} samples")
        # The smallest K within k_tolerance of the best score.
        best = int(np.argmax(scores))
        k = int(ks[int(np.flatnonzero(scores >= scores[best] - k_tolerance)[0])])
        weights, means, cov, _ = em(
            Z, np.ones((1, len(Z))), k, reg_covar=reg_covar, max_iter=max_iter, tol=tol, stats=stats
        )
    gmm = GMM(weights=weights[0], means=means[0] * sd + mu, covariances=cov[0] * np.outer(sd, sd)[None])
    return GMMFit(gmm, k, ks, scores, len(folds), ses)
