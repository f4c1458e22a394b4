"""Reproducing a learnt task on the simulated robots cell, logged (``visuoteach reproduce``).

:func:`open_robot_cell` sets the cell up as a user sets up hardware (:mod:`visuoteach.experiments.session`):
the robots variant of the sewing cell, its stereo rig calibrated from rendered board images written as
files, arms A and B (the needle drivers) registered to the camera through vision. :func:`run_reproduction`
then reproduces stitches of a :class:`~visuoteach.learn.TaskModel` with
:func:`~visuoteach.experiments.sewing.run_stitches` (servoed, or open loop through the registration: the
paper's baseline) and writes, stitch by stitch, what the robots executed to a reproduction log
(:mod:`visuoteach.experiments.reproduction_log`): per robot the measured, estimated and reference tool
poses every control tick, the flange commands its driver accepted, the vision poses fused, the jaw
commands, each primitive's and stitch's outcome, and the simulator's ground truth.

The flange commands are taken at the drivers: during the run, arms A and B are wrapped in a driver that
records each accepted ``command_flange`` with the clock time (the executor's own logs do not keep the
commands); the cell is given back its drivers afterwards.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from visuoteach.control.executor import ExecutionResult
from visuoteach.errors import InvalidInputError
from visuoteach.experiments.reproduction_log import PrimitiveRecord, ReproductionWriter, primitive_records
from visuoteach.experiments.session import Session
from visuoteach.experiments.sewing import SewingConfig, SewingResult, StitchOutcome, run_stitches, summarise
from visuoteach.geometry import se3
from visuoteach.learn.task import TaskModel

__all__ = [
    "ROBOT_TOOLS",
    "CellSetup",
    "ReproductionRun",
    "check_model",
    "open_robot_cell",
    "run_reproduction",
    "run_summary",
]

#: The robots that reproduce the task and the tool each holds (arm C presents the mandrel).
ROBOT_TOOLS = {"A": "driver_a", "B": "driver_b"}
SetupProgress = Callable[[str, int, int], None]
StitchReport = Callable[[StitchOutcome, list[PrimitiveRecord], list[ExecutionResult], list[tuple]], None]


@dataclass(frozen=True)
class CellSetup:
    """How the robots cell is set up before a reproduction.

    Attributes
    ----------
    seed : int
        Seeds the arms' kinematic errors, the camera noise, the calibration views and the registration
        poses.
    camera_rate_hz : float
    calibration_views : int
        Board pairs rendered and calibrated from.
    register_poses : int
        Poses visited per arm to register it.
    register_settle_s : float
        Wait after each registration move before vision is read (s).
    """

    seed: int = 0
    camera_rate_hz: float = 30.0
    calibration_views: int = 12
    register_poses: int = 16
    register_settle_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.camera_rate_hz > 0:
            raise InvalidInputError(f"cell set-up: camera_rate_hz must be positive, got {self.camera_rate_hz}")
        if self.calibration_views < 4:
            raise InvalidInputError(f"cell set-up: calibration_views must be >= 4, got {self.calibration_views}")
        if self.register_poses < 4:
            raise InvalidInputError(f"cell set-up: register_poses must be >= 4, got {self.register_poses}")
        if not self.register_settle_s >= 0:
            raise InvalidInputError(f"cell set-up: register_settle_s must be >= 0, got {self.register_settle_s}")


def open_robot_cell(
    work_dir: str | Path, setup: CellSetup | None = None, progress: SetupProgress | None = None
) -> Session:
    """The robots cell, calibrated (board images under ``work_dir/calibration``) and A and B registered.

    ``progress(stage, done, total)`` is called as calibration pairs and registered arms are done
    (``stage`` ``"calibrating"`` or ``"registering"``). Close the session when done.
    """
    from visuoteach.experiments.session import VisionSource, calibrate_rig, open_session, register_robots
    from visuoteach.sim import CameraConfig, sewing_cell

    cfg = setup or CellSetup()

    def say(stage: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda done, total: progress(stage, done, total))

    s = open_session(sewing_cell("robots", seed=cfg.seed), CameraConfig(rate_hz=cfg.camera_rate_hz, seed=cfg.seed))
    try:
        calibrate_rig(
            s, Path(work_dir) / "calibration", n_views=cfg.calibration_views, seed=cfg.seed, progress=say("calibrating")
        )
        src = VisionSource(s.camera, s.rig, [s.tools[t] for t in ROBOT_TOOLS.values()])
        try:
            register_robots(
                s,
                src,
                list(ROBOT_TOOLS),
                n_poses=cfg.register_poses,
                settle_s=cfg.register_settle_s,
                seed=cfg.seed,
                progress=say("registering"),
            )
        finally:
            src.close()
    except BaseException:
        s.close()
        raise
    return s


def check_model(model: TaskModel, where: str = "task model") -> None:
    """Raise :class:`InvalidInputError` unless the model is a task the sewing cell's robots can run: its
    tools include the two drivers and its task frame is the mandrel."""
    missing = [t for t in ROBOT_TOOLS.values() if t not in model.tools]
    if missing:
        raise InvalidInputError(
            f"{where}: the sim cell's robots hold {', '.join(ROBOT_TOOLS.values())}; the model has no "
            f"{', '.join(missing)} (its tools: {', '.join(model.tools)})"
        )
    if model.task_frame != "mandrel":
        raise InvalidInputError(
            f"{where}: task frame {model.task_frame!r}, the sim cell reproduces tasks on the mandrel"
        )


class _CommandLog:
    """A robot driver that records each flange command it accepts, ``(t, T_base_ee)``, and is otherwise the
    driver it wraps (attributes read and set go through)."""

    def __init__(self, driver, clock) -> None:
        object.__setattr__(self, "_driver", driver)
        object.__setattr__(self, "_clock", clock)
        object.__setattr__(self, "_log", [])

    def command_flange(self, T_base_ee: NDArray[np.float64]) -> None:
        self._driver.command_flange(T_base_ee)
        self._log.append((self._clock.now(), np.array(T_base_ee, dtype=float)))

    def drain(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The commands since the last call: times (n,) and flange poses (n, 4, 4)."""
        log = self._log[:]
        self._log.clear()
        if not log:
            return np.empty(0), np.empty((0, 4, 4))
        return np.array([t for t, _ in log]), np.stack([T for _, T in log])

    def __getattr__(self, name: str):
        return getattr(self._driver, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._driver, name, value)


