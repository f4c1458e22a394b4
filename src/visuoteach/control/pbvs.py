"""Position-based visual servoing, look-and-move, as the paper runs it (Huang et al. 2017, Sec. IV-C).

The reference is a series of target poses in a task frame (e.g. the sewing slot: ``T_slot_tool*``; for a
grasped object, ``T_slot_needle*`` with :func:`target_tool_poses` and the grasp ``T_tool_needle``), so one
learned motion serves every slot. Each robot tick, with the filtered tool pose ``T_cam_tool`` and the
target ``T_cam_tool* = T_cam_frame @ T_frame_tool*`` (the task frame's pose from vision and the design
file), the error is ``T_tool_tool* = inv(T_cam_tool) @ T_cam_tool*`` in the tool frame; the tool's
velocity (tool frame) is the classic decoupled PBVS law (Chaumette and Hutchinson 2006)

    v = gain * t_err + R_err v_ref,    omega = gain * theta_u_err + R_err omega_ref,

where ``(v_ref, omega_ref)`` is the reference's own velocity (feed-forward, so the tool follows the
reference between camera frames instead of lagging it by ``1 / gain``), limited in speed and in
acceleration, and integrated over one tick into a tool motion ``Step``. The tool frame is the same
physical frame for the camera and for the robot, so the flange command is the robot's own tool pose
moved by that step, ``T_base_ee_cmd = T_base_tool @ Step @ inv(T_ee_tool)``: the registration's
rotation error does not tilt the correction. The registration enters through the estimate: with
servoing, the filter's (initialised from ``T_cam_base @ T_base_tool`` and corrected by vision); without
(the paper's open-loop baseline, :func:`open_loop_estimate`), ``T_cam_base @ T_base_tool`` itself.

Written by hand: it is the paper's control law (three lines, as in the Machine Vision Toolbox's PBVS),
and it must run in a few microseconds per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visuoteach.control._so3 import pose_inv, rot_exp_rows, rot_log_rows
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

__all__ = ["PBVS", "ServoLimits", "open_loop_estimate", "reference_twists", "target_tool_poses"]


@dataclass(frozen=True)
class ServoLimits:
    """Gain and limits of :class:`PBVS`.

    Attributes
    ----------
    gain : float
        Proportional gain on the pose error (1/s): the error decays as ``exp(-gain t)`` within the limits.
    max_speed_m_s, max_angular_speed_rad_s : float
        Limits on the tool's commanded linear and angular speed.
    max_accel_m_s2, max_angular_accel_rad_s2 : float
        Limits on the change of the commanded velocity.
    """

    gain: float = 8.0
    max_speed_m_s: float = 0.1
    max_angular_speed_rad_s: float = 1.0
    max_accel_m_s2: float = 2.0
    max_angular_accel_rad_s2: float = 20.0

    def __post_init__(self) -> None:
        for name in ("gain", "max_speed_m_s", "max_angular_speed_rad_s", "max_accel_m_s2", "max_angular_accel_rad_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"ServoLimits.{name} must be a positive number, got {v!r}")


def target_tool_poses(T_frame_obj: ArrayLike, T_tool_obj: ArrayLike) -> NDArray[np.float64]:
    """Target tool poses from target object poses and the grasp: ``T_frame_tool* = T_frame_obj* @ inv(T_tool_obj)``.

    Parameters
    ----------
    T_frame_obj : ndarray, shape (..., 4, 4)
        Target poses of the grasped object (e.g. the needle) in the task frame.
    T_tool_obj : ndarray, shape (4, 4)
        The grasp: the object's pose in the tool frame (re-detected at the start of each cycle).

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    return se3.as_pose(T_frame_obj, "T_frame_obj") @ se3.inv(se3.as_pose(T_tool_obj, "T_tool_obj"))


def open_loop_estimate(T_cam_base: NDArray[np.float64], T_base_tool: NDArray[np.float64]) -> NDArray[np.float64]:
    """The tool pose the robot's kinematics and the registration predict, ``T_cam_base @ T_base_tool``."""
    return T_cam_base @ T_base_tool


def _limit(
    x: float, y: float, z: float, max_norm: float, px: float, py: float, pz: float, max_change: float
) -> tuple[float, float, float]:
    """Clamp the vector's norm to ``max_norm``, then its change from ``(px, py, pz)`` to ``max_change``."""
    n = math.sqrt(x * x + y * y + z * z)
    if n > max_norm:
        k = max_norm / n
        x, y, z = x * k, y * k, z * k
    dx, dy, dz = x - px, y - py, z - pz
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    if n > max_change:
        k = max_change / n
        x, y, z = px + dx * k, py + dy * k, pz + dz * k
    return x, y, z


