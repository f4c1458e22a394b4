"""Pose features for statistics: position and rotation vector in the tangent space about a mean rotation.

A pose ``T`` becomes ``x = [p, log(R0^T R)]`` (m, rad), with ``R0`` the chordal L2 mean rotation of all
the samples being modelled (:func:`visuoteach.geometry.se3.mean`). Near ``R0`` the tangent coordinates
are continuous however the rotation is written elsewhere: a yaw passing through +-pi or a quaternion
changing sign leaves them smooth, where Euler angles or raw quaternions would jump. The chart is valid
while every rotation stays within pi of ``R0``, which a demonstrated primitive does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from visuoteach.geometry import se3

__all__ = ["TangentChart"]


@dataclass(frozen=True)
class TangentChart:
    """The map between poses and 6-vectors ``[x, y, z, rx, ry, rz]`` about the rotation ``R0``.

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

    def to_features(self, T: NDArray[np.float64]) -> NDArray[np.float64]:
        """Poses ``(..., 4, 4)`` to features ``(..., 6)``."""
        R = self.R0.T @ T[..., :3, :3]
        rv = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*T.shape[:-2], 3)
        return np.concatenate([T[..., :3, 3], rv], axis=-1)

    def to_poses(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Features ``(..., 6)`` to poses ``(..., 4, 4)``."""
        x = np.asarray(x, dtype=float)
        R = Rotation.from_rotvec(x[..., 3:].reshape(-1, 3)).as_matrix().reshape(*x.shape[:-1], 3, 3)
        return se3.make(self.R0 @ R, x[..., :3])
