"""``visuoteach demo``: the pipeline as a user runs it on hardware, in the embedded simulated sewing cell.

Stages, every one through the real code (the simulator's ground truth only measures the outcome):

1. **calibrate**: the cell shows a chessboard to the stereo cameras; the image pairs are written to
   ``calibration/`` and the rig is calibrated from those files (``rig.yaml``, OpenCV FileStorage);
2. **register**: every arm moves its tool through well-spread poses tracked by vision; ``T_cam_base``
   per arm goes to ``registration.yaml``;
3. **trajectory** (the paper's Task 1): a demonstrated approach reproduced by arm A with and without
   visual servoing, under the home registration and after registering in the task region, and the
   speed sweep; the vision stream of the trials is recorded (``recordings/trajectory``, MCAP);
4. **demonstrate** (Task 2): the person sews with the hand-held drivers in front of the same cameras
   (the demonstration variant of the cell: the rig calibrated in stage 1 is used, as the cameras do not
   move); each demonstration is tracked by vision and recorded (``recordings/demos/demo_<k>``, MCAP).
   The stage runs in a second process from the end of stage 1, beside stages 2 and 3, which it does
   not depend on (``stage_durations_s`` in the summary gives its own wall time as
   ``"demonstrate (worker)"``, and ``"demonstrate"`` the time waited for it after stage 3);
5. **learn**: the task model from those recordings (``task.json``; ``primitives/`` the paper's
   motion-primitive figure per primitive);
6. **sew**: the robots reproduce stitches under visual servoing with the speed schedule, each judged by
   the sewing check (a failure reason per failed stitch), and some at constant demonstration speed for
   the cycle-time comparison. The worker process runs half of them
   (:func:`~visuoteach.experiments.shares.stitch_shares`: the constant-speed ones, then the last
   scheduled ones) on a fresh session of the same cell, with this session's rig and registrations;
7. **report**: ``summary.json`` (schema in :mod:`visuoteach.experiments.report`), ``report.html`` with
   the figures inline, the PNG figures, and ``replay.rrd`` (Rerun) of Task 1's reproduced paths and of
   the first stitch (needle, drivers and mandrel, the simulator's truth).

Everything goes to ``OUT/<timestamp>/``.
"""

from __future__ import annotations

import datetime as _dt
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visuoteach.control.registration import save_registration
from visuoteach.demo.recording import Recorder
from visuoteach.errors import InvalidInputError, TaskRefused
from visuoteach.experiments.demonstrations import learn_demonstrations, record_demonstrations
from visuoteach.experiments.replay import Trajectory, write_replay
from visuoteach.experiments.report import Result, Summary, write_report
from visuoteach.experiments.session import (
    CellCalibration,
    CellSetup,
    VisionSource,
    calibrate,
    open_cell,
    register,
    registration_error,
    rig_error,
)
from visuoteach.experiments.sewing import plot_results, summarise
from visuoteach.experiments.shares import run_stitches_shared
from visuoteach.experiments.stitches import SewingConfig, SewingResult, refused
from visuoteach.experiments.trajectory import TrajectoryConfig, TrajectoryResult, run_trajectory_trials
from visuoteach.experiments.worker import Worker, report
from visuoteach.geometry import se3
from visuoteach.learn.task import TaskModel
from visuoteach.vision.rigfile import save_rig

__all__ = ["STAGES", "DemoConfig", "DemoResult", "run_demo"]

# The replay's world is the camera frame turned so that z is up (the camera looks down).
_FLIP = se3.make(np.diag([1.0, -1.0, -1.0]))

STAGES = ("calibrate", "register", "trajectory", "demonstrate", "learn", "sew", "report")


