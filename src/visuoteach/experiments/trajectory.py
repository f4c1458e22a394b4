"""Task 1 of the paper: reproduce a demonstrated trajectory with and without visual servoing.

The demonstrated trajectory is the simulated person's approach with needle driver A towards the entry
slot (step a of the first stitch), expressed in the mandrel's frame, as the learned references are. In
the robot cell arm A holds driver A; it is calibrated-for and registered through the real pipeline
(:mod:`visuoteach.experiments.session`) and runs the trajectory under the executor, ``trials`` times
with servoing (dual-rate Kalman filter + PBVS on the tracked poses) and ``trials`` times without (the
registration and the robot's own kinematics: the paper's baseline). The simulator's ground truth of the
tool (the paper used an optical tracker) is compared with the reference by DTW: per trial, the mean over
the reference's samples of the translation and rotation error of the executed poses matched to them.
The speed sweep runs the same reference at several sampling-rate ratios (task durations).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from dtaidistance import dtw_ndim
from numpy.typing import NDArray

from visuoteach.control.executor import Executor
from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack
from visuoteach.errors import InvalidInputError
from visuoteach.experiments.session import Session, VisionSource, register_robots, wait_until_still
from visuoteach.geometry import se3
from visuoteach.sim import demonstrate
from visuoteach.sim.layout import T_WORLD_MANDREL
from visuoteach.vision.sewing import load_sewing_objects

__all__ = [
    "TrajectoryConfig",
    "TrajectoryResult",
    "TrialResult",
    "demonstrated_reference",
    "dtw_errors",
    "run_trajectory_trials",
]

ProgressFn = Callable[[str], None]


@dataclass(frozen=True)
class TrajectoryConfig:
    """Settings of Task 1.

    Attributes
    ----------
    trials : int
        Trials with and (as many) without servoing, at demonstration speed.
    speeds : tuple of float
        Sampling-rate ratios of the speed sweep (1 = demonstration speed, 2 = twice as fast).
    sweep_servo_only : bool
        Run the sweep with servoing only (the open loop's error does not depend on speed).
    task_registration : bool
        After the trials under the session's registration (done around the arm's home pose), register
        the arm again around the trajectory's start (in the task region) and run the trials again: the
        open loop's error depends on where the robot was registered, the servo's should not.
    registration_poses : int
        Poses of that second registration.
    arm, tool : str
        The robot and its tool.
    demo_seed : int
        Seed of the simulated demonstration.
    sample_period_s : float
        Period at which the reference and the ground truth are sampled for the comparison (s).
    """

    trials: int = 5
    speeds: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0)
    sweep_servo_only: bool = True
    task_registration: bool = True
    registration_poses: int = 16
    arm: str = "A"
    tool: str = "driver_a"
    demo_seed: int = 0
    sample_period_s: float = 0.01

    def __post_init__(self) -> None:
        if self.trials < 1 or not self.speeds or min(self.speeds) <= 0:
            raise InvalidInputError("trajectory: trials >= 1 and positive speeds needed")


@dataclass(frozen=True)
class TrialResult:
    """One run of the reference.

    Attributes
    ----------
    servo : bool
    registration : str
        Where the robot was registered: ``"home"`` (around its home pose) or ``"task"`` (around the
        trajectory's start).
    speed : float
        Sampling-rate ratio.
    translation_error_m, rotation_error_rad : float
        DTW-aligned mean errors against the reference (m, rad).
    max_translation_error_m : float
    duration_s : float
        Duration of the tracking (s).
    ok : bool
        The executor finished without an abort.
    reason : str or None
        The abort reason otherwise.
    detail : str
        The executor's account of an abort (empty when ok).
    """

    servo: bool
    registration: str
    speed: float
    translation_error_m: float
    rotation_error_rad: float
    max_translation_error_m: float
    duration_s: float
    ok: bool
    reason: str | None
    detail: str = ""


@dataclass(frozen=True)
class TrajectoryResult:
    """Task 1's trials and sweep, and for the figures the reference and one executed path per mode."""

    trials: tuple[TrialResult, ...]
    sweep: tuple[TrialResult, ...]
    reference_duration_s: float
    T_cam_reference: NDArray[np.float64]
    executed: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def mean(self, servo: bool, registration: str = "task", what: str = "translation_error_m") -> float:
        """Mean of a figure over the completed demonstration-speed trials with or without servoing (NaN if
        none completed)."""
        vals = [getattr(t, what) for t in self.trials if t.servo == servo and t.registration == registration and t.ok]
        return float(np.mean(vals)) if vals else float("nan")

    def failures(self) -> list[TrialResult]:
        """Trials (and sweep runs) the executor aborted."""
        return [t for t in (*self.trials, *self.sweep) if not t.ok]


def demonstrated_reference(
    seed: int = 0, tool: str = "driver_a", period_s: float = 0.01
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The demonstrated approach of a driver towards the entry slot, in the mandrel frame.

    Returns
    -------
    times_s : ndarray, shape (n,)
        From 0 (s).
    T_mandrel_tool : ndarray, shape (n, 4, 4)
    """
    design, needle = load_sewing_objects()
    demo = demonstrate(design, needle, 1, T_WORLD_MANDREL, seed=seed)
    t0, t1 = demo.primitive_bounds[0, 0], demo.insert_bounds[0, 0]
    t = np.arange(t0, t1 + 1e-9, period_s)
    poses = demo.poses_at(t)
    T_mandrel_tool = se3.inv(poses["mandrel"]) @ poses[tool]
    return t - t[0], T_mandrel_tool


def dtw_errors(T_ref: NDArray[np.float64], T_exec: NDArray[np.float64]) -> tuple[float, float, float]:
    """Mean translation (m) and rotation (rad) error and the largest translation error of an executed
    trajectory against a reference, after aligning their positions by DTW.

    Each reference sample's error is the mean over the executed samples the warping path matches to it;
    the figures are means over the reference's samples, so a pause in the execution does not weigh more.
    As with any DTW comparison, an error along the path's direction is absorbed by the warp: what is
    measured is how far the executed path lies from the reference path, not its lag.
    """
    if len(T_ref) < 2 or len(T_exec) < 2:
        raise InvalidInputError("dtw_errors: need at least two samples on each side")
    path = np.asarray(dtw_ndim.warping_path(T_ref[:, :3, 3].copy(), T_exec[:, :3, 3].copy(), use_c=True))
    i, j = path[:, 0], path[:, 1]
    et = se3.translation_distance(T_ref[i], T_exec[j])
    er = se3.rotation_angle(T_ref[i], T_exec[j])
    n = len(T_ref)
    cnt = np.bincount(i, minlength=n)
    et_ref = np.bincount(i, weights=et, minlength=n) / cnt
    er_ref = np.bincount(i, weights=er, minlength=n) / cnt
    return float(et_ref.mean()), float(er_ref.mean()), float(et_ref.max())


def _tracking_window(T_cam_target: NDArray[np.float64]) -> slice:
    """Ticks during which the reference moved (the track phase), from the executor's trace."""
    moved = np.flatnonzero(np.any(np.abs(np.diff(T_cam_target[:, :3, 3], axis=0)) > 0, axis=1))
    if moved.size == 0:
        return slice(0, len(T_cam_target))
    return slice(int(moved[0]), int(moved[-1]) + 2)


def run_trajectory_trials(
    session: Session,
    source: VisionSource,
    config: TrajectoryConfig | None = None,
    progress: ProgressFn | None = None,
) -> TrajectoryResult:
    """Run Task 1 in a calibrated, registered session (see the module docstring)."""
    cfg = config or TrajectoryConfig()
    if cfg.arm not in session.registrations:
        raise InvalidInputError(f"trajectory: robot {cfg.arm} is not registered")
    t_ref, T_mandrel_tool = demonstrated_reference(cfg.demo_seed, cfg.tool, cfg.sample_period_s)
    cell, camera = session.cell, session.camera
    T_world_cam = camera.T_world_camera("left")
    T_cam_mandrel_true = se3.inv(T_world_cam) @ cell.pose("mandrel")
    T_cam_reference = T_cam_mandrel_true @ T_mandrel_tool

    def frame_mandrel() -> NDArray[np.float64]:
        pose = source.latest.get("mandrel")
        if pose is None or not pose.ok:
            raise InvalidInputError("trajectory: the mandrel is not tracked")
        return pose.T_cam_tool

    truth: list[NDArray[np.float64]] = []
    logging = [False]
    nan = float("nan")

    def log_truth(t: float) -> None:
        if logging[0]:
            truth.append(cell.pose(cfg.tool))

    cell.add_hook(log_truth)
    robot = session.robots[cfg.arm]

    def run(servo: bool, speed: float, registration: str) -> tuple[TrialResult, NDArray[np.float64]]:
        ex = Executor(
            {cfg.arm: robot},
            session.clock,
            source,
            tools={cfg.arm: cfg.tool},
            T_cam_base={cfg.arm: session.T_cam_base(cfg.arm)},
            servo=servo,
        )
        prim = PrimitiveReference(
            f"trajectory x{speed:g}",
            (ToolTrack(cfg.arm, t_ref, T_mandrel_tool, frame="mandrel"),),
            speed_times_s=np.array([0.0]),
            speed_ratio=np.array([speed]),
        )
        truth.clear()
        logging[0] = True
        try:
            res = ex.run(TaskReference((prim,)), frames={"mandrel": frame_mandrel})
        finally:
            logging[0] = False
        trace, out = res.traces[cfg.arm], res.outcomes[0]
        n = min(len(truth), len(trace.t))
        T_exec, dur = np.empty((0, 4, 4)), 0.0
        if n >= 2:
            win = _tracking_window(trace.T_cam_target[:n])
            step = max(1, round(cfg.sample_period_s / 1e-3))
            T_exec = se3.inv(T_world_cam) @ np.stack(truth[:n])[win][::step]
            dur = (win.stop - win.start) * 1e-3
        if len(T_exec) < 2:  # aborted before the reference moved: nothing to compare
            return TrialResult(servo, registration, speed, nan, nan, nan, dur, False, out.reason, out.detail), T_exec
        et, er, emax = dtw_errors(T_cam_reference, T_exec)
        return TrialResult(servo, registration, speed, et, er, emax, dur, out.ok, out.reason, out.detail), T_exec

    try:
        return _trials(session, source, cfg, run, frame_mandrel, t_ref, T_mandrel_tool, T_cam_reference, progress)
    finally:
        cell.remove_hook(log_truth)


def _trials(session, source, cfg, run, frame_mandrel, t_ref, T_mandrel_tool, T_cam_reference, progress):
    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    trials, executed = [], {}
    registrations = ["home", "task"] if cfg.task_registration else ["home"]
    for registration in registrations:
        if registration == "task":
            say("registering in the task region")
            _move_to(session, source, cfg, frame_mandrel() @ T_mandrel_tool[0])
            register_robots(session, source, [cfg.arm], n_poses=cfg.registration_poses, seed=cfg.demo_seed + 17)
            session.clock.sleep_until(session.clock.now() + 1.0)
            source.poll()
        for k in range(cfg.trials):
            for servo in (True, False):
                say(
                    f"{registration} registration: trial {k + 1}/{cfg.trials} {'with' if servo else 'without'} servoing"
                )
                tr, T_exec = run(servo, 1.0, registration)
                trials.append(tr)
                if len(T_exec) >= 2:
                    executed.setdefault(f"{'servo' if servo else 'open loop'}, {registration} registration", T_exec)
    sweep = []
    for speed in cfg.speeds:
        for servo in (True,) if cfg.sweep_servo_only else (True, False):
            say(f"speed x{speed:g} {'with' if servo else 'without'} servoing")
            sweep.append(run(servo, speed, registrations[-1])[0])
    return TrajectoryResult(tuple(trials), tuple(sweep), float(t_ref[-1]), T_cam_reference, executed)


def _move_to(session: Session, source: VisionSource, cfg: TrajectoryConfig, T_cam_tool: NDArray[np.float64]) -> None:
    """Bring the arm's tool to a camera-frame pose open loop (through the registration) and let it settle."""
    robot = session.robots[cfg.arm]
    robot.command_flange(se3.inv(session.T_cam_base(cfg.arm)) @ T_cam_tool @ se3.inv(robot.T_ee_tool))
    wait_until_still(session, [cfg.arm])
    source.poll()