def reference_twists(T_cam_target: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
    """Velocity of a reference sampled every ``dt``, in its own frame: ``log`` of successive steps / dt.

    Parameters
    ----------
    T_cam_target : ndarray, shape (n, 4, 4)
    dt : float

    Returns
    -------
    ndarray, shape (n, 6)
        ``[v, omega]`` (m/s, rad/s); row k is the motion from sample k - 1 to k (row 0: zero).
    """
    out = np.zeros((len(T_cam_target), 6))
    if len(T_cam_target) > 1:
        D = se3.inv(T_cam_target[:-1]) @ T_cam_target[1:]
        out[1:, :3] = D[:, :3, 3] / dt
        out[1:, 3:] = se3.to_vec(D)[:, 3:] / dt
    return out


class PBVS:
    """Look-and-move PBVS of one tool (see the module docstring).

    Parameters
    ----------
    T_ee_tool : ndarray, shape (4, 4)
        The tool's mounting on the flange (the driver's ``T_ee_tool``).
    limits : ServoLimits

    Attributes
    ----------
    error : ndarray, shape (6,)
        The latest error ``[t, theta_u]`` of ``T_tool_tool*`` (m, rad; tool frame).
    """

    def __init__(self, T_ee_tool: ArrayLike, limits: ServoLimits | None = None):
        self.T_tool_ee = se3.inv(se3.as_pose(T_ee_tool, "T_ee_tool"))
        self.limits = limits or ServoLimits()
        self.error = np.zeros(6)
        self._twist = (0.0,) * 6
        self._ref_prev: NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forget the velocity and the previous reference (start of a primitive, after a hold)."""
        self._twist = (0.0,) * 6
        self._ref_prev = None

    @property
    def error_m(self) -> float:
        """Translation part of the latest error (m)."""
        return math.sqrt(float(self.error[:3] @ self.error[:3]))

    @property
    def error_rad(self) -> float:
        """Rotation angle of the latest error (rad)."""
        return math.sqrt(float(self.error[3:] @ self.error[3:]))

    def step(
        self,
        dt: float,
        T_cam_tool: NDArray[np.float64],
        T_cam_target: NDArray[np.float64],
        T_base_tool: NDArray[np.float64],
        twist_ref: NDArray[np.float64] | None = None,
        limits: ServoLimits | None = None,
    ) -> NDArray[np.float64]:
        """One servo tick: the flange command that moves the tool toward the reference.

        Parameters
        ----------
        dt : float
            Tick period (s).
        T_cam_tool : ndarray, shape (4, 4)
            The (filtered) tool pose now.
        T_cam_target : ndarray, shape (4, 4)
            The reference tool pose now, ``T_cam_frame @ T_frame_tool*`` (see :meth:`target_in_cam`).
        T_base_tool : ndarray, shape (4, 4)
            The tool pose by the robot's own kinematics now.
        twist_ref : ndarray, shape (6,), optional
            The reference's velocity ``[v, omega]`` in its own (target) frame (m/s, rad/s), e.g. from
            :func:`reference_twists`; by default taken from the previous call's target.
        limits : ServoLimits, optional
            This tick's limits in place of :attr:`limits` (an approach's lower speeds).

        Returns
        -------
        ndarray, shape (4, 4)
            ``T_base_ee`` set-point for the driver's ``command_flange``.
        """
        # Scalar float arithmetic: a dozen numpy calls on 3-vectors cost more than the whole law.
        lim = self.limits if limits is None else limits
        g = lim.gain
        E = (pose_inv(T_cam_tool) @ T_cam_target).tolist()
        ex, ey, ez = E[0][3], E[1][3], E[2][3]
        wx, wy, wz = rot_log_rows(E)
        self.error = np.array([ex, ey, ez, wx, wy, wz])
        vx, vy, vz, ox, oy, oz = g * ex, g * ey, g * ez, g * wx, g * wy, g * wz
        if twist_ref is None and self._ref_prev is not None:
            D = (pose_inv(self._ref_prev) @ T_cam_target).tolist()
            rx, ry, rz = rot_log_rows(D)
            f = [D[0][3] / dt, D[1][3] / dt, D[2][3] / dt, rx / dt, ry / dt, rz / dt]
        elif twist_ref is not None:
            f = [float(twist_ref[i]) for i in range(6)]
        else:
            f = None
        self._ref_prev = T_cam_target
        if f is not None:  # the reference's velocity, rotated from the target frame into the tool frame
            r0, r1, r2 = E[0], E[1], E[2]
            vx += r0[0] * f[0] + r0[1] * f[1] + r0[2] * f[2]
            vy += r1[0] * f[0] + r1[1] * f[1] + r1[2] * f[2]
            vz += r2[0] * f[0] + r2[1] * f[1] + r2[2] * f[2]
            ox += r0[0] * f[3] + r0[1] * f[4] + r0[2] * f[5]
            oy += r1[0] * f[3] + r1[1] * f[4] + r1[2] * f[5]
            oz += r2[0] * f[3] + r2[1] * f[4] + r2[2] * f[5]
        p = self._twist
        vx, vy, vz = _limit(vx, vy, vz, lim.max_speed_m_s, p[0], p[1], p[2], lim.max_accel_m_s2 * dt)
        ox, oy, oz = _limit(
            ox, oy, oz, lim.max_angular_speed_rad_s, p[3], p[4], p[5], lim.max_angular_accel_rad_s2 * dt
        )
        self._twist = (vx, vy, vz, ox, oy, oz)
        return self._moved(T_base_tool, dt)

    @property
    def twist(self) -> NDArray[np.float64]:
        """The latest commanded tool velocity ``[v, omega]`` (m/s, rad/s; tool frame)."""
        return np.array(self._twist)

    @staticmethod
    def target_in_cam(T_cam_frame: NDArray[np.float64], T_frame_tool_star: NDArray[np.float64]) -> NDArray[np.float64]:
        """``T_cam_tool* = T_cam_frame @ T_frame_tool*``: a reference relative to a task frame (e.g. the slot)."""
        return T_cam_frame @ T_frame_tool_star

    def hold(self, T_base_tool: NDArray[np.float64]) -> NDArray[np.float64]:
        """The flange command that keeps the tool where the robot's kinematics say it is (velocity reset)."""
        self.reset()
        return T_base_tool @ self.T_tool_ee

    def brake(self, dt: float, T_base_tool: NDArray[np.float64]) -> NDArray[np.float64]:
        """One tick of a stop within the limits: the flange command that moves the tool on from
        ``T_base_tool`` (the last command's tool pose) at the latest commanded velocity, reduced towards
        zero by at most the acceleration limits; once stopped, ``T_base_tool`` itself.

        A stop by :meth:`hold` puts the set-point back at the measured pose at once: on a servo that trails
        its set-points (a real arm's), that is a jump of the trail, which the joints can follow only past
        their acceleration limits and then overshoot. Braking keeps the set-points a trajectory the arm
        can follow; the robot comes to rest a braking distance on (``v^2 / 2a``: 2.5 mm at 0.1 m/s and
        2 m/s^2)."""
        lim = self.limits
        p = self._twist
        vx, vy, vz = _limit(0.0, 0.0, 0.0, lim.max_speed_m_s, p[0], p[1], p[2], lim.max_accel_m_s2 * dt)
        w_max, dw = lim.max_angular_speed_rad_s, lim.max_angular_accel_rad_s2 * dt
        ox, oy, oz = _limit(0.0, 0.0, 0.0, w_max, p[3], p[4], p[5], dw)
        self._twist = (vx, vy, vz, ox, oy, oz)
        self._ref_prev = None
        return self._moved(T_base_tool, dt)

    def slowed(self, share: float, dt: float, T_base_tool: NDArray[np.float64]) -> NDArray[np.float64]:
        """This tick's command again with the commanded twist scaled by ``share`` (0-1): the flange command
        that moves the tool on from ``T_base_tool`` (the pose the last :meth:`step` moved on from) at that
        slower twist, which the next step's acceleration limits then start from."""
        self._twist = tuple(share * v for v in self._twist)
        return self._moved(T_base_tool, dt)

    def _moved(self, T_base_tool: NDArray[np.float64], dt: float) -> NDArray[np.float64]:
        """The flange command that moves the tool on from ``T_base_tool`` at the commanded twist for ``dt``."""
        vx, vy, vz, ox, oy, oz = self._twist
        step = rot_exp_rows(ox * dt, oy * dt, oz * dt)
        step[0].append(vx * dt)
        step[1].append(vy * dt)
        step[2].append(vz * dt)
        step.append([0.0, 0.0, 0.0, 1.0])
        return T_base_tool @ (np.array(step) @ self.T_tool_ee)
