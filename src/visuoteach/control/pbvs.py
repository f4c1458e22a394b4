"""Position-based visual servoing, look-and-move, as the paper runs it (Huang et al. 2017, Sec. IV-C).

The reference is a series of target poses in a task frame (e.g. the sewing slot: ``T_slot_tool*``; for a
grasped object, ``T_slot_needle*`` with :func:`target_tool_poses` and the grasp ``T_tool_needle``). Each
robot tick, with the filtered tool pose ``T_cam_tool`` and the task frame's pose ``T_cam_frame``, the
error is ``T_tool_tool* = inv(T_cam_tool) @ T_cam_frame @ T_frame_tool*`` in the tool frame; the tool's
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

from visuoteach.control._so3 import pose_inv, rot_exp, rot_log
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

__all__ = ["PBVS", "ServoLimits", "open_loop_estimate", "target_tool_poses"]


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


def _clamp_norm(v: NDArray[np.float64], limit: float) -> NDArray[np.float64]:
    n = math.sqrt(float(v @ v))
    return v * (limit / n) if n > limit else v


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
    twist : ndarray, shape (6,)
        The latest commanded tool velocity ``[v, omega]`` (m/s, rad/s; tool frame).
    """

    def __init__(self, T_ee_tool: ArrayLike, limits: ServoLimits | None = None):
        self.T_tool_ee = se3.inv(se3.as_pose(T_ee_tool, "T_ee_tool"))
        self.limits = limits or ServoLimits()
        self.error = np.zeros(6)
        self.twist = np.zeros(6)
        self._ref_prev: NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forget the velocity and the previous reference (start of a primitive, after a hold)."""
        self.twist = np.zeros(6)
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
        T_cam_frame: NDArray[np.float64],
        T_frame_tool_star: NDArray[np.float64],
        T_base_tool: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """One servo tick: the flange command that moves the tool toward the reference.

        Parameters
        ----------
        dt : float
            Tick period (s).
        T_cam_tool : ndarray, shape (4, 4)
            The (filtered) tool pose now.
        T_cam_frame : ndarray, shape (4, 4)
            The task frame the reference is expressed in (identity for the camera frame).
        T_frame_tool_star : ndarray, shape (4, 4)
            The reference tool pose now, in the task frame.
        T_base_tool : ndarray, shape (4, 4)
            The tool pose by the robot's own kinematics now.

        Returns
        -------
        ndarray, shape (4, 4)
            ``T_base_ee`` set-point for the driver's ``command_flange``.
        """
        lim = self.limits
        E = pose_inv(T_cam_tool) @ (T_cam_frame @ T_frame_tool_star)
        R_E = E[:3, :3]
        e = np.empty(6)
        e[:3] = E[:3, 3]
        e[3:] = rot_log(R_E)
        self.error = e
        v = lim.gain * e
        if self._ref_prev is not None:
            D = pose_inv(self._ref_prev) @ T_frame_tool_star
            v[:3] += R_E @ (D[:3, 3] / dt)
            v[3:] += R_E @ (rot_log(D[:3, :3]) / dt)
        self._ref_prev = T_frame_tool_star
        lin = _clamp_norm(v[:3], lim.max_speed_m_s)
        ang = _clamp_norm(v[3:], lim.max_angular_speed_rad_s)
        lin = self.twist[:3] + _clamp_norm(lin - self.twist[:3], lim.max_accel_m_s2 * dt)
        ang = self.twist[3:] + _clamp_norm(ang - self.twist[3:], lim.max_angular_accel_rad_s2 * dt)
        self.twist = np.concatenate([lin, ang])
        step = np.empty((4, 4))
        step[:3, :3] = rot_exp(ang * dt)
        step[:3, 3] = lin * dt
        step[3] = (0.0, 0.0, 0.0, 1.0)
        return T_base_tool @ step @ self.T_tool_ee

    def hold(self, T_base_tool: NDArray[np.float64]) -> NDArray[np.float64]:
        """The flange command that keeps the tool where the robot's kinematics say it is (velocity reset)."""
        self.reset()
        return T_base_tool @ self.T_tool_ee