class _ReportingClock:
    """The session's clock, reporting the time every ``every_s`` of simulated time."""

    def __init__(self, clock, on_time: Callable[[float], None], every_s: float = 0.1) -> None:
        self._clock, self._on_time, self._every = clock, on_time, every_s
        self._next = -math.inf

    def now(self) -> float:
        return self._clock.now()

    def sleep_until(self, t: float) -> None:
        self._clock.sleep_until(t)
        now = self._clock.now()
        if now >= self._next:
            self._next = now + self._every
            self._on_time(now)


@dataclass(frozen=True)
class ReproductionRun:
    """What :func:`run_reproduction` did.

    Attributes
    ----------
    result : SewingResult
        The stitches' outcomes.
    primitives : tuple of PrimitiveRecord
        Every primitive run, in order.
    log_path : Path
        The reproduction log.
    n_messages : int
        Messages written to it.
    """

    result: SewingResult
    primitives: tuple[PrimitiveRecord, ...]
    log_path: Path
    n_messages: int

    @property
    def ok(self) -> bool:
        """Whether every stitch succeeded."""
        return all(s.success for s in self.result.stitches)


def run_reproduction(
    session: Session,
    model: TaskModel,
    log_path: str | Path,
    config: SewingConfig | None = None,
    *,
    metadata: Mapping[str, Any] | None = None,
    record_rate_hz: float | None = None,
    progress: Callable[[str], None] | None = None,
    on_time: Callable[[float], None] | None = None,
    on_stitch: StitchReport | None = None,
) -> ReproductionRun:
    """Reproduce stitches of ``model`` in a set-up session (:func:`open_robot_cell`) and log them.

    Parameters
    ----------
    session : Session
        Calibrated, A and B registered.
    model : TaskModel
    log_path : path
        The ``.mcap`` reproduction log to write (must not exist).
    config : SewingConfig, optional
        Stitches, seed, ``servo`` (False: open loop), ...
    metadata : dict, optional
        Added to the log's metadata (e.g. the task model's path, the command line).
    record_rate_hz : float, optional
        Thin the per-tick channels to this rate (every tick when None).
    progress : callable, optional
        Called with a line of text as each stitch starts.
    on_time : callable, optional
        Called with the clock time (s) every 0.1 s of it while the stitches run.
    on_stitch : callable, optional
        Called after each stitch is logged as ``on_stitch(outcome, records, results, truth)``: its
        :class:`StitchOutcome`, its primitives, the executor's results and the ground-truth log.
    """
    cfg = config or SewingConfig()
    check_model(model)
    missing = [r for r in ROBOT_TOOLS if r not in session.registrations]
    if session.rig is None or missing:
        raise InvalidInputError(f"reproduction: the session needs a calibrated rig and robots {missing} registered")
    T_world_cam = session.camera.T_world_camera("left")
    T_cam_world = se3.inv(T_world_cam)
    meta = {
        "task": model.task,
        "tools": list(model.tools),
        "primitives": [p.label for p in model.primitives],
        "cell": "sim",
        "servo": cfg.servo,
        "stitches": cfg.stitches,
        "seed": cfg.seed,
        "sewing_config": dataclasses.asdict(cfg),
        "camera": dataclasses.asdict(session.camera.config),
        "robots": {
            r: {
                "tool": tool,
                "T_ee_tool": session.robots[r].T_ee_tool,
                "T_cam_base": session.T_cam_base(r),
                "base_frame": f"{r}/base",
            }
            for r, tool in ROBOT_TOOLS.items()
        },
        "truth": {
            "T_world_cam": T_world_cam,
            "T_world_base": {r: session.robots[r].true_T_world_base() for r in ROBOT_TOOLS},
        },
        **dict(metadata or {}),
    }
    clock = session.clock
    drivers = {r: session.robots[r] for r in ROBOT_TOOLS}
    logs = {r: _CommandLog(d, clock) for r, d in drivers.items()}
    records: list[PrimitiveRecord] = []
    writer = ReproductionWriter(log_path, list(ROBOT_TOOLS), meta, t_start_s=clock.now(), record_rate_hz=record_rate_hz)

    def hook(outcome: StitchOutcome, results: list, truth: list) -> None:
        recs = primitive_records(outcome.index, results, truth, T_cam_world, ROBOT_TOOLS)
        cmds = {r: log.drain() for r, log in logs.items()}
        writer.write_stitch(outcome, recs, results, truth, cmds, t_s=clock.now())
        records.extend(recs)
        if on_stitch is not None:
            on_stitch(outcome, recs, results, truth)

    try:
        session.robots.update(logs)  # type: ignore[arg-type]
        if on_time is not None:
            session.clock = _ReportingClock(clock, on_time)  # type: ignore[assignment]
        result = run_stitches(session, model, cfg, progress=progress, on_stitch=hook)
    finally:
        session.robots.update(drivers)
        session.clock = clock
        writer.close()
    return ReproductionRun(result, tuple(records), Path(log_path), writer.n_messages)


