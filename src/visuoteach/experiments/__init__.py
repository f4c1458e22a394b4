"""The paper's experiments and their reports: summaries, HTML reports, 3-D replays."""

from visuoteach.experiments.replay import Trajectory, write_replay
from visuoteach.experiments.report import Result, Summary, write_report

__all__ = ["Result", "Summary", "Trajectory", "write_replay", "write_report"]
from visuoteach.experiments.sewing import (
    ExperimentConfig,
    SewingConfig,
    SewingResult,
    StitchOutcome,
    run_experiment,
    run_stitches,
)

__all__ += ["ExperimentConfig", "SewingConfig", "SewingResult", "StitchOutcome", "run_experiment", "run_stitches"]
