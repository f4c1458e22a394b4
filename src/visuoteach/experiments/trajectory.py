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

The servo's filter noise is measured, not assumed: a first pass of the reference under servoing with the
paper's Q and R (not counted) logs vision's poses with the robot's kinematic poses, and
:func:`~visuoteach.control.noise.estimate_filter_noise` gives the Q and R of the counted trials. On the
simulated cell the drift of the arm's kinematic error over a frame dominates (Q), vision's own noise is
small (R), so the measured filter follows vision closely where the paper's (Q/R about 0.7) averages
frames. The servo's gain (``servo_gain``) is what folds the filter's corrections into the motion: what is
left of the robot's kinematic velocity error (the model's Jacobian against the arm's, some per cent here)
is a velocity disturbance, and a proportional servo lags it by that velocity over the gain (at the
default gain of 8/s, 0.4 mm at the reference's 20 mm/s mean speed; at 20/s, 0.2 mm).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from dtaidistance import dtw_ndim
from numpy.typing import NDArray

from visuoteach.control.executor import ExecutionResult, Executor
from visuoteach.control.kalman import OFFSET_DRIFT
from visuoteach.control.noise import FilterNoise, estimate_filter_noise
from visuoteach.control.pbvs import ServoLimits
from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack
from visuoteach.control.registration import RobotRegistration
from visuoteach.errors import DegenerateInputError, InvalidInputError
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
    "measure_pose",
    "measured_filter_noise",
    "registration_prior",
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
    servo_gain : float
        Proportional gain of the servo (1/s; :class:`~visuoteach.control.pbvs.ServoLimits`, other limits
        the defaults).
    measure_filter_noise : bool
        Measure the filter's Q and R in a first, uncounted servo pass (see the module docstring); False
        keeps the paper's.
    approach_min_frames : int
        Vision poses the filter fuses before a trial's approach may end (the executor's
        ``approach_min_frames``): the first trial after a registration starts at the reference's first
        pose, so its approach is shorter than the camera's latency and would otherwise start tracking on
        the registration's prior (a 3 mm, 1.7 deg error at the start of that trial's track).
    offset_drift : bool
        The servo's filter models the drift of the arm's kinematic offset
        (:class:`~visuoteach.control.kalman.DualRateKalman`'s ``drift``,
        :data:`~visuoteach.control.kalman.OFFSET_DRIFT`); False (the default): the paper's filter. On the
        ideal world's development cells 4242, 23, 3 and 0, whose arms err by the paper's 5 mm, it took
        Task 1's servo error from 0.53, 0.47, 0.22 and 0.38 mm to 0.41, 0.38, 0.21 and 0.34 mm; on the
        realistic world's development cell 7, whose drawn arm errors leave 0.5 mm, from 0.32 to 0.36 mm
        (the rate's noise through a 100-170 ms latency outweighs a drift that small). Off until its
        intensity is measured per cell rather than fixed.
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
    servo_gain: float = 20.0
    measure_filter_noise: bool = True
    approach_min_frames: int = 3
    offset_drift: bool = False

    def __post_init__(self) -> None:
        if self.trials < 1 or not self.speeds or min(self.speeds) <= 0:
            raise InvalidInputError("trajectory: trials >= 1 and positive speeds needed")
        if not self.servo_gain > 0:
            raise InvalidInputError(f"trajectory: servo_gain must be positive, got {self.servo_gain}")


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
        DTW-aligned mean errors against the reference (m, rad; each on its own warp, :func:`dtw_errors`).
    max_translation_error_m : float
    duration_s : float
        Duration of the tracking (s).
    ok : bool
        The executor finished without an abort.
    reason : str or None
        The abort reason otherwise.
    detail : str
        The executor's account of an abort (empty when ok).
    rotation_error_position_aligned_rad : float
        The mean rotation error on the positions' warp instead (rad; :func:`dtw_errors` with
        ``rotation_alignment="position"``), for comparison.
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
    rotation_error_position_aligned_rad: float = float("nan")


