"""The filter's noise, measured rather than assumed.

:func:`run_noise_experiment` is the paper's experiment (``visuoteach estimate-noise``): the tool moves
slowly along a straight line at constant speed, and :func:`estimate_measurement_noise` fits the line
(position and rotation linear in time) and takes the deviations' variances as the diagonal measurement
noise R.

:func:`estimate_filter_noise` goes further, for the process noise Q the paper assumed: from any log of
vision poses with the robot's kinematic tool poses at the same capture times, the measurement at frame
``k + h`` is compared with the one at frame ``k`` carried forward by the robot's own motion (the filter's
prediction). The difference is the change of the kinematic error over ``h`` frames plus two measurement
noises, so its variance grows as ``h Q + 2 R``; a straight-line fit over the lags gives Q (per frame
period) as the slope and R as half the intercept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visuoteach.control._so3 import rot_log
from visuoteach.control.driver import Clock, RobotDriver
from visuoteach.control.registration import PoseSourceLike, as_poll
from visuoteach.errors import DegenerateInputError, InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.records import ToolPose

__all__ = [
    "FilterNoise",
    "NoiseEstimate",
    "estimate_filter_noise",
    "estimate_measurement_noise",
    "run_noise_experiment",
]


@dataclass(frozen=True)
class NoiseEstimate:
    """Result of :func:`estimate_measurement_noise`.

    Attributes
    ----------
    R : ndarray, shape (6, 6)
        Diagonal measurement noise in the filter's coordinates (m^2 position in ``cam``, rad^2 rotation
        about the tool frame).
    std_position_m, std_rotation_rad : ndarray, shape (3,)
        Square roots of its diagonal.
    velocity_m_s : ndarray, shape (3,)
        The fitted line's velocity (camera frame).
    n_samples : int
    """

    R: NDArray[np.float64]
    std_position_m: NDArray[np.float64]
    std_rotation_rad: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    n_samples: int


def estimate_measurement_noise(t: ArrayLike, T_cam_tool: ArrayLike) -> NoiseEstimate:
    """Diagonal R from vision poses of a tool moving at constant speed along a straight line.

    Position and rotation (the rotation vector about the poses' mean rotation) are each fitted linear
    in time by least squares; the residuals' variances (with n - 2 degrees of freedom) are R's diagonal.
    Fitting in time, not just in space, keeps the noise along the line too.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Capture times (s), n >= 10.
    T_cam_tool : ndarray, shape (n, 4, 4)

    Returns
    -------
    NoiseEstimate
    """
    t = np.asarray(t, dtype=float)
    T = se3.as_pose(T_cam_tool, "T_cam_tool")
    if T.ndim != 3 or t.shape != (len(T),):
        raise InvalidInputError(f"estimate_measurement_noise: need n times and n poses, got {t.shape}, {T.shape}")
    if len(t) < 10:
        raise DegenerateInputError(f"estimate_measurement_noise: need at least 10 poses, got {len(t)}")
    if np.ptp(t) <= 0:
        raise DegenerateInputError("estimate_measurement_noise: the poses' times do not vary")
    R_mean = se3.mean(T)[:3, :3]
    rv = np.stack([rot_log(R_mean.T @ Ri) for Ri in T[:, :3, :3]])
    A = np.stack([np.ones_like(t), t - t.mean()], axis=1)
    Y = np.concatenate([T[:, :3, 3], rv], axis=1)
    coef, *_ = np.linalg.lstsq(A, Y, rcond=None)
    res = Y - A @ coef
    var = (res**2).sum(axis=0) / (len(t) - 2)
    return NoiseEstimate(
        R=np.diag(var),
        std_position_m=np.sqrt(var[:3]),
        std_rotation_rad=np.sqrt(var[3:]),
        velocity_m_s=coef[1, :3],
        n_samples=len(t),
    )


def run_noise_experiment(
    driver: RobotDriver,
    clock: Clock,
    source: PoseSourceLike,
    tool: str,
    *,
    direction: ArrayLike = (1.0, 0.0, 0.0),
    length_m: float = 0.05,
    speed_m_s: float = 0.005,
    dt_s: float = 1e-3,
    flush_s: float = 0.5,
) -> NoiseEstimate:
    """The paper's noise experiment (``visuoteach estimate-noise``): one call.

    Moves the tool from its current pose along ``direction`` (robot base frame) by ``length_m`` at
    ``speed_m_s``, commanding the flange every ``dt_s``, collects the vision poses captured meanwhile, and
    returns :func:`estimate_measurement_noise` of them; it waits ``flush_s`` after the motion for frames
    still in flight (at least the camera latency).
    """
    d = np.asarray(direction, dtype=float)
    if d.shape != (3,) or not np.linalg.norm(d) > 0:
        raise InvalidInputError("run_noise_experiment: direction must be a non-zero 3-vector")
    if not (length_m > 0 and speed_m_s > 0 and dt_s > 0):
        raise InvalidInputError("run_noise_experiment: length_m, speed_m_s and dt_s must be positive")
    d = d / np.linalg.norm(d)
    poll = as_poll(source)
    T0 = driver.state().T_base_ee
    t0 = clock.now()
    duration = length_m / speed_m_s
    poll()
    poses: list[ToolPose] = []
    k = 0
    while True:
        k += 1
        t = t0 + k * dt_s
        s = min(t - t0, duration) * speed_m_s
        T = T0.copy()
        T[:3, 3] += s * d
        driver.command_flange(T)
        clock.sleep_until(t)
        poses.extend(p for p in poll() if p.tool == tool and p.ok and t0 < p.t <= t0 + duration)
        if t - t0 >= duration + flush_s:  # the last frames arrive a latency after capture
            break
    if len(poses) < 10:
        raise DegenerateInputError(f"noise experiment: vision gave only {len(poses)} poses of {tool}")
    return estimate_measurement_noise([p.t for p in poses], np.stack([p.T_cam_tool for p in poses]))


@dataclass(frozen=True)
class FilterNoise:
    """Result of :func:`estimate_filter_noise`.

    Attributes
    ----------
    Q : ndarray, shape (6, 6)
        Diagonal process noise per frame period (m^2, rad^2): for :class:`DualRateKalman` with
        ``q_period_s = period_s``.
    R : ndarray, shape (6, 6)
        Diagonal measurement noise (m^2, rad^2).
    period_s : float
        The median frame period of the log (s).
    lag_variances : ndarray, shape (max_lag, 6)
        Variance of the prediction differences at lags 1..max_lag, per error coordinate.
    """

    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    period_s: float
    lag_variances: NDArray[np.float64]


def estimate_filter_noise(
    t: ArrayLike, T_cam_tool: ArrayLike, T_base_tool: ArrayLike, *, max_lag: int = 10
) -> FilterNoise:
    """Q and R of the filter from a log of vision poses and kinematic tool poses (see the module docstring).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Capture times of the frames (s), increasing, about evenly spaced.
    T_cam_tool : ndarray, shape (n, 4, 4)
        Vision's tool poses.
    T_base_tool : ndarray, shape (n, 4, 4)
        The robot's kinematic tool poses at the same capture times.
    max_lag : int
        Largest lag (frames) in the fit, >= 2.

    Returns
    -------
    FilterNoise
        Negative estimates (noise) are clipped to zero.
    """
    t = np.asarray(t, dtype=float)
    Z = se3.as_pose(T_cam_tool, "T_cam_tool")
    B = se3.as_pose(T_base_tool, "T_base_tool")
    if Z.ndim != 3 or Z.shape != B.shape or t.shape != (len(Z),):
        raise InvalidInputError(
            f"estimate_filter_noise: need n times and n pose pairs, got {t.shape}, {Z.shape}, {B.shape}"
        )
    if max_lag < 2 or len(t) < 5 * max_lag:
        raise DegenerateInputError(f"estimate_filter_noise: need max_lag >= 2 and at least {5 * max_lag} frames")
    if np.any(np.diff(t) <= 0):
        raise InvalidInputError("estimate_filter_noise: times must increase strictly")
    # The offset O_k = Z_k inv(B_k) is the kinematic error seen by vision; the prediction of frame k + h
    # from frame k is O_k B_{k+h}, and its error coordinates are the filter's (position in cam, rotation
    # about the tool).
    O = Z @ se3.inv(B)
    var = np.empty((max_lag, 6))
    for h in range(1, max_lag + 1):
        pred = O[:-h] @ B[h:]
        dp = Z[h:, :3, 3] - pred[:, :3, 3]
        dr = np.stack([rot_log(Ri) for Ri in np.swapaxes(pred[:, :3, :3], 1, 2) @ Z[h:, :3, :3]])
        d = np.concatenate([dp, dr], axis=1)
        var[h - 1] = np.mean((d - d.mean(axis=0)) ** 2, axis=0)
    lags = np.arange(1, max_lag + 1, dtype=float)
    A = np.stack([lags, np.full_like(lags, 2.0)], axis=1)
    coef, *_ = np.linalg.lstsq(A, var, rcond=None)
    q, r = np.clip(coef[0], 0.0, None), np.clip(coef[1], 0.0, None)
    return FilterNoise(Q=np.diag(q), R=np.diag(r), period_s=float(np.median(np.diff(t))), lag_variances=var)
