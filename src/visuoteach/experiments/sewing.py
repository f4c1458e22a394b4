"""Task 2 of the paper: bimanual sewing, demonstrated by a person seen by the cameras, reproduced by robots.

**Demonstrations** (:func:`record_demonstrations`): the demonstration variant of the cell (hand-held
drivers, the mandrel on a stand). Each demonstration is one cycle of the simulated person
(:func:`~visuoteach.sim.demonstrate`) on slot pair 0, played onto the cell's free bodies; the stereo
frames the cameras deliver are tracked by the real :class:`~visuoteach.vision.tracker.Tracker` through a
calibrated rig, and written with :class:`~visuoteach.demo.recording.Recorder` (tool poses, the person's
jaw events, metadata with the initial states, the object ``"needle"``, the task frame ``"mandrel"`` and
the grasp of driver A: the design's nominal one, or with ``measure_grasp`` the one measured by
:func:`~visuoteach.vision.needle.detect_needle_grasp` where the person first shows the needle to the
cameras, :func:`needle_view_pose`). :func:`learn_demonstrations` reads them
back and fits the :class:`~visuoteach.learn.TaskModel`.
All demonstrations are on pair 0: the learnt references are relative to that pair's stitch frame, which
the design file maps to any other pair.

**Reproduction** (:func:`run_stitches`): the robots cell, calibrated and registered by
:mod:`visuoteach.experiments.session`. Per stitch: drivers A and B go to their start postures; arm C
presents the slot pair (:func:`~visuoteach.sim.robot.present_slot_pair`) from a home pose perturbed a
little (the mandrel pose varies); the needle is put in A's jaws with a random grasp offset (with
``SewingConfig.measure_grasp``, A shows it to the cameras at :func:`needle_view_pose`, away from the
mandrel, whose slots' bright strips pass for wire, the grasp is measured there by vision and A returns to
its start; by default the nominal grasp is assumed, see there); the executor runs the five primitives
of :func:`~visuoteach.control.taskref.task_reference`
under servoing, in the frame ``T_cam_mandrel @ T_mandrel_stitch(pair) @ inv(T_mandrel_stitch(0))`` from
the tracked mandrel. Between primitives the grasps follow the handovers (the new holder's grasp from the
two drivers' tracked poses while both hold the needle). The needle passes between the drivers as the
simulated jaws open and close (a cell hook); the ground truth (needle, mandrel, drivers) is logged every
tick and judged by :func:`~visuoteach.sim.check_stitch`. An executor abort fails the stitch with the
executor's reason (:data:`EXECUTOR_REASONS`). Seeds per stitch (grasp, mandrel pose, camera noise) are
recorded in the result.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from visuoteach.control.pbvs import ServoLimits
from visuoteach.demo.events import ToolEvent
from visuoteach.demo.recording import Recorder
from visuoteach.errors import InvalidInputError
from visuoteach.experiments.session import Session, VisionSource
from visuoteach.geometry import se3
from visuoteach.learn.task import TaskModel, fit_task
from visuoteach.sim import SewingTolerances, StitchResult, check_stitch, demonstrate
from visuoteach.sim.cell import JAW_OPEN_RAD, JAW_SPEED_RAD_S
from visuoteach.sim.layout import T_WORLD_MANDREL
from visuoteach.vision.camera import StereoRig
from visuoteach.vision.needle import NeedleNotFoundError, detect_needle_grasp

__all__ = [
    "EXECUTOR_REASONS",
    "SEWING_JAW_WAIT_S",
    "SEWING_SERVO_LIMITS",
    "DemoRecord",
    "ExperimentConfig",
    "SewingConfig",
    "SewingResult",
    "StitchOutcome",
    "executor_settings",
    "flange_roll_range",
    "learn_demonstrations",
    "merge_results",
    "needle_view_pose",
    "nominal_grasp",
    "plot_results",
    "record_demonstrations",
    "run_experiment",
    "run_stitches",
    "run_stitches_fresh",
    "run_stitches_shared",
    "start_posture",
    "stitch_shares",
    "summarise",
    "task_start_q",
    "usable",
]

ProgressFn = Callable[[str], None]
StitchHook = Callable[["StitchOutcome", list, list], None]
DEMO_TOOLS = ("driver_a", "driver_b", "mandrel")


@dataclass(frozen=True)
class DemoRecord:
    """One recorded demonstration.

    Attributes
    ----------
    path : Path
        The recording (bag directory).
    seed : int
        Seed of the simulated person.
    duration_s : float
        Length of the cycle (s).
    grasp_source : str
        ``"vision"``, or ``"nominal (why)"`` when vision did not find the needle and the design's grasp
        was recorded.
    grasp_error_m, grasp_error_rad : float
        The recorded grasp of driver A against the true one (needle origin distance, angle).
    grasp_residual_px : float
        The grasp fit's RMS residual (pixels), NaN when not found.
    tracking_error_m : dict of str to float
        Per tool, the median distance of the tracked poses from the truth at their capture times (m).
    lost_fraction : dict of str to float
        Per tool, the fraction of frames without a pose.
    """

    path: Path
    seed: int
    duration_s: float
    grasp_source: str
    grasp_error_m: float
    grasp_error_rad: float
    grasp_residual_px: float
    tracking_error_m: dict[str, float] = field(default_factory=dict)
    lost_fraction: dict[str, float] = field(default_factory=dict)


def record_demonstrations(
    session: Session,
    rig: StereoRig,
    out_dir: str | Path,
    n_demos: int,
    *,
    seed: int = 0,
    pair: int = 0,
    measure_grasp: bool = False,
    progress: ProgressFn | None = None,
) -> list[DemoRecord]:
    """Record ``n_demos`` demonstrations seen by the cameras of a demonstration-cell session.

    Parameters
    ----------
    session : Session
        Of ``sewing_cell("demonstration")``.
    rig : StereoRig
        The calibrated rig (:func:`~visuoteach.experiments.session.calibrate_rig`).
    out_dir : path
        Recordings go to ``out_dir/demo_<k>``.
    n_demos : int
    seed : int
        Demonstration ``k`` is the person's cycle with seed ``seed + k``.
    pair : int
        The slot pair sewn.
    measure_grasp : bool
        The person shows the needle to the cameras before each demonstration and the grasp vision measures
        there is recorded; False (the default, as :attr:`SewingConfig.measure_grasp`): the design's nominal
        grasp is recorded. Learning and the reproduction must agree on this (see there).
    """
    if n_demos < 1:
        raise InvalidInputError(f"record demonstrations: n_demos must be >= 1, got {n_demos}")
    cell, camera = session.cell, session.camera
    if cell.arms:
        raise InvalidInputError("record demonstrations: needs the demonstration cell (hand-held tools)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    source = VisionSource(camera, rig, [session.tools[t] for t in DEMO_TOOLS])
    T_cam_world = se3.inv(camera.T_world_camera("left"))
    records = []
    try:
        for k in range(n_demos):
            if progress is not None:
                progress(f"demonstration {k + 1}/{n_demos}")
            demo = demonstrate(cell.design, cell.needle, 1, T_WORLD_MANDREL, seed=seed + k, pairs=[pair])
            records.append(_record_one(session, source, demo, T_cam_world, out / f"demo_{k}", seed + k, measure_grasp))
    finally:
        source.close()
    return records


def _record_one(
    session: Session, source: VisionSource, demo, T_cam_world, path: Path, seed: int, measure_grasp: bool = False
) -> DemoRecord:
    cell, camera = session.cell, session.camera
    # The person first shows the needle in A's jaws to the cameras, held up in front of them (where the
    # wire is seen against the table, not across the mandrel's slots), as a cell measures the grasp.
    if measure_grasp:
        shown = _show_needle_by_hand(session, source, demo, T_cam_world)
    else:
        shown = (cell.needle.T_tool_needle(), "nominal (not measured)", float("nan"))
    # Start on the next camera period, after the frames of the previous demonstration are out.
    t0 = float(np.ceil((cell.t + 0.3) * 10.0) / 10.0)
    for name, T in demo.bodies().items():
        cell.play(name, demo.times + t0, T)
    cell.schedule_jaws([ToolEvent(e.t + t0, e.tool, e.state) for e in demo.events])
    cell.advance_to(t0 - 0.15)
    while camera.poll() is not None:  # frames of the hand-over from the previous demonstration
        pass
    source.tracker.reset()
    t_end = t0 + float(demo.times[-1])
    poses, first_frame = [], None
    n_frames = 0
    while True:
        cell.advance_to(cell.t + 0.005)
        while (frame := camera.poll()) is not None:
            if frame.left.t_capture < t0:
                continue
            if frame.left.t_capture > t_end:
                break
            n_frames += 1
            got = source.tracker.step(frame)
            if first_frame is None:
                first_frame = (frame, {p.tool: p for p in got})
            poses.extend(got)
        if cell.t > t_end + camera.config.latency_s + 2.0 / camera.config.rate_hz:
            break
    for name in demo.bodies():
        cell.stop(name)
    # The grasp, measured where the person showed the needle (the paper detects it at the start of each
    # cycle). Not on the first frame: there the wire crosses the mandrel's slots, whose bright strips
    # pass for wire. When vision does not find it, the design's nominal grasp is recorded instead, and
    # the metadata says so.
    grasp, grasp_source, g_res = shown
    true = demo.T_tool_needle_a[0]
    g_err = float(se3.translation_distance(grasp, true))
    g_rad = float(se3.rotation_angle(grasp, true))
    t_grasp = first_frame[0].left.t_capture if first_frame is not None else t0
    grasps = [{"t": float(t_grasp), "tool": "driver_a", "T_tool_object": grasp}]
    meta = {
        "task": "sewing",
        "rig": "simulated stereo rig",
        "initial_states": dict(demo.initial_states),
        "initial_holder": demo.initial_holder,
        "object": "needle",
        "task_frame": "mandrel",
        "grasps": grasps,
        "grasp_source": grasp_source,
        "sim_seed": seed,
    }
    with Recorder(path, list(DEMO_TOOLS), meta) as rec:
        events = [ToolEvent(e.t + t0, e.tool, e.state) for e in demo.events]
        merged = sorted([(p.t, 0, p) for p in poses] + [(e.t, 1, e) for e in events], key=lambda x: (x[0], x[1]))
        for _, kind, item in merged:
            if kind == 0:
                if item.ok:
                    rec.write_pose(item)
            else:
                rec.write_event(item)
    # Tracking against the truth at the capture times.
    err, lost = {}, {}
    for tool in DEMO_TOOLS:
        mine = [p for p in poses if p.tool == tool]
        ok = [p for p in mine if p.ok]
        lost[tool] = 1.0 - len(ok) / max(n_frames, 1)
        if ok:
            truth = demo.poses_at(np.array([p.t - t0 for p in ok]))[tool]
            e = se3.translation_distance(np.stack([p.T_cam_tool for p in ok]), T_cam_world @ truth)
            err[tool] = float(np.median(e))
        else:
            err[tool] = float("nan")
    return DemoRecord(path, seed, float(demo.times[-1]), grasp_source, g_err, g_rad, g_res, err, lost)


#: Detector settings for the simulated cell's renders (sharp, one-pixel wire; the jaws' bright faces beside
#: it): see :func:`~visuoteach.vision.needle.detect_needle_grasp`.
SIM_NEEDLE_DETECTION = {"jaws_m": (0.0018, 0.012), "grow_threshold": 0.15}


def body_mask_m(tool, margin_m: float = 0.0) -> tuple[float, float, float] | None:
    """``(radius, near, far)`` (m) of a driver's marker prism about its axis behind the tool origin, for
    :func:`~visuoteach.vision.needle.detect_needle_grasp`'s ``body_m``: the prism's circumradius and extent
    along ``-z`` from its :class:`~visuoteach.vision.tools.ToolBody`, ``margin_m`` around (the mask adds
    2 px; 1 mm more hid wire near the tail: slip error median 0.038 rad against 0.024, 8 grasps). None for
    a tool without a prism on its axis."""
    prism = tool.prism
    if prism is None:
        return None
    centre = -float(tool.T_tool_body[2, 3])
    if centre <= 0.0 or np.linalg.norm(tool.T_tool_body[:2, 3]) > 1e-6:
        return None
    r = prism.apothem_m / np.cos(np.pi / prism.faces) + margin_m
    half = 0.5 * prism.length_m + margin_m
    return (float(r), max(centre - half, 0.0), centre + half)


def needle_view_pose(
    rig: StereoRig,
    distance_m: float = 0.14,
    below_rad: float = 0.1,
    from_edge_on_rad: float = float(np.radians(40.0)),
    shaft_azimuth_rad: float = float(np.radians(35.0)),
    needle_radius_m: float = 0.004,
) -> NDArray[np.float64]:
    """Where a driver shows its needle to the cameras (``T_cam_tool``, left camera frame), shape (4, 4).

    The needle's centre (of its nominal grasp, ``needle_radius_m`` from the jaws) sits on the rig's
    midline, ``distance_m`` from the cameras and ``below_rad`` below their axes, where both views see
    it against the table, away from the mandrel and the arms. The driver's axis (the needle's normal)
    is ``pi/2 + from_edge_on_rad`` from the line of sight, pointing towards the cameras, so that the
    marker body, 60 mm back along the shaft, is farther away than the needle and in both views; the
    shaft recedes to the left and up by ``shaft_azimuth_rad``; the needle hangs from the jaws across the
    line of sight. Close and oblique, the arc is ~35 px long, its tip end shows the slip and its plane's
    tilt moves the tip by about a pixel per degree. Chosen on the simulated cell (tilt and tip errors
    over 10-16 random grasps, tracked driver) against edge-on views at 0.14 m (slip unobserved: 0.035
    rad), 50 degrees from edge-on at 0.17 m (tilt p90 1.6 degrees), and views from the needle's front
    (the shaft towards the cameras: the markers then too close and lost).
    """
    mid_x = -0.5 * float(rig.T_right_left[0, 3])
    c = np.array([mid_x, below_rad * distance_m, distance_m])
    los = c / np.linalg.norm(c)
    side = np.array([np.cos(shaft_azimuth_rad), np.sin(shaft_azimuth_rad), 0.0])
    side -= (side @ los) * los
    side /= np.linalg.norm(side)
    a = 0.5 * np.pi + from_edge_on_rad
    z = np.cos(a) * los + np.sin(a) * side
    x = np.cross(los, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    # The needle's centre is at (-r, 0, 0) in the tool frame (the nominal grasp): the jaws are r along x.
    return se3.make(R, c + needle_radius_m * x)


def _show_needle_by_hand(
    session: Session, source: VisionSource, demo, T_cam_world, T_cam_tool_show=None, settle_s: float = 0.25
):
    """The simulated person holds driver A with the needle at ``T_cam_tool_show`` (:func:`needle_view_pose`
    by default; the other bodies at the demonstration's start) until the cameras have seen it;
    ``_detect_grasp`` on the first frame taken there with driver A tracked."""
    cell, camera, rig = session.cell, session.camera, source.tracker.rig
    T_world_cam = se3.inv(T_cam_world)
    T_show = T_world_cam @ (needle_view_pose(rig) if T_cam_tool_show is None else T_cam_tool_show)
    start = {name: T[0] for name, T in demo.bodies().items()}
    start["driver_a"] = T_show
    start["needle"] = T_show @ demo.T_tool_needle_a[0]
    t_show = cell.t
    hold = settle_s + camera.config.latency_s + 4.0 / camera.config.rate_hz
    for name, T in start.items():
        cell.play(name, np.array([t_show, t_show + hold]), np.stack([T, T]))
    source.tracker.reset()
    shown = None
    while cell.t < t_show + hold and shown is None:
        cell.advance_to(cell.t + 0.005)
        while (frame := camera.poll()) is not None:
            got = {p.tool: p for p in source.tracker.step(frame)}
            pose = got.get("driver_a")
            if frame.left.t_capture >= t_show + 1e-6 and pose is not None and pose.ok:
                shown = (frame, got)
    for name in start:
        cell.stop(name)
    return _detect_grasp(rig, shown, "driver_a", cell.needle, session.tools["driver_a"])


def _detect_grasp(rig: StereoRig, first_frame, tool: str, needle, body=None) -> tuple[NDArray[np.float64], str, float]:
    """``(T_tool_needle, source, residual_px)``: vision's grasp on the frame, or the nominal one. ``body``:
    the tool's :class:`~visuoteach.vision.tools.ToolBody`, whose prism is masked (:func:`body_mask_m`)."""
    if first_frame is None:
        return needle.T_tool_needle(), "nominal (no frame)", float("nan")
    frame, got = first_frame
    pose = got.get(tool)
    if pose is None or not pose.ok:
        return needle.T_tool_needle(), f"nominal ({tool} not tracked)", float("nan")
    try:
        g = detect_needle_grasp(
            rig,
            (frame.left.image, frame.right.image),
            pose.T_cam_tool,
            needle,
            tool_covariance=pose.covariance,
            body_m=None if body is None else body_mask_m(body),
            **SIM_NEEDLE_DETECTION,
        )
    except NeedleNotFoundError as exc:
        return needle.T_tool_needle(), f"nominal (vision: {exc})", float("nan")
    return g.T_tool_needle, "vision", float(g.residual_px)


def usable(demo, min_poses: int = 3) -> str | None:
    """Why a read-back demonstration cannot be learnt from (a tool with fewer than ``min_poses`` tracked
    poses in one of its primitives: vision lost it there), or None when it can."""
    from visuoteach.demo.segment import segment

    for seg in segment(demo):
        for tool, t in demo.times.items():
            n = int(np.count_nonzero((t >= seg.t0) & (t <= seg.t1)))
            if n < min_poses:
                return f"{tool} tracked in {n} frames of primitive {seg.index + 1} ({seg.t0:.2f}-{seg.t1:.2f} s)"
    return None


def learn_demonstrations(
    paths: Sequence[str | Path], model_path: str | Path | None = None, **fit_kwargs
) -> tuple[TaskModel, dict[str, str]]:
    """Read the recordings back and learn the task (``fit_kwargs`` go to :func:`~visuoteach.learn.fit_task`),
    saved as JSON to ``model_path`` when given. Recordings in which vision lost a tool for a whole
    primitive are left out (:func:`usable`); returns the model and, per recording left out, why."""
    from visuoteach.demo.recording import read_recording

    demos, dropped = [], {}
    for p in paths:
        d = read_recording(p)
        why = usable(d)
        if why is None:
            demos.append(d)
        else:
            dropped[str(p)] = why
    if len(demos) < 2:
        raise InvalidInputError(f"sewing: fewer than 2 usable demonstrations ({dropped})")
    model = fit_task(demos, **fit_kwargs)
    if model_path is not None:
        model.save(model_path)
    return model, dropped


# -- reproduction ---------------------------------------------------------------------------------------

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
    :data:`SEWING_JAW_WAIT_S`, the vision watchdog counting this camera's periods)."""
    from visuoteach.control.executor import SafetyConfig

    kw = dict(config.executor_kwargs)
    kw.setdefault("safety", SafetyConfig(camera_period_s=1.0 / camera_rate_hz))
    kw.setdefault("limits", SEWING_SERVO_LIMITS)
    kw.setdefault("jaw_wait_s", SEWING_JAW_WAIT_S)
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
        of the frames the cameras take during it (:meth:`~visuoteach.sim.camera.SimCamera.reseed`).
    grasp_slip_rad, grasp_tilt_rad : float
        1-sigma of the needle's grasp offset in A's jaws: along its arc and about the jaws' axis.
    mandrel_m, mandrel_rad : float
        1-sigma of the perturbation of arm C's home flange pose (the mandrel pose).
    servo : bool
    constant_speed : bool
        Run at demonstration speed (no speed schedule).
    tolerances : SewingTolerances or None
        Of the sewing check (its defaults when None).
    fault : {"blackout", "joint_limit"} or None
        A forced fault in the first stitch: the cameras deliver black frames from ``fault_at_s`` into
        primitive 1 on; or arm A starts with joint 7 ``fault_q7_margin_rad`` from the limit the task's
        roll turns it towards.
    fault_at_s : float
    fault_q7_margin_rad : float
    executor_kwargs : dict
        Passed to :class:`~visuoteach.control.executor.Executor`, over the sewing defaults
        (:func:`executor_settings`).
    measure_grasp : bool
        Arm A shows the needle to the cameras before each stitch and the reproduction uses the grasp vision
        measures there (:func:`_show_needle_by_robot`); False, the default: the design's nominal grasp.
        The demonstrations must have been recorded the same way (:func:`record_demonstrations`): the learnt
        needle path is the tracked driver's through the recorded grasp. Off because it costs success here:
        the measurement errs by 0.19 mm at the tip (median, 20 grasps) where the grasps themselves vary by
        1.5 deg of tilt (0.1 mm across the needle's circle), and the demonstrations' and the stitches'
        measurement errors do not cancel (seed 0: 10 of 15 stitches measured, 28 of 30 nominal).
    """

    stitches: int = 8
    first: int = 0
    seed: int = 0
    grasp_slip_rad: float = 0.03
    grasp_tilt_rad: float = float(np.radians(1.5))
    mandrel_m: float = 0.001
    mandrel_rad: float = float(np.radians(0.5))
    servo: bool = True
    constant_speed: bool = False
    tolerances: SewingTolerances | None = None
    fault: str | None = None
    fault_at_s: float = 0.5
    fault_q7_margin_rad: float = 0.1
    executor_kwargs: dict = field(default_factory=dict)
    measure_grasp: bool = False

    def __post_init__(self) -> None:
        if self.stitches < 1 or self.first < 0:
            raise InvalidInputError(f"sewing: need stitches >= 1 and first >= 0, got {self.stitches}, {self.first}")
        if self.fault not in (None, "blackout", "joint_limit"):
            raise InvalidInputError(f"sewing: unknown fault {self.fault!r} (blackout, joint_limit)")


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
        The drawn (slip, tilt) of the needle in A's jaws.
    grasp_source : str
        ``"vision"`` or ``"nominal (why)"``.
    check : StitchResult or None
        The sewing check's verdict on what was done; after an executor abort it judges the partial
        stitch (for diagnosis: how far the needle got, its clearance), the stitch's verdict is the abort.
    max_tracking_error_m : dict of str to float
        Per robot, the largest servo error over the primitives.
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


@dataclass(frozen=True)
class SewingResult:
    """The stitches of a run and its settings."""

    stitches: tuple[StitchOutcome, ...]
    config: SewingConfig
    demo_duration_s: float

    @property
    def success_rate(self) -> float:
        return float(np.mean([s.success for s in self.stitches]))

    @property
    def mean_cycle_time_s(self) -> float:
        done = [s.cycle_time_s for s in self.stitches if s.failed_primitive is None]
        return float(np.mean(done)) if done else float("nan")


class _NeedleHands:
    """Cell hook: the needle passes to the other driver when its holder opens while the other is closed,
    stays where it is (in the fabric) when no driver holds it, and is taken by a driver closing within
    ``grab_m`` of the wire. Logs the ground truth every tick."""

    def __init__(self, cell, grab_m: float = 0.0015):
        self.cell, self.grab_m = cell, grab_m
        self.drivers = ("driver_a", "driver_b")
        self.log: list[tuple] = []
        self.logging = False
        self.enabled = True

    def __call__(self, t: float) -> None:
        if not self.enabled:
            return
        c = self.cell
        h = c.needle_holder
        if h is not None and not c.jaw_closed(h):
            other = [d for d in self.drivers if d != h and c.jaw_closed(d)]
            if other:
                c.attach_needle(other[0])
            else:
                c.release_needle()
        elif h is None:
            for d in self.drivers:
                if c.jaw_closed(d) and self._near(d):
                    c.attach_needle(d)
                    break
        if self.logging:
            self.log.append((t, c.pose("needle"), c.pose("mandrel"), c.pose("driver_a"), c.pose("driver_b")))

    def _near(self, d: str) -> bool:
        c = self.cell
        p = se3.inv(c.pose("needle")) @ c.pose(d)
        rho = float(np.hypot(p[0, 3], p[1, 3]))
        return abs(rho - c.needle.radius_m) < self.grab_m and abs(p[2, 3]) < self.grab_m


class _Tap:
    """The session camera as the reproduction's vision sees it: keeps the last frame (for the grasp
    detection) and blacks frames out in a window when a fault is forced."""

    def __init__(self, camera):
        self.camera = camera
        self.blur_sigma_px = getattr(camera, "blur_sigma_px", None)  # for VisionSource
        self.last = None
        self.black: tuple[float, float] | None = None

    def poll(self):
        f = self.camera.poll()
        if f is None:
            return None
        if self.black is not None and self.black[0] <= f.left.t_capture < self.black[1]:
            black = [dataclasses.replace(fr, image=np.zeros_like(fr.image)) for fr in (f.left, f.right)]
            f = dataclasses.replace(f, left=black[0], right=black[1])
        self.last = f
        return f


def _wait(clock, dt_s: float) -> None:
    clock.sleep_until(clock.now() + dt_s)


def _go_home(session: Session, arm: str, q: NDArray[np.float64], timeout_s: float = 4.0) -> None:
    """Joint move back to a start posture (the arm's servo limits the speed)."""
    robot, clock = session.robots[arm], session.clock
    robot.command_joints(q)
    t_end = clock.now() + timeout_s
    while clock.now() < t_end and np.max(np.abs(robot.state().q - q)) > 1e-5:
        _wait(clock, 0.01)
    robot.rest_q = q.copy()


def _fresh_poses(session: Session, tap: _Tap, source: VisionSource, tool: str, timeout_s: float = 1.0):
    """Poll until a frame exposed from now on has ``tool`` tracked: ``(frame, poses)``, or None."""
    clock = session.clock
    t_from = clock.now()
    t_end = t_from + timeout_s
    while clock.now() < t_end:
        _wait(clock, 0.01)
        if not source.poll():
            continue
        pose = source.latest.get(tool)  # of the last frame polled, tap.last
        if pose is not None and pose.ok and pose.t >= t_from and tap.last is not None:
            return tap.last, dict(source.latest)
    return None


def _show_needle_by_robot(
    session: Session, tap: _Tap, source: VisionSource, q_start: NDArray[np.float64], needle, corrections: int = 2
) -> tuple[NDArray[np.float64], str]:
    """Arm A turns the needle in its jaws towards the cameras at :func:`needle_view_pose` (through a
    waypoint 3 cm back along the shaft from its start, clear of the mandrel), corrects its pose there
    from the tracked driver (look and move, up to ``corrections`` times), the grasp is measured
    (``_detect_grasp``), and A returns to ``q_start``. Returns ``(T_tool_needle, source)``; the nominal
    grasp, with why, when the pose is out of reach or vision does not find the needle."""
    from visuoteach.control.driver import JointLimitError, UnreachableError

    robot, rig = session.robots["A"], session.rig
    T_base_cam = se3.inv(session.T_cam_base("A"))
    T_view = needle_view_pose(rig)

    def solve(T_cam_tool, seeds):
        T_base_ee = T_base_cam @ T_cam_tool @ se3.inv(robot.T_ee_tool)
        for q0 in seeds:
            try:
                return robot.inverse_kinematics(T_base_ee, q0)
            except (JointLimitError, UnreachableError):
                continue
        return None

    T_start = se3.inv(T_base_cam) @ robot.forward_kinematics(q_start) @ robot.T_ee_tool
    q_back = solve(T_start @ se3.make(t=[0.0, 0.0, -0.03]), [q_start])
    q_view = solve(T_view, [q_start + np.eye(7)[6] * d for d in (0.0, -1.5, 1.5, -3.0, 3.0)])
    if q_back is None or q_view is None:
        return needle.T_tool_needle(), "nominal (the needle's viewing pose is out of reach)"
    try:
        _go_home(session, "A", q_back)
        _go_home(session, "A", q_view)
        shown = _fresh_poses(session, tap, source, "driver_a")
        T_cmd = T_view
        for _ in range(corrections):
            if shown is None:
                break
            T_seen = shown[1]["driver_a"].T_cam_tool
            if se3.translation_distance(T_seen, T_view) < 1e-3 and se3.rotation_angle(T_seen, T_view) < 0.02:
                break
            T_cmd = T_view @ se3.inv(T_seen) @ T_cmd
            q = solve(T_cmd, [q_view])
            if q is None:
                break
            _go_home(session, "A", q)
            shown = _fresh_poses(session, tap, source, "driver_a")
        grasp, why, _ = _detect_grasp(rig, shown, "driver_a", needle, session.tools["driver_a"])
    finally:
        _go_home(session, "A", q_back)
        _go_home(session, "A", q_start)
    return grasp, why


def run_stitches(
    session: Session,
    model: TaskModel,
    config: SewingConfig | None = None,
    progress: ProgressFn | None = None,
    on_stitch: StitchHook | None = None,
) -> SewingResult:
    """Reproduce ``config.stitches`` stitches in a calibrated session with arms A and B registered (see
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
        every tick as ``(t, T_world_needle, T_world_mandrel, T_world_driver_a, T_world_driver_b)`` tuples.
        For recording the executed trajectories (``visuoteach reproduce``).
    """
    from visuoteach.control.driver import JointLimitError, UnreachableError
    from visuoteach.control.executor import Executor
    from visuoteach.control.reference import TaskReference
    from visuoteach.control.taskref import task_reference
    from visuoteach.experiments.trajectory import measure_pose
    from visuoteach.sim.robot import present_slot_pair

    cfg = config or SewingConfig()
    ex_kwargs = executor_settings(cfg, session.camera.config.rate_hz)
    if session.rig is None:
        raise InvalidInputError("sewing: the session's rig is not calibrated")
    missing = [a for a in ("A", "B") if a not in session.registrations]
    if missing:
        raise InvalidInputError(f"sewing: robots {missing} are not registered")
    cell, clock, design, needle = session.cell, session.clock, session.cell.design, session.cell.needle
    tap = _Tap(session.camera)
    source = VisionSource(tap, session.rig, [session.tools[t] for t in DEMO_TOOLS])  # type: ignore[arg-type]
    hands = _NeedleHands(cell)
    cell.add_hook(hands)
    q_home = {a: cell.arms[a].q_home.copy() for a in ("A", "B", "C")}
    robot_c = session.robots["C"]
    T_c_home = robot_c.forward_kinematics(q_home["C"])
    reference = task_reference(model, {"driver_a": "A", "driver_b": "B"}, constant_speed=cfg.constant_speed)
    rolls = {}
    for a in ("A", "B"):
        r = session.robots[a]
        grasp = nominal_grasp(needle, a)
        tool = {"A": "driver_a", "B": "driver_b"}[a]
        learnt = {k: p.streams[tool].T_tool_subject for k, p in enumerate(model.primitives) if tool in p.streams}
        rolls[a] = flange_roll_range(reference, a, r.T_ee_tool, grasp, learnt)
        q_home[a] = task_start_q(r, reference, grasp, q_home[a], rolls[a])
    if cfg.fault == "joint_limit":
        # Joint 7 started where the insert's roll drives it through its limit.
        lo7, hi7 = session.robots["A"].joint_limits[6]
        lo, hi = rolls["A"]
        q_home["A"][6] = hi7 - cfg.fault_q7_margin_rad if hi > -lo else lo7 + cfg.fault_q7_margin_rad
    T_ms0_inv = se3.inv(design.T_mandrel_stitch(0))
    outcomes = []
    try:
        for i in range(cfg.first, cfg.first + cfg.stitches):
            pair = i % len(design.pairs)
            if progress is not None:
                progress(f"stitch {i + 1 - cfg.first}/{cfg.stitches} (index {i}, pair {pair})")
            rng = np.random.default_rng([cfg.seed, i])
            if hasattr(session.camera, "reseed"):
                session.camera.reseed(cfg.seed, i)  # this stitch's camera noise
            # The set-up of the stitch: drivers at their start postures, the pair presented, a needle
            # loaded in A's jaws with a grasp that differs from the nominal one.
            cell.release_needle()
            cell.set_jaw("driver_b", False)
            for a in ("A", "B"):
                _go_home(session, a, q_home[a])
            dT = se3.from_rotvec(rng.normal(0, cfg.mandrel_rad, 3), rng.normal(0, cfg.mandrel_m, 3))
            _go_home(session, "C", q_home["C"])
            try:
                present_slot_pair(robot_c, clock, design, pair, T_c_home @ dT)
            except (JointLimitError, UnreachableError) as exc:
                reason = "joint limit" if isinstance(exc, JointLimitError) else "unreachable"
                failed = StitchOutcome(
                    i,
                    pair,
                    False,
                    reason,
                    str(exc),
                    "presenting the slot pair (arm C)",
                    float("nan"),
                    (),
                    {"stitch": [cfg.seed, i]},
                    (float("nan"), float("nan")),
                    "",
                    None,
                    {},
                )
                outcomes.append(failed)
                if on_stitch is not None:
                    on_stitch(failed, [], [])
                continue
            slip, tilt = rng.normal(0, cfg.grasp_slip_rad), rng.normal(0, cfg.grasp_tilt_rad)
            T_grasp = se3.from_rotvec([0.0, tilt, 0.0]) @ needle.T_tool_needle(needle.grasp_angle_rad + slip)
            cell.set_jaw("driver_a", True)
            cell.attach_needle("driver_a", T_grasp)
            # A shows the needle to the cameras, away from the mandrel, and comes back to its start.
            if cfg.measure_grasp:
                grasp_a, grasp_source = _show_needle_by_robot(session, tap, source, q_home["A"], needle)
            else:
                grasp_a, grasp_source = needle.T_tool_needle(), "nominal (not measured)"
            # The task frame: the mandrel's pose measured once, now, while arm C holds it still through the
            # stitch (the robust mean of 10 tracked frames). Read afresh at each primitive's start it was
            # the pose of a single frame, and at some starts a driver beside the slot hid the mandrel.
            try:
                T_cam_mandrel = measure_pose(session, source, "mandrel", timeout_s=2.0)
            except InvalidInputError as exc:
                failed = StitchOutcome(
                    i, pair, False, "tracking lost", str(exc), "measuring the mandrel", float("nan"), (),
                    {"stitch": [cfg.seed, i]}, (slip, tilt), grasp_source, None, {},
                )  # fmt: skip
                outcomes.append(failed)
                if on_stitch is not None:
                    on_stitch(failed, [], [])
                continue
            T_cam_slot = T_cam_mandrel @ design.T_mandrel_stitch(pair) @ T_ms0_inv

            ex = Executor(
                {a: session.robots[a] for a in ("A", "B")},
                clock,
                source,
                tools={"A": "driver_a", "B": "driver_b"},
                T_cam_base={a: session.T_cam_base(a) for a in ("A", "B")},
                servo=cfg.servo,
                **ex_kwargs,
            )
            if cfg.fault == "blackout" and i == cfg.first:
                tap.black = (clock.now() + cfg.fault_at_s, np.inf)
            grasps = {"A": grasp_a}
            hands.log.clear()
            hands.logging = True
            prim_out, results = [], []
            jaw_state = {"A": "closed", "B": "open"}  # as the stitch starts: A holds the needle
            jaws: tuple = ()
            for prim in reference.primitives:
                res = ex.run(TaskReference((prim,)), frames={"mandrel": T_cam_slot}, grasps=grasps)
                out, jaws = res.outcomes[0], res.jaw_events
                prim_out.append(out)
                results.append(res)
                if not out.ok:
                    break
                grasps = _handover_grasps(
                    prim, res, jaws, source, grasps, jaw_state, ex_kwargs["jaw_wait_s"], clock.now()
                )
            hands.logging = False
            tap.black = None
            jaw_events = [ToolEvent(t, {"A": "driver_a", "B": "driver_b"}[r], st) for t, r, st in jaws]
            outcomes.append(
                _judge(i, pair, prim_out, hands.log, jaw_events, design, needle, cfg, (slip, tilt), grasp_source)
            )
            if on_stitch is not None:
                on_stitch(outcomes[-1], results, list(hands.log))
    finally:
        source.close()
        hands.enabled = False
    demo_T = float(sum(p.demo_duration_s for p in model.primitives))
    return SewingResult(tuple(outcomes), cfg, demo_T)


def run_stitches_fresh(
    spec,
    camera_config,
    rig: StereoRig,
    registrations: Mapping,
    model_path: str | Path,
    config: SewingConfig,
    progress: ProgressFn | None = None,
) -> SewingResult:
    """:func:`run_stitches` on a session of its own: the cell of ``spec`` built afresh, given the rig and
    the robots' registrations of a session of the same cell (a worker process's share of a run's stitches,
    :mod:`visuoteach.experiments.worker`).

    Parameters
    ----------
    spec : CellSpec
        The robots cell's spec, as the calibrated session's (same seed: the same as-built errors).
    camera_config : CameraConfig
    rig : StereoRig
    registrations : mapping of str to RobotRegistration
        At least arms A and B.
    model_path : path
        The task model (JSON).
    config : SewingConfig
        Its ``first`` and ``stitches`` choose the share.
    """
    from visuoteach.experiments.session import open_session

    session = open_session(spec, camera_config)
    try:
        session.rig = rig
        session.registrations = dict(registrations)
        return run_stitches(session, TaskModel.load(model_path), config, progress=progress)
    finally:
        session.close()


def stitch_shares(stitches: int, constant: int) -> tuple[int, int]:
    """How many of a run's speed-scheduled and constant-speed stitches a worker process runs beside the
    calibrated session (:func:`run_stitches_fresh`): half of all, rounded down, the constant-speed ones
    first and the scheduled ones from the end of the run. Never all the scheduled ones: the first stitch
    stays in the calibrated session."""
    w = (stitches + constant) // 2
    wc = min(constant, w)
    return max(0, min(w - wc, stitches - 1)), wc


def merge_results(parts: Sequence[SewingResult], config: SewingConfig) -> SewingResult:
    """One result of a run's stitches that ran in parts (sorted by stitch index), under ``config``."""
    stitches = tuple(sorted((st for p in parts for st in p.stitches), key=lambda st: st.index))
    return SewingResult(stitches, config, parts[0].demo_duration_s)


def run_stitches_shared(
    session: Session,
    model: TaskModel,
    config: SewingConfig,
    constant_stitches: int,
    *,
    spec,
    camera_config,
    model_path: str | Path,
    worker: bool = True,
    chunk: int = 5,
    progress: ProgressFn | None = None,
    on_stitch: Callable[[str, StitchOutcome, list, list], None] | None = None,
) -> tuple[SewingResult, SewingResult | None]:
    """A run's scheduled stitches (``config``) and ``constant_stitches`` at constant speed, half of them in
    a worker process (:func:`stitch_shares`; :mod:`visuoteach.experiments.worker`).

    The worker runs its share in chunks of ``chunk`` stitches, each on a fresh session of the cell of
    ``spec`` with ``session``'s rig and registrations (:func:`run_stitches_fresh`), while this process runs
    the rest in ``session``. Every stitch keeps its own seeds, so the share changes only the cell's history
    before a stitch. A forced fault (``config.fault``) stays in this process: it is the run's first stitch.

    Parameters
    ----------
    session, model, config : as for :func:`run_stitches`
    constant_stitches : int
        Stitches at constant demonstration speed, with the seeds of the scheduled stitches
        ``config.first ...``.
    spec : CellSpec
        ``session``'s cell spec (same seed).
    camera_config : CameraConfig
        ``session``'s camera settings.
    model_path : path
        ``model`` as a file, for the worker.
    worker : bool
        False: every stitch in this process, in order.
    progress : callable, optional
        A line as each stitch starts (the worker's latest appended).
    on_stitch : callable, optional
        ``on_stitch(schedule, outcome, results, truth)`` after each stitch, ``schedule`` ``"variance"`` or
        ``"constant"``; the worker's stitches as each of its chunks ends, with ``results`` and ``truth``
        empty (they stay in the worker).

    Returns
    -------
    (SewingResult, SewingResult or None)
        The scheduled stitches and the constant-speed ones (None without any), each in stitch order.
    """
    from visuoteach.experiments.worker import Worker, report

    const_cfg = dataclasses.replace(config, stitches=max(1, constant_stitches), constant_speed=True)
    w_sched, w_const = stitch_shares(config.stitches, constant_stitches) if worker else (0, 0)
    parts: dict[str, list[SewingResult]] = {"variance": [], "constant": []}
    pool = Worker() if w_sched or w_const else None
    jobs: list = []
    fresh = (spec, camera_config, session.rig, session.registrations, model_path)
    shares = [
        ("constant", const_cfg, const_cfg.first + constant_stitches - w_const, w_const),
        ("variance", config, config.first + config.stitches - w_sched, w_sched),
    ]
    for kind, base, first, n in shares:
        for k in range(first, first + n, chunk):
            c = dataclasses.replace(base, first=k, stitches=min(chunk, first + n - k), fault=None)
            jobs.append((kind, pool.submit(run_stitches_fresh, *fresh, c, report)))

    def say(text: str) -> None:
        beside = pool.latest() if pool is not None else None
        if progress is not None:
            progress(text + (f"; worker: {beside}" if beside else ""))

    def collect(block: bool) -> None:
        while jobs and (block or jobs[0][1].ready()):
            kind, job = jobs.pop(0)
            part = pool.wait(job, lambda m: progress(f"worker: {m}") if progress is not None else None)
            parts[kind].append(part)
            for st in part.stitches:
                if on_stitch is not None:
                    on_stitch(kind, st, [], [])

    def hook(kind: str) -> StitchHook:
        def after(outcome: StitchOutcome, results: list, truth: list) -> None:
            if on_stitch is not None:
                on_stitch(kind, outcome, results, truth)
            collect(block=False)

        return after

    try:
        here = dataclasses.replace(config, stitches=config.stitches - w_sched)
        parts["variance"].append(run_stitches(session, model, here, progress=say, on_stitch=hook("variance")))
        if constant_stitches > w_const:
            if progress is not None:
                progress("constant demonstration speed")
            c = dataclasses.replace(const_cfg, stitches=constant_stitches - w_const)
            parts["constant"].append(run_stitches(session, model, c, progress=say, on_stitch=hook("constant")))
        collect(block=True)
    finally:
        if pool is not None:
            pool.close()
    const = merge_results(parts["constant"], const_cfg) if parts["constant"] else None
    return merge_results(parts["variance"], config), const


def _handover_grasps(
    prim,
    res,
    jaw_events: Sequence[tuple[float, str, str]],
    source: VisionSource,
    grasps: dict,
    jaws: dict[str, str],
    jaw_wait_s: float,
    t_end: float,
) -> dict:
    """After a primitive in which both jaws were closed, the grasp of the driver that keeps the needle:
    while both hold it rigidly, ``T_new_needle = inv(T_cam_new) @ T_cam_old @ T_old_needle`` from the
    tracked poses, averaged (robust mean) over the frames both tools were seen in from the last jaw closing
    (plus ``jaw_wait_s``, the jaws' travel) to ``t_end``, as learning averages it over the demonstrations'
    hand-overs (:func:`visuoteach.demo.frames.grasps`). From one frame, as it was, the two tools' tracking
    errors carried 0.2-0.9 mm to B's needle tip (seed 0, 8 stitches). ``res``: the primitive's
    :class:`~visuoteach.control.executor.ExecutionResult`; ``jaw_events``: the jaw commands ``(t, robot,
    state)`` so far; ``jaws``: each robot's jaw state so far, updated here with the primitive's
    commands. Without a common frame in the window, the latest poses of ``source``."""
    for tr in prim.tracks:
        for state in (tr.jaw_start, tr.jaw_end):
            if state is not None:
                jaws[tr.robot] = state
    closed = {r for r, st in jaws.items() if st == "closed"}
    if len(grasps) != 1 or closed != {"A", "B"}:
        return grasps
    ((old, T_old),) = grasps.items()
    new = "B" if old == "A" else "A"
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
    tool = {"A": "driver_a", "B": "driver_b"}
    po, pn = source.latest.get(tool[old]), source.latest.get(tool[new])
    if po is None or pn is None or not (po.ok and pn.ok):
        return {**grasps, new: T_old}  # nothing better; the executor will hold for vision anyway
    return {old: T_old, new: se3.inv(pn.T_cam_tool) @ po.T_cam_tool @ T_old}


def nominal_grasp(needle, robot: str) -> NDArray[np.float64]:
    """The design grasp ``T_tool_needle`` of a robot's driver: A near the tail, B near the tip from the
    other side of the needle's plane (as the simulated person holds them)."""
    if robot == "A":
        return needle.T_tool_needle()
    return needle.T_tool_needle(np.pi - needle.grasp_angle_rad, flipped=True)


def task_start_q(
    robot, reference, grasp: NDArray[np.float64], q_seed: NDArray[np.float64], roll_range: tuple[float, float]
) -> NDArray[np.float64]:
    """The start posture of a robot for a task: joint positions that put its tool at its first reference
    pose, through the nominal layout (arm C presents every slot pair where pair 0 sits at
    :data:`~visuoteach.sim.layout.T_WORLD_MANDREL`), with the most room for joint 7 to turn over
    ``roll_range`` (:func:`flange_roll_range`); solved from ``q_seed`` with joint 7 seeded 1.5 and 3 rad either
    way, and each solution's wrist flip (:func:`start_posture`). ``start_posture(q_seed)`` when no pose
    is reachable inside the limits. Starting there, the executor's first approach is short and turns the
    flange little, so joint 7's room is what the task itself needs."""
    from visuoteach.control.driver import JointLimitError, UnreachableError

    q_seed = np.asarray(q_seed, dtype=float)
    track = next(
        (tr for prim in reference.primitives for tr in prim.tracks if tr.robot == robot.name and not tr.static),
        None,
    )
    candidates = []
    if track is not None:
        T = track.T_frame_target[0] if track.target == "tool" else track.T_frame_target[0] @ se3.inv(grasp)
        T_base_ee = se3.inv(robot.nominal_T_world_base()) @ T_WORLD_MANDREL @ T @ se3.inv(robot.T_ee_tool)
        for dq7 in (0.0, -1.5, 1.5, -3.0, 3.0):
            try:
                q = robot.inverse_kinematics(T_base_ee, q_seed + np.eye(7)[6] * dq7)
            except (JointLimitError, UnreachableError):
                continue
            candidates += [q, *_wrist_flips(robot, q)]
    if not candidates:
        return start_posture(robot, q_seed, roll_range)[0]
    lim = robot.joint_limits

    def score(q):
        # Enough room for joint 7's roll first, then the other joints away from their limits (the task
        # moves them too), then near the seed (the home posture's elbow).
        margin = float(np.min(np.minimum(q[:6] - lim[:6, 0], lim[:6, 1] - q[:6])))
        return (
            min(_joint7_room(robot, q, roll_range), 0.3) + min(margin, 0.5) - 0.01 * float(np.linalg.norm(q - q_seed))
        )

    return max(candidates, key=score)


def flange_roll_range(
    reference,
    robot: str,
    T_ee_tool: NDArray[np.float64],
    grasp: NDArray[np.float64],
    grasps: Mapping[int, NDArray[np.float64]] | None = None,
) -> tuple[float, float]:
    """The lowest and highest cumulative roll of a robot's flange about its own axis over a task, from
    its start (rad): what its last joint must have room for.

    The flange poses are the reference's tool targets (object targets through the grasp: ``grasps[k]``
    in primitive ``k`` when given, e.g. the learnt ones, else the nominal ``grasp``); the roll is the sum
    of the relative rotations' components about the flange's ``z``.
    """
    rolls = [0.0]
    T_prev = None
    for k, prim in enumerate(reference.primitives):
        g = grasp if grasps is None else grasps.get(k, grasp)
        for tr in prim.tracks:
            if tr.robot != robot or tr.static:
                continue
            T = tr.T_frame_target if tr.target == "tool" else tr.T_frame_target @ se3.inv(g)
            T_fl = T @ se3.inv(T_ee_tool)
            seq = T_fl if T_prev is None else np.concatenate([T_prev[None], T_fl])
            dR = np.swapaxes(seq[:-1, :3, :3], 1, 2) @ seq[1:, :3, :3]
            dz = Rotation.from_matrix(dR).as_rotvec()[:, 2]
            rolls.extend(rolls[-1] + np.cumsum(dz))
            T_prev = T_fl[-1]
    return float(min(rolls)), float(max(rolls))


def start_posture(
    robot, q_home: NDArray[np.float64], roll_range: tuple[float, float], margin_rad: float = 0.1
) -> tuple[NDArray[np.float64], bool]:
    """The start posture of an arm whose last joint must turn over ``roll_range`` (rad) during the task:
    its home posture, or the same flange pose with the spherical wrist flipped (``q5 -/+ pi``,
    ``q6 -> -q6``, ``q7 -/+ pi``) when that leaves joint 7 room for the whole range and joint 5 half a
    radian from its limits (home otherwise); returns it and whether it is the flipped one. (The insert
    rolls the driver about its shaft by a large angle; from the home posture arm A's joint 7 can run
    into its limit.)
    """
    candidates = [np.asarray(q_home, dtype=float).copy(), *_wrist_flips(robot, q_home, margin_rad)]
    best = max(range(len(candidates)), key=lambda k: _joint7_room(robot, candidates[k], roll_range))
    if best > 0 and _joint7_room(robot, candidates[best], roll_range) <= 0:
        best = 0  # neither fits: keep the home posture (and let the executor's check say where it fails)
    return candidates[best], best > 0


def _wrist_flips(robot, q: NDArray[np.float64], margin_rad: float = 0.1) -> list[NDArray[np.float64]]:
    """The same flange pose with the spherical wrist flipped (``q5 -/+ pi``, ``q6 -> -q6``, ``q7 -/+ pi``),
    those inside the joint limits by ``margin_rad``."""
    lim = robot.joint_limits
    q = np.asarray(q, dtype=float)
    out = []
    for sign in (-1.0, 1.0):
        f = q.copy()
        f[4] += sign * np.pi
        f[5] = -f[5]
        f[6] += sign * np.pi
        if np.all(f >= lim[:, 0] + margin_rad) and np.all(f <= lim[:, 1] - margin_rad):
            T, T0 = robot.forward_kinematics(f), robot.forward_kinematics(q)
            if se3.translation_distance(T, T0) < 1e-6 and se3.rotation_angle(T, T0) < 1e-6:
                out.append(f)
    return out


def _joint7_room(robot, q: NDArray[np.float64], roll_range: tuple[float, float]) -> float:
    """Joint 7's room beyond a roll range from ``q`` (rad); a posture with joint 5 near its limit is no better."""
    lim, (lo, hi) = robot.joint_limits, roll_range
    wrist = min(q[4] - lim[4, 0], lim[4, 1] - q[4]) - 0.5
    return float(min(q[6] + lo - lim[6, 0], lim[6, 1] - (q[6] + hi), wrist))


def _judge(i, pair, prim_out, log, jaw_events, design, needle, cfg, offset, grasp_source) -> StitchOutcome:
    durations = tuple(o.duration_s for o in prim_out)
    cycle = float(prim_out[-1].t_end - prim_out[0].t_start) if prim_out else float("nan")
    max_err: dict[str, float] = {}
    for o in prim_out:
        for r, e in o.max_tracking_error_m.items():
            max_err[r] = max(max_err.get(r, 0.0), float(e))
    seeds = {"stitch": [cfg.seed, i]}
    bad = next((o for o in prim_out if not o.ok), None)
    check = _check(log, jaw_events, pair, design, needle, cfg) if len(log) > 1 else None
    if bad is not None:
        reason = EXECUTOR_REASONS.get(bad.reason, bad.reason)
        return StitchOutcome(
            i, pair, False, reason, bad.detail, bad.name, cycle, durations, seeds, offset, grasp_source, check, max_err
        )
    return StitchOutcome(
        i, pair, check.success, check.reason, check.detail, None, cycle, durations, seeds, offset, grasp_source,
        check, max_err,
    )  # fmt: skip


def _check(log, jaw_events, pair, design, needle, cfg) -> StitchResult:
    t, Tn, Tm, Ta, Tb = (np.array(x) if k == 0 else np.stack(x) for k, x in enumerate(zip(*log, strict=True)))
    return check_stitch(
        t,
        Tn,
        Tm,
        pair,
        design,
        needle,
        tool_poses={"driver_a": Ta, "driver_b": Tb},
        events=jaw_events,
        initial_states={"driver_a": "closed", "driver_b": "open"},
        initial_holder="driver_a",
        tolerances=cfg.tolerances,
    )


# -- the whole experiment -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExperimentConfig:
    """Task 2 end to end (``visuoteach experiment sewing``).

    Attributes
    ----------
    demos : int
        Demonstrations recorded (the paper: 5).
    sewing : SewingConfig
        The reproduction (its ``stitches``: the paper's 8).
    constant_stitches : int
        Stitches also run at constant demonstration speed, for the cycle-time comparison.
    camera_rate_hz : float
    cell_seed : int
        Seeds the cells' kinematic errors.
    calibration_views : int
    register_poses : int
    model_path : Path or None
        Reproduce this task model instead of recording and learning one.
    worker : bool
        Run half of the stitches in a second process (:func:`stitch_shares`, :func:`run_stitches_fresh`),
        in chunks of ``worker_chunk``; False: all in this one, in order.
    worker_chunk : int
    """

    demos: int = 5
    sewing: SewingConfig = field(default_factory=SewingConfig)
    constant_stitches: int = 2
    camera_rate_hz: float = 30.0
    cell_seed: int = 0
    calibration_views: int = 12
    register_poses: int = 16
    model_path: Path | None = None
    worker: bool = True
    worker_chunk: int = 5


def run_experiment(
    out_dir: str | Path, config: ExperimentConfig | None = None, progress: ProgressFn | None = None
) -> dict:
    """Record, learn, reproduce, and write ``out_dir/sewing.json`` and the figures; returns the summary.

    Each stitch is also appended to ``out_dir/stitches.jsonl`` as it ends (one JSON object per line: the
    ``per_stitch`` entry of ``sewing.json`` with ``"schedule": "variance"`` or ``"constant"``); those of the
    worker process (``config.worker``), as each of its chunks ends.
    """
    import json

    from visuoteach.experiments.session import calibrate_rig, open_session, register_robots, registration_error
    from visuoteach.learn.plot import plot_task
    from visuoteach.sim import CameraConfig, sewing_cell

    cfg = config or ExperimentConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cam = CameraConfig(rate_hz=cfg.camera_rate_hz)

    def say(msg: str) -> None:
        if progress is not None:
            progress(msg)

    recs, dropped = [], {}
    if cfg.model_path is not None:
        model = TaskModel.load(cfg.model_path)
    else:
        say("demonstration cell: calibrating the rig")
        s = open_session(sewing_cell("demonstration", seed=cfg.cell_seed), cam)
        try:
            rig = calibrate_rig(s, out / "calibration_demo", n_views=cfg.calibration_views)
            recs = record_demonstrations(
                s,
                rig,
                out / "demos",
                cfg.demos,
                seed=cfg.sewing.seed,
                measure_grasp=cfg.sewing.measure_grasp,
                progress=say,
            )
        finally:
            s.close()
        say("learning")
        model, dropped = learn_demonstrations([r.path for r in recs], out / "task.json")
    figures = [str(p) for p in plot_task(model, out / "primitives")]
    say("robot cell: calibrating and registering")
    # One line per stitch as it ends: a long run (the 100-stitch goal) can be watched, and what it
    # measured survives if it is stopped.
    s = open_session(sewing_cell("robots", seed=cfg.cell_seed), cam)
    log = (out / "stitches.jsonl").open("w")
    try:
        calibrate_rig(s, out / "calibration_robots", n_views=cfg.calibration_views)
        src = VisionSource(s.camera, s.rig, [s.tools["driver_a"], s.tools["driver_b"]])
        try:
            register_robots(s, src, ["A", "B"], n_poses=cfg.register_poses)
        finally:
            src.close()
        reg = {a: registration_error(s, a) for a in ("A", "B")}

        def logged(schedule: str, outcome: StitchOutcome, results: list, truth: list) -> None:
            log.write(json.dumps({"schedule": schedule, **_stitch_json(outcome)}, default=float) + "\n")
            log.flush()

        res, const = run_stitches_shared(
            s,
            model,
            cfg.sewing,
            cfg.constant_stitches,
            spec=sewing_cell("robots", seed=cfg.cell_seed),
            camera_config=cam,
            model_path=cfg.model_path if cfg.model_path is not None else out / "task.json",
            worker=cfg.worker,
            chunk=cfg.worker_chunk,
            progress=say,
            on_stitch=logged,
        )
    finally:
        s.close()
        log.close()
    figures += plot_results(res, const, out)
    summary = summarise(res, const, recs, dropped, reg)
    summary["figures"] = figures
    (out / "sewing.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def _stitch_json(st: StitchOutcome) -> dict:
    c = st.check
    return {
        "index": st.index,
        "pair": st.pair,
        "success": st.success,
        "reason": st.reason,
        "detail": st.detail,
        "failed_primitive": st.failed_primitive,
        "cycle_time_s": st.cycle_time_s,
        "primitive_durations_s": list(st.primitive_durations_s),
        "seeds": st.seeds,
        "grasp_offset_rad": list(st.grasp_offset_rad),
        "grasp_source": st.grasp_source,
        "max_tracking_error_m": st.max_tracking_error_m,
        "check": None
        if c is None
        else {
            "success": c.success,
            "reason": c.reason,
            "detail": c.detail,
            "entry_offset_m": list(c.entry_offset_m),
            "exit_offset_m": list(c.exit_offset_m),
            "min_clearance_m": c.min_clearance_m,
        },
    }


def summarise(res: SewingResult, const: SewingResult | None, recs, dropped, reg) -> dict:
    """The machine-readable summary of a run (``sewing.json``)."""
    cycle = res.mean_cycle_time_s
    cycle_c = const.mean_cycle_time_s if const is not None else float("nan")
    return {
        "schema": "visuoteach.sewing",
        "version": 1,
        "stitches": len(res.stitches),
        "successes": int(sum(s.success for s in res.stitches)),
        "success_rate": res.success_rate,
        "failure_reasons": {
            r: sum(1 for s in res.stitches if s.reason == r)
            for r in sorted({s.reason for s in res.stitches if s.reason})
        },
        "demo_duration_s": res.demo_duration_s,
        "cycle_time_s": cycle,
        "cycle_time_constant_s": cycle_c,
        "cycle_time_ratio_to_demo": cycle / res.demo_duration_s,
        "cycle_time_ratio_schedule_to_constant": cycle / cycle_c,
        "primitive_durations_s": _primitive_means(res),
        "primitive_durations_constant_s": _primitive_means(const) if const is not None else [],
        "per_stitch": [_stitch_json(s) for s in res.stitches],
        "per_stitch_constant": [] if const is None else [_stitch_json(s) for s in const.stitches],
        "demonstrations": [
            {
                "path": str(r.path),
                "seed": r.seed,
                "duration_s": r.duration_s,
                "grasp_source": r.grasp_source,
                "grasp_error_m": r.grasp_error_m,
                "tracking_error_m": r.tracking_error_m,
                "lost_fraction": r.lost_fraction,
            }
            for r in recs
        ],
        "dropped_demonstrations": dropped,
        "registration_error": {a: {"m": e[0], "rad": e[1]} for a, e in reg.items()},
        "config": dataclasses.asdict(res.config),
    }


def _primitive_means(res: SewingResult) -> list[float]:
    """Per primitive, the mean clock duration over the stitches that completed it (s; NaN for none)."""
    out = []
    for k in range(5):
        d = [
            s.primitive_durations_s[k]
            for s in res.stitches
            if len(s.primitive_durations_s) > k and (s.failed_primitive is None or len(s.primitive_durations_s) > k + 1)
        ]
        out.append(float(np.mean(d)) if d else float("nan"))
    return out


def plot_results(res: SewingResult, const: SewingResult | None, out_dir: str | Path) -> list[str]:
    """Success per stitch with its reason, and the cycle times with the schedule and at constant speed
    (PNG); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visuoteach.experiments.figures import save_figure

    out = Path(out_dir)
    paths = []
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.35 * len(res.stitches)))
    for st in res.stitches:
        ax.barh(st.index, 1, color="tab:green" if st.success else "tab:red")
        label = "success" if st.success else f"{st.reason} ({st.failed_primitive or 'sewing check'})"
        ax.text(0.02, st.index, f"stitch {st.index + 1}, pair {st.pair}: {label}", va="center", fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.invert_yaxis()
    ax.set_title(f"Task 2: {sum(s.success for s in res.stitches)} of {len(res.stitches)} stitches succeeded")
    paths.append(str(save_figure(fig, out / "sewing_success.png")))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    groups = [("speed schedule", res)] + ([("constant speed", const)] if const is not None else [])
    for k, (_, r) in enumerate(groups):
        times = [s.cycle_time_s for s in r.stitches if s.failed_primitive is None]
        ax.bar(k, np.mean(times) if times else 0.0, color="tab:blue" if k == 0 else "tab:gray", alpha=0.7)
        ax.plot(np.full(len(times), k), times, "k.", ms=4)
        ax.text(k, 0.2, f"n={len(times)}", ha="center", color="w")
    ax.axhline(res.demo_duration_s, color="tab:orange", ls="--", label="demonstrations (mean)")
    ax.set_xticks(range(len(groups)), [g[0] for g in groups])
    ax.set_ylabel("cycle time (s), completed stitches")
    ax.legend(fontsize=8)
    paths.append(str(save_figure(fig, out / "sewing_cycle_time.png")))
    return paths
