"""Task 2's reproduction: the stitch loop, on the protocols.

:func:`run_stitches` reproduces stitches of a learnt task in a calibrated :class:`~visuoteach.experiments.
session.Session` whose holders are registered. It reads the cell only through its protocols (the
cameras' :class:`~visuoteach.vision.frames.LiveFrameSource`, the robots'
:class:`~visuoteach.control.driver.PlanningRobot`, the :class:`~visuoteach.control.driver.Clock`), its
:class:`~visuoteach.control.roles.Roles` and rough :class:`~visuoteach.control.roles.Layout`, and a
:class:`~visuoteach.experiments.harness.CellHarness` for what only a simulator does.

Per stitch: the holders' start postures are planned once through the rough layout
(:func:`~visuoteach.experiments.postures.task_start_q`) and moved, per stitch, onto the registrations and the
mandrel's measured pose (:func:`~visuoteach.experiments.postures.registered_start_q`); the fixture (arm C)
presents the slot pair (:func:`~visuoteach.experiments.postures.present_slot_pair`) from a home pose perturbed
a little (the mandrel pose varies); the needle is loaded in the initial holder's jaws (the harness: the
simulator with a random grasp offset; with ``SewingConfig.measure_grasp`` the holder shows it to the cameras
at :func:`~visuoteach.experiments.needle_grasp.needle_view_pose`, away from the mandrel, the grasp is measured
there by vision and the holder returns to its start); the executor runs the task's primitives
(:func:`~visuoteach.control.taskref.task_reference`; with ``SewingConfig.hold_to_design`` the needle held to
the design's placement in the wall, :func:`~visuoteach.experiments.stitch_refinement.refine_on_design`) under
servoing, in the frame ``T_cam_mandrel @ T_mandrel_stitch(pair) @ inv(T_mandrel_stitch(0))`` from the tracked
mandrel.
Between primitives the grasps follow the handovers (the new holder's grasp from the two drivers' tracked
poses while both hold the needle, :func:`handover_grasps`). The harness logs the ground truth and judges the
stitch (the simulator's sewing check, :func:`~visuoteach.sim.check_stitch`); an executor abort fails the
stitch with the executor's reason (:data:`EXECUTOR_REASONS`). Seeds per stitch (grasp, mandrel pose, camera
noise) are recorded in the result.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from visuoteach.control.driver import JointLimitError, UnreachableError
from visuoteach.control.pbvs import ServoLimits
from visuoteach.demo.events import ToolEvent
from visuoteach.errors import InvalidInputError
from visuoteach.experiments.harness import Fault, GraspScatter, LabHarness
from visuoteach.experiments.needle_grasp import show_needle_by_robot
from visuoteach.experiments.postures import (
    flange_roll_range,
    go_to,
    nominal_grasp,
    present_slot_pair,
    registered_start_q,
    task_start_q,
)
from visuoteach.experiments.session import Session, VisionSource
from visuoteach.experiments.stitch_refinement import reference_clearance, refine_on_design
from visuoteach.geometry import se3
from visuoteach.learn.task import TaskModel
from visuoteach.sim.cell import JAW_OPEN_RAD, JAW_SPEED_RAD_S
from visuoteach.sim.sewing_check import SewingTolerances, StitchResult

__all__ = [
    "EXECUTOR_REASONS",
    "SEWING_JAW_WAIT_S",
    "SEWING_SERVO_LIMITS",
    "SewingConfig",
    "SewingResult",
    "StitchOutcome",
    "executor_settings",
    "handover_grasps",
    "reference_clearance",
    "refused",
    "run_stitches",
]

ProgressFn = Callable[[str], None]
StitchHook = Callable[["StitchOutcome", list, list], None]

#: The servo limits of the sewing arms A and B (KUKA LBR iiwa 14 R820; data-sheet joint speeds 85, 85, 100,
#: 75, 130, 135, 135 deg/s, which the simulated joint servo enforces). The drivers' half-turn rolls about
#: their shafts (each driver turns about 190 degrees in primitives 1, 3 and 5; the person rolls at up to
#: 3.7 rad/s) are joint 7's, 135 deg/s = 2.36 rad/s: 2.2 rad/s leaves a margin for rolls that are not about
#: joint 7's axis alone (joints 5 and 6: 130 and 135 deg/s). 0.2 m/s keeps the tool under the executor's
#: 0.25 m/s safety stop (ISO 10218-1's reduced speed); the arm itself would move the tool faster. The
#: executor's generic 0.1 m/s and 1 rad/s made its speed override stretch every roll to 1 rad/s.
SEWING_SERVO_LIMITS = ServoLimits(max_speed_m_s=0.2, max_angular_speed_rad_s=2.2)

#: The executor's wait after a jaw command: the simulated drivers' jaws take ``JAW_OPEN_RAD /
#: JAW_SPEED_RAD_S`` = 0.1 s to open or close (the executor's generic default is 0.2 s).
SEWING_JAW_WAIT_S = JAW_OPEN_RAD / JAW_SPEED_RAD_S


def executor_settings(config: SewingConfig, camera_rate_hz: float) -> dict:
    """The :class:`~visuoteach.control.executor.Executor` keyword arguments of the reproduction:
    ``config.executor_kwargs`` over the sewing defaults (:data:`SEWING_SERVO_LIMITS`,
    :data:`SEWING_JAW_WAIT_S`, the vision watchdog counting this camera's periods, and an approach that
    ends only once vision has seen each servoed tool in 3 frames: from a start posture solved through the
    registration, a tool begins within the approach's tolerance of its first pose by its own kinematics,
    and at 0 frames the approach ended before vision had looked: the servo error jumped when vision's
    frames came in, and a stitch in the worker test diverged where it should have lost tracking)."""
    from visuoteach.control.executor import SafetyConfig
    from visuoteach.control.kalman import OFFSET_DRIFT

    kw = dict(config.executor_kwargs)
    kw.setdefault("safety", SafetyConfig(camera_period_s=1.0 / camera_rate_hz))
    kw.setdefault("limits", SEWING_SERVO_LIMITS)
    kw.setdefault("jaw_wait_s", SEWING_JAW_WAIT_S)
    kw.setdefault("approach_min_frames", 3)
    if config.offset_drift:
        kw.setdefault("kalman_kwargs", {"drift": OFFSET_DRIFT})
    return kw


#: The executor's abort reasons as stitch failure reasons (the sewing check's names where it has one).
EXECUTOR_REASONS = {
    "joint_limit": "joint limit",
    "vision_watchdog": "tracking lost",
    "unreachable": "unreachable",
    "workspace": "workspace",
    "speed_limit": "speed limit",
    "divergence": "divergence",
}


@dataclass(frozen=True)
class SewingConfig:
    """Settings of the reproduction.

    Attributes
    ----------
    stitches : int
        Stitches reproduced (the paper: 8).
    first : int
        Index of the first stitch: stitches ``first .. first + stitches - 1`` are run, each with its own
        seeds, slot pair and camera noise, so one stitch of a long run can be run again on its own.
    seed : int
        Per stitch ``i`` the seeds ``[seed, i]`` draw its grasp offset and mandrel pose, and the sensor noise
        of the frames the cameras take during it (the harness's ``begin_stitch``).
    scatter : GraspScatter
        How the simulator loads the needle: 1-sigma of its grasp offset in the initial holder's jaws.
    mandrel_m, mandrel_rad : float
        1-sigma of the perturbation of the fixture's home flange pose (the mandrel pose).
    servo : bool
    constant_speed : bool
        Run at demonstration speed (no speed schedule).
    tolerances : SewingTolerances or None
        Of the sewing check (its defaults when None).
    fault : Fault or None
        A fault the simulator forces in the run's first stitch (:class:`~visuoteach.experiments.harness.
        Fault`: a camera blackout, or a start against joint 7's limit).
    executor_kwargs : dict
        Passed to :class:`~visuoteach.control.executor.Executor`, over the sewing defaults
        (:func:`executor_settings`).
    measure_grasp : bool
        The initial holder shows the needle to the cameras before each stitch and the reproduction uses
        the grasp vision measures there (:func:`~visuoteach.experiments.needle_grasp.show_needle_by_robot`),
        as the paper detects the needle at each cycle's start: the default. False: the design's nominal
        grasp is assumed (the ideal world's reference). The demonstrations must have been recorded the same
        way (:func:`~visuoteach.experiments.demonstrations.record_demonstrations`): the learnt needle path
        is the tracked driver's through the recorded grasp.
    offset_drift : bool
        The servo's filters model the drift of each arm's kinematic offset
        (:class:`~visuoteach.control.kalman.DualRateKalman`'s ``drift``,
        :data:`~visuoteach.control.kalman.OFFSET_DRIFT`); False: the paper's filter.
    hold_to_design : bool
        Where the learnt needle is in the wall, hold it to the design's stitch placement with the most
        clearance, at the learnt pace (:func:`~visuoteach.experiments.stitch_refinement.refine_on_design`),
        beyond the paper. False, the default, reproduces the learnt path as it is (the paper's way): the
        demonstrations were seen through the same rig as the reproduction, so the learnt path carries that
        rig's bias and copying it cancels much of it, where the design's placement in the measured frame
        does not (ideal cell 7307: 4 of 10 stitches held, 8 of 10 as learnt, the same seeds).
    """

    stitches: int = 8
    first: int = 0
    seed: int = 0
    scatter: GraspScatter = field(default_factory=GraspScatter)
    mandrel_m: float = 0.001
    mandrel_rad: float = float(np.radians(0.5))
    servo: bool = True
    constant_speed: bool = False
    tolerances: SewingTolerances | None = None
    fault: Fault | None = None
    executor_kwargs: dict = field(default_factory=dict)
    measure_grasp: bool = True
    offset_drift: bool = False
    hold_to_design: bool = False

    def __post_init__(self) -> None:
        if self.stitches < 1 or self.first < 0:
            raise InvalidInputError(f"sewing: need stitches >= 1 and first >= 0, got {self.stitches}, {self.first}")
        if self.fault is not None and not isinstance(self.fault, Fault):
            raise InvalidInputError(f"sewing: fault must be a Fault, got {self.fault!r}")


@dataclass(frozen=True)
class StitchOutcome:
    """One reproduced stitch.

    Attributes
    ----------
    index, pair : int
        Stitch number and slot pair.
    success : bool
    reason : str or None
        A sewing-check reason (:data:`visuoteach.sim.REASONS`) or an executor abort
        (:data:`EXECUTOR_REASONS` values); None on success.
    detail : str
    failed_primitive : str or None
        The primitive the executor aborted in.
    cycle_time_s : float
        Clock time from the first primitive's start to the last one's end (s).
    primitive_durations_s : tuple of float
    seeds : dict of str to int or list
        What was drawn, to replay the stitch.
    grasp_offset_rad : tuple of float
        The drawn (slip, tilt) of the needle in the initial holder's jaws (NaN where nobody knows it).
    grasp_source : str
        ``"vision"`` or ``"nominal (why)"``.
    check : StitchResult or None
        The sewing check's verdict on what was done; after an executor abort it judges the partial
        stitch (for diagnosis: how far the needle got, its clearance), the stitch's verdict is the abort.
        None where nothing judges it (a real cell: no ground truth; :attr:`judged`).
    max_tracking_error_m : dict of str to float
        Per robot, the largest servo error over the primitives.
    start_postures : dict of str to str
        Per holder, how its start posture was found: ``"registered"`` (through its registration and the
        measured task frame) or ``"planned (why)"`` (the layout's, kept:
        :func:`~visuoteach.experiments.postures.registered_start_q`).
    """

    index: int
    pair: int
    success: bool
    reason: str | None
    detail: str
    failed_primitive: str | None
    cycle_time_s: float
    primitive_durations_s: tuple[float, ...]
    seeds: dict
    grasp_offset_rad: tuple[float, float]
    grasp_source: str
    check: StitchResult | None
    max_tracking_error_m: dict[str, float]
    start_postures: dict[str, str] = field(default_factory=dict)

    @property
    def judged(self) -> bool:
        """Whether the verdict is a judgement: an abort, or the sewing check's (a stitch that ran to its end
        on a cell without ground truth is reported as completed, not judged)."""
        return self.check is not None or self.failed_primitive is not None


@dataclass(frozen=True)
class SewingResult:
    """The stitches of a run and its settings.

    ``reference_clearance_m``: per primitive that moves the needle, the reproduced needle path's own
    smallest wall clearance (:func:`~visuoteach.experiments.stitch_refinement.reference_clearance`; empty
    where not computed, a refused run); ``learnt_clearance_m`` the same of the learnt path before it was
    held to the design, and ``design_hold`` what holding it did, or why it did not
    (``SewingConfig.hold_to_design``).
    """

    stitches: tuple[StitchOutcome, ...]
    config: SewingConfig
    demo_duration_s: float
    reference_clearance_m: dict[str, float] = field(default_factory=dict)
    learnt_clearance_m: dict[str, float] = field(default_factory=dict)
    design_hold: str = ""

    @property
    def success_rate(self) -> float:
        return float(np.mean([s.success for s in self.stitches]))

    @property
    def mean_cycle_time_s(self) -> float:
        done = [s.cycle_time_s for s in self.stitches if s.failed_primitive is None]
        return float(np.mean(done)) if done else float("nan")


class _FrameTap:
    """The frames vision reads, with the last one kept (for the grasp detection)."""

    def __init__(self, camera):
        self.camera = camera
        self.blur_sigma_px = getattr(camera, "blur_sigma_px", None)  # for VisionSource
        self.last = None

    @property
    def rate_hz(self) -> float:
        return self.camera.rate_hz

    def poll(self):
        f = self.camera.poll()
        if f is not None:
            self.last = f
        return f


@dataclass
class _Plan:
    """What a run of stitches plans once: the executor's reference and settings, the robots' start
    postures, the fixture's home flange pose."""

    reference: object
    executor_kwargs: dict
    q_start: dict[str, NDArray[np.float64]]
    q_home: dict[str, NDArray[np.float64]]
    T_fixture_home: NDArray[np.float64] | None
    rolls: dict[str, tuple[float, float]]
    learnt_clearance_m: dict[str, float]
    design_hold: str


def _plan(session: Session, model: TaskModel, cfg: SewingConfig, harness) -> _Plan:
    from visuoteach.control.taskref import task_reference

    roles, layout = session.roles, session.layout
    reference = task_reference(model, roles.robots_by_tool, constant_speed=cfg.constant_speed)
    as_learnt = reference_clearance(session, reference)
    hold = "not asked (the learnt path as it is)"
    if cfg.hold_to_design:
        reference, refinement = refine_on_design(reference, session.design, session.needle, roles)
        hold = refinement.why
    q_start = {r: layout.home(r) for r in roles.holders}
    T_fix = None
    if roles.fixture is not None:
        fix = roles.fixture[0]
        q_start[fix] = layout.home(fix)
        T_fix = session.robots[fix].forward_kinematics(q_start[fix])
    rolls = {}
    for robot, tool in roles.holders.items():
        r = session.robots[robot]
        grasp = nominal_grasp(session.needle, receiver=tool != roles.initial_holder)
        learnt = {k: p.streams[tool].T_tool_subject for k, p in enumerate(model.primitives) if tool in p.streams}
        rolls[robot] = flange_roll_range(reference, robot, r.T_ee_tool, grasp, learnt)
        q_start[robot] = task_start_q(
            r, reference, grasp, q_start[robot], rolls[robot], layout.T_world_base[robot], layout.T_world_task,
            learnt,
        )  # fmt: skip
    q_start = harness.start_postures(q_start, rolls)
    q_home = {r: layout.home(r) for r in roles.holders}
    ex_kwargs = {**session.executor_defaults, **executor_settings(cfg, session.camera.rate_hz)}
    return _Plan(reference, ex_kwargs, q_start, q_home, T_fix, rolls, as_learnt, hold)


def run_stitches(
    session: Session,
    model: TaskModel,
    config: SewingConfig | None = None,
    progress: ProgressFn | None = None,
    on_stitch: StitchHook | None = None,
) -> SewingResult:
    """Reproduce ``config.stitches`` stitches in a calibrated session with its holders registered (see
    the module docstring).

    Parameters
    ----------
    session : Session
    model : TaskModel
    config : SewingConfig, optional
    progress : callable, optional
        Called with a line of text as each stitch starts.
    on_stitch : callable, optional
        Called after each stitch as ``on_stitch(outcome, results, truth)``: the :class:`StitchOutcome`,
        the executor's :class:`~visuoteach.control.executor.ExecutionResult` of each primitive run (in
        order; empty when the stitch failed before the executor started), and the ground truth logged
        every tick (:data:`~visuoteach.experiments.harness.TruthLog`; empty without ground truth). For
        recording the executed trajectories (``visuoteach reproduce``).
    """
    cfg = config or SewingConfig()
    if session.rig is None:
        raise InvalidInputError("sewing: the session's rig is not calibrated")
    missing = [a for a in session.roles.holders if a not in session.registrations]
    if missing:
        raise InvalidInputError(f"sewing: robots {missing} are not registered")
    session.check_registrations(list(session.roles.holders))
    harness = session.harness if session.harness is not None else LabHarness()
    tap = _FrameTap(harness.vision_frames(session.camera))
    source = VisionSource(tap, session.rig, [session.tools[t] for t in session.roles.tracked])  # type: ignore[arg-type]
    harness.begin_run(session.roles, cfg.scatter, cfg.fault)
    outcomes = []
    try:
        plan = _plan(session, model, cfg, harness)
        margin = reference_clearance(session, plan.reference)
        if progress is not None and margin:
            worst = min(margin, key=margin.get)
            learnt = min(plan.learnt_clearance_m.values()) if plan.learnt_clearance_m else float("nan")
            progress(
                f"the needle path clears the wall by {1e3 * margin[worst]:.3f} mm at its closest ({worst}; "
                f"as learnt {1e3 * learnt:.3f} mm; {plan.design_hold}): the margin a reproduction's needle "
                "error must fit in"
            )
        for i in range(cfg.first, cfg.first + cfg.stitches):
            pair = i % len(session.design.pairs)
            if progress is not None:
                progress(f"stitch {i + 1 - cfg.first}/{cfg.stitches} (index {i}, pair {pair})")
            outcome, results, truth = _stitch(session, harness, tap, source, plan, cfg, i, pair)
            outcomes.append(outcome)
            if on_stitch is not None:
                on_stitch(outcome, results, truth)
    finally:
        source.close()
        harness.end_run()
    demo_T = float(sum(p.demo_duration_s for p in model.primitives))
    return SewingResult(tuple(outcomes), cfg, demo_T, margin, plan.learnt_clearance_m, plan.design_hold)


def refused(config: SewingConfig, model: TaskModel, why: str, n_pairs: int) -> SewingResult:
    """The result of a run refused before its first stitch: each of its stitches failed, ``why``."""
    stitches = []
    for i in range(config.first, config.first + config.stitches):
        pair = i % n_pairs
        stitches.append(_failed(i, pair, config, "refused", why, "before the first stitch", (np.nan, np.nan), ""))
    return SewingResult(tuple(stitches), config, float(sum(p.demo_duration_s for p in model.primitives)))


def _failed(i: int, pair: int, cfg: SewingConfig, reason: str, detail: str, where: str, offset, grasp_source):
    return StitchOutcome(
        index=i, pair=pair, success=False, reason=reason, detail=detail, failed_primitive=where,
        cycle_time_s=float("nan"), primitive_durations_s=(), seeds={"stitch": [cfg.seed, i]},
        grasp_offset_rad=offset, grasp_source=grasp_source, check=None, max_tracking_error_m={},
    )  # fmt: skip


def _stitch(session: Session, harness, tap, source, plan: _Plan, cfg: SewingConfig, i: int, pair: int):
    """One stitch: its set-up, its primitives, its verdict. Returns ``(outcome, results, truth)``."""
    from visuoteach.control.executor import Executor
    from visuoteach.experiments.trajectory import measure_pose

    roles, clock, robots = session.roles, session.clock, session.robots
    holder = roles.initial_holder or roles.tools[0]
    rng = np.random.default_rng([cfg.seed, i])
    harness.begin_stitch(cfg.seed, i)
    # The set-up of the stitch: the holders at their start postures with the jaws that will take the needle
    # open, the pair presented, a needle loaded in the initial holder's jaws.
    harness.clear_object()
    for robot, tool in roles.holders.items():
        if tool != holder:
            robots[robot].set_jaw(False)
    # The holders wait at home, clear of the cameras' view of the task frame's body, while it is presented
    # and measured: at their start postures, beside the slot, their prisms can hide it (seed 555: the
    # mandrel's prism behind both drivers', no pose in 2 s).
    for robot in roles.holders:
        go_to(robots[robot], clock, plan.q_home[robot])
    dT = se3.from_rotvec(rng.normal(0, cfg.mandrel_rad, 3), rng.normal(0, cfg.mandrel_m, 3))
    if roles.fixture is not None:
        fix = robots[roles.fixture[0]]
        go_to(fix, clock, plan.q_start[roles.fixture[0]])
        try:
            present_slot_pair(fix, clock, session.design, pair, plan.T_fixture_home @ dT)
        except (JointLimitError, UnreachableError) as exc:
            reason = "joint limit" if isinstance(exc, JointLimitError) else "unreachable"
            where = f"presenting the slot pair (arm {roles.fixture[0]})"
            return _failed(i, pair, cfg, reason, str(exc), where, (float("nan"), float("nan")), ""), [], []
    # The task frame: the body's pose measured once, now, while the fixture holds it still through the
    # stitch and nothing hides it (the robust mean of 10 tracked frames). Read afresh at each primitive's
    # start it was the pose of a single frame, and at some starts a driver beside the slot hid the mandrel.
    try:
        T_cam_mandrel = measure_pose(session, source, roles.task_frame, timeout_s=2.0)
    except InvalidInputError as exc:
        where = f"measuring the {roles.task_frame} (holders at home)"
        return _failed(i, pair, cfg, "tracking lost", str(exc), where, (float("nan"), float("nan")), ""), [], []
    T_cam_slot = T_cam_mandrel @ session.design.T_mandrel_stitch(pair) @ se3.inv(session.design.T_mandrel_stitch(0))
    starts = _registered_starts(session, plan, T_cam_slot)
    q_start = harness.start_postures({r: q for r, (q, _) in starts.items()}, plan.rolls)
    how = {r: h for r, (_, h) in starts.items()}
    for robot in roles.holders:
        go_to(robots[robot], clock, q_start[robot])
    robots[roles.robot_of(holder)].set_jaw(True)
    offset = harness.load_object(holder, rng)
    # The holder shows the needle to the cameras, away from the mandrel, and comes back to its start.
    if cfg.measure_grasp:
        grasp, grasp_source = show_needle_by_robot(
            session, tap, source, q_start[roles.robot_of(holder)], session.needle
        )
    else:
        grasp, grasp_source = session.needle.T_tool_needle(), "nominal (not measured)"
    ex = Executor(
        {r: robots[r] for r in roles.holders},
        clock,
        source,
        tools=roles.holders,
        T_cam_base={r: session.T_cam_base(r) for r in roles.holders},
        T_ee_tool=session.mounts(list(roles.holders)),
        servo=cfg.servo,
        **plan.executor_kwargs,
    )
    harness.task_started(i, clock.now())
    harness.truth_start()
    prim_out, results, jaws = _primitives(ex, plan, source, roles, T_cam_slot, {roles.robot_of(holder): grasp}, clock)
    truth = harness.truth_stop()
    jaw_events = [ToolEvent(t, roles.holders[r], st) for t, r, st in jaws]
    check = harness.judge(truth, jaw_events, pair, cfg.tolerances)
    outcome = replace(_judged(i, pair, prim_out, check, cfg, offset, grasp_source), start_postures=how)
    return outcome, results, list(truth or [])


def _registered_starts(session: Session, plan: _Plan, T_cam_slot) -> dict[str, tuple[NDArray[np.float64], str]]:
    """The holders' planned start postures moved onto their registrations and the task frame measured
    for this stitch, each with how it was found (:func:`~visuoteach.experiments.postures.registered_start_q`)."""
    roles = session.roles
    q = {}
    for robot, tool in roles.holders.items():
        grasp = nominal_grasp(session.needle, receiver=tool != roles.initial_holder)
        q[robot] = registered_start_q(
            session.robots[robot], plan.reference, grasp, plan.q_start[robot], session.T_cam_base(robot),
            session.T_ee_tool(robot), T_cam_slot,
        )  # fmt: skip
    return q


def _primitives(ex, plan: _Plan, source, roles, T_cam_slot, grasps: dict, clock):
    """The task's primitives in turn until one aborts; the grasps follow the handovers."""
    from visuoteach.control.reference import TaskReference

    prim_out, results = [], []
    jaw_state = {r: roles.initial_states()[t] for r, t in roles.holders.items()}  # as the stitch starts
    jaws: tuple = ()
    for prim in plan.reference.primitives:
        res = ex.run(TaskReference((prim,)), frames={roles.task_frame: T_cam_slot}, grasps=grasps)
        out, jaws = res.outcomes[0], res.jaw_events
        prim_out.append(out)
        results.append(res)
        if not out.ok:
            break
        grasps = handover_grasps(
            prim, res, jaws, source, grasps, jaw_state, plan.executor_kwargs["jaw_wait_s"], clock.now(),
            roles.holders,
        )  # fmt: skip
    return prim_out, results, jaws


def _judged(i, pair, prim_out, check: StitchResult | None, cfg: SewingConfig, offset, grasp_source) -> StitchOutcome:
    durations = tuple(o.duration_s for o in prim_out)
    cycle = float(prim_out[-1].t_end - prim_out[0].t_start) if prim_out else float("nan")
    max_err: dict[str, float] = {}
    for o in prim_out:
        for r, e in o.max_tracking_error_m.items():
            max_err[r] = max(max_err.get(r, 0.0), float(e))
    bad = next((o for o in prim_out if not o.ok), None)
    if bad is not None:
        success, reason, detail, where = False, EXECUTOR_REASONS.get(bad.reason, bad.reason), bad.detail, bad.name
    elif check is not None:
        success, reason, detail, where = check.success, check.reason, check.detail, None
    else:
        success, reason, detail, where = True, None, "completed; not judged (no ground truth)", None
    return StitchOutcome(
        index=i, pair=pair, success=success, reason=reason, detail=detail, failed_primitive=where,
        cycle_time_s=cycle, primitive_durations_s=durations, seeds={"stitch": [cfg.seed, i]},
        grasp_offset_rad=offset, grasp_source=grasp_source, check=check, max_tracking_error_m=max_err,
    )  # fmt: skip


def handover_grasps(
    prim,
    res,
    jaw_events: Sequence[tuple[float, str, str]],
    source: VisionSource,
    grasps: dict,
    jaws: dict[str, str],
    jaw_wait_s: float,
    t_end: float,
    tools: Mapping[str, str] | None = None,
) -> dict:
    """After a primitive in which both jaws were closed, the grasp of the driver that keeps the needle:
    while both hold it rigidly, ``T_new_needle = inv(T_cam_new) @ T_cam_old @ T_old_needle`` from the
    tracked poses, averaged (robust mean) over the frames both tools were seen in from the last jaw closing
    (plus ``jaw_wait_s``, the jaws' travel) to ``t_end``, as learning averages it over the demonstrations'
    hand-overs (:func:`visuoteach.demo.frames.grasps`). From one frame, as it was, the two tools' tracking
    errors carried 0.2-0.9 mm to B's needle tip (seed 0, 8 stitches). ``res``: the primitive's
    :class:`~visuoteach.control.executor.ExecutionResult`; ``jaw_events``: the jaw commands ``(t, robot,
    state)`` so far; ``jaws``: each robot's jaw state so far, updated here with the primitive's
    commands; ``tools``: each robot's tool (the roles' holders; default A and B with the two drivers).
    Without a common frame in the window, the latest poses of ``source``."""
    tools = dict(tools or {"A": "driver_a", "B": "driver_b"})
    for tr in prim.tracks:
        for state in (tr.jaw_start, tr.jaw_end):
            if state is not None:
                jaws[tr.robot] = state
    closed = {r for r, st in jaws.items() if st == "closed"}
    if len(grasps) != 1 or closed != set(tools) or len(tools) != 2:
        return grasps
    ((old, T_old),) = grasps.items()
    new = next(r for r in tools if r != old)
    t_closed = max((t for t, _, st in jaw_events if st == "closed"), default=-np.inf)
    mo, mn = res.measurements.get(old), res.measurements.get(new)
    if mo is not None and mn is not None and len(mo.t) and len(mn.t):
        lo = t_closed + jaw_wait_s
        io = np.flatnonzero((mo.t >= lo) & (mo.t <= t_end))
        jn = np.searchsorted(mn.t, mo.t[io])
        ok = jn < len(mn.t)
        io, jn = io[ok], jn[ok]
        same = np.abs(mn.t[jn] - mo.t[io]) < 1e-6  # the same stereo frame
        io, jn = io[same], jn[same]
        if len(io):
            G = se3.inv(mn.T_cam_tool[jn]) @ mo.T_cam_tool[io] @ T_old
            return {old: T_old, new: se3.mean(G, robust=len(io) >= 3)}
    po, pn = source.latest.get(tools[old]), source.latest.get(tools[new])
    if po is None or pn is None or not (po.ok and pn.ok):
        return {**grasps, new: T_old}  # nothing better; the executor will hold for vision anyway
    return {old: T_old, new: se3.inv(pn.T_cam_tool) @ po.T_cam_tool @ T_old}
