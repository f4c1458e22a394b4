"""Closed-form rotation and pose math for one pose at a time, for the 1 kHz control tick.

:mod:`visuoteach.geometry.se3` is the shared, batched home of this math and goes through
``scipy.spatial.transform.Rotation``, which costs about 60 microseconds per call for a single rotation:
more than the whole control tick may take. These are the same formulas (Rodrigues' exponential, the
rotation logarithm with its half-turn branch) written out for a single 3x3 block with scalar ``math``;
the tests check them against :mod:`~visuoteach.geometry.se3`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["pose_inv", "rot_exp", "rot_exp_rows", "rot_log", "rot_log_rows"]

# Below this angle (rad) the series forms are used (1 - cos and sin / theta lose digits there).
_SMALL = 1e-6
# Within this of a half turn the axis comes from the symmetric part of R (sin(theta) ~ 0).
_NEAR_PI = 1e-3


def rot_exp(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix of a rotation vector ``w`` (rad), shape (3,) -> (3, 3) (Rodrigues)."""
    return np.array(rot_exp_rows(float(w[0]), float(w[1]), float(w[2])))


def rot_exp_rows(x: float, y: float, z: float) -> list[list[float]]:
    """:func:`rot_exp` of ``(x, y, z)`` as nested lists (rows), for callers working in floats."""
    th2 = x * x + y * y + z * z
    if th2 < _SMALL * _SMALL:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return [
        [1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
        [a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z],
        [-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)],
    ]


def rot_log(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vector (rad) of a rotation matrix, shape (3, 3) -> (3,), norm in [0, pi].

    The angle is ``atan2(|v|, cos)`` with ``v`` the axial part, accurate at every angle; near a half turn
    the axis is taken from the symmetric part ``(R + R^T)/2 - cos I = (1 - cos) a a^T``.
    """
    return np.array(rot_log_rows(R.tolist()))


def rot_log_rows(r: list[list[float]]) -> tuple[float, float, float]:
    """:func:`rot_log` of a rotation given as nested lists (at least its 3x3 top-left block)."""
    vx, vy, vz = 0.5 * (r[2][1] - r[1][2]), 0.5 * (r[0][2] - r[2][0]), 0.5 * (r[1][0] - r[0][1])
    c = 0.5 * (r[0][0] + r[1][1] + r[2][2] - 1.0)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    th = math.atan2(s, c)
    if th < _SMALL:
        f = 1.0 + th * th / 6.0
        return (f * vx, f * vy, f * vz)
    if th < math.pi - _NEAR_PI:
        f = th / s
        return (f * vx, f * vy, f * vz)
    # Half turn: a a^T = (S - c I) / (1 - c); take the best-conditioned column.
    one_c = 1.0 - c
    d = [(r[i][i] - c) / one_c for i in range(3)]
    k = max(range(3), key=d.__getitem__)
    col = [0.5 * (r[i][k] + r[k][i]) / one_c for i in range(3)]
    col[k] = d[k]
    n = math.sqrt(max(d[k], 1e-300))
    a = [ci / n for ci in col]
    if a[0] * vx + a[1] * vy + a[2] * vz < 0.0:
        a = [-ai for ai in a]
    return (th * a[0], th * a[1], th * a[2])


def pose_inv(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of one rigid transform, shape (4, 4) (``R^T``, ``-R^T t``), written out in floats."""
    (a, b, c, x), (d, e, f, y), (g, h, i, z), _ = T.tolist()
    return np.array(
        [
            [a, d, g, -(a * x + d * y + g * z)],
            [b, e, h, -(b * x + e * y + h * z)],
            [c, f, i, -(c * x + f * y + i * z)],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
