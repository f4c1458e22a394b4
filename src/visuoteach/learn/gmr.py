"""Gaussian mixture regression: the conditional mean and covariance of the outputs given the input.

For a GMM over ``[t, x]`` (one input dimension first, D - 1 outputs) the conditional of component k is
Gaussian with mean ``a_k + b_k t`` and a covariance ``C_k`` that does not depend on t; the mixture
conditional has weights ``h_k(t) ~ pi_k N(t; mu_t,k, s_t,k)``. :class:`GMR` precomputes ``a_k, b_k, C_k``
and the weights' constants once, so a query is a handful of small array operations (a single time step
costs microseconds, where the ``gmr`` library recomputes the conditioning on every call). The
covariance returned is that of the mixture (law of total covariance),
``sum_k h_k (C_k + (m_k - m)(m_k - m)^T)``, as ``gmr``'s ``condition(...).to_mvn()`` computes it.
Written here, not taken from ``gmr``, for the batching and the precomputation; ``gmr`` is the test oracle.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visuoteach.errors import InvalidInputError
from visuoteach.learn.gmm import GMM

__all__ = ["GMR"]


class GMR:
    """Regression of dimensions 1.. on dimension 0 of a GMM.

    Parameters
    ----------
    gmm : GMM
        Over ``[t, x_1..x_d]``.
    """

    def __init__(self, gmm: GMM) -> None:
        m, S, w = gmm.means, gmm.covariances, gmm.weights
        if S.shape[1] < 2:
            raise InvalidInputError("GMR: the GMM needs at least one output dimension")
        var_t = S[:, 0, 0]
        if np.any(var_t <= 0):
            raise InvalidInputError("GMR: an input variance is not positive")
        self.n_outputs = S.shape[1] - 1
        self._mu_t = m[:, 0].copy()
        self._inv_var = 1.0 / var_t
        self._log_c = np.log(w) - 0.5 * np.log(2.0 * np.pi * var_t)
        b = S[:, 1:, 0] / var_t[:, None]  # (K, d)
        self._b = b
        self._a = m[:, 1:] - b * m[:, :1]
        self._C = S[:, 1:, 1:] - b[:, :, None] * S[:, None, 0, 1:]
        self._half_inv_var = 0.5 * self._inv_var
        d = self.n_outputs
        # For query(): sum_k h_k (C_k + m_k m_k^T) and sum_k h_k m_k with m_k = a_k + b_k t are one product
        # [h, t h, t^2 h] @ Q, Q stacking the coefficients of 1, t and t^2. Outputs are centred on c first
        # so that E[x x^T] - m m^T does not cancel digits.
        self._c = np.average(m[:, 1:], axis=0, weights=w)
        a_c = self._a - self._c
        outer = lambda u, v: (u[:, :, None] * v[:, None, :]).reshape(len(w), d * d)  # noqa: E731
        self._Q = np.vstack(
            [
                np.hstack([self._C.reshape(len(w), -1) + outer(a_c, a_c), a_c]),
                np.hstack([outer(a_c, b) + outer(b, a_c), b]),
                np.hstack([outer(b, b), np.zeros_like(b)]),
            ]
        )
        self._dd = d * d
        self._shape = (d, d)
        # log h_k(t) + const = alpha_k + beta_k t + gamma_k t^2.
        self._abg = np.vstack(
            [
                self._log_c - self._half_inv_var * self._mu_t**2,
                2.0 * self._half_inv_var * self._mu_t,
                -self._half_inv_var,
            ]
        )
        self._single = len(w) == 1

    def predict(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Conditional mean ``(m, d)`` and covariance ``(m, d, d)`` at inputs ``t`` ``(m,)``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if self._single:
            mean = self._a[0] + t[:, None] * self._b[0]
            return mean, np.broadcast_to(self._C[0], (len(t), *self._C.shape[1:])).copy()
        dt = t[:, None] - self._mu_t[None]
        lw = self._log_c[None] - self._half_inv_var[None] * (dt * dt)
        h = np.exp(lw - lw.max(axis=1, keepdims=True))
        h /= h.sum(axis=1, keepdims=True)
        v = np.hstack([h, t[:, None] * h, (t * t)[:, None] * h]) @ self._Q  # (m, d*d + d)
        mean = v[:, self._dd :]
        cov = v[:, : self._dd].reshape(len(t), *self._shape) - mean[:, :, None] * mean[:, None, :]
        return mean + self._c, cov

    def query(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One input: conditional mean ``(d,)`` and covariance ``(d, d)``; the fast path for control loops."""
        if self._single:
            return self._a[0] + t * self._b[0], self._C[0]
        tv = np.array((1.0, t, t * t))
        h = np.exp(tv @ self._abg)
        total = h.sum()
        if not 0.0 < total < np.inf:  # far outside every component: the max-shifted weights of predict()
            mean, cov = self.predict([t])
            return mean[0], cov[0]
        v = np.multiply.outer(tv, h).ravel() @ self._Q
        v /= total
        mean = v[self._dd :]
        cov = v[: self._dd].reshape(self._shape) - np.outer(mean, mean)
        return mean + self._c, cov
