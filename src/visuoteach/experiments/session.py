"""A session in the simulated cell, set up as a user sets up real hardware.

:func:`open_session` builds the cell, its cameras, robots and clock; :func:`calibrate_rig` shows the
calibration board to the cameras, saves the image pairs as files and calibrates the rig from them with
the real calibration code; :class:`VisionSource` runs the real tracker on the frames the cameras deliver;
:func:`register_robots` registers every arm to the camera through that vision, with the real
registration code. Nothing of the simulator's ground truth reaches these steps: it is used afterwards,
only to measure them (:func:`rig_error`, :func:`registration_error`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from visuoteach.control.registration import RobotRegistration, register_robot
from visuoteach.demo.recording import Recorder
from visuoteach.geometry import se3
from visuoteach.sim import CameraConfig, Cell, CellSpec, SimCamera, SimClock, SimRobot, build_cell
from visuoteach.vision.boards import ChessboardSpec
from visuoteach.vision.calibration import calibrate_stereo
from visuoteach.vision.camera import StereoRig
from visuoteach.vision.records import ToolPose
from visuoteach.vision.tools import ToolBody, load_tools
from visuoteach.vision.tracker import Tracker, TrackerConfig

__all__ = [
    "Session",
    "VisionSource",
    "calibrate_rig",
    "open_session",
    "register_robots",
    "registration_error",
    "rig_error",
    "wait_until_still",
]

ProgressFn = Callable[[int, int], None]


@dataclass
class Session:
    """The simulated cell and what has been set up on it so far.

    Attributes
    ----------
    cell : Cell
    camera : SimCamera
    robots : dict of str to SimRobot
        By arm name.
    clock : SimClock
    tools : dict of str to ToolBody
    rig : StereoRig or None
        The calibrated rig (None until :func:`calibrate_rig`).
    registrations : dict of str to RobotRegistration
        By arm name (empty until :func:`register_robots`).
    """

    cell: Cell
    camera: SimCamera
    robots: dict[str, SimRobot]
    clock: SimClock
    tools: dict[str, ToolBody]
    rig: StereoRig | None = None
    registrations: dict[str, RobotRegistration] = field(default_factory=dict)

    def T_cam_base(self, arm: str) -> NDArray[np.float64]:
        """The registered pose of an arm's base in the camera frame."""
        return self.registrations[arm].T_cam_base

    def close(self) -> None:
        """Free the renderers."""
        self.camera.close()


def open_session(spec: CellSpec, camera_config: CameraConfig | None = None) -> Session:
    """Build the cell of ``spec`` with a streaming stereo camera, a driver per arm and the cell's clock."""
    cell = build_cell(spec)
    camera = SimCamera(cell, camera_config)
    robots = {name: SimRobot(cell, name) for name in cell.arms}
    return Session(cell, camera, robots, SimClock(cell), load_tools(spec.tools_path))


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
    views = session.camera.calibration_views(n_views, seed=seed)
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


class VisionSource:
    """The tool poses of the frames the cameras have delivered by now (a control loop's pose source).

    Each :meth:`poll` runs the tracker on every stereo pair delivered since the previous call (never
    waiting for one) and returns their poses in delivery order. The latest pose of each tool is kept in
    :attr:`latest`.

    Parameters
    ----------
    camera : SimCamera
    rig : StereoRig
        The calibrated rig.
    tools : sequence of ToolBody
    config : TrackerConfig, optional
        By default the tracker's defaults with the camera's blur (``camera.blur_sigma_px``).
    recorder : Recorder, optional
        Every pose is also written to this recording (:mod:`visuoteach.demo.recording`).
    """

    def __init__(
        self,
        camera: SimCamera,
        rig: StereoRig,
        tools: Sequence[ToolBody],
        config: TrackerConfig | None = None,
        recorder: Recorder | None = None,
    ):
        self.camera = camera
        if config is None:  # templates blurred like the camera's images
            blur = getattr(camera, "blur_sigma_px", None)
            config = TrackerConfig() if blur is None else TrackerConfig(blur_sigma_px=blur)
        self.tracker = Tracker(rig, list(tools), config)
        self.recorder = recorder
        self.latest: dict[str, ToolPose] = {}
        self.n_frames = 0

    def poll(self) -> list[ToolPose]:
        """Poses from the frames delivered since the last call (possibly none)."""
        out: list[ToolPose] = []
        while (frame := self.camera.poll()) is not None:
            self.n_frames += 1
            for pose in self.tracker.step(frame):
                out.append(pose)
                self.latest[pose.tool] = pose
                if self.recorder is not None:
                    self.recorder.write_pose(pose)
        return out

    def close(self) -> None:
        """Stop the tracker's worker threads."""
        self.tracker.close()


