"""The multi-robot executor: runs a task's primitives in order, every robot under PBVS, with safety checks.

Per primitive, all robots run one loop at the robot rate (``dt_s``) on the shared :class:`Clock`:

1. **jaws** at the start (closes before opens, each followed by ``jaw_wait_s`` unless every jaw commanded
   was already in that state), so at a handover both jaws are closed before the giver's opens;
2. **approach**: servo to each track's first pose (the reference clock waits) until every robot is within
   ``approach_tol_m`` / ``approach_tol_rad`` (and, servoing, its filter has fused ``approach_min_frames``
   vision poses since the run began) or ``approach_timeout_s`` passes;
3. **track**: the reference clock runs, scaled by the primitive's speed schedule; every robot follows its
   own track (static tracks hold);
4. **settle** on the last poses until within ``settle_tol_m`` or ``settle_timeout_s``;
5. **jaws** at the end. The next primitive starts when every robot is done (synchronised boundaries).

Each tick, per robot: read the state, predict its :class:`DualRateKalman` with its kinematic tool pose,
fuse the vision poses delivered since the last tick, and command the flange from :class:`PBVS` (without
servoing, the estimate is the registration's ``T_cam_base @ T_base_tool``: the paper's open-loop
baseline). Safety checks, each aborting the primitive with a named reason (:data:`ABORT_REASONS`):

* ``joint_limit``: a joint within ``joint_margin_rad`` of its limit, or the driver refusing a command;
* ``unreachable``: the driver's inverse kinematics cannot reach a command;
* ``workspace``: a commanded tool position outside the robot's box (its base frame);
* ``speed_limit``: the tool moving faster than ``max_tool_speed_m_s`` (from successive states);
* ``vision_watchdog``: no fresh pose of a servoed tool for ``watchdog_frames`` camera periods makes
  every robot hold (the reference clock stops; with ``step_from_command``, the commands brake to a stop
  within the servo's acceleration limits rather than jump back to the measured pose); fresh poses resume
  it; a hold longer than ``watchdog_timeout_s`` aborts;
* ``divergence``: a robot's servo error stays more than ``divergence_m`` above its smallest value in the
  current phase for ``divergence_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from visuoteach.control.driver import Clock, JointLimitError, RobotDriver, UnreachableError
from visuoteach.control.kalman import DualRateKalman
from visuoteach.control.pbvs import PBVS, ServoLimits, reference_twists
from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack
from visuoteach.control.registration import PoseSourceLike, as_poll
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

__all__ = [
    "ABORT_REASONS",
    "ExecutionResult",
    "Executor",
    "Measurements",
    "PrimitiveOutcome",
    "SafetyConfig",
    "Trace",
    "reproduce",
]

ABORT_REASONS = ("joint_limit", "unreachable", "workspace", "speed_limit", "vision_watchdog", "divergence")

FrameLike = ArrayLike | Callable[[], ArrayLike]

_ZERO6 = np.zeros(6)


#: The tool's angular speed bound while approaching, for an arm whose joint servo trails its set-points
#: and accelerates within its limits (an LBR under FRI position control): half the servo's 1 rad/s, so
#: the joint accelerations a saturated approach asks for (the square of its speed) are a quarter
#: (Executor's ``approach_angular_speed_rad_s``).
TRAILING_APPROACH_ANGULAR_SPEED_RAD_S = 0.5
#: The share of a robot's joint speed and acceleration limits an approach's (or settle's) flange commands may
#: ask for, for a robot that gives its acceleration limits (``joint_acceleration_limits``: an arm whose servo
#: accelerates within them and trails its set-points). The tool's speed bounds alone do not keep the joints
#: inside theirs: near the wrist's singularity a turn of the tool at 0.5 rad/s turned joints 5 and 7 against
#: each other at about 1 rad/s, joint 5's set-point asked 30-36 rad/s^2 of its 12.2, fell 67 mrad behind and
#: caught up past the 0.25 m/s speed stop (realistic cell 7001, the x2 trial). At half its limits the servo
#: keeps room for its own corrections (its braking curve plans with 0.7 of them, ``sim.dynamics``).
APPROACH_JOINT_SHARE = 0.5


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the executor's safety checks (see the module docstring).

    Attributes
    ----------
    joint_margin_rad : float
        Abort when a joint comes this close to a limit (rad; prismatic joints in m).
    workspace_m : dict of str to ndarray, shape (2, 3)
        Per robot, the box ``[[x_min, y_min, z_min], [x_max, y_max, z_max]]`` (m, robot base frame) the
        commanded tool position must stay in; robots not listed are unchecked.
    max_tool_speed_m_s : float
        Abort when the tool (by the robot's kinematics) moves faster.
    watchdog_frames : int
        Hold after this many camera periods without a fresh pose of a servoed tool.
    camera_period_s : float
    watchdog_timeout_s : float
        Abort when a hold lasts longer (s).
    divergence_m, divergence_s : float
        Abort when the servo error stays this much above its minimum in the phase for this long.
    """

    joint_margin_rad: float = 0.02
    workspace_m: Mapping[str, NDArray[np.float64]] = field(default_factory=dict)
    max_tool_speed_m_s: float = 0.25
    watchdog_frames: int = 5
    camera_period_s: float = 1.0 / 30.0
    watchdog_timeout_s: float = 2.0
    divergence_m: float = 0.01
    divergence_s: float = 0.3

    @property
    def watchdog_window_s(self) -> float:
        """Time without a fresh pose after which the robots hold (s)."""
        return self.watchdog_frames * self.camera_period_s


