"""Temporal alignment of demonstrations by multi-dimensional dynamic time warping.

Each demonstration of a primitive is warped onto a reference demonstration with dtaidistance's C
implementation (``dtw_ndim.warping_path(..., use_c=True)``; its default is the pure-Python path, 600x
slower). The result is a phase ``s`` in [0, 1] for every sample of every demonstration: the normalised
time of the reference sample it is matched to (the mean when it is matched to several). Features are
standardised per dimension over all demonstrations first, so metres and radians weigh alike; dimensions
that only mean something together (the nine entries of a rotation matrix) can be scaled as one block
(``blocks``): centred per dimension, divided by one common scale, weighing as much as ``n`` standardised
dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from dtaidistance import dtw_ndim
from numpy.typing import NDArray

from visuoteach.errors import InvalidInputError

__all__ = ["Alignment", "Block", "align", "choose_reference", "standardisation", "warp_to"]

#: Dimensions ``start:stop`` scaled together so that they weigh as much as ``n_effective`` standardised ones.
Block = tuple[int, int, float]


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align`.

    Attributes
    ----------
    reference : int
        Index of the reference demonstration.
    phases : list of ndarray, shape (n_i,)
        Per demonstration, the aligned normalised time of each sample, non-decreasing, in [0, 1].
    distances : ndarray, shape (n_demos,)
        DTW distance of each demonstration to the reference (standardised units).
    """

    reference: int
    phases: list[NDArray[np.float64]]
    distances: NDArray[np.float64]


def standardisation(
    X: NDArray[np.float64], blocks: Sequence[Block] = ()
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre ``mu`` and scale ``sd`` (both ``(d,)``) of samples ``X`` ``(n, d)``: per dimension, or, for the
    dimensions of each block ``(start, stop, n_effective)``, one common scale giving the block a total
    variance of ``n_effective``. Use as ``(x - mu) / sd``."""
    X = np.asarray(X, dtype=float)
    mu, sd = X.mean(axis=0), X.std(axis=0)
    for start, stop, n_eff in blocks:
        total = float(np.sum(sd[start:stop] ** 2))
        sd[start:stop] = np.sqrt(total / n_eff) if total > 0 else 1.0
    return mu, np.where(sd > 1e-12, sd, 1.0)


def _standardise(series: Sequence[NDArray[np.float64]], blocks: Sequence[Block] = ()) -> list[NDArray[np.float64]]:
    mu, sd = standardisation(np.concatenate(series), blocks)
    return [np.ascontiguousarray((x - mu) / sd, dtype=np.double) for x in series]


def warp_to(x_ref: NDArray[np.float64], x: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Phase in [0, 1] of each sample of ``x`` ``(n, d)`` on reference ``x_ref`` ``(m, d)``, and the distance.

    The inputs are used as given (standardise them first when dimensions have different units).
    """
    path = dtw_ndim.warping_path(x_ref, x, use_c=True)
    p = np.asarray(path, dtype=float)
    s_ref = p[:, 0] / max(len(x_ref) - 1, 1)
    j = p[:, 1].astype(int)
    sums = np.bincount(j, weights=s_ref, minlength=len(x))
    counts = np.bincount(j, minlength=len(x))
    phase = sums / np.maximum(counts, 1)
    d = dtw_ndim.distance(x_ref, x, use_c=True)
    return phase, float(d)


def choose_reference(series: Sequence[NDArray[np.float64]], blocks: Sequence[Block] = ()) -> int:
    """The medoid: the demonstration with the least total DTW distance to the others."""
    z = _standardise(series, blocks)
    n = len(z)
    D = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            D[i, j] = D[j, i] = dtw_ndim.distance(z[i], z[j], use_c=True)
    return int(np.argmin(D.sum(axis=1)))


def align(
    series: Sequence[NDArray[np.float64]], reference: int | None = None, blocks: Sequence[Block] = ()
) -> Alignment:
    """Align several demonstrations of one primitive to a reference by multi-dimensional DTW.

    Parameters
    ----------
    series : sequence of ndarray, shape (n_i, d)
        Feature series (e.g. the concatenated tangent features of every moving tool).
    reference : int, optional
        Index of the reference; the medoid (:func:`choose_reference`) when omitted.
    blocks : sequence of (start, stop, n_effective)
        Dimensions standardised together (:func:`standardisation`); the others one by one.

    Returns
    -------
    Alignment
    """
    if len(series) < 1 or any(np.ndim(x) != 2 or len(x) < 2 for x in series):
        raise InvalidInputError("align: need series of shape (n >= 2, d)")
    if len({np.shape(x)[1] for x in series}) != 1:
        raise InvalidInputError("align: series have different dimensions")
    ref = choose_reference(series, blocks) if reference is None else int(reference)
    z = _standardise(series, blocks)
    phases, dists = [], []
    for i, x in enumerate(z):
        if i == ref:
            phases.append(np.linspace(0.0, 1.0, len(x)))
            dists.append(0.0)
        else:
            ph, d = warp_to(z[ref], x)
            phases.append(ph)
            dists.append(d)
    return Alignment(ref, phases, np.array(dists))
