"""Rigid transforms in 3-D (SE(3)) as plain homogeneous 4x4 numpy arrays.

One representation only: a pose is an ``ndarray`` of shape ``(4, 4)``, a batch of poses one of shape
``(..., 4, 4)``. ``T_a_b`` is the pose of frame ``b`` in frame ``a``; composition is the matrix product,
read left to right: ``T_a_c = T_a_b @ T_b_c``. Plain arrays were chosen over a wrapper class because
numpy's batched ``@`` is already the composition, arrays cross process and file boundaries unchanged, and
every other package (OpenCV, MuJoCo, rerun) speaks 4x4 matrices. Rotation arithmetic that is not a
matrix product goes through :class:`scipy.spatial.transform.Rotation`.

Two 6-vector forms exist, for two different jobs:

- :func:`to_vec` / :func:`from_vec`: ``[x, y, z, rx, ry, rz]``, position and rotation vector. The state
  of the Kalman filter and the features of the GMM are in this form (a tangent space at the identity for
  the rotation, the plain position for the translation).
- :func:`log` / :func:`exp`: the SE(3) twist ``[rho, omega]`` (translation part first), the true Lie
  group logarithm, whose exponential follows a screw motion.

Units: metres and radians.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from visuoteach.errors import InvalidInputError

__all__ = [
    "as_pose",
    "compose",
    "exp",
    "from_quat",
    "from_rotvec",
    "from_vec",
    "identity",
    "interpolate",
    "inv",
    "log",
    "make",
    "mean",
    "resample",
    "rotation_angle",
    "to_quat",
    "to_vec",
    "transform_points",
    "translation_distance",
]

_ORTHO_TOL = 1e-6
# Below this angle (rad) the closed forms of exp/log switch to their Taylor series: the closed forms
# lose digits there (1 - cos(theta) cancels), the series are exact to machine precision.
_SMALL_ANGLE = 1e-4


def identity(n: int | None = None) -> NDArray[np.float64]:
    """The identity pose, or ``n`` of them, shape ``(4, 4)`` or ``(n, 4, 4)``."""
    eye = np.eye(4)
    return eye if n is None else np.broadcast_to(eye, (n, 4, 4)).copy()


def as_pose(T: ArrayLike, name: str = "pose") -> NDArray[np.float64]:
    """Validate and return ``T`` as a float array of rigid transforms, shape ``(..., 4, 4)``.

    Use at the edges (files, user input); the functions of this module trust their input.

    Raises
    ------
    InvalidInputError
        If ``T`` has the wrong shape, holds NaN or infinite entries, its last row is not ``[0, 0, 0, 1]``
        or its rotation block is not orthonormal with determinant +1 (tolerance 1e-6).
    """
    T = np.asarray(T, dtype=float)
    if T.shape == (4, 4):
        _check_one_pose(T, name)
        return T
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise InvalidInputError(f"{name}: expected shape (..., 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InvalidInputError(f"{name}: contains NaN or infinite entries")
    if np.abs(T[..., 3, :] - [0.0, 0.0, 0.0, 1.0]).max() > _ORTHO_TOL:
        raise InvalidInputError(f"{name}: last row is not [0, 0, 0, 1]")
    R = T[..., :3, :3]
    gram = np.swapaxes(R, -1, -2) @ R
    # det(R) by cofactors along the first row: +1 for a rotation, -1 for a reflection.
    det = (
        R[..., 0, 0] * (R[..., 1, 1] * R[..., 2, 2] - R[..., 1, 2] * R[..., 2, 1])
        - R[..., 0, 1] * (R[..., 1, 0] * R[..., 2, 2] - R[..., 1, 2] * R[..., 2, 0])
        + R[..., 0, 2] * (R[..., 1, 0] * R[..., 2, 1] - R[..., 1, 1] * R[..., 2, 0])
    )
    if np.abs(gram - np.eye(3)).max() > _ORTHO_TOL or det.min() <= 0:
        raise InvalidInputError(f"{name}: rotation block is not a proper rotation matrix")
    return T


def _check_one_pose(T: NDArray[np.float64], name: str) -> None:
    """:func:`as_pose`'s checks for one (4, 4) pose, in scalars: a robot validates its flange command at every
    1 ms tick, where the batched checks' dozen numpy calls cost more than the inverse kinematics' error."""
    v = T.ravel().tolist()
    if not all(map(math.isfinite, v)):
        raise InvalidInputError(f"{name}: contains NaN or infinite entries")
    if max(abs(v[12]), abs(v[13]), abs(v[14]), abs(v[15] - 1.0)) > _ORTHO_TOL:
        raise InvalidInputError(f"{name}: last row is not [0, 0, 0, 1]")
    a, b, c, d, e, f, g, h, i = v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]
    # R^T R - I (columns' dot products) and det(R) by cofactors along the first row.
    gram_error = max(
        abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0), abs(c * c + f * f + i * i - 1.0),
        abs(a * b + d * e + g * h), abs(a * c + d * f + g * i), abs(b * c + e * f + h * i),
    )  # fmt: skip
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if gram_error > _ORTHO_TOL or det <= 0:
        raise InvalidInputError(f"{name}: rotation block is not a proper rotation matrix")


def make(R: Rotation | ArrayLike | None = None, t: ArrayLike | None = None) -> NDArray[np.float64]:
    """Build poses from a rotation and a translation.

    Parameters
    ----------
    R : Rotation or ndarray, shape (..., 3, 3), optional
        Rotation (identity when omitted).
    t : ndarray, shape (..., 3), optional
        Translation in metres (zero when omitted).

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    if isinstance(R, Rotation):
        R = R.as_matrix()
    R = np.eye(3) if R is None else np.asarray(R, dtype=float)
    t = np.zeros(3) if t is None else np.asarray(t, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def from_rotvec(rotvec: ArrayLike, t: ArrayLike | None = None) -> NDArray[np.float64]:
    """Poses from rotation vectors (rad), shape ``(..., 3)``, and translations (m), ``(..., 3)``."""
    rotvec = np.asarray(rotvec, dtype=float)
    R = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(*rotvec.shape[:-1], 3, 3)
    return make(R, t)


def from_quat(quat_xyzw: ArrayLike, t: ArrayLike | None = None) -> NDArray[np.float64]:
    """Poses from unit quaternions stored ``(x, y, z, w)``, shape ``(..., 4)``, and translations (m)."""
    q = np.asarray(quat_xyzw, dtype=float)
    R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*q.shape[:-1], 3, 3)
    return make(R, t)