@dataclass(frozen=True)
class PrimitiveOutcome:
    """How one primitive went.

    Attributes
    ----------
    name : str
    ok : bool
    reason : str or None
        The abort reason (one of :data:`ABORT_REASONS`), None when ok.
    detail : str
        A sentence on what happened (empty when ok).
    robot : str or None
        The robot whose check fired.
    t_start, t_end : float
        Clock times (s).
    hold_s : float
        Time spent holding for vision (s).
    final_error_m, final_error_rad : dict of str to float
        Per robot, the servo error (estimate to reference) at the end; NaN for a static track.
    max_tracking_error_m : dict of str to float
        Per robot, the largest servo error while tracking.
    n_frames : dict of str to int
        Per robot, vision poses fused.
    settled : bool
        Whether every robot came within the settle tolerance.
    """

    name: str
    ok: bool
    reason: str | None
    detail: str
    robot: str | None
    t_start: float
    t_end: float
    hold_s: float
    final_error_m: dict[str, float]
    final_error_rad: dict[str, float]
    max_tracking_error_m: dict[str, float]
    n_frames: dict[str, int]
    settled: bool

    @property
    def duration_s(self) -> float:
        """Wall (clock) duration of the primitive (s)."""
        return self.t_end - self.t_start


@dataclass(frozen=True)
class Trace:
    """What one robot did, one sample per tick.

    Attributes
    ----------
    t : ndarray, shape (n,)
    T_base_tool : ndarray, shape (n, 4, 4)
        By the robot's kinematics.
    T_cam_tool : ndarray, shape (n, 4, 4)
        The estimate the servo used.
    T_cam_target : ndarray, shape (n, 4, 4)
        The reference (camera frame); while holding, the reference where it paused (for a static track,
        the estimated pose when the hold began).
    primitive : ndarray of int, shape (n,)
        Index of the primitive.
    """

    t: NDArray[np.float64]
    T_base_tool: NDArray[np.float64]
    T_cam_tool: NDArray[np.float64]
    T_cam_target: NDArray[np.float64]
    primitive: NDArray[np.int64]


@dataclass(frozen=True)
class Measurements:
    """The vision poses one robot's filter fused, with the robot's kinematic tool pose at each capture.

    Attributes
    ----------
    t : ndarray, shape (m,)
        Capture times (s).
    T_cam_tool : ndarray, shape (m, 4, 4)
        Vision's tool poses.
    T_base_tool : ndarray, shape (m, 4, 4)
        The robot's kinematic tool pose at the capture times (from the filter's history): with
        ``T_cam_tool``, the input of :func:`~visuoteach.control.noise.estimate_filter_noise`.
    """

    t: NDArray[np.float64]
    T_cam_tool: NDArray[np.float64]
    T_base_tool: NDArray[np.float64]


