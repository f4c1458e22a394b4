"""``visuoteach demo``: the pipeline as a user runs it on hardware, in the embedded simulated sewing cell.

Stages, every one through the real code (the simulator's ground truth only measures the outcome):

1. **calibrate**: the cell shows a chessboard to the stereo cameras; the image pairs are written to
   ``calibration/`` and the rig is calibrated from those files (``rig.yaml``, OpenCV FileStorage);
2. **register**: every arm moves its tool through well-spread poses tracked by vision; ``T_cam_base``
   per arm goes to ``registration.yaml``;
3. **trajectory** (the paper's Task 1): a demonstrated approach reproduced by arm A with and without
   visual servoing, under the home registration and after registering in the task region, and the
   speed sweep; the vision stream of the trials is recorded (``recordings/trajectory``, MCAP);
4. **report**: ``summary.json`` (schema in :mod:`visuoteach.experiments.report`), ``report.html`` with
   the figures inline, the PNG figures, and ``replay.rrd`` (Rerun) of the reproduced paths.

Everything goes to ``OUT/<timestamp>/``.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visuoteach.control.registration import save_registration
from visuoteach.demo.recording import Recorder
from visuoteach.experiments import figures
from visuoteach.experiments.replay import Trajectory, write_replay
from visuoteach.experiments.report import Result, Summary, write_report
from visuoteach.experiments.session import (
    VisionSource,
    calibrate_rig,
    open_session,
    register_robots,
    rig_error,
)
from visuoteach.experiments.trajectory import TrajectoryConfig, TrajectoryResult, run_trajectory_trials
from visuoteach.geometry import se3
from visuoteach.sim import CameraConfig, sewing_cell
from visuoteach.vision.rigfile import save_rig

__all__ = ["STAGES", "DemoConfig", "DemoResult", "run_demo"]

STAGES = ("calibrate", "register", "trajectory", "report")


@dataclass(frozen=True)
class DemoConfig:
    """Settings of :func:`run_demo`; :meth:`quick` gives the short run."""

    seed: int = 0
    calibration_views: int = 12
    registration_poses: int = 16
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    camera_noise_std: float = 2.0

    @classmethod
    def quick(cls, seed: int = 0) -> DemoConfig:
        """Fewer, shorter steps: 8 board views, 10 registration poses, 2 trials, two speeds."""
        return cls(
            seed=seed,
            calibration_views=8,
            registration_poses=10,
            trajectory=TrajectoryConfig(trials=2, speeds=(1.0, 2.0), registration_poses=10, demo_seed=seed),
        )


@dataclass(frozen=True)
class DemoResult:
    """Where the run went and what it found."""

    run_dir: Path
    summary: Summary
    trajectory: TrajectoryResult


class _Progress:
    """Forwards stage starts and step messages to the caller's callbacks, if any."""

    def __init__(self, on_stage: Callable[[str, int, int], None] | None, on_step: Callable[[str], None] | None):
        self.on_stage, self.on_step = on_stage, on_step

    def stage(self, name: str) -> None:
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
    run = _run_dir(Path(out_root))
    session = open_session(sewing_cell(seed=cfg.seed), CameraConfig(noise_std=cfg.camera_noise_std, seed=cfg.seed))
    try:
        progress.stage("calibrate")
        rig = calibrate_rig(
            session,
            run / "calibration",
            n_views=cfg.calibration_views,
            seed=cfg.seed,
            progress=lambda done, total: progress.step(f"board pair {done}/{total}"),
        )
        save_rig(rig, run / "rig.yaml")

        progress.stage("register")
        (run / "recordings").mkdir()
        recorder = Recorder(
            run / "recordings" / "trajectory",
            tools=list(session.tools),
            metadata={"task": "trajectory reproduction (Task 1)", "rig": "simulated stereo rig", "object": None},
        )
        source = VisionSource(session.camera, rig, list(session.tools.values()), recorder=recorder)
        try:
            regs = register_robots(
                session,
                source,
                n_poses=cfg.registration_poses,
                seed=cfg.seed,
                progress=lambda done, total: progress.step(f"robot {done}/{total} registered"),
            )
            save_registration(run / "registration.yaml", regs)
            session.clock.sleep_until(session.clock.now() + 1.0)
            source.poll()

            progress.stage("trajectory")
            traj = run_trajectory_trials(session, source, cfg.trajectory, progress=progress.step)
        finally:
            recorder.close()
            source.close()

        progress.stage("report")
        summary = _summary(command, cfg, session, rig, regs, traj)
        summary.figures.extend(
            p.name
            for p in (
                figures.plot_trajectory_errors(traj, run / "trajectory_errors.png"),
                figures.plot_speed_sweep(traj, run / "speed_sweep.png"),
                figures.plot_paths(traj, run / "trajectory_paths.png"),
            )
        )
        write_replay(run / "replay.rrd", _replay(traj), points={"reference": traj.T_cam_reference[:, :3, 3]})
        write_report(run, summary, title="visuoteach demo: the simulated sewing cell")
        return DemoResult(run, summary, traj)
    finally:
        session.close()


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
    for t in traj.sweep:
        if t.servo and np.isfinite(t.translation_error_m):
            results[f"Task 1 servo error at x{t.speed:g} speed"] = Result(
                t.translation_error_m * mm, "mm", goal="<= 1.0 mm at x2" if t.speed == 2.0 else None
            )
    results = {k: r for k, r in results.items() if np.isfinite(r.value)}
    results["Task 1 aborted trials"] = Result(float(len(traj.failures())), "trials", goal="0")
    sections = {
        "calibration": {"rms_px": rig.rms_px, "pairs_used": rig.meta.get("pairs_used"), **rig_error(session)},
        "registration": {
            n: {
                "rms_translation_mm": r.fit.rms_translation_m * mm,
                "rms_rotation_deg": r.fit.rms_rotation_rad * deg,
                "pairs": len(r.T_base_tool),
                "rejected": r.n_rejected,
                "skipped": [s for s in r.skipped if s is not None],
            }
            for n, r in regs.items()
        },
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
    )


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
    # The replay's world is the camera frame turned so that z is up (the camera looks down).
    flip = se3.make(np.diag([1.0, -1.0, -1.0]))
    return {k: Trajectory(v.t, flip @ v.T_world_body, v.color) for k, v in out.items()}