@dataclass(frozen=True)
class DemoConfig:
    """Settings of :func:`run_demo`; :meth:`quick` gives the short run.

    Attributes
    ----------
    setup : CellSetup
        How the cell is set up (its seed seeds everything: the arms, the cameras, the person, the stitches).
    trajectory : TrajectoryConfig
        Task 1.
    demonstrations, stitches, constant_stitches : int
        Task 2: demonstrations recorded, stitches with the speed schedule and at constant speed.
    measure_grasp : bool
        The needle's grasp measured by vision in every demonstration and before every stitch, as the paper
        does (:attr:`~visuoteach.experiments.stitches.SewingConfig.measure_grasp`); False assumes the
        design's grasp.
    hold_to_design : bool
        Task 2's learnt needle held to the design's stitch placement where it is in the wall
        (:attr:`~visuoteach.experiments.stitches.SewingConfig.hold_to_design`); False, the default,
        reproduces it as learnt, the paper's way.
    """

    setup: CellSetup = field(default_factory=CellSetup)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    demonstrations: int = 5
    stitches: int = 8
    constant_stitches: int = 1
    measure_grasp: bool = True
    hold_to_design: bool = False

    @property
    def seed(self) -> int:
        """The run's seed (the set-up's)."""
        return self.setup.seed

    def __post_init__(self) -> None:
        if self.demonstrations < 2 or self.stitches < 1 or self.constant_stitches < 0:
            raise InvalidInputError(
                "demo: need >= 2 demonstrations, >= 1 stitch and >= 0 constant-speed stitches, got "
                f"{self.demonstrations}, {self.stitches}, {self.constant_stitches}"
            )

    @classmethod
    def quick(cls, seed: int = 0) -> DemoConfig:
        """Fewer, shorter steps, every stage still run: 8 board views, 8 registration poses per arm (and in
        Task 1's task region), 1 trial per mode and registration, the sweep at twice demonstration speed
        only (the trials are at demonstration speed), 5 demonstrations as in the full run (from 3 the learnt
        reference left the stitch 0.002-0.11 mm of the wall), 1 stitch (none at constant speed).
        (More board views bring the rig's focal length and principal point in, not its extrinsic rotation:
        0.08-2.4 mrad from 8, 16 and 32 views on cells 7301-7303, not falling with them, ``results/dev/issue16_session3/
        calibration_views_7301_7303.txt``.)"""
        return cls(
            setup=CellSetup(seed=seed, calibration_views=8, register_poses=8),
            trajectory=TrajectoryConfig(trials=1, speeds=(2.0,), registration_poses=8, demo_seed=seed),
            demonstrations=5,
            stitches=1,
            constant_stitches=0,
        )


@dataclass(frozen=True)
class DemoResult:
    """Where the run went and what it found."""

    run_dir: Path
    summary: Summary
    trajectory: TrajectoryResult
    sewing: SewingResult
    sewing_constant: SewingResult | None


class _Progress:
    """Forwards stage starts and step messages to the caller's callbacks, if any, and times the stages
    (wall clock, s)."""

    def __init__(self, on_stage: Callable[[str, int, int], None] | None, on_step: Callable[[str], None] | None):
        self.on_stage, self.on_step = on_stage, on_step
        self.durations_s: dict[str, float] = {}
        self._current: tuple[str, float] | None = None

    def stage(self, name: str) -> None:
        now = time.perf_counter()
        if self._current is not None:
            self.durations_s[self._current[0]] = now - self._current[1]
        self._current = (name, now)
        if self.on_stage is not None:
            self.on_stage(name, STAGES.index(name), len(STAGES))

    def step(self, text: str) -> None:
        if self.on_step is not None:
            self.on_step(text)


def _run_dir(out_root: Path) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run = out_root / stamp
    k = 1
    while run.exists():
        run = out_root / f"{stamp}-{k}"
        k += 1
    run.mkdir(parents=True)
    return run