def to_quat(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotations of poses as unit quaternions ``(x, y, z, w)`` with ``w >= 0``, shape ``(..., 4)``."""
    q = Rotation.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).as_quat(canonical=True)
    return q.reshape(*T.shape[:-2], 4)


def inv(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of rigid transforms, ``T_b_a = inv(T_a_b)``, shape ``(..., 4, 4)``.

    Uses the structure of SE(3) (``R^T``, ``-R^T t``): exact, and faster than a general matrix inverse.
    """
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def compose(*Ts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Compose transforms left to right: ``compose(T_a_b, T_b_c, T_c_d) == T_a_d``.

    Batches broadcast like ``numpy.matmul``; ``compose(A, B)`` is ``A @ B``.
    """
    if not Ts:
        raise InvalidInputError("compose: needs at least one transform")
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def transform_points(T: NDArray[np.float64], points: ArrayLike) -> NDArray[np.float64]:
    """Apply transforms to 3-D points.

    Parameters
    ----------
    T : ndarray, shape (4, 4) or (..., 4, 4)
        ``T_a_b``.
    points : ndarray, shape (..., 3)
        Points in frame ``b`` (m). With a batch of transforms, batch dimensions broadcast.

    Returns
    -------
    ndarray, shape (..., 3)
        The points in frame ``a``.
    """
    p = np.asarray(points, dtype=float)
    if T.ndim == 2:
        return p @ T[:3, :3].T + T[:3, 3]
    return (T[..., :3, :3] @ p[..., None])[..., 0] + T[..., :3, 3]


def to_vec(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """Poses as ``[x, y, z, rx, ry, rz]``: translation (m) and rotation vector (rad), shape ``(..., 6)``.

    The rotation vector's norm is in ``[0, pi]``; at exactly pi its sign is arbitrary.
    """
    rv = Rotation.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).as_rotvec()
    return np.concatenate([T[..., :3, 3], rv.reshape(*T.shape[:-2], 3)], axis=-1)


def from_vec(x: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`to_vec`: ``[x, y, z, rx, ry, rz]``, shape ``(..., 6)``, to poses."""
    x = np.asarray(x, dtype=float)
    return from_rotvec(x[..., 3:], x[..., :3])


def _hat(w: NDArray[np.float64]) -> NDArray[np.float64]:
    W = np.zeros((*w.shape[:-1], 3, 3))
    W[..., 0, 1], W[..., 0, 2] = -w[..., 2], w[..., 1]
    W[..., 1, 0], W[..., 1, 2] = w[..., 2], -w[..., 0]
    W[..., 2, 0], W[..., 2, 1] = -w[..., 1], w[..., 0]
    return W


def exp(xi: ArrayLike) -> NDArray[np.float64]:
    """SE(3) exponential of twists ``[rho, omega]`` (m, rad), shape ``(..., 6)``, to poses ``(..., 4, 4)``."""
    xi = np.asarray(xi, dtype=float)
    rho, w = xi[..., :3], xi[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    W = _hat(w)
    W2 = W @ W
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    th2 = th * th
    # V = I + b W + c W^2 with b = (1 - cos)/theta^2, c = (theta - sin)/theta^3.
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / (th2 * th))
    V = np.eye(3) + b[..., None, None] * W + c[..., None, None] * W2
    R = Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(*w.shape[:-1], 3, 3)
    return make(R, (V @ rho[..., None])[..., 0])


def log(T: NDArray[np.float64]) -> NDArray[np.float64]:
    """SE(3) logarithm: poses ``(..., 4, 4)`` to twists ``[rho, omega]`` (m, rad), shape ``(..., 6)``.

    Stable near the identity and near a half turn (``theta = pi``), where ``V^-1`` is written with
    ``cot(theta / 2)`` instead of ``sin(theta)`` in the denominator.
    """
    w = Rotation.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).as_rotvec().reshape(*T.shape[:-2], 3)
    theta = np.linalg.norm(w, axis=-1)
    W = _hat(w)
    small = theta < _SMALL_ANGLE
    th = np.where(small, 1.0, theta)
    # V^-1 = I - W/2 + d W^2, d = 1/theta^2 - cot(theta/2) / (2 theta).
    d = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / th**2 - 1.0 / (2.0 * th * np.tan(th / 2.0)))
    V_inv = np.eye(3) - 0.5 * W + d[..., None, None] * (W @ W)
    rho = (V_inv @ T[..., :3, 3:4])[..., 0]
    return np.concatenate([rho, w], axis=-1)


