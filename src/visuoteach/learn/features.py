"""Pose features for statistics: position and a rotation vector small enough to average.

A pose ``T`` becomes ``x = [p, r]`` (m, rad) with ``r = log(R_c^T R)``, the rotation relative to a
chart's reference rotation ``R_c`` (``R = R_c exp(r)``: ``r`` is expressed in the reference's own axes).
The rotation vector is only a faithful coordinate while every rotation stays within pi of ``R_c``; past
that it wraps (``|r|`` jumps from pi to -pi along the other way round), its mean over demonstrations is
meaningless and a regression through it spins. Two charts:

- :class:`TangentChart`: one fixed ``R0``, the chordal L2 mean rotation of all the samples
  (:func:`visuoteach.geometry.se3.mean`). Near ``R0`` the coordinates are continuous however the rotation
  is written elsewhere (a yaw through +-pi, a quaternion changing sign), but a primitive that turns by
  more than pi about its mean (a needle driven along its circle, a driver re-grasping it after a turn)
  leaves the chart.
- :class:`ReferenceChart`: a reference rotation that moves with the phase, ``R_c(s)``: the chordal mean
  of the demonstrations' rotations at the same (DTW-aligned) phase, at ``n`` knots, geodesic (slerp) in
  between. The features are the residuals about that reference, as small as the demonstrations'
  disagreement at a phase however far the primitive turns: a turn of 400 degrees is a smooth reference and
  residuals of a few degrees. GMM and GMR work on ``[s, p, r]`` as before; a pose is rebuilt at its phase,
  ``R = R_c(s) exp(r)``.

For the time warping, which must compare orientations before any phase is known, :func:`alignment_features`
embeds a rotation in R^9 by its matrix (the chordal embedding): continuous and single-valued over all of
SO(3), with the chordal distance ``2 sqrt(2) sin(angle / 2)`` between two rotations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

__all__ = ["ReferenceChart", "TangentChart", "alignment_features"]


def _log(R: NDArray[np.float64]) -> NDArray[np.float64]:
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*R.shape[:-2], 3)


_EYE = np.eye(3)


def _exp(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (Rodrigues; numpy, no per-call
    object overhead: the reference is queried one phase at a time in loops)."""
    r = np.asarray(r, dtype=float)
    th = np.sqrt(np.sum(r * r, axis=-1))[..., None, None]
    a = np.sinc(th / np.pi)  # sin(th) / th
    b = 0.5 * np.sinc(th / (2.0 * np.pi)) ** 2  # (1 - cos(th)) / th^2
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    o = np.zeros_like(x)
    K = np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(*r.shape[:-1], 3, 3)
    return _EYE + a * K + b * (K @ K)


@dataclass(frozen=True)
class TangentChart:
    """The map between poses and 6-vectors ``[x, y, z, rx, ry, rz]`` about one fixed rotation ``R0``.

    Attributes
    ----------
    R0 : ndarray, shape (3, 3)
        The base rotation.
    """

    R0: NDArray[np.float64]

    @classmethod
    def about_mean(cls, T: NDArray[np.float64]) -> TangentChart:
        """The chart about the mean rotation of poses ``T``, shape ``(n, 4, 4)``."""
        return cls(se3.mean(np.asarray(T).reshape(-1, 4, 4))[:3, :3])

    def to_features(self, T: NDArray[np.float64], s: ArrayLike | None = None) -> NDArray[np.float64]:
        """Poses ``(..., 4, 4)`` to features ``(..., 6)`` (the phase ``s`` is not needed: a fixed chart)."""
        rv = _log(self.R0.T @ T[..., :3, :3])
        return np.concatenate([T[..., :3, 3], rv], axis=-1)

    def to_poses(self, x: NDArray[np.float64], s: ArrayLike | None = None) -> NDArray[np.float64]:
        """Features ``(..., 6)`` to poses ``(..., 4, 4)``."""
        x = np.asarray(x, dtype=float)
        return se3.make(self.R0 @ _exp(x[..., 3:]), x[..., :3])