def run_demo(
    out_root: str | Path = "runs",
    config: DemoConfig | None = None,
    *,
    command: str = "visuoteach demo",
    on_stage: Callable[[str, int, int], None] | None = None,
    on_step: Callable[[str], None] | None = None,
) -> DemoResult:
    """Run the whole pipeline in the simulated cell (see the module docstring).

    Parameters
    ----------
    out_root : path
        Folder under which the run's ``<timestamp>/`` folder is made.
    config : DemoConfig, optional
    command : str
        The command line, recorded in the summary.
    on_stage : callable, optional
        ``on_stage(name, index, n_stages)`` as each stage starts.
    on_step : callable, optional
        ``on_step(text)`` for progress within a stage.
    """
    cfg = config or DemoConfig()
    progress = _Progress(on_stage, on_step)
    durations_s: dict[str, float] = {}
    run = _run_dir(Path(out_root))
    # The figures are drawn in a process of their own while the simulation goes on (matplotlib takes a
    # few seconds of a core per figure set), so they never wait behind the worker's demonstrations or
    # stitches. It starts now, so its imports are done by the time the first figures are asked for.
    setup = cfg.setup
    session = open_cell(setup)
    painter = Worker()
    worker = Worker()
    try:
        painter.submit(_import_figures)
        progress.stage("calibrate")
        rig = calibrate(
            session, setup, run, lambda done, total: progress.step(f"board pair {done}/{total}"), say=progress.step
        )
        save_rig(rig, run / "rig.yaml")
        # The demonstrations need only the calibrated rig: they are recorded in the worker process while
        # this one registers the robots and runs Task 1 (the stages' simulations each keep about one core).
        demonstrations = worker.submit(_demonstrate_in_worker, run, cfg, session.calibration())

        progress.stage("register")
        (run / "recordings").mkdir(exist_ok=True)  # the worker may have made it
        recorder = Recorder(
            run / "recordings" / "trajectory",
            tools=list(session.tools),
            metadata={"task": "trajectory reproduction (Task 1)", "rig": "simulated stereo rig", "object": None},
        )
        source = VisionSource(session.camera, rig, list(session.tools.values()), recorder=recorder)
        try:
            regs = register(
                session, setup, source, progress=lambda done, total: progress.step(f"robot {done}/{total} registered")
            )
            save_registration(run / "registration.yaml", regs)
            session.clock.sleep_until(session.clock.now() + 1.0)
            source.poll()

            progress.stage("trajectory")
            traj = run_trajectory_trials(session, source, cfg.trajectory, progress=progress.step)
        finally:
            recorder.close()
            source.close()

        trajectory_figures = painter.submit(_trajectory_figures, traj, run)
        progress.stage("demonstrate")
        recs, durations_s["demonstrate (worker)"] = worker.wait(demonstrations, progress.step)
        progress.stage("learn")
        model, dropped = learn_demonstrations([r.path for r in recs], run / "task.json")
        primitive_figures = painter.submit(_primitive_figures, run / "task.json", run)
        progress.stage("sew")
        stitch_log: dict[str, list] = {}

        def keep_first(schedule, outcome, results, truth) -> None:
            if not stitch_log and schedule == "variance":
                stitch_log["truth"] = truth

        sewing = SewingConfig(
            stitches=cfg.stitches, seed=cfg.seed, measure_grasp=cfg.measure_grasp, hold_to_design=cfg.hold_to_design
        )
        try:
            sew, const = run_stitches_shared(
                session,
                model,
                sewing,
                cfg.constant_stitches,
                spec=setup.world.cell_spec("robots", seed=setup.seed),
                camera_config=setup.camera_config(),
                model_path=run / "task.json",
                progress=progress.step,
                on_stitch=keep_first,
            )
        except TaskRefused as exc:  # refused before the first stitch: every stitch fails, named
            progress.step(str(exc))
            sew, const = refused(sewing, model, str(exc), len(session.design.pairs)), None
        reg_error = {a: registration_error(session, a) for a in session.roles.holders}

        progress.stage("report")
        summary = _summary(command, cfg, session, rig, regs, traj)
        _sewing_summary(summary, sew, const, recs, dropped, reg_error)
        # The report stage's own time is not in it: the summary is written during that stage.
        summary.sections["stage_durations_s"] = {**progress.durations_s, **durations_s}
        sewing_figures = painter.submit(plot_results, sew, const, run)
        T_cam_world = session.harness.T_cam_world()
        write_replay(
            run / "replay.rrd",
            {**_replay(traj), **_stitch_replay(stitch_log.get("truth", []), T_cam_world)},
            points={"reference": traj.T_cam_reference[:, :3, 3] @ _FLIP[:3, :3].T},
        )
        summary.figures.extend(painter.wait(trajectory_figures))
        summary.figures.extend(Path(p).name for p in painter.wait(sewing_figures))
        summary.figures.extend(painter.wait(primitive_figures))
        write_report(run, summary, title="visuoteach demo: the simulated sewing cell")
        return DemoResult(run, summary, traj, sew, const)
    finally:
        session.close()
        worker.close()
        painter.close()


