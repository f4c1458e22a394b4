"""The paper's experiments in the simulated cell, and their reports: summaries, HTML reports, 3-D replays.

Task 1 (trajectory reproduction) is :mod:`~visuoteach.experiments.trajectory`, run by the main job
:mod:`~visuoteach.experiments.demo`; Task 2 (bimanual sewing) is :mod:`~visuoteach.experiments.sewing`.
"""

from visuoteach.experiments.replay import Trajectory, write_replay
from visuoteach.experiments.report import Result, Summary, write_report
from visuoteach.experiments.sewing import (
    ExperimentConfig,
    SewingConfig,
    SewingResult,
    StitchOutcome,
    run_experiment,
    run_stitches,
)

__all__ = [
    "ExperimentConfig",
    "Result",
    "SewingConfig",
    "SewingResult",
    "StitchOutcome",
    "Summary",
    "Trajectory",
    "run_experiment",
    "run_stitches",
    "write_replay",
    "write_report",
]