@dataclass(frozen=True)
class ReferenceChart:
    """Features about a reference rotation that varies with the phase, ``R_c(s)`` (module docstring).

    Attributes
    ----------
    s : ndarray, shape (m,)
        Knot phases, strictly increasing (m >= 2), normally ``linspace(0, 1, m)``. Phases outside
        ``[s[0], s[-1]]`` take the end knots' rotations.
    R : ndarray, shape (m, 3, 3)
        The reference rotation at each knot; geodesic (slerp) between knots, so consecutive knots must be
        less than pi apart.
    """

    s: NDArray[np.float64]
    R: NDArray[np.float64]

    def __post_init__(self) -> None:
        s, R = np.asarray(self.s, dtype=float), np.asarray(self.R, dtype=float)
        if s.ndim != 1 or len(s) < 2 or R.shape != (len(s), 3, 3):
            raise InvalidInputError(
                f"reference chart: needs m >= 2 knots s (m,) and R (m, 3, 3), got {s.shape}, {R.shape}"
            )
        if np.any(np.diff(s) <= 0):
            raise InvalidInputError("reference chart: knot phases must be strictly increasing")
        if self.knot_steps_rad.max() > 0.9 * np.pi:
            raise InvalidInputError(
                f"reference chart: consecutive knots {np.degrees(self.knot_steps_rad.max()):.0f} deg apart "
                "(slerp between them needs well under 180 deg: use more knots)"
            )

    @cached_property
    def knot_steps_rad(self) -> NDArray[np.float64]:
        """Angle between consecutive knots (rad), shape ``(m - 1,)``."""
        R = np.asarray(self.R, dtype=float)
        return np.linalg.norm(_log(np.swapaxes(R[:-1], 1, 2) @ R[1:]), axis=-1)

    @cached_property
    def _segments(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Knots, knot rotations and each segment's rotation vector (body frame), for slerp."""
        s, R = np.asarray(self.s, dtype=float), np.asarray(self.R, dtype=float)
        return s, R, _log(np.swapaxes(R[:-1], 1, 2) @ R[1:])

    def R_at(self, s: ArrayLike) -> NDArray[np.float64]:
        """The reference rotation at phases ``s`` ``(...)``, shape ``(..., 3, 3)`` (slerp between knots)."""
        knots, R, v = self._segments
        s = np.asarray(s, dtype=float)
        q = np.clip(s.reshape(-1), knots[0], knots[-1])
        k = np.clip(np.searchsorted(knots, q, side="right") - 1, 0, len(knots) - 2)
        f = (q - knots[k]) / (knots[k + 1] - knots[k])
        return (R[k] @ _exp(f[:, None] * v[k])).reshape(*s.shape, 3, 3)

    def to_features(self, T: NDArray[np.float64], s: ArrayLike) -> NDArray[np.float64]:
        """Poses ``(..., 4, 4)`` at phases ``s`` ``(...)`` to features ``(..., 6)``."""
        Rc = self.R_at(np.broadcast_to(np.asarray(s, dtype=float), T.shape[:-2]))
        rv = _log(np.swapaxes(Rc, -1, -2) @ T[..., :3, :3])
        return np.concatenate([T[..., :3, 3], rv], axis=-1)

    def to_poses(self, x: NDArray[np.float64], s: ArrayLike) -> NDArray[np.float64]:
        """Features ``(..., 6)`` at phases ``s`` ``(...)`` to poses ``(..., 4, 4)``."""
        x = np.asarray(x, dtype=float)
        Rc = self.R_at(np.broadcast_to(np.asarray(s, dtype=float), x.shape[:-1]))
        return se3.make(Rc @ _exp(x[..., 3:]), x[..., :3])

    @classmethod
    def from_aligned(
        cls,
        phases: Sequence[NDArray[np.float64]],
        T: Sequence[NDArray[np.float64]],
        n_knots: int = 21,
    ) -> ReferenceChart:
        """The chart of aligned demonstrations: at each of ``n_knots`` uniform phases, the chordal mean over
        the demonstrations of each one's rotation there.

        Parameters
        ----------
        phases : sequence of ndarray, shape (n_i,)
            Per demonstration, the non-decreasing phase of each sample (:func:`visuoteach.learn.align`).
        T : sequence of ndarray, shape (n_i, 4, 4)
            The poses (only the rotations are used).
        n_knots : int
            Knots at ``linspace(0, 1, n_knots)``, at least 2.

        Notes
        -----
        A demonstration's rotation at a knot is its slerp there between the samples on either side,
        corrected by a local linear fit (tangent space, weights falling linearly to zero one knot spacing
        away) of its samples near the knot, so that noise averages out without biasing a rotation that
        goes on turning through the window.
        """
        if n_knots < 2:
            raise InvalidInputError(f"reference chart: n_knots must be >= 2, got {n_knots}")
        if len(phases) != len(T) or len(T) < 1:
            raise InvalidInputError("reference chart: give one phase series per pose series, at least one")
        knots = np.linspace(0.0, 1.0, n_knots)
        h = 1.0 / (n_knots - 1)
        per_demo = []
        for ph, Ti in zip(phases, T, strict=True):
            ph = np.asarray(ph, dtype=float)
            Ri = np.asarray(Ti)[:, :3, :3]
            if len(ph) != len(Ri) or len(ph) < 1:
                raise InvalidInputError("reference chart: a phase series and its poses differ in length")
            u, first = np.unique(ph, return_index=True)
            if len(u) >= 2:
                at = Slerp(u, Rotation.from_matrix(Ri[first]))(np.clip(knots, u[0], u[-1])).as_matrix()
            else:
                at = np.broadcast_to(Ri[0], (n_knots, 3, 3))
            out = np.empty((n_knots, 3, 3))
            for k, sk in enumerate(knots):
                d = ph - sk
                near = np.flatnonzero(np.abs(d) < h)
                out[k] = at[k]
                if len(near) >= 3 and np.ptp(d[near]) > 0:
                    w = np.sqrt(1.0 - np.abs(d[near]) / h)
                    A = np.column_stack([np.ones(len(near)), d[near]]) * w[:, None]
                    r = _log(at[k].T @ Ri[near]) * w[:, None]
                    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
                    out[k] = at[k] @ _exp(coef[0])
            per_demo.append(Rotation.from_matrix(out).as_quat())
        Q = np.stack(per_demo, axis=1)  # (n_knots, n_demos, 4)
        R = np.stack([Rotation.from_quat(Q[k]).mean().as_matrix() for k in range(n_knots)])
        return cls(knots, R)


def alignment_features(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Poses ``(n, 4, 4)`` to ``(n, 12)``: position (m) and the rotation matrix's entries (row-major), for
    time warping (continuous over all of SO(3), no chart to leave)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], T[..., :3, :3].reshape(*T.shape[:-2], 9)], axis=-1)