def _import_figures() -> None:
    """The figure worker's first job: its imports. (Only the worker imports matplotlib: this process
    never draws.)"""
    from visuoteach.experiments import figures  # noqa: F401
    from visuoteach.learn import plot  # noqa: F401


def _trajectory_figures(traj: TrajectoryResult, run: Path) -> list[str]:
    """Task 1's figures (in the figure worker); returns their names in the run folder."""
    from visuoteach.experiments import figures

    return [
        p.name
        for p in (
            figures.plot_trajectory_errors(traj, run / "trajectory_errors.png"),
            figures.plot_speed_sweep(traj, run / "speed_sweep.png"),
            figures.plot_paths(traj, run / "trajectory_paths.png"),
        )
    ]


def _primitive_figures(model_path: Path, run: Path) -> list[str]:
    """The motion-primitive figures of the learnt model (in the figure worker), relative to the run folder."""
    from visuoteach.learn.plot import plot_task

    model = TaskModel.load(model_path)
    return [Path(p).relative_to(run).as_posix() for p in plot_task(model, run / "primitives")]


def _demonstrate(run: Path, cfg: DemoConfig, calibration: CellCalibration, say: Callable[[str], None]) -> list:
    """Stage 4: the person's demonstrations in the demonstration variant of the cell, seen by the same
    (calibrated) cameras, their stamps corrected and their tools calibrated as the robots cell measured
    (``calibration``), tracked and recorded."""
    demo_session = calibration.apply(open_cell(cfg.setup, "demonstration"))
    try:
        return record_demonstrations(
            demo_session, calibration.rig, run / "recordings" / "demos", cfg.demonstrations, seed=cfg.seed,
            progress=say, measure_grasp=cfg.measure_grasp,
        )  # fmt: skip
    finally:
        demo_session.close()


def _demonstrate_in_worker(run: Path, cfg: DemoConfig, calibration: CellCalibration) -> tuple[list, float]:
    """:func:`_demonstrate` in the worker process; returns the records and its wall time (s)."""
    t0 = time.perf_counter()
    recs = _demonstrate(run, cfg, calibration, report)
    return recs, time.perf_counter() - t0