def interpolate(T0: NDArray[np.float64], T1: NDArray[np.float64], s: ArrayLike) -> NDArray[np.float64]:
    """Interpolate between two poses: slerp of the rotation, lerp of the translation.

    Parameters
    ----------
    T0, T1 : ndarray, shape (4, 4)
        End poses, returned exactly at ``s = 0`` and ``s = 1``.
    s : float or ndarray, shape (m,)
        Interpolation parameters; values outside [0, 1] extrapolate along the same geodesic.

    Returns
    -------
    ndarray, shape (4, 4) or (m, 4, 4)
    """
    s_arr = np.asarray(s, dtype=float)
    flat = np.atleast_1d(s_arr)
    R0 = T0[:3, :3]
    dR = Rotation.from_matrix(R0.T @ T1[:3, :3]).as_rotvec()
    R = R0 @ Rotation.from_rotvec(flat[:, None] * dR).as_matrix()
    t = (1.0 - flat)[:, None] * T0[:3, 3] + flat[:, None] * T1[:3, 3]
    out = make(R, t)
    # Return the end poses bit for bit where asked for them.
    out[flat == 0.0] = T0
    out[flat == 1.0] = T1
    return out[0] if s_arr.ndim == 0 else out


def resample(times: ArrayLike, T: NDArray[np.float64], query_times: ArrayLike) -> NDArray[np.float64]:
    """Sample a timestamped pose series at other times (slerp + lerp between neighbours).

    Parameters
    ----------
    times : ndarray, shape (n,)
        Strictly increasing sample times (s).
    T : ndarray, shape (n, 4, 4)
        Poses at ``times``.
    query_times : ndarray, shape (m,)
        Times to sample at (s); outside ``[times[0], times[-1]]`` the end pose is held.

    Returns
    -------
    ndarray, shape (m, 4, 4)

    Raises
    ------
    InvalidInputError
        If fewer than two samples are given, the times do not increase strictly, or lengths differ.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or len(times) < 2 or len(times) != len(T):
        raise InvalidInputError(f"resample: need n >= 2 times matching n poses, got {times.shape}, {T.shape}")
    if np.any(np.diff(times) <= 0):
        raise InvalidInputError("resample: times must increase strictly")
    q = np.clip(np.atleast_1d(np.asarray(query_times, dtype=float)), times[0], times[-1])
    R = Slerp(times, Rotation.from_matrix(T[:, :3, :3]))(q).as_matrix()
    t = np.stack([np.interp(q, times, T[:, i, 3]) for i in range(3)], axis=-1)
    return make(R, t)


def translation_distance(T1: NDArray[np.float64], T2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Euclidean distance between the origins of poses (m), batched, shape ``(...)``."""
    return np.linalg.norm(T1[..., :3, 3] - T2[..., :3, 3], axis=-1)


