"""Learning: DTW alignment, GMM with cross-validated K, GMR, the speed schedule, the task model."""

from visuoteach.learn.align import Alignment, align, choose_reference, warp_to
from visuoteach.learn.evaluate import HeldOutError, held_out_error, leave_one_out
from visuoteach.learn.features import ReferenceChart, TangentChart
from visuoteach.learn.gmm import GMM, GMMFit, fit_gmm
from visuoteach.learn.gmr import GMR
from visuoteach.learn.schedule import SpeedSchedule, SpeedThresholds, sampling_ratio, speed_schedule, spread
from visuoteach.learn.task import PrimitiveModel, StreamModel, TaskModel, TimedReference, fit_task

__all__ = [
    "GMM",
    "GMR",
    "Alignment",
    "GMMFit",
    "HeldOutError",
    "PrimitiveModel",
    "ReferenceChart",
    "SpeedSchedule",
    "SpeedThresholds",
    "StreamModel",
    "TangentChart",
    "TaskModel",
    "TimedReference",
    "align",
    "choose_reference",
    "fit_gmm",
    "fit_task",
    "held_out_error",
    "leave_one_out",
    "sampling_ratio",
    "speed_schedule",
    "spread",
    "warp_to",
]