def _summary(command, cfg: DemoConfig, session, rig, regs, traj: TrajectoryResult) -> Summary:
    mm, deg = 1e3, float(np.degrees(1.0))
    results = {
        "stereo calibration RMS": Result(float(rig.rms_px), "px", goal="sub-pixel"),
    }
    for name, reg in regs.items():
        results[f"registration residual, arm {name}"] = Result(
            reg.fit.rms_translation_m * mm, "mm", goal="the arm's kinematic error (~5 mm)"
        )
    results["Task 1 servo translation error"] = Result(
        traj.mean(True, "task") * mm, "mm", paper=0.80, goal="<= 0.5 mm (paper 0.80-1.11 mm)"
    )
    results["Task 1 servo rotation error"] = Result(
        traj.mean(True, "task", "rotation_error_rad") * deg, "deg", goal="<= 0.3 deg"
    )
    results["Task 1 servo rotation error, on the positions' warp"] = Result(
        traj.mean(True, "task", "rotation_error_position_aligned_rad") * deg, "deg"
    )
    results["Task 1 open-loop error, task-region registration"] = Result(
        traj.mean(False, "task") * mm, "mm", paper=5.23, goal="about 5 mm"
    )
    if any(t.registration == "home" for t in traj.trials):
        results["Task 1 servo error, home registration"] = Result(traj.mean(True, "home") * mm, "mm", paper=0.80)
        results["Task 1 open-loop error, home registration"] = Result(traj.mean(False, "home") * mm, "mm", paper=5.23)
    for t in traj.sweep:  # a trial the executor stopped is counted under "aborted trials", not here
        if t.servo and t.ok and np.isfinite(t.translation_error_m):
            results[f"Task 1 servo error at x{t.speed:g} speed"] = Result(
                t.translation_error_m * mm, "mm", goal="<= 1.0 mm at x2" if t.speed == 2.0 else None
            )
    results = {k: r for k, r in results.items() if np.isfinite(r.value)}
    results["Task 1 aborted trials"] = Result(float(len(traj.failures())), "trials", goal="0")
    sections = {
        "calibration": {"rms_px": rig.rms_px, "pairs_used": rig.meta.get("pairs_used"), **rig_error(session)},
        "tool_calibration": {
            name: {k: report[k] for k in ("views", "frames", "rms_px", "sigma_mm", "sigma_deg") if k in report}
            for name, report in session.tool_calibrations.items()
        },
        "registration": {
            n: {
                "rms_translation_mm": r.fit.rms_translation_m * mm,
                "rms_rotation_deg": r.fit.rms_rotation_rad * deg,
                "pairs": len(r.T_base_tool),
                "rejected": r.n_rejected,
                "skipped": [s for s in r.skipped if s is not None],
                "mount": _mount_json(r, session.robots[n].T_ee_tool),
            }
            for n, r in regs.items()
        },
        "registration_checks": {n: _verdict_json(r.verdict) for n, r in regs.items() if r.verdict is not None},
        "trajectory": {
            "reference_duration_s": traj.reference_duration_s,
            "servo_gain_per_s": cfg.trajectory.servo_gain,
            "filter_noise": _noise_json(traj),
            "trials": [_trial_json(t) for t in traj.trials],
            "aborts": [
                f"{'servo' if t.servo else 'open loop'} x{t.speed:g}: {t.reason}: {t.detail}" for t in traj.failures()
            ],
            "sweep": [_trial_json(t) for t in traj.sweep],
        },
    }
    return Summary(
        command=command,
        seeds={"cell": cfg.seed, "demonstration": cfg.trajectory.demo_seed},
        results=results,
        sections=sections,
        world=cfg.setup.world.name,
    )


def _sewing_summary(summary: Summary, sew: SewingResult, const, recs, dropped, reg_error) -> None:
    """Task 2's headline figures (beside the paper's 6 of 8 stitches) and its section (``sewing.json``'s
    content, :func:`~visuoteach.experiments.sewing.summarise`)."""
    doc = summarise(sew, const, recs, dropped, reg_error)
    r = summary.results
    r["Task 2 stitches succeeded"] = Result(
        100.0 * doc["success_rate"], "%", paper=75.0, goal=">= 98 % (paper: 6 of 8)"
    )
    if sew.learnt_clearance_m:  # the design alone: what a perfect reproduction of the learnt path would clear
        r["Task 2 learnt needle path's wall clearance"] = Result(1e3 * min(sew.learnt_clearance_m.values()), "mm")
    if sew.reference_clearance_m:  # and of the path reproduced (held to the design's placement)
        r["Task 2 reproduced needle path's wall clearance"] = Result(
            1e3 * min(sew.reference_clearance_m.values()), "mm", goal="> 0: the margin for the needle's error"
        )
    completed = [s.cycle_time_s for s in sew.stitches if s.failed_primitive is None]
    if completed:
        r["Task 2 cycle time, speed schedule"] = Result(float(np.mean(completed)), "s")
        r["Task 2 cycle time / demonstrations"] = Result(
            float(np.mean(completed)) / sew.demo_duration_s, "x", goal="<= 0.7"
        )
    if const is not None:
        done = [s.cycle_time_s for s in const.stitches if s.failed_primitive is None]
        if done:
            r["Task 2 cycle time, constant speed"] = Result(float(np.mean(done)), "s")
    r["Task 2 demonstrations' mean duration"] = Result(sew.demo_duration_s, "s")
    summary.seeds["sewing"] = sew.config.seed
    summary.sections["sewing"] = _json_safe(doc)


