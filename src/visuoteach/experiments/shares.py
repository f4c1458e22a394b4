"""A run's stitches shared between this process and a worker process
(:mod:`visuoteach.experiments.worker`): the stitches are independent, each with its own seeds, so half of
them run on a fresh session of the same cell, with this session's rig and registrations."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from visuoteach.experiments.session import Session
from visuoteach.experiments.stitches import SewingConfig, SewingResult, StitchHook, StitchOutcome, run_stitches
from visuoteach.learn.task import TaskModel

__all__ = ["merge_results", "run_stitches_fresh", "run_stitches_shared", "stitch_shares"]

ProgressFn = Callable[[str], None]


def run_stitches_fresh(
    spec,
    camera_config,
    calibration,
    registrations: Mapping,
    model_path: str | Path,
    config: SewingConfig,
    progress: ProgressFn | None = None,
    world=None,
) -> SewingResult:
    """:func:`run_stitches` on a session of its own: the cell of ``spec`` built afresh, given the calibration
    (rig, stamp delay, tools) and the robots' registrations of a session of the same cell (a worker
    process's share of a run's stitches, :mod:`visuoteach.experiments.worker`).

    Parameters
    ----------
    spec : CellSpec
        The robots cell's spec, as the calibrated session's (same seed: the same as-built errors).
    camera_config : CameraConfig
    calibration : CellCalibration
        The calibrated session's (:meth:`~visuoteach.experiments.session.Session.calibration`).
    registrations : mapping of str to RobotRegistration
        At least arms A and B.
    model_path : path
        The task model (JSON).
    config : SewingConfig
        Its ``first`` and ``stitches`` choose the share.
    world : World, optional
        The error sources ``spec`` and ``camera_config`` were made with (the calibrated session's).
    """
    from visuoteach.experiments.session import open_session

    session = calibration.apply(open_session(spec, camera_config, world))
    try:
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
    done = next((p for p in parts if p.reference_clearance_m), parts[0])
    return SewingResult(
        stitches, config, parts[0].demo_duration_s, done.reference_clearance_m, done.learnt_clearance_m,
        done.design_hold,
    )  # fmt: skip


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
    fresh = (spec, camera_config, session.calibration(), session.registrations, model_path)
    world = getattr(session.harness, "world", None)
    shares = [
        ("constant", const_cfg, const_cfg.first + constant_stitches - w_const, w_const),
        ("variance", config, config.first + config.stitches - w_sched, w_sched),
    ]
    for kind, base, first, n in shares:
        for k in range(first, first + n, chunk):
            c = dataclasses.replace(base, first=k, stitches=min(chunk, first + n - k), fault=None)
            jobs.append((kind, pool.submit(run_stitches_fresh, *fresh, c, report, world)))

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
