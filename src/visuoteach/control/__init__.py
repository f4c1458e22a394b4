"""Reproduction: the robot driver protocol, registration of robots to the camera, the dual-rate Kalman
filter, PBVS look-and-move and the multi-robot executor."""

from visuoteach.control.driver import Clock, JointLimitError, RobotDriver, RobotState, UnreachableError
from visuoteach.control.executor import (
    ABORT_REASONS,
    ExecutionResult,
    Executor,
    Measurements,
    PrimitiveOutcome,
    SafetyConfig,
    Trace,
    reproduce,
)
from visuoteach.control.kalman import PAPER_Q, PAPER_R, DualRateKalman, noise_from_mm_rad
from visuoteach.control.noise import (
    FilterNoise,
    NoiseEstimate,
    estimate_filter_noise,
    estimate_measurement_noise,
    run_noise_experiment,
)
from visuoteach.control.pbvs import PBVS, ServoLimits, open_loop_estimate, reference_twists, target_tool_poses
from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack, time_warp
from visuoteach.control.registration import (
    PoseSource,
    RegistrationFileError,
    RobotRegistration,
    load_registration,
    register_robot,
    registration_poses,
    save_registration,
)

__all__ = [
    "ABORT_REASONS",
    "PAPER_Q",
    "PAPER_R",
    "PBVS",
    "Clock",
    "DualRateKalman",
    "ExecutionResult",
    "Executor",
    "FilterNoise",
    "JointLimitError",
    "Measurements",
    "NoiseEstimate",
    "PoseSource",
    "PrimitiveOutcome",
    "PrimitiveReference",
    "RegistrationFileError",
    "RobotDriver",
    "RobotRegistration",
    "RobotState",
    "SafetyConfig",
    "ServoLimits",
    "TaskReference",
    "ToolTrack",
    "Trace",
    "UnreachableError",
    "estimate_filter_noise",
    "estimate_measurement_noise",
    "load_registration",
    "noise_from_mm_rad",
    "open_loop_estimate",
    "reference_twists",
    "register_robot",
    "registration_poses",
    "reproduce",
    "run_noise_experiment",
    "save_registration",
    "target_tool_poses",
    "time_warp",
]
