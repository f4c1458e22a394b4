"""SE(3) poses as 4x4 arrays (:mod:`~visuoteach.geometry.se3`) and absolute orientation
(:mod:`~visuoteach.geometry.registration`)."""

from visuoteach.geometry import se3
from visuoteach.geometry.registration import PoseRegistration, Registration, register_points, register_poses

__all__ = ["PoseRegistration", "Registration", "register_points", "register_poses", "se3"]