@dataclass(frozen=True)
class ExecutionResult:
    """Outcome of :meth:`Executor.run`: per primitive outcomes, per robot traces and fused vision poses,
    and the jaw commands issued as ``(t, robot, "open" | "closed")``."""

    outcomes: tuple[PrimitiveOutcome, ...]
    traces: dict[str, Trace]
    jaw_events: tuple[tuple[float, str, str], ...]
    measurements: dict[str, Measurements] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether every primitive of the task ran and succeeded."""
        return all(o.ok for o in self.outcomes)


class _Abort(Exception):
    def __init__(self, reason: str, robot: str | None, detail: str):
        super().__init__(detail)
        self.reason, self.robot, self.detail = reason, robot, detail


class _Robot:
    """Per-robot loop state."""

    def __init__(
        self, name: str, driver: RobotDriver, tool: str, T_cam_base: NDArray, limits: ServoLimits, kf_args, T_ee_tool
    ):
        self.name, self.driver, self.tool = name, driver, tool
        self.T_cam_base = se3.as_pose(T_cam_base, f"T_cam_base of robot {name}")
        mount = driver.T_ee_tool if T_ee_tool is None else T_ee_tool
        self.T_ee_tool = se3.as_pose(np.asarray(mount, dtype=float), f"T_ee_tool of robot {name}")
        self.limits_q = np.asarray(driver.joint_limits, dtype=float)
        # The joint-space bound of approach and settle commands (Executor._joint_bounded): the arm's
        # acceleration and speed limits where it gives them and can solve its inverse kinematics.
        amax = getattr(driver, "joint_acceleration_limits", None)
        self.joint_bound = None
        if amax is not None and hasattr(driver, "flange_solution") and hasattr(driver, "joint_set_point"):
            self.joint_bound = (np.asarray(amax, dtype=float), np.asarray(driver.joint_speed_limits, dtype=float))
        self.q_prev: NDArray | None = None  # the set-point before the last command, and that command's time
        self.t_q_cmd = -math.inf
        self.kf = DualRateKalman(*kf_args[:2], **kf_args[2])
        self.pbvs = PBVS(self.T_ee_tool, limits)
        self.approach_limits = limits  # the PBVS limits away from the reference (Executor's approach bound)
        self.T_bt = np.eye(4)
        self.T_cmd_tool: NDArray | None = None  # the tool pose of the last flange command (robot's model)
        self.p_prev: NDArray | None = None
        self.last_fresh = -math.inf
        self.n_frames = 0
        self.log: list[tuple] = []
        self.meas: list[tuple] = []


class Executor:
    """Runs a :class:`TaskReference` on several robots (see the module docstring).

    Parameters
    ----------
    robots : dict of str to RobotDriver
    clock : Clock
    source : PoseSource or callable
        Vision's tool poses.
    tools : dict of str to str
        Robot name to its tool's name in the vision records.
    T_cam_base : dict of str to ndarray, shape (4, 4)
        The registration of each robot.
    servo : bool
        Close the loop on vision; False replays open loop through the registration.
    dt_s : float
        Control period (s).
    limits : ServoLimits or dict of str to ServoLimits, optional
    safety : SafetyConfig, optional
    Q, R : ndarray, shape (6, 6), optional
        The filters' noise (the paper's by default); ``kalman_kwargs`` go to :class:`DualRateKalman`.
    prior_covariance : ndarray (6, 6) or dict of str to ndarray (6, 6), optional
        Covariance of each filter's starting estimate ``T_cam_base @ T_base_tool`` (m^2, rad^2): how far
        the registration's prediction may be off (e.g. from its residuals). None: ``R``.
    approach_tol_m, approach_tol_rad, approach_timeout_s, settle_tol_m, settle_timeout_s, jaw_wait_s
        Phase tolerances and times (m, rad, s).
    approach_min_frames : int
        Under servoing, an approach is not done before each moving robot's filter has fused this many
        vision poses since the run began. The filter starts from the registration's prior (the open
        loop's error, millimetres); an approach short enough to end within the camera's latency would
        otherwise start tracking on that prior. 0 (the default): the tolerances alone.
    speed_fraction : float or None
        Where the reference would ask a robot for more than this fraction of its servo's speed limits,
        its clock slows down (the speed override of :meth:`_retime`, shared by all robots); None: never.
    step_from_command : bool
        Move each flange command on from the previous command rather than from the measured pose. A real
        joint servo trails its set-points by a few ticks: a command that is the measured pose plus one
        tick's motion then lags it, and the trail feeds back into the next command (on the simulated
        FRI servo of ``RobotWorld.realistic`` the loop rings to tens of millimetres). Stepping from the
        previous command, as FRI clients integrate their set-points, removes it; the estimate still
        follows the measured pose. False (the default) keeps the behaviour the instantaneous servo of the
        ideal world was tuned with.
    approach_angular_speed_rad_s : float or None
        A bound on the tool's angular speed while approaching and settling (PBVS away from the
        reference, its command saturated), below the servo limits'; None: the limits' alone. The joint accelerations
        a saturated approach asks for grow with the square of its speed (the arm's Jacobian turns along
        the path), and at the servo's 1 rad/s the wrist of an LBR had to reverse at more than its 12
        rad/s^2: it fell 60-160 mrad behind and caught up at twice the commanded tool speed (the realistic
        world's speed stops; :data:`TRAILING_APPROACH_ANGULAR_SPEED_RAD_S` for such an arm).
    T_ee_tool : dict of str to ndarray, shape (4, 4), optional
        Per robot, the tool's mount on the flange as its registration measured it
        (:attr:`~visuoteach.control.registration.RobotRegistration.T_ee_tool`); the driver's (the tool
        file's) otherwise.
    """

    def __init__(
        self,
        robots: Mapping[str, RobotDriver],
        clock: Clock,
        source: PoseSourceLike,
        *,
        tools: Mapping[str, str],
        T_cam_base: Mapping[str, ArrayLike],
        servo: bool = True,
        dt_s: float = 1e-3,
        limits: ServoLimits | Mapping[str, ServoLimits] | None = None,
        safety: SafetyConfig | None = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        kalman_kwargs: Mapping[str, object] | None = None,
        prior_covariance: ArrayLike | Mapping[str, ArrayLike] | None = None,
        approach_tol_m: float = 1e-3,
        approach_tol_rad: float = 0.01,
        approach_timeout_s: float = 3.0,
        settle_tol_m: float = 0.5e-3,
        settle_timeout_s: float = 1.0,
        jaw_wait_s: float = 0.2,
        speed_fraction: float | None = 0.8,
        approach_min_frames: int = 0,
        step_from_command: bool = False,
        approach_angular_speed_rad_s: float | None = None,
        T_ee_tool: Mapping[str, ArrayLike] | None = None,
    ) -> None:
        missing = [r for r in robots if r not in tools or r not in T_cam_base]
        if missing:
            raise InvalidInputError(f"Executor: robots {missing} need a tool name and a T_cam_base")
        if not dt_s > 0:
            raise InvalidInputError("Executor: dt_s must be positive")
        self.clock, self.poll, self.servo, self.dt = clock, as_poll(source), bool(servo), float(dt_s)
        self.safety = safety or SafetyConfig()
        kf_args = (Q, R, dict(kalman_kwargs or {}))
        self.robots: dict[str, _Robot] = {}
        for name, drv in robots.items():
            lim = limits.get(name) if isinstance(limits, Mapping) else limits
            mount = None if T_ee_tool is None else T_ee_tool.get(name)
            self.robots[name] = _Robot(name, drv, tools[name], T_cam_base[name], lim or ServoLimits(), kf_args, mount)
        if approach_angular_speed_rad_s is not None and not approach_angular_speed_rad_s > 0:
            raise InvalidInputError(
                f"Executor: approach_angular_speed_rad_s must be positive, got {approach_angular_speed_rad_s!r}"
            )
        for r in self.robots.values():
            lim = r.pbvs.limits
            w = lim.max_angular_speed_rad_s if approach_angular_speed_rad_s is None else approach_angular_speed_rad_s
            r.approach_limits = replace(lim, max_angular_speed_rad_s=min(lim.max_angular_speed_rad_s, w))
        self._by_tool = {r.tool: r for r in self.robots.values()}
        self._prior: dict[str, NDArray[np.float64] | None] = {}
        for name in self.robots:
            P0 = prior_covariance.get(name) if isinstance(prior_covariance, Mapping) else prior_covariance
            self._prior[name] = None if P0 is None else np.asarray(P0, dtype=float)
        self.approach_tol = (approach_tol_m, approach_tol_rad)
        self.approach_timeout_s, self.settle_tol_m, self.settle_timeout_s = (
            approach_timeout_s, settle_tol_m, settle_timeout_s,
        )  # fmt: skip
        self.jaw_wait_s = jaw_wait_s
        if speed_fraction is not None and not 0 < speed_fraction <= 1:
            raise InvalidInputError(f"Executor: speed_fraction must be in (0, 1], got {speed_fraction}")
        self.speed_fraction = speed_fraction
        if approach_min_frames < 0:
            raise InvalidInputError(f"Executor: approach_min_frames must be >= 0, got {approach_min_frames}")
        self.approach_min_frames = int(approach_min_frames)
        self.step_from_command = bool(step_from_command)
        self._jaw_events: list[tuple[float, str, str]] = []
        self._started = False
        self._k_prim = 0
        self._t_tick = -math.inf

    # -- public ------------------------------------------------------------------------------------
    def run(
        self,
        task: TaskReference,
        *,
        frames: Mapping[str, FrameLike] | None = None,
        grasps: Mapping[str, ArrayLike] | None = None,
        on_primitive: Callable[[PrimitiveOutcome], None] | None = None,
        stop_on_abort: bool = True,
    ) -> ExecutionResult:
        """Run the task's primitives in order (``visuoteach reproduce``): one call.

        Parameters
        ----------
        task : TaskReference
        frames : dict of str to ndarray (4, 4) or callable returning one
            ``T_cam_frame`` of each named task frame (e.g. ``"slot"``); a callable is evaluated at the
            start of each primitive (so a re-detected mandrel or the next slot is picked up).
        grasps : dict of str to ndarray (4, 4)
            Per robot, ``T_tool_obj`` for tracks whose target is a grasped object.
        on_primitive : callable, optional
            Called with each outcome as it completes (progress display).
        stop_on_abort : bool
            Stop at the first failed primitive (the others are not run).
        """
        outcomes = []
        for k, prim in enumerate(task.primitives):
            self._k_prim = k
            out = self.run_primitive(prim, frames=frames, grasps=grasps)
            outcomes.append(out)
            if on_primitive is not None:
                on_primitive(out)
            if not out.ok and stop_on_abort:
                break
        return ExecutionResult(tuple(outcomes), self.traces(), tuple(self._jaw_events), self.measurements())

    def traces(self) -> dict[str, Trace]:
        """Per robot, everything logged so far."""
        out = {}
        for name, r in self.robots.items():
            if not r.log:
                z = np.empty((0, 4, 4))
                out[name] = Trace(np.empty(0), z, z, z, np.empty(0, dtype=np.int64))
                continue
            t, Tb, Tc, Tg, k = zip(*r.log, strict=True)
            out[name] = Trace(np.array(t), np.stack(Tb), np.stack(Tc), np.stack(Tg), np.array(k, dtype=np.int64))
        return out

    def measurements(self) -> dict[str, Measurements]:
        """Per robot, the vision poses fused so far."""
        out = {}
        for name, r in self.robots.items():
            if r.meas:
                t, Tc, Tb = zip(*r.meas, strict=True)
                out[name] = Measurements(np.array(t), np.stack(Tc), np.stack(Tb))
            else:
                out[name] = Measurements(np.empty(0), np.empty((0, 4, 4)), np.empty((0, 4, 4)))
        return out

    def run_primitive(
        self,
        prim: PrimitiveReference,
        *,
        frames: Mapping[str, FrameLike] | None = None,
        grasps: Mapping[str, ArrayLike] | None = None,
    ) -> PrimitiveOutcome:
        """Run one primitive; see :meth:`run`."""
        plan = self._plan(prim, frames or {}, grasps or {})
        t_start = self.clock.now()
        state = {"hold_s": 0.0, "max_err": dict.fromkeys(plan, 0.0), "settled": False}
        for r in self.robots.values():
            r.n_frames = 0
            r.T_cmd_tool = None  # each primitive's first step starts from where the robot is
        try:
            if not self._started:
                self._start()
            self._jaws(prim, "jaw_start", plan, state)
            self._phase("approach", plan, state, self.approach_timeout_s)
            self._phase("track", plan, state, None)
            state["settled"] = self._phase("settle", plan, state, self.settle_timeout_s)
            self._jaws(prim, "jaw_end", plan, state)
        except _Abort as a:
            # Leave every robot where it is.
            for r in self.robots.values():
                self._command_safely(r, r.pbvs.hold(r.T_bt))
            return self._outcome(prim, plan, state, t_start, a)
        return self._outcome(prim, plan, state, t_start, None)

    # -- planning ----------------------------------------------------------------------------------
    def _plan(self, prim: PrimitiveReference, frames, grasps) -> dict[str, dict]:
        plan = {}
        for tr in prim.tracks:
            if tr.robot not in self.robots:
                raise InvalidInputError(f"primitive {prim.name!r}: no robot {tr.robot!r} in the executor")
            plan[tr.robot] = self._plan_track(prim, tr, frames, grasps)
        self._retime(plan)
        return plan

    def _retime(self, plan: dict) -> None:
        """Slow the primitive's reference clock where following it would ask a robot for more than
        ``speed_fraction`` of its servo's speed limits, or (a robot that gives its joint acceleration limits)
        more than :data:`APPROACH_JOINT_SHARE` of its joints' (:meth:`_joint_ratio`): a speed override, shared
        by all robots so they stay in step: reference time then runs at ``1 / f`` of the clock, ``f`` the
        largest ratio of reference to allowed speed over the robots, with ramps of ``0.2 s`` on the clock. The
        path is unchanged; without it the servo saturates and the tool lags its reference (a fast roll of a
        driver lagging by tens of degrees)."""
        moving = [p for p in plan.values() if not p["track"].static and len(p["targets"]) > 1]
        if not moving or self.speed_fraction is None:
            return
        n = max(len(p["targets"]) for p in moving)
        f = np.ones(n)
        for p in moving:
            lim = self.robots[p["track"].robot].pbvs.limits
            tw = p["twists"]
            ratio = np.maximum(
                np.linalg.norm(tw[:, :3], axis=1) / (self.speed_fraction * lim.max_speed_m_s),
                np.linalg.norm(tw[:, 3:], axis=1) / (self.speed_fraction * lim.max_angular_speed_rad_s),
            )
            joints = self._joint_ratio(self.robots[p["track"].robot], p["targets"])
            if joints is not None:
                ratio = np.maximum(ratio, joints)
            f[: len(ratio)] = np.maximum(f[: len(ratio)], ratio)
        if f.max() <= 1.0:
            return
        # The playback speed (reference seconds per clock second) is at most 1 / f, and changes by at most
        # 1 per 0.2 s of the clock (full speed to a stop in 0.2 s): it slows down ahead of the fast part and
        # picks up after it, the ramps timed on the clock, where the servo's acceleration limits act.
        # (A filter over reference samples would slow a reference the speed schedule plays fast for longer
        # on the clock than the same reference at demonstration speed.)
        f = _ramped(1.0 / np.maximum(f, 1.0), self.dt, 1.0 / 0.2)
        ref_t = np.arange(n) * self.dt
        exec_t = np.concatenate([[0.0], np.cumsum(f[1:] * self.dt)])
        new_exec = np.arange(0.0, exec_t[-1] + 0.5 * self.dt, self.dt)
        new_ref = np.interp(new_exec, exec_t, ref_t)
        for p in moving:
            k = len(p["targets"])
            q = np.minimum(new_ref, ref_t[k - 1])
            p["targets"] = se3.resample(ref_t[:k], p["targets"], q)
            p["twists"] = reference_twists(p["targets"], self.dt)

    def _joint_ratio(self, r: _Robot, targets: NDArray[np.float64], every_s: float = 0.02) -> NDArray | None:
        """Per reference sample (``dt`` apart), how many times faster than :data:`APPROACH_JOINT_SHARE` of the
        robot's joint speed and acceleration limits following the tool targets (camera frame) would turn its
        joints: the joints by its own inverse kinematics every ``every_s`` along them (through the
        registration), from the present set-point; an acceleration ``f`` times over its bound needs the
        clock slowed by ``sqrt(f)``. None for a robot without a joint bound, or where the kinematics fail
        (the run then says why)."""
        if r.joint_bound is None or len(targets) < 3:
            return None
        amax, vmax = r.joint_bound
        k = max(1, round(every_s / self.dt))
        idx = np.unique(np.r_[np.arange(0, len(targets), k), len(targets) - 1])
        T_base_ee = se3.inv(r.T_cam_base) @ targets[idx] @ se3.inv(r.T_ee_tool)
        q = [np.asarray(r.driver.joint_set_point, dtype=float)]
        try:
            for T in T_base_ee:
                q.append(r.driver.inverse_kinematics(T, q[-1]))
        except (JointLimitError, UnreachableError):
            return None
        q = np.array(q[1:])
        t = idx * self.dt
        qd = np.gradient(q, t, axis=0)
        qdd = np.gradient(qd, t, axis=0)
        f = np.maximum(
            (np.abs(qd) / (APPROACH_JOINT_SHARE * vmax)).max(axis=1),
            np.sqrt((np.abs(qdd) / (APPROACH_JOINT_SHARE * amax)).max(axis=1)),
        )
        return np.interp(np.arange(len(targets)), idx, f)

    def _plan_track(self, prim: PrimitiveReference, tr: ToolTrack, frames, grasps) -> dict:
        where = f"primitive {prim.name!r}, robot {tr.robot!r}"
        if tr.frame == "cam":
            T_cam_frame = np.eye(4)
        elif tr.frame in frames:
            f = frames[tr.frame]
            T_cam_frame = se3.as_pose(f() if callable(f) else f, f"{where}: frame {tr.frame!r}")
        else:
            raise InvalidInputError(f"{where}: no pose given for its frame {tr.frame!r}")
        T = tr.T_frame_target
        if tr.target != "tool":
            if tr.robot not in grasps:
                raise InvalidInputError(f"{where}: target {tr.target!r} needs the grasp T_tool_obj of the robot")
            T = T @ se3.inv(se3.as_pose(grasps[tr.robot], f"{where}: grasp"))
        tau = prim.executed_times(tr.times_s)
        grid = np.arange(0.0, tau[-1] + 0.5 * self.dt, self.dt)
        poses = np.broadcast_to(T[0], (len(grid), 4, 4)).copy() if len(tau) == 1 else se3.resample(tau, T, grid)
        targets = T_cam_frame @ poses
        twists = reference_twists(targets, self.dt)
        return {"track": tr, "targets": targets, "twists": twists, "T_hold": None, "target": None}

    # -- the loop ----------------------------------------------------------------------------------
    def _start(self) -> None:
        t = self.clock.now()
        for r in self.robots.values():
            r.T_bt = r.driver.state().T_base_ee @ r.T_ee_tool
            r.kf.predict(t, r.T_bt)
            r.kf.reset(r.T_cam_base @ r.T_bt, self._prior[r.name])
            r.last_fresh = t
            r.p_prev = r.T_bt[:3, 3].copy()
        self._started = True
        self._t_tick = t

    def _jaws(self, prim: PrimitiveReference, which: str, plan, state) -> None:
        cmds = [(tr.robot, getattr(tr, which)) for tr in prim.tracks if getattr(tr, which) is not None]
        for want in ("closed", "open"):
            todo = [rb for rb, j in cmds if j == want]
            if not todo:
                continue
            # A jaw the driver reports already in the commanded state does not move: no dwell for it
            # (the first primitive sets every tool's state, most of them as they already are).
            moving = [rb for rb in todo if self.robots[rb].driver.state().jaw_closed != (want == "closed")]
            for rb in todo:
                self.robots[rb].driver.set_jaw(want == "closed")
                self._jaw_events.append((self.clock.now(), rb, want))
            if moving:
                self._phase("dwell", plan, state, self.jaw_wait_s)

    def _phase(self, phase: str, plan, state, timeout_s: float | None) -> bool:
        """Tick until the phase's goal is met (True) or its timeout passes (False).

        ``approach`` servos to the first reference poses, ``track`` runs the reference clock, ``settle``
        servos on the last poses, ``dwell`` holds every robot for ``timeout_s`` (the jaws acting).
        """
        t0 = self.clock.now()
        n_ref = max((len(p["targets"]) for p in plan.values() if not p["track"].static), default=1)
        k_ref = 0  # reference clock, in ticks; it stops while holding for vision
        ph = {"holding_since": None, "err_min": dict.fromkeys(plan, math.inf), "above_since": dict.fromkeys(plan)}
        for p in plan.values():
            p["T_hold"] = None
        while True:
            t = self._next_tick()
            self._sense(t)
            if self.servo:
                self._watchdog(t, plan, ph, state)
            holding = ph["holding_since"] is not None
            idx = {"approach": 0, "track": min(k_ref, n_ref - 1)}.get(phase, n_ref - 1)
            done = True
            for n, p in plan.items():
                r = self.robots[n]
                if phase == "dwell" or holding or p["track"].static:
                    self._hold(r, p, t)
                    continue
                e_m, e_rad = self._servo(r, p, t, idx, phase == "track")
                if phase == "track":
                    state["max_err"][n] = max(state["max_err"][n], e_m)
                self._check_divergence(n, e_m, t, ph)
                if phase == "approach":
                    done &= e_m < self.approach_tol[0] and e_rad < self.approach_tol[1]
                    done &= not self.servo or r.n_frames >= self.approach_min_frames
                elif phase == "settle":
                    done &= e_m < self.settle_tol_m
            if holding:
                continue
            k_ref += 1
            if phase == "track":
                if k_ref >= n_ref:
                    return True
            elif phase == "dwell":
                if t - t0 >= timeout_s - 1e-12:
                    return True
            elif done:
                return True
            elif timeout_s is not None and t - t0 >= timeout_s:
                return False

    def _watchdog(self, t: float, plan, ph: dict, state: dict) -> None:
        """Hold every robot while a servoed tool has no fresh pose; resume when it has; abort on timeout."""
        sf = self.safety
        stale = [
            n for n, p in plan.items() if not p["track"].static and t - self.robots[n].last_fresh > sf.watchdog_window_s
        ]
        since = ph["holding_since"]
        if stale and since is None:
            ph["holding_since"] = t
            for p in plan.values():
                p["T_hold"] = None  # each robot holds where it is now
        elif not stale and since is not None:
            state["hold_s"] += t - since
            ph["holding_since"] = None
            for n, p in plan.items():
                p["T_hold"] = None
                if not self.step_from_command:  # else the brake's velocity carries on (continuous commands)
                    self.robots[n].pbvs.reset()
                ph["err_min"][n], ph["above_since"][n] = math.inf, None
        if stale and since is not None and t - since > sf.watchdog_timeout_s:
            state["hold_s"] += t - since
            gap_s = t - since + sf.watchdog_window_s
            tool = self.robots[stale[0]].tool
            raise _Abort("vision_watchdog", stale[0], f"no fresh pose of tool {tool!r} for {gap_s:.2f} s")

    def _hold(self, r: _Robot, p: dict, t: float) -> None:
        """Keep the robot where its kinematics put it when the hold began; with ``step_from_command``,
        stop the commands within the servo's acceleration limits from where they were going
        (:meth:`PBVS.brake`), since a servo that trails its set-points is not where they are."""
        if p["target"] is None:  # a static track's target: where it is when it starts holding
            p["target"] = r.kf.T_cam_tool if self.servo else r.T_cam_base @ r.T_bt
        if self.step_from_command and r.T_cmd_tool is not None:
            self._command(r, r.pbvs.brake(self.dt, r.T_cmd_tool))
        else:
            if p["T_hold"] is None:
                p["T_hold"] = r.pbvs.hold(r.T_bt)
            self._command(r, p["T_hold"])
        r.log.append((t, r.T_bt, r.kf.T_cam_tool, p["target"], self._k_prim))

    def _servo(self, r: _Robot, p: dict, t: float, idx: int, moving: bool) -> tuple[float, float]:
        """One PBVS step toward reference sample ``idx``; returns the servo error (m, rad)."""
        est = r.kf.T_cam_tool if self.servo else r.T_cam_base @ r.T_bt
        i = min(idx, len(p["targets"]) - 1)
        T_target = p["targets"][i]
        base = r.T_cmd_tool if self.step_from_command and r.T_cmd_tool is not None else r.T_bt
        if moving:
            cmd = r.pbvs.step(self.dt, est, T_target, base, p["twists"][i])
        else:
            cmd = r.pbvs.step(self.dt, est, T_target, base, _ZERO6, limits=r.approach_limits)
            if r.joint_bound is not None:
                cmd = self._joint_bounded(r, base, cmd, t)
        if cmd is not None:
            self._command(r, cmd)
        p["target"] = T_target
        r.log.append((t, r.T_bt, est, T_target, self._k_prim))
        return r.pbvs.error_m, r.pbvs.error_rad

    def _joint_bounded(self, r: _Robot, T_base_tool, cmd: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        """An approach's (or settle's) flange command slowed, where need be, until the joint velocity and
        its change since the last command stay within :data:`APPROACH_JOINT_SHARE` of the arm's limits: the
        joints the driver's own flange command would set (``flange_solution``) against its last two
        set-points; the path is the same, the twist shorter. The tool's bounds are Cartesian; near a
        singularity they ask the joints for more than they can do (:data:`APPROACH_JOINT_SHARE`'s note).
        Returns the flange command, or None when the bounded command went to the joints already."""
        dt, drv = self.dt, r.driver
        amax, vmax = r.joint_bound
        q0 = drv.joint_set_point
        # The set-point's velocity: from the one before the last command, when that was the last tick's.
        known = r.q_prev is not None and abs(t - r.t_q_cmd - dt) < 0.5 * dt
        try:
            q1 = drv.flange_solution(cmd)
        except (JointLimitError, UnreachableError):
            return cmd  # the command path says why
        v, v_prev = (q1 - q0) / dt, (q0 - r.q_prev) / dt if known else (q1 - q0) / dt
        share = _joint_share(v, v_prev, APPROACH_JOINT_SHARE * amax * dt, APPROACH_JOINT_SHARE * vmax)
        if share >= 1.0:
            return cmd
        self._check_workspace(r, cmd)
        r.q_prev, r.t_q_cmd = q0, t
        r.pbvs.slowed(share, dt, T_base_tool)  # the twist the next tick starts from
        q = q0 + share * (q1 - q0)
        try:
            drv.command_joints(q)
        except JointLimitError as e:
            raise _Abort("joint_limit", r.name, str(e)) from e
        if self.step_from_command:
            r.T_cmd_tool = drv.forward_kinematics(q) @ r.T_ee_tool
        return None

    def _check_divergence(self, n: str, e_m: float, t: float, ph: dict) -> None:
        """Abort when the servo error stays well above the best it reached in this phase."""
        sf = self.safety
        e_min = ph["err_min"][n] = min(ph["err_min"][n], e_m)
        if e_m <= e_min + sf.divergence_m:
            ph["above_since"][n] = None
            return
        since = ph["above_since"][n] = t if ph["above_since"][n] is None else ph["above_since"][n]
        if t - since >= sf.divergence_s:
            raise _Abort(
                "divergence", n,
                f"servo error {e_m * 1e3:.1f} mm, {(e_m - e_min) * 1e3:.1f} mm above its minimum for {t - since:.2f} s",
            )  # fmt: skip

    def _next_tick(self) -> float:
        """Wait for the next tick of a fixed schedule (re-synchronised after an overrun); returns its time."""
        t = self._t_tick + self.dt
        now = self.clock.now()
        if now > t + self.dt:  # overran by more than a tick: start the schedule again from now
            t = now
        self.clock.sleep_until(t)
        self._t_tick = t
        return t

    def _sense(self, t: float) -> None:
        sf = self.safety
        for r in self.robots.values():
            st = r.driver.state()
            q = np.asarray(st.q, dtype=float)
            lo, hi = r.limits_q[:, 0] + sf.joint_margin_rad, r.limits_q[:, 1] - sf.joint_margin_rad
            bad = np.flatnonzero((q < lo) | (q > hi))
            if len(bad):
                j = int(bad[0])
                raise _Abort(
                    "joint_limit", r.name,
                    f"robot {r.name}: joint {j + 1} at {q[j]:.4f} is within {sf.joint_margin_rad} of its limits "
                    f"[{r.limits_q[j, 0]:.4f}, {r.limits_q[j, 1]:.4f}]",
                )  # fmt: skip
            r.T_bt = st.T_base_ee @ r.T_ee_tool
            p = r.T_bt[:3, 3]
            if r.p_prev is not None:
                v = float(np.linalg.norm(p - r.p_prev)) / self.dt
                if v > sf.max_tool_speed_m_s:
                    raise _Abort(
                        "speed_limit", r.name,
                        f"robot {r.name}: tool moving at {v:.3f} m/s, limit {sf.max_tool_speed_m_s} m/s",
                    )  # fmt: skip
            r.p_prev = p.copy()
            r.kf.predict(max(st.t, r.kf.t), r.T_bt)  # the reading's own time, shared with the cameras
        for pose in self.poll():
            r = self._by_tool.get(pose.tool)
            if r is not None and self.servo and pose.ok and r.kf.update_tool_pose(pose):
                r.last_fresh = t
                r.n_frames += 1
                r.meas.append((pose.t, pose.T_cam_tool, r.kf.robot_pose_at(pose.t)))

    def _check_workspace(self, r: _Robot, T_base_ee: NDArray[np.float64]) -> None:
        box = self.safety.workspace_m.get(r.name)
        if box is not None:
            p = (T_base_ee @ r.T_ee_tool)[:3, 3]
            box = np.asarray(box, dtype=float)
            if np.any(p < box[0]) or np.any(p > box[1]):
                raise _Abort(
                    "workspace", r.name,
                    f"robot {r.name}: commanded tool position {np.round(p, 4).tolist()} m leaves its workspace box",
                )  # fmt: skip

    def _command(self, r: _Robot, T_base_ee: NDArray[np.float64]) -> None:
        self._check_workspace(r, T_base_ee)
        if r.joint_bound is not None:  # the set-point before this command (the joint bound's velocity)
            r.q_prev, r.t_q_cmd = r.driver.joint_set_point, self.clock.now()
        try:
            r.driver.command_flange(T_base_ee)
        except JointLimitError as e:
            raise _Abort("joint_limit", r.name, str(e)) from e
        except UnreachableError as e:
            raise _Abort("unreachable", r.name, str(e)) from e
        if self.step_from_command:
            r.T_cmd_tool = T_base_ee @ r.T_ee_tool

    def _command_safely(self, r: _Robot, T_base_ee: NDArray[np.float64]) -> None:
        try:
            r.driver.command_flange(T_base_ee)
        except (JointLimitError, UnreachableError):
            pass  # holding where the robot already is; nothing better to do after an abort

    def _outcome(self, prim, plan, state, t_start, abort: _Abort | None) -> PrimitiveOutcome:
        nan = float("nan")
        return PrimitiveOutcome(
            name=prim.name,
            ok=abort is None,
            reason=None if abort is None else abort.reason,
            detail="" if abort is None else abort.detail,
            robot=None if abort is None else abort.robot,
            t_start=t_start,
            t_end=self.clock.now(),
            hold_s=state["hold_s"],
            final_error_m={n: nan if plan[n]["track"].static else self.robots[n].pbvs.error_m for n in plan},
            final_error_rad={n: nan if plan[n]["track"].static else self.robots[n].pbvs.error_rad for n in plan},
            max_tracking_error_m=dict(state["max_err"]),
            n_frames={n: self.robots[n].n_frames for n in plan},
            settled=bool(state["settled"]),
        )


def _ramped(speed: NDArray[np.float64], dt: float, rate: float) -> NDArray[np.float64]:
    """The largest playback speeds under ``speed`` (per reference sample ``dt`` apart, in (0, 1]) that change
    by at most ``rate`` per second of the clock (a sample at speed ``u`` lasts ``dt / u`` on it): a forward
    and a backward pass. Returns the slow-down factors ``1 / speed`` (>= 1)."""
    u = np.asarray(speed, dtype=float).tolist()
    step = rate * dt
    for i in range(1, len(u)):  # pick up no faster than the rate after a slow part
        u[i] = min(u[i], u[i - 1] + step / u[i - 1])
    for i in range(len(u) - 2, -1, -1):  # slow down ahead of one
        u[i] = min(u[i], u[i + 1] + step / u[i + 1])
    return 1.0 / np.array(u)


def reproduce(
    robots: Mapping[str, RobotDriver],
    clock: Clock,
    source: PoseSourceLike,
    task: TaskReference,
    *,
    tools: Mapping[str, str],
    T_cam_base: Mapping[str, ArrayLike],
    servo: bool = True,
    frames: Mapping[str, FrameLike] | None = None,
    grasps: Mapping[str, ArrayLike] | None = None,
    on_primitive: Callable[[PrimitiveOutcome], None] | None = None,
    stop_on_abort: bool = True,
    **executor_kwargs,
) -> ExecutionResult:
    """Reproduce a task on the cell (``visuoteach reproduce``; ``servo=False`` for ``--no-servo``): one call.

    Builds an :class:`Executor` (``executor_kwargs`` go to it) and runs ``task``; see :meth:`Executor.run`.
    """
    ex = Executor(robots, clock, source, tools=tools, T_cam_base=T_cam_base, servo=servo, **executor_kwargs)
    return ex.run(task, frames=frames, grasps=grasps, on_primitive=on_primitive, stop_on_abort=stop_on_abort)


def _joint_share(v, v_prev, dv_max, v_max) -> float:
    """The largest share ``s`` (0-1) of a joint velocity ``v`` with ``|s v - v_prev| <= dv_max`` and
    ``|s v| <= v_max`` on every joint; where none meets all (a stop faster than the limits allow), the share
    that exceeds them least (relative to ``dv_max``)."""
    s = np.linspace(0.0, 1.0, 41)[:, None]
    over = np.maximum(np.abs(s * v - v_prev) - dv_max, 0.0) / dv_max + np.maximum(np.abs(s * v) - v_max, 0.0) / v_max
    worst = over.max(axis=1)
    ok = np.flatnonzero(worst <= 0.0)
    return float(s[ok[-1], 0]) if len(ok) else float(s[np.argmin(worst), 0])