@dataclass(frozen=True)
class TrajectoryResult:
    """Task 1's trials and sweep, and for the figures the reference and one executed path per mode.

    ``filter_noise`` is the measured filter noise the servo trials ran with (None: the paper's Q and R,
    when not measured or when the measuring pass gave too little to fit; ``filter_noise_note`` says why).
    """

    trials: tuple[TrialResult, ...]
    sweep: tuple[TrialResult, ...]
    reference_duration_s: float
    T_cam_reference: NDArray[np.float64]
    executed: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    filter_noise: FilterNoise | None = None
    filter_noise_note: str = ""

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


def dtw_errors(
    T_ref: NDArray[np.float64], T_exec: NDArray[np.float64], rotation_alignment: str = "rotation"
) -> tuple[float, float, float]:
    """Mean translation (m) and rotation (rad) error and the largest translation error of an executed
    trajectory against a reference, each after aligning the two by DTW.

    Each reference sample's error is the mean over the executed samples the warping path matches to it;
    the figures are means over the reference's samples, so a pause in the execution does not weigh more.
    As with any DTW comparison, an error along the path is absorbed by the warp: what is measured is how
    far the executed path lies from the reference path, not its lag. The translation error is taken along
    a warp of the positions; the rotation error along a warp of the rotations (``rotation_alignment =
    "rotation"``, DTW on the rotation matrices: how far the executed orientations lie from the reference's
    path of orientations), or along the positions' warp (``"position"``). On the positions' warp any
    sideways offset of the path matches samples at other times, whose orientation differs where the
    reference turns (the demonstrated approach turns at up to 20 deg/s: 10 ms of mismatch is 0.2 deg), so
    it charges the rotation with the translation's error.
    """
    if len(T_ref) < 2 or len(T_exec) < 2:
        raise InvalidInputError("dtw_errors: need at least two samples on each side")
    if rotation_alignment not in ("rotation", "position"):
        raise InvalidInputError(
            f"dtw_errors: rotation_alignment must be 'rotation' or 'position', got {rotation_alignment!r}"
        )
    n = len(T_ref)

    def per_reference(i: NDArray[np.int64], e: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.bincount(i, weights=e, minlength=n) / np.bincount(i, minlength=n)

    path = np.asarray(dtw_ndim.warping_path(T_ref[:, :3, 3].copy(), T_exec[:, :3, 3].copy(), use_c=True))
    i, j = path[:, 0], path[:, 1]
    et_ref = per_reference(i, se3.translation_distance(T_ref[i], T_exec[j]))
    if rotation_alignment == "rotation":
        R_ref, R_exec = T_ref[:, :3, :3].reshape(n, 9), T_exec[:, :3, :3].reshape(len(T_exec), 9)
        path = np.asarray(dtw_ndim.warping_path(R_ref.copy(), R_exec.copy(), use_c=True))
        i, j = path[:, 0], path[:, 1]
    er_ref = per_reference(i, se3.rotation_angle(T_ref[i], T_exec[j]))
    return float(et_ref.mean()), float(er_ref.mean()), float(et_ref.max())


def measure_pose(
    session: Session, source: VisionSource, tool: str, n_frames: int = 10, timeout_s: float = 3.0
) -> NDArray[np.float64]:
    """A still tool's pose in the camera frame: the robust mean of its next ``n_frames`` tracked poses
    (frames where the tracker lost it are skipped), shape (4, 4).

    Raises
    ------
    InvalidInputError
        If ``timeout_s`` of frames gave fewer than ``n_frames`` poses.
    """
    clock = session.clock
    t_end = clock.now() + timeout_s
    source.poll()  # what was captured before now
    poses: list[NDArray[np.float64]] = []
    while len(poses) < n_frames and clock.now() < t_end:
        clock.sleep_until(clock.now() + 1.0 / 30.0)
        poses.extend(p.T_cam_tool for p in source.poll() if p.tool == tool and p.ok)
    if len(poses) < n_frames:
        raise InvalidInputError(
            f"vision: the {tool} is not tracked ({len(poses)} poses in {timeout_s:g} s, {n_frames} needed)"
        )
    return se3.mean(np.stack(poses[:n_frames]), robust=True)


# Floors of the measured filter noise's diagonal (m^2, rad^2): (0.01 mm)^2 and (0.01 deg)^2, below vision's
# jitter on a still tool (a few hundredths of a millimetre), so they only keep the filter's gain defined
# where an estimate clips at zero.
_NOISE_FLOOR = np.array([1e-10, 1e-10, 1e-10, 3e-8, 3e-8, 3e-8])


def measured_filter_noise(result: ExecutionResult, robot: str, max_lag: int = 5) -> FilterNoise:
    """The filter noise of a robot from an executor run under servoing (the vision poses it fused, with its
    kinematic poses at their capture times): :func:`~visuoteach.control.noise.estimate_filter_noise`
    over lags of 1 to ``max_lag`` frames, each diagonal entry floored at (0.01 mm)^2 / (0.01 deg)^2.

    Raises
    ------
    DegenerateInputError
        If the run fused too few frames (fewer than ``5 * max_lag``).
    """
    m = result.measurements.get(robot)
    if m is None or len(m.t) < 5 * max_lag:
        n = 0 if m is None else len(m.t)
        raise DegenerateInputError(f"trajectory: {n} vision poses fused, {5 * max_lag} needed to measure the noise")
    fn = estimate_filter_noise(m.t, m.T_cam_tool, m.T_base_tool, max_lag=max_lag)
    floor = np.diag(_NOISE_FLOOR)
    return FilterNoise(np.maximum(fn.Q, floor), np.maximum(fn.R, floor), fn.period_s, fn.lag_variances)


def registration_prior(registration: RobotRegistration) -> NDArray[np.float64]:
    """Covariance (m^2, rad^2, shape (6, 6)) of a tool pose predicted through a registration, from its
    residuals: each axis a third of the squared RMS translation and rotation residual. What the filter's
    starting estimate ``T_cam_base @ T_base_tool`` may be off by (the arm's kinematic error left by the
    registration), so its first vision poses are weighed against that, not against a vision pose's noise."""
    var_t = registration.fit.rms_translation_m**2 / 3.0
    var_r = registration.fit.rms_rotation_rad**2 / 3.0
    return np.diag([var_t, var_t, var_t, var_r, var_r, var_r])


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
    # The simulator's truth, for measuring only: where the reference is in the camera frame, and the tool's
    # executed poses (the paper used an optical tracker).
    harness = session.harness
    T_cam_world = harness.T_cam_world()
    T_cam_reference = harness.T_cam_body("mandrel") @ T_mandrel_tool

    # The task frame: the mandrel's pose, measured once while nothing hides it (arm C holds it still through
    # Task 1). Re-read at each trial, it was hidden or half-hidden by driver A left at the slot or beside it
    # (after an open-loop trial, 30 mm off), and a half-hidden prism's pose can be 20 mm off.
    T_cam_mandrel = measure_pose(session, source, "mandrel")
    truth = harness.log_bodies([cfg.tool])
    nan = float("nan")
    robot = session.robots[cfg.arm]

    def run(
        servo: bool, speed: float, registration: str, noise: FilterNoise | None = None
    ) -> tuple[TrialResult, NDArray[np.float64], ExecutionResult]:
        kf: dict = {}
        if noise is not None:
            kf = {"Q": noise.Q, "R": noise.R, "kalman_kwargs": {"q_period_s": noise.period_s}}
        if cfg.offset_drift:
            kf.setdefault("kalman_kwargs", {})["drift"] = OFFSET_DRIFT
        if noise is not None:  # the filter starts from the registration: as uncertain as its residuals say
            kf["prior_covariance"] = registration_prior(session.registrations[cfg.arm])
        ex = Executor(
            {cfg.arm: robot},
            session.clock,
            source,
            tools={cfg.arm: cfg.tool},
            T_cam_base={cfg.arm: session.T_cam_base(cfg.arm)},
            T_ee_tool=session.mounts([cfg.arm]),
            servo=servo,
            limits=ServoLimits(gain=cfg.servo_gain),
            approach_min_frames=cfg.approach_min_frames,
            **session.executor_defaults,
            **kf,
        )
        prim = PrimitiveReference(
            f"trajectory x{speed:g}",
            (ToolTrack(cfg.arm, t_ref, T_mandrel_tool, frame="mandrel"),),
            speed_times_s=np.array([0.0]),
            time_scale=np.array([1.0 / speed]),
        )
        truth.rows.clear()
        truth.logging = True
        try:
            res = ex.run(TaskReference((prim,)), frames={"mandrel": T_cam_mandrel})
        finally:
            truth.logging = False
        trace, out = res.traces[cfg.arm], res.outcomes[0]
        n = min(len(truth.rows), len(trace.t))
        T_exec, dur = np.empty((0, 4, 4)), 0.0
        if n >= 2:
            win = _tracking_window(trace.T_cam_target[:n])
            step = max(1, round(cfg.sample_period_s / 1e-3))
            T_exec = T_cam_world @ np.stack([row[0] for row in truth.rows[:n]])[win][::step]
            dur = (win.stop - win.start) * 1e-3
        if len(T_exec) < 2:  # aborted before the reference moved: nothing to compare
            failed = TrialResult(servo, registration, speed, nan, nan, nan, dur, False, out.reason, out.detail)
            return failed, T_exec, res
        et, er, emax = dtw_errors(T_cam_reference, T_exec)
        er_pos = dtw_errors(T_cam_reference, T_exec, rotation_alignment="position")[1]
        trial = TrialResult(servo, registration, speed, et, er, emax, dur, out.ok, out.reason, out.detail, er_pos)
        return trial, T_exec, res

    try:
        return _trials(session, source, cfg, run, T_cam_mandrel, t_ref, T_mandrel_tool, T_cam_reference, progress)
    finally:
        truth.close()


def _trials(session, source, cfg, run, T_cam_mandrel, t_ref, T_mandrel_tool, T_cam_reference, progress):
    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    noise, note = None, "the paper's Q and R (not measured)"
    if cfg.measure_filter_noise:
        say("measuring the filter's noise (one servo pass, not counted)")
        res = run(True, 1.0, "home")[2]
        try:
            noise, note = measured_filter_noise(res, cfg.arm), "measured in a first servo pass"
        except DegenerateInputError as e:
            note = f"the paper's Q and R: {e}"
    trials, executed = [], {}
    registrations = ["home", "task"] if cfg.task_registration else ["home"]
    for registration in registrations:
        if registration == "task":
            say("registering in the task region")
            _move_to(session, source, cfg, T_cam_mandrel @ T_mandrel_tool[0])
            mount = "fit" if session.registrations[cfg.arm].T_ee_tool is not None else "file"  # as the arm's first
            register_robots(
                session, source, [cfg.arm], n_poses=cfg.registration_poses, seed=cfg.demo_seed + 17, mount=mount
            )
            session.clock.sleep_until(session.clock.now() + 1.0)
            source.poll()
        for k in range(cfg.trials):
            for servo in (True, False):
                say(
                    f"{registration} registration: trial {k + 1}/{cfg.trials} {'with' if servo else 'without'} servoing"
                )
                tr, T_exec, _ = run(servo, 1.0, registration, noise)
                trials.append(tr)
                if len(T_exec) >= 2:
                    executed.setdefault(f"{'servo' if servo else 'open loop'}, {registration} registration", T_exec)
    sweep = []
    for speed in cfg.speeds:
        for servo in (True,) if cfg.sweep_servo_only else (True, False):
            say(f"speed x{speed:g} {'with' if servo else 'without'} servoing")
            sweep.append(run(servo, speed, registrations[-1], noise)[0])
    return TrajectoryResult(tuple(trials), tuple(sweep), float(t_ref[-1]), T_cam_reference, executed, noise, note)


def _move_to(session: Session, source: VisionSource, cfg: TrajectoryConfig, T_cam_tool: NDArray[np.float64]) -> None:
    """Bring the arm's tool to a camera-frame pose open loop (through the registration) and let it settle.

    A joint move to the posture nearest the present one that puts the flange there (the robot's own
    inverse kinematics seeded and pulled towards where it is), which becomes the posture the arm resolves
    its redundancy towards (``rest_q``): the trials that follow start from it. (A flange command resolves
    towards the home posture with joint 7 where it is; after the trials that can ask the wrist for a flip
    past joint 5's limit.)
    """
    robot = session.robots[cfg.arm]
    T_base_ee = se3.inv(session.T_cam_base(cfg.arm)) @ T_cam_tool @ se3.inv(session.T_ee_tool(cfg.arm))
    q = robot.inverse_kinematics(T_base_ee, robot.state().q)
    robot.command_joints(q)
    wait_until_still(session, [cfg.arm])
    robot.rest_q = q.copy()
    source.poll()