def rotation_angle(T1: NDArray[np.float64], T2: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Angle of the relative rotation ``R1^T R2`` in ``[0, pi]`` (rad), batched, shape ``(...)``.

    With one argument, the rotation angle of ``T1`` itself. Accurate at small angles too: it uses
    ``atan2(|axis part|, cos part)``, not ``arccos`` of the trace.
    """
    R = T1[..., :3, :3] if T2 is None else np.swapaxes(T1[..., :3, :3], -1, -2) @ T2[..., :3, :3]
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    sin = 0.5 * np.linalg.norm(
        np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
        axis=-1,
    )
    return np.arctan2(sin, cos)


def mean(
    T: NDArray[np.float64],
    weights: ArrayLike | None = None,
    *,
    robust: bool = False,
    max_iter: int = 100,
    tol: float = 1e-12,
) -> NDArray[np.float64]:
    """Mean of several poses.

    The plain mean is the weighted chordal L2 mean of the rotations (Markley's quaternion average, as
    :meth:`Rotation.mean` computes it) with the weighted mean of the translations. The robust mean is the
    L1 mean: the geometric median of the translations (Weiszfeld) and the L1 rotation mean on SO(3)
    (Hartley, Aftab and Trumpf 2011, a Weiszfeld iteration in the tangent space), which tolerates up to
    half the samples being outliers.

    Parameters
    ----------
    T : ndarray, shape (n, 4, 4)
    weights : ndarray, shape (n,), optional
        Non-negative weights (uniform when omitted).
    robust : bool
        L1 (robust) instead of L2 mean.

    Returns
    -------
    ndarray, shape (4, 4)
    """
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or len(T) == 0:
        raise InvalidInputError(f"mean: expected shape (n, 4, 4) with n >= 1, got {T.shape}")
    w = np.ones(len(T)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(T),) or np.any(w < 0) or not np.any(w > 0):
        raise InvalidInputError("mean: weights must be n non-negative numbers, not all zero")
    rots = Rotation.from_matrix(T[:, :3, :3])
    R_mean = rots.mean(weights=w)
    t = T[:, :3, 3]
    t_mean = w @ t / w.sum()
    if robust:
        eps = 1e-12
        for _ in range(max_iter):
            d = np.maximum(np.linalg.norm(t - t_mean, axis=1), eps)
            t_new = (w / d) @ t / np.sum(w / d)
            v = (R_mean.inv() * rots).as_rotvec()
            a = np.maximum(np.linalg.norm(v, axis=1), eps)
            step = (w / a) @ v / np.sum(w / a)
            R_mean = R_mean * Rotation.from_rotvec(step)
            done = np.linalg.norm(t_new - t_mean) < tol and np.linalg.norm(step) < tol
            t_mean = t_new
            if done:
                break
    return make(R_mean.as_matrix(), t_mean)