def run_summary(run: ReproductionRun, session: Session) -> dict:
    """The machine-readable summary of a reproduction (the CLI's ``reproduction.json``): the sewing
    summary of :func:`~visuoteach.experiments.sewing.summarise` (stitches, reasons, cycle times), every
    primitive's outcome and true final error, the registrations' errors against the truth, the log."""
    from visuoteach.experiments.session import registration_error

    reg = {r: registration_error(session, r) for r in ROBOT_TOOLS}
    out = summarise(run.result, None, [], {}, reg)
    out["schema"] = "visuoteach.reproduction_summary"
    out["log"] = str(run.log_path)
    out["messages"] = run.n_messages
    out["per_primitive"] = [
        {
            "stitch": p.stitch,
            "index": p.index,
            "name": p.outcome.name,
            "ok": p.outcome.ok,
            "reason": p.outcome.reason,
            "detail": p.outcome.detail,
            "robot": p.outcome.robot,
            "t_start_s": p.outcome.t_start,
            "t_end_s": p.outcome.t_end,
            "duration_s": p.outcome.duration_s,
            "hold_s": p.outcome.hold_s,
            "settled": p.outcome.settled,
            "final_error_m": p.outcome.final_error_m,
            "final_error_rad": p.outcome.final_error_rad,
            "max_tracking_error_m": p.outcome.max_tracking_error_m,
            "n_frames": p.outcome.n_frames,
            "true_final_error_m": p.true_final_error_m,
        }
        for p in run.primitives
    ]
    return out