def register_robots(
    session: Session,
    source: VisionSource,
    arms: Sequence[str] | None = None,
    *,
    n_poses: int = 16,
    settle_s: float = 1.0,
    seed: int = 0,
    progress: ProgressFn | None = None,
) -> dict[str, RobotRegistration]:
    """Register each arm to the camera by moving its tool through well-spread poses seen by vision.

    ``settle_s`` is the wait after each move before vision is read: the arm's joint servo needs about a
    second to come to rest after a move of a few centimetres (shorter waits fail the jitter check).
    """
    names = list(arms) if arms is not None else list(session.robots)
    for i, name in enumerate(names):
        robot = session.robots[name]
        tool = robot.tool
        if tool is None:
            continue
        session.registrations[name] = register_robot(
            robot, session.clock, source, tool, n_poses=n_poses, seed=seed + i, settle_s=settle_s
        )
        wait_until_still(session, [name])
        if progress is not None:
            progress(i + 1, len(names))
    return session.registrations


def wait_until_still(session: Session, arms: Sequence[str] | None = None, timeout_s: float = 10.0) -> float:
    """Let time pass until the arms' joints stop moving (a large joint move after a command can take
    seconds at the joints' speed limits). Returns the time waited (s)."""
    names = list(arms) if arms is not None else list(session.robots)
    t0 = session.clock.now()
    q = {n: session.robots[n].state().q for n in names}
    while session.clock.now() - t0 < timeout_s:
        session.clock.sleep_until(session.clock.now() + 0.05)
        q_new = {n: session.robots[n].state().q for n in names}
        still = all(np.max(np.abs(q_new[n] - q[n])) < 1e-6 for n in names)
        q = q_new
        if still:
            break
    return session.clock.now() - t0


# -- measuring the set-up against the simulator's ground truth (experiments only) ------------------------
def rig_error(session: Session) -> dict[str, float]:
    """How far the calibrated rig is from the true one: focal length (relative), principal point (px),
    baseline (relative), extrinsic rotation (rad) and translation (m)."""
    if session.rig is None:
        raise ValueError("rig_error: the rig has not been calibrated")
    true = session.camera.true_rig()
    cal = session.rig
    return {
        "focal_rel": float(abs(cal.left.K[0, 0] / true.left.K[0, 0] - 1.0)),
        "principal_point_px": float(np.linalg.norm(cal.left.K[:2, 2] - true.left.K[:2, 2])),
        "baseline_rel": float(abs(cal.baseline_m / true.baseline_m - 1.0)),
        "extrinsic_rotation_rad": float(se3.rotation_angle(cal.T_right_left, true.T_right_left)),
        "extrinsic_translation_m": float(se3.translation_distance(cal.T_right_left, true.T_right_left)),
    }


def registration_error(session: Session, arm: str) -> tuple[float, float]:
    """Distance (m) and angle (rad) between a registered ``T_cam_base`` and the true one."""
    T_world_cam = session.camera.T_world_camera("left")
    true = se3.inv(T_world_cam) @ session.robots[arm].true_T_world_base()
    est = session.T_cam_base(arm)
    return float(se3.translation_distance(est, true)), float(se3.rotation_angle(est, true))
