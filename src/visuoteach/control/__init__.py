"""Reproduction: the robot driver protocol, the dual-rate Kalman filter (and, as they land, registration,
servoing and the executor)."""

from visuoteach.control.driver import Clock, JointLimitError, RobotDriver, RobotState, UnreachableError
from visuoteach.control.kalman import PAPER_Q, PAPER_R, DualRateKalman, noise_from_mm_rad

__all__ = [
    "PAPER_Q",
    "PAPER_R",
    "Clock",
    "DualRateKalman",
    "JointLimitError",
    "RobotDriver",
    "RobotState",
    "UnreachableError",
    "noise_from_mm_rad",
]
