"""The paper's experiments and their reports: summaries, HTML reports, 3-D replays."""

from visuoteach.experiments.replay import Trajectory, write_replay
from visuoteach.experiments.report import Result, Summary, write_report

__all__ = ["Result", "Summary", "Trajectory", "write_replay", "write_report"]
