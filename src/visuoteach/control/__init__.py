"""Reproduction: the robot driver protocol, the dual-rate Kalman filter (and, as they land, registration,
servoing and the executor)."""

from visuoteach.control.driver import Clock, JointLimitError, RobotDriver, RobotState, UnreachableError
from visuoteach.control.kalman import PAPER_Q, PAPER_R, DualRateKalman, noise_from_mm_rad
from visuoteach.control.registration import (
    NoiseEstimate,
    PoseSource,
    RegistrationFileError,
    RobotRegistration,
    estimate_measurement_noise,
    load_registration,
    register_robot,
    registration_poses,
    run_noise_experiment,
    save_registration,
)

__all__ = [
    "PAPER_Q",
    "PAPER_R",
    "Clock",
    "DualRateKalman",
    "JointLimitError",
    "NoiseEstimate",
    "PoseSource",
    "RegistrationFileError",
    "RobotDriver",
    "RobotRegistration",
    "RobotState",
    "UnreachableError",
    "estimate_measurement_noise",
    "load_registration",
    "noise_from_mm_rad",
    "register_robot",
    "registration_poses",
    "run_noise_experiment",
    "save_registration",
]
