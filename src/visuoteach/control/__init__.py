"""Reproduction: the robot driver protocol (and, as it lands, registration, filtering, servoing)."""

from visuoteach.control.driver import Clock, JointLimitError, RobotDriver, RobotState, UnreachableError

__all__ = ["Clock", "JointLimitError", "RobotDriver", "RobotState", "UnreachableError"]