def _mount_json(reg, T_ee_tool_file) -> dict | None:
    """How far the registration's measured tool mount is from the tool file's (None: not measured)."""
    if reg.T_ee_tool is None:
        return None
    return {
        "offset_mm": se3.translation_distance(reg.T_ee_tool, T_ee_tool_file) * 1e3,
        "offset_deg": float(np.degrees(se3.rotation_angle(reg.T_ee_tool, T_ee_tool_file))),
    }


def _verdict_json(v) -> dict:
    return {"ok": v.ok, "reason": v.reason, "ratio_m": v.ratio_m, "ratio_rad": v.ratio_rad, "attempts": v.attempts}


def _json_safe(x):
    """``x`` with non-finite floats as None (strict JSON has no NaN) and tuples as lists."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _noise_json(traj: TrajectoryResult) -> dict:
    """The servo trials' filter noise: per-axis standard deviations of Q (per frame period) and R, in mm
    and deg, or null for the paper's."""
    fn = traj.filter_noise
    out: dict = {"note": traj.filter_noise_note, "Q": None, "R": None, "period_s": None}
    if fn is not None:
        for name, M in (("Q", fn.Q), ("R", fn.R)):
            d = np.sqrt(np.diag(M))
            out[name] = {"std_position_mm": (d[:3] * 1e3).tolist(), "std_rotation_deg": np.degrees(d[3:]).tolist()}
        out["period_s"] = fn.period_s
    return out


def _trial_json(t) -> dict:
    return {
        "servo": t.servo,
        "registration": t.registration,
        "speed": t.speed,
        "translation_error_mm": t.translation_error_m * 1e3 if np.isfinite(t.translation_error_m) else None,
        "rotation_error_deg": float(np.degrees(t.rotation_error_rad)) if np.isfinite(t.rotation_error_rad) else None,
        "rotation_error_position_aligned_deg": (
            float(np.degrees(t.rotation_error_position_aligned_rad))
            if np.isfinite(t.rotation_error_position_aligned_rad)
            else None
        ),
        "max_translation_error_mm": t.max_translation_error_m * 1e3 if np.isfinite(t.max_translation_error_m) else None,
        "duration_s": t.duration_s,
        "ok": t.ok,
        "reason": t.reason,
        "detail": t.detail,
    }


def _replay(traj: TrajectoryResult) -> dict[str, Trajectory]:
    dt = 0.01
    out = {"reference": Trajectory(np.arange(len(traj.T_cam_reference)) * dt, traj.T_cam_reference, (20, 20, 20))}
    colours = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (255, 127, 14)]
    for i, (name, T) in enumerate(traj.executed.items()):
        key = name.replace(", ", "_").replace(" ", "_")
        out[key] = Trajectory(np.arange(len(T)) * dt, T, colours[i % len(colours)])
    return {k: Trajectory(v.t, _FLIP @ v.T_world_body, v.color) for k, v in out.items()}


def _stitch_replay(truth: list, T_cam_world, period_s: float = 0.01) -> dict[str, Trajectory]:
    """The first stitch's ground truth (needle, mandrel, drivers; logged every tick) in the replay's world,
    thinned to ``period_s``."""
    if len(truth) < 2:
        return {}
    t = np.array([row[0] for row in truth])
    keep = np.flatnonzero(np.diff(np.floor(t / period_s), prepend=-1.0) > 0)
    colours = {
        "needle": (120, 120, 120),
        "mandrel": (148, 103, 189),
        "driver_a": (31, 119, 180),
        "driver_b": (214, 39, 40),
    }
    out = {}
    for k, body in enumerate(("needle", "mandrel", "driver_a", "driver_b"), start=1):
        T_world_body = np.stack([truth[i][k] for i in keep])
        out[f"stitch_1/{body}"] = Trajectory(t[keep] - t[0], _FLIP @ T_cam_world @ T_world_body, colours[body])
    return out
