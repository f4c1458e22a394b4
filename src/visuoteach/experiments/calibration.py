"""The set-up's calibration steps, what a cell measures of its cameras and tools before a task: the stereo
rig from board pairs written as files (:func:`calibrate_rig`), the cameras' stamp delay
(:func:`estimate_stamps`), the tools' marker layouts (:func:`calibrate_tools`), in the set-up's order
(:func:`calibrate`), and what they measured, for a second session of the same cameras and tools
(:class:`CellCalibration`). :mod:`visuoteach.experiments.session` re-exports them."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2

from visuoteach.errors import InvalidInputError
from visuoteach.experiments.session import CellSetup, ProgressFn, Session, VisionSource, wait_until_still
from visuoteach.vision.boards import ChessboardSpec
from visuoteach.vision.calibration import calibrate_stereo
from visuoteach.vision.camera import StereoRig
from visuoteach.vision.tools import ToolBody

__all__ = ["CellCalibration", "calibrate", "calibrate_rig", "calibrate_tools", "estimate_stamps"]


@dataclass(frozen=True)
class CellCalibration:
    """What a cell's calibration measured of its cameras and tools, not of its robots: the rig, the cameras'
    stamp delay, and the layouts of the tools that were calibrated. A second session of the same cameras
    and tools (a worker process's, or the demonstration cell's) starts from it (:meth:`apply`) instead of
    calibrating again; the robots' registrations travel on their own.

    Attributes
    ----------
    rig : StereoRig
    stamps : StampCorrection or None
    tools : dict of str to ToolBody
        The calibrated tools (the others are the tool file's).
    tool_reports : dict of str to dict
        Their calibrations' summaries (:attr:`Session.tool_calibrations`).
    """

    rig: StereoRig
    stamps: Any = None
    tools: dict[str, ToolBody] = field(default_factory=dict)
    tool_reports: dict[str, dict] = field(default_factory=dict)

    def apply(self, session: Session) -> Session:
        """Give ``session`` this rig, stamp correction (wrapping its camera) and tools; returns it."""
        from visuoteach.vision.stamps import CorrectedFrames

        if unknown := sorted(set(self.tools) - set(session.tools)):
            raise InvalidInputError(f"calibration: the session has no tool {', '.join(unknown)}")
        session.rig = self.rig
        if self.stamps is not None and session.stamp_correction is None:
            session.camera = CorrectedFrames(session.camera, self.stamps)
            session.stamp_correction = self.stamps
        return self.apply_tools(session)

    def apply_tools(self, session: Session) -> Session:
        """Give ``session`` only the calibrated tools (a cell that calibrates its own rig); returns it."""
        unknown = sorted(set(self.tools) - set(session.tools))
        if unknown:
            raise InvalidInputError(f"calibration: the session has no tool {', '.join(unknown)}")
        session.tools.update(self.tools)
        session.tool_calibrations.update(self.tool_reports)
        return session


def calibrate(
    session: Session,
    setup: CellSetup,
    work_dir: str | Path,
    progress: ProgressFn | None = None,
    say: Callable[[str], None] | None = None,
) -> StereoRig:
    """The set-up's calibration step: :func:`calibrate_rig` from ``setup.board_views`` board pairs
    written to ``work_dir/calibration``, seeded by the set-up; then, when the cameras' stamps are not
    exposure times (the world's ``timing``), their delay estimated (:func:`estimate_stamps`); then the
    layouts of the tools (``setup.tool_calibration_views`` pairs each, :func:`calibrate_tools`), written to
    ``work_dir/tools.yaml``. ``progress(done, total)`` counts the board pairs; ``say(text)`` gets a line
    as the delay is estimated and as each tool is calibrated."""
    rig = calibrate_rig(
        session, Path(work_dir) / "calibration", n_views=setup.board_views, seed=setup.seed, progress=progress
    )
    if setup.world.timing and session.roles.holders and session.robots:
        if say is not None:
            say("estimating the cameras' stamp delay (an arm turns its tool)")
        estimate_stamps(session)
    if setup.tool_calibration_views:
        calibrate_tools(session, setup.tool_calibration_views, Path(work_dir) / "tools.yaml", seed=setup.seed, say=say)
    return rig


def calibrate_tools(
    session: Session,
    n_views: int,
    tools_file: str | Path | None = None,
    *,
    tools: Sequence[str] | None = None,
    seed: int = 0,
    say: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """Measure the marker layouts of ``tools`` (default: every tool of the session not calibrated yet) from
    ``n_views`` stereo pairs each of the tool turned by hand (the harness's ``tool_views``), through the
    calibrated rig (:func:`~visuoteach.vision.toolcal.calibrate_tool`): ``session.tools`` then holds the
    calibrated bodies, ``session.tool_calibrations`` their summaries, and ``tools_file`` (if given) the
    tool file with them, as ``visuoteach calibrate-tool`` writes it; ``say(text)`` gets a line per tool.
    Returns the summaries of this call.

    Raises
    ------
    InvalidInputError
        If the rig is not calibrated, or the cell cannot show its tools (a real cell: calibrate each tool
        with ``visuoteach calibrate-tool`` and give the cell its tool file).
    """
    from visuoteach.vision.toolcal import ToolCalConfig, calibrate_tool, write_tool_file
    from visuoteach.vision.tools import default_tools_path

    if session.rig is None:
        raise InvalidInputError("tool calibration: the rig has not been calibrated")
    if not hasattr(session.harness, "tool_views"):
        raise InvalidInputError(
            "tool calibration: this cell cannot show its tools by hand; run visuoteach calibrate-tool per tool"
        )
    names = list(tools) if tools is not None else [t for t in session.tools if t not in session.tool_calibrations]
    config = ToolCalConfig(blur_sigma_px=getattr(session.camera, "blur_sigma_px", ToolCalConfig.blur_sigma_px))
    done: dict[str, dict] = {}
    for k, name in enumerate(names):
        if say is not None:
            say(f"tool {k + 1}/{len(names)}: calibrating {name} from {n_views} pairs of it turned by hand")
        frames = session.harness.tool_views(name, n_views, seed=seed)
        cal = calibrate_tool(frames, session.rig, session.tools[name], config)
        session.tools[name] = cal.tool
        done[name] = {"views": n_views, **cal.summary()}
    session.tool_calibrations.update(done)
    if tools_file is not None and done:
        source = getattr(getattr(session.harness, "cell", None), "spec", None)
        source = getattr(source, "tools_path", None) or default_tools_path()
        out = Path(tools_file)
        out.parent.mkdir(parents=True, exist_ok=True)
        for k, name in enumerate(done):
            write_tool_file(source if k == 0 else out, session.tools[name], out)
    return done


def estimate_stamps(session: Session, arm: str | None = None):
    """Estimate how late the cameras stamp their frames, from the first holder (or ``arm``) turning its
    tool about its last joint (:func:`~visuoteach.control.latency.run_latency_experiment`), and correct
    every frame the session's vision reads from now on (:class:`~visuoteach.vision.stamps.CorrectedFrames`).
    Returns the :class:`~visuoteach.control.latency.LatencyRun`; ``session.stamp_correction`` keeps it."""
    from visuoteach.control.latency import run_latency_experiment
    from visuoteach.vision.stamps import CorrectedFrames, StampCorrection

    arm = arm or next(iter(session.roles.holders))
    tool = session.roles.tool_of(arm)
    source = VisionSource(session.camera, session.rig, [session.tools[tool]])
    try:
        run = run_latency_experiment(session.robots[arm], session.clock, source, tool)
    finally:
        source.close()
    wait_until_still(session, [arm])
    session.stamp_correction = StampCorrection(float(run.estimate.stamp_delay_s))
    session.camera = CorrectedFrames(session.camera, session.stamp_correction)
    return run


def calibrate_rig(
    session: Session, out_dir: str | Path, *, n_views: int = 12, seed: int = 0, progress: ProgressFn | None = None
) -> StereoRig:
    """Calibrate the stereo rig from rendered board images, through the files a user would have.

    The cell shows its chessboard at ``n_views`` poses; each pair is written to ``out_dir/left`` and
    ``out_dir/right`` as PNG and the rig is calibrated from those files by
    :func:`visuoteach.vision.calibration.calibrate_stereo`. The result is stored in ``session.rig``.
    """
    out = Path(out_dir)
    (out / "left").mkdir(parents=True, exist_ok=True)
    (out / "right").mkdir(parents=True, exist_ok=True)
    if not hasattr(session.harness, "calibration_views"):
        raise InvalidInputError("calibrate: this cell cannot show a board itself; calibrate from image files")
    views = session.harness.calibration_views(n_views, seed=seed)
    lefts, rights = [], []
    for i, (left, right) in enumerate(zip(views.left, views.right, strict=True)):
        lp, rp = out / "left" / f"{i:03d}.png", out / "right" / f"{i:03d}.png"
        cv2.imwrite(str(lp), left)
        cv2.imwrite(str(rp), right)
        lefts.append(lp)
        rights.append(rp)
    cols, rows = views.board.inner_corners
    board = ChessboardSpec(cols, rows, views.board.square_m)
    session.rig = calibrate_stereo(lefts, rights, board, progress=progress)
    return session.rig
