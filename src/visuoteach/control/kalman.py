"""The paper's dual-rate, latency-compensating Kalman filter of a tool's pose in the camera frame.

The state is the tool pose ``T_cam_tool``; its error is 6-DoF, ``[dp, dtheta]``: position (m, camera
frame) and a rotation vector (rad) about the current estimate (``R_true = R_est @ exp(dtheta)``), with
F = H = I as in Huang et al. (2017), Sec. IV-C. Two rates:

* **predict** at the robot's rate (1 kHz) from the robot's own motion: the estimate is carried by the
  motion the robot's kinematics report, ``T_est <- T_est @ inv(T_base_tool(t_prev)) @ T_base_tool(t)``,
  and ``P += Q dt / q_period_s``. When the robot follows the command the servo gave it, this is the paper's
  "x_pred = the last commanded reference pose" expressed relative to the estimate, so the correction
  vision made is kept instead of being thrown away every robot tick.
* **update** at the camera's rate with the latency-compensated measurement
  ``z_hat(t) = T_cam_tool(t_L) @ inv(T_base_tool(t_L)) @ T_base_tool(t)``, ``t_L`` the frame's capture
  time: the delayed camera pose carried forward by the robot's own motion since the frame was exposed.
  ``t_L`` must be the exposure time on the robot's clock; a driver stamps frames when they arrive, so
  its stamps are corrected by the measured delay first (:mod:`visuoteach.control.latency`).
  ``K = P (P + R)^-1``, ``x += K y``, ``P = (I - K) P`` (the paper prints a plus sign: a typo).

**A drifting offset** (``drift``, off by default: the paper's filter). What vision corrects is the offset
between the robot's kinematic pose and the true one, ``O = T_cam_tool @ inv(T_base_tool)``, and the filter
above carries the offset measured at ``t_L`` unchanged to ``t``. But the offset is the arm's kinematic
error, a function of its posture: along a motion it changes, and the estimate then lags it by the
camera's latency. Measured on the simulated cell (Task 1, development seed 4242, the true rig): the
offset moved 3.2 mm in 2.7 s, vision's poses erred by 0.05 mm, and the paper's filter's estimate by
0.28 mm, the offset of 100-150 ms before. With ``drift`` the state also holds the offset's rate ``r``
(6, in the error coordinates, per second), a constant-velocity model: the estimate moves by ``r (t -
t_post)`` between updates, and a frame captured at ``t_L`` is compared with the estimate taken back by
``r (t - t_L)`` (``H = [I, -(t - t_L) I]``), so the latency no longer turns the offset's motion into a lag.
``drift`` is the rate's random-walk intensity (its variance grows by ``drift`` per second); the process
noise of the pair is the discretised white-noise-acceleration model, ``Q dt / q_period_s`` on the offset
added to ``D [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.

The history of robot poses needed to look up ``T_base_tool(t_L)`` is bounded (``history_s``); a frame
captured before the oldest entry, after the newest, or not after the previous accepted frame is rejected
and counted in :attr:`DualRateKalman.rejected`.

The filter is written by hand (the paper's own algorithm): filterpy's ``KalmanFilter`` has no pose
state, no latency compensation, and its per-call overhead is larger than this whole update; it is the
oracle in the tests instead.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visuoteach.control._so3 import pose_inv, rot_exp, rot_log
from visuoteach.errors import InvalidInputError
from visuoteach.vision.records import ToolPose

__all__ = ["OFFSET_DRIFT", "PAPER_Q", "PAPER_R", "DualRateKalman", "noise_from_mm_rad"]


def noise_from_mm_rad(position_mm2: ArrayLike, rotation_rad2: ArrayLike) -> NDArray[np.float64]:
    """A diagonal 6x6 covariance in SI units from variances in mm^2 (position) and rad^2 (rotation).

    Parameters
    ----------
    position_mm2 : float or ndarray, shape (3,)
        Position variances (mm^2).
    rotation_rad2 : float or ndarray, shape (3,)
        Rotation variances (rad^2).

    Returns
    -------
    ndarray, shape (6, 6)
        ``diag(position_mm2 * 1e-6, rotation_rad2)``: m^2 and rad^2.
    """
    p = np.broadcast_to(np.asarray(position_mm2, dtype=float), (3,))
    r = np.broadcast_to(np.asarray(rotation_rad2, dtype=float), (3,))
    if np.any(p < 0) or np.any(r < 0) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise InvalidInputError("noise_from_mm_rad: variances must be finite and non-negative")
    return np.diag(np.concatenate([p * 1e-6, r]))


# The paper's Q and R (Sec. V), read as variances in mm^2 and rad^2, converted to SI once, here.
PAPER_Q = noise_from_mm_rad(0.25, 0.02)
PAPER_R = noise_from_mm_rad(0.35, 0.04)

# The offset rate's random-walk intensity for the sewing cell's arms (``drift``): along Task 1's approach the
# offset moved 3.2 mm in 2.7 s, its rate of 1-3 mm/s changing sign within a second (development seed 4242),
# so (3 mm/s)^2 per second; the rotation (0.6 deg/s)^2 per second.
OFFSET_DRIFT = np.diag([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4])

_EYE6 = np.eye(6)


def _check_cov(M: ArrayLike, name: str) -> NDArray[np.float64]:
    M = np.array(M, dtype=float)
    if M.shape != (6, 6) or not np.all(np.isfinite(M)):
        raise InvalidInputError(f"DualRateKalman: {name} must be a finite 6x6 matrix, got shape {M.shape}")
    if np.abs(M - M.T).max() > 1e-12 * max(1.0, np.abs(M).max()) or np.linalg.eigvalsh(M).min() < 0:
        raise InvalidInputError(f"DualRateKalman: {name} must be symmetric positive semi-definite")
    return M


class DualRateKalman:
    """Dual-rate Kalman filter of ``T_cam_tool`` with latency compensation (see the module docstring).

    Parameters
    ----------
    Q : ndarray, shape (6, 6), optional
        Process noise added per ``q_period_s`` of prediction (m^2, rad^2); the paper's by default.
    R : ndarray, shape (6, 6), optional
        Measurement noise of one camera pose (m^2, rad^2); the paper's by default.
    q_period_s : float
        The time over which ``Q`` accrues. The paper's Q is per camera frame (its steady state, about
        0.44 mm per axis, is the paper's 0.8 mm in 3-D), so the default is one 30 Hz frame; predicting
        at any rate then adds the same process noise per second.
    history_s : float
        How far back robot poses are kept for latency compensation (s).
    compensate_latency : bool
        Use ``z_hat``; False treats a delayed frame as if it were current (the uncompensated baseline).
    drift : ndarray, shape (6, 6), optional
        Model the offset's rate (see the module docstring): its random-walk intensity (variance per second
        of the rate, (m/s)^2/s and (rad/s)^2/s). None: the paper's filter (F = H = I).

    Attributes
    ----------
    rejected : dict of str to int
        Frames rejected: ``"too_old"`` (captured before the history), ``"out_of_order"`` (not after the
        previous accepted frame), ``"future"`` (captured after the latest robot pose).
    n_updates : int
        Frames accepted.
    """

    def __init__(
        self,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        *,
        q_period_s: float = 1.0 / 30.0,
        history_s: float = 0.5,
        compensate_latency: bool = True,
        drift: ArrayLike | None = None,
    ) -> None:
        if not (q_period_s > 0 and history_s > 0):
            raise InvalidInputError("DualRateKalman: q_period_s and history_s must be positive")
        self.Q = _check_cov(PAPER_Q if Q is None else Q, "Q")
        self.R = _check_cov(PAPER_R if R is None else R, "R")
        #: The offset rate's random-walk intensity, or None (the paper's filter).
        self.drift = None if drift is None else _check_cov(drift, "drift")
        self._r = np.zeros(6)  # the offset's rate (drift only)
        self._Q_rate = self.Q / q_period_s
        self.q_period_s = float(q_period_s)
        self.history_s = float(history_s)
        self.compensate_latency = bool(compensate_latency)
        self.rejected = {"too_old": 0, "out_of_order": 0, "future": 0}
        self.n_updates = 0
        # The estimate is kept as the offset O = T_cam_tool @ inv(T_base_tool) at the latest robot pose:
        # predicting (T_est <- T_est @ inv(T_bt_prev) @ T_bt) then only records T_bt, and T_est = O @ T_bt.
        # Likewise P = P_post + Q_rate (t - t_post) is evaluated when needed. Same filter, O(1) per tick.
        self._O = np.eye(4)
        self._T_pending: NDArray[np.float64] | None = None
        self._P_post = self._full(self.R.copy())
        self._t_post = -math.inf
        self._initialised = False
        self._t = -math.inf
        self._last_capture = -math.inf
        # History as a contiguous window [start, end) of two parallel arrays, compacted when full.
        cap = 4096
        self._ht = np.empty(cap)
        self._hT = np.empty((cap, 4, 4))
        self._h0 = 0
        self._h1 = 0

    # -- state -------------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        """Whether the filter has an estimate (from :meth:`reset` or a first accepted frame)."""
        return self._initialised

    @property
    def T_cam_tool(self) -> NDArray[np.float64]:
        """The current estimate of ``T_cam_tool``, shape (4, 4) (a new array)."""
        if self._h1 == self._h0:
            return np.eye(4) if self._T_pending is None else self._T_pending.copy()
        T = self._O @ self._hT[self._h1 - 1]
        if self.drift is not None and self._t_post > -math.inf:
            T = _moved(T, self._r * (self._t - self._t_post))
        return T

    @property
    def P(self) -> NDArray[np.float64]:
        """The pose's error covariance now, shape (6, 6) (m^2, rad^2; a new array)."""
        return self._P_now()[:6, :6].copy()

    @property
    def drift_rate(self) -> NDArray[np.float64]:
        """The offset's estimated rate ``[dp/dt (m/s, camera frame), dtheta/dt (rad/s, tool frame)]`` (zeros
        without ``drift``)."""
        return self._r.copy()

    def _P_now(self) -> NDArray[np.float64]:
        """The full error covariance (6x6, or 12x12 with the drift's rate) predicted to the latest time."""
        if self._t_post == -math.inf:
            return self._P_post.copy()
        dt = self._t - self._t_post
        if self.drift is None:
            return self._P_post + self._Q_rate * dt
        F = np.eye(12)
        F[:6, 6:] = dt * _EYE6
        D = self.drift
        Qd = np.block([[self._Q_rate * dt + D * dt**3 / 3.0, D * dt**2 / 2.0], [D * dt**2 / 2.0, D * dt]])
        return F @ self._P_post @ F.T + Qd

    def _full(self, P: NDArray[np.float64]) -> NDArray[np.float64]:
        """A pose covariance with the drift's rate block appended (its prior: half a second of random walk)."""
        if self.drift is None:
            return P
        out = np.zeros((12, 12))
        out[:6, :6] = P
        out[6:, 6:] = self.drift * 0.5
        return out

    @property
    def t(self) -> float:
        """Time of the latest prediction (s)."""
        return self._t

    def reset(self, T_cam_tool: ArrayLike, P: ArrayLike | None = None) -> None:
        """Start from an a-priori estimate (e.g. ``T_cam_base @ T_base_tool``), covariance ``P`` (R if None)."""
        T = np.asarray(T_cam_tool, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InvalidInputError("DualRateKalman.reset: T_cam_tool must be a finite 4x4 pose")
        self._P_post = self._full(self.R.copy() if P is None else _check_cov(P, "P"))
        self._r = np.zeros(6)
        if self._h1 > self._h0:
            self._O = T @ pose_inv(self._hT[self._h1 - 1])
            self._t_post = self._t
        else:
            self._T_pending = T.copy()
            self._t_post = -math.inf
        self._initialised = True

    # -- robot rate --------------------------------------------------------------------------------
    def predict(self, t: float, T_base_tool: NDArray[np.float64]) -> None:
        """Carry the estimate by the robot's motion to time ``t`` and record ``T_base_tool(t)``.

        Parameters
        ----------
        t : float
            Time of the robot state (s); not before the previous call's.
        T_base_tool : ndarray, shape (4, 4)
            Tool pose by the robot's own kinematics at ``t`` (``T_base_ee @ T_ee_tool``).
        """
        if t < self._t:
            raise InvalidInputError(f"DualRateKalman.predict: time went back from {self._t:.6f} to {t:.6f} s")
        if self._h1 > self._h0 and t == self._t:
            self._h1 -= 1  # same instant: replace the entry
        self._t = t
        self._push(t, T_base_tool)
        if self._T_pending is not None:  # reset() before the first robot pose
            self._O = self._T_pending @ pose_inv(T_base_tool)
            self._T_pending = None
            self._t_post = t

    def _push(self, t: float, T: NDArray[np.float64]) -> None:
        cap = len(self._ht)
        if self._h1 == cap:
            n = self._h1 - self._h0
            if n > cap // 2:  # history longer than half the buffer: grow it
                self._ht = np.concatenate([self._ht, np.empty(cap)])
                self._hT = np.concatenate([self._hT, np.empty((cap, 4, 4))])
            self._ht[:n] = self._ht[self._h0 : self._h1]
            self._hT[:n] = self._hT[self._h0 : self._h1]
            self._h0, self._h1 = 0, n
        self._ht[self._h1] = t
        self._hT[self._h1] = T
        self._h1 += 1
        # Drop entries older than the history, keeping one at or before t - history_s to interpolate from.
        t_min = t - self.history_s
        while self._h0 + 1 < self._h1 and self._ht[self._h0 + 1] <= t_min:
            self._h0 += 1

    def robot_pose_at(self, t: float) -> NDArray[np.float64] | None:
        """``T_base_tool`` at time ``t`` from the history (interpolated), or None outside it."""
        h0, h1 = self._h0, self._h1
        if h1 == h0 or t < self._ht[h0] or t > self._ht[h1 - 1]:
            return None
        i = h0 + int(np.searchsorted(self._ht[h0:h1], t, side="left"))
        if self._ht[i] == t or i == h0:
            return self._hT[i].copy()
        t0, t1 = self._ht[i - 1], self._ht[i]
        s = (t - t0) / (t1 - t0)
        A, B = self._hT[i - 1], self._hT[i]
        out = np.empty((4, 4))
        out[:3, :3] = A[:3, :3] @ rot_exp(s * rot_log(A[:3, :3].T @ B[:3, :3]))
        out[:3, 3] = A[:3, 3] + s * (B[:3, 3] - A[:3, 3])
        out[3] = (0.0, 0.0, 0.0, 1.0)
        return out

    # -- camera rate -------------------------------------------------------------------------------
    def update(self, t_capture: float, T_cam_tool: NDArray[np.float64], R: NDArray[np.float64] | None = None) -> bool:
        """Fuse a camera pose captured at ``t_capture`` (possibly delivered later).

        Parameters
        ----------
        t_capture : float
            Exposure time of the frame (s), at most the latest prediction's time.
        T_cam_tool : ndarray, shape (4, 4)
            The measured tool pose at ``t_capture``.
        R : ndarray, shape (6, 6), optional
            This measurement's noise in the filter's error coordinates (position in ``cam``, rotation
            about the tool frame); the filter's R if None.

        Returns
        -------
        bool
            Whether the frame was used (False: rejected and counted in :attr:`rejected`).
        """
        if not math.isfinite(float(T_cam_tool.sum())):
            raise InvalidInputError(f"DualRateKalman.update: measurement at t={t_capture:.6f} s has NaN entries")
        if t_capture <= self._last_capture:
            self.rejected["out_of_order"] += 1
            return False
        if t_capture > self._t:
            self.rejected["future"] += 1
            return False
        if self.compensate_latency:
            T_bt_L = self.robot_pose_at(t_capture) if t_capture >= self._t - self.history_s else None
            if T_bt_L is None:
                self.rejected["too_old"] += 1
                return False
            z = T_cam_tool @ (pose_inv(T_bt_L) @ self._hT[self._h1 - 1])
        else:
            z = T_cam_tool
        self._last_capture = t_capture
        self.n_updates += 1
        Rm = self.R if R is None else R
        T_bt_now = self._hT[self._h1 - 1]
        if not self._initialised:
            self._O = np.asarray(z, dtype=float) @ pose_inv(T_bt_now)
            self._P_post = self._full(np.array(Rm, dtype=float))
            self._t_post = self._t
            self._initialised = True
            return True
        if self.drift is not None:
            self._update_drifting(z, Rm, T_bt_now, self._t - t_capture if self.compensate_latency else 0.0)
            return True
        T = self._O @ T_bt_now
        y = np.empty(6)
        y[:3] = z[:3, 3] - T[:3, 3]
        y[3:] = rot_log(T[:3, :3].T @ z[:3, :3])
        P = self._P_post + self._Q_rate * (self._t - self._t_post)
        # K = P (P + R)^-1; P and P + R are symmetric, so K^T = (P + R)^-1 P.
        K = np.linalg.solve(P + Rm, P).T
        dx = K @ y
        T[:3, 3] += dx[:3]
        T[:3, :3] = T[:3, :3] @ rot_exp(dx[3:])
        self._O = T @ pose_inv(T_bt_now)
        P = (_EYE6 - K) @ P
        self._P_post = 0.5 * (P + P.T)
        self._t_post = self._t
        return True

    def _update_drifting(self, z, Rm, T_bt_now, tau: float) -> None:
        """The update with the offset's rate (module docstring): ``z`` against the estimate taken back by
        the rate over ``tau``, the time since the frame was exposed."""
        T = self.T_cam_tool
        back = _moved(T, -self._r * tau)
        y = np.empty(6)
        y[:3] = z[:3, 3] - back[:3, 3]
        y[3:] = rot_log(back[:3, :3].T @ z[:3, :3])
        P = self._P_now()
        H = np.hstack([_EYE6, -tau * _EYE6])
        PHt = P @ H.T
        K = np.linalg.solve(H @ PHt + Rm, PHt.T).T
        dx = K @ y
        T = _moved(T, dx[:6])
        self._r = self._r + dx[6:]
        self._O = T @ pose_inv(T_bt_now)
        P = (np.eye(12) - K @ H) @ P
        self._P_post = 0.5 * (P + P.T)
        self._t_post = self._t

    def update_tool_pose(self, pose: ToolPose, *, use_covariance: bool = False) -> bool:
        """:meth:`update` from a vision record; a lost pose is ignored (returns False, not counted).

        With ``use_covariance`` and a covariance in the record (tool-frame error, see
        :class:`~visuoteach.vision.records.ToolPose`), its translation block is rotated into the camera
        frame and used as this measurement's R.
        """
        if not pose.ok:
            return False
        T = pose.T_cam_tool
        R = None
        if use_covariance and pose.covariance is not None:
            J = np.zeros((6, 6))
            J[:3, :3] = T[:3, :3]
            J[3:, 3:] = np.eye(3)
            R = J @ pose.covariance @ J.T
        return self.update(pose.t, T, R)


def _moved(T: NDArray[np.float64], d: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T`` moved by an error-coordinate step ``d = [dp (camera frame), dtheta (about T's frame)]``."""
    out = np.array(T, dtype=float)
    out[:3, 3] += d[:3]
    out[:3, :3] = out[:3, :3] @ rot_exp(np.asarray(d[3:], dtype=float))
    return out
