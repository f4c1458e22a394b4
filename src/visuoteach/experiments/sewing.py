"""Task 2 of the paper end to end: bimanual sewing, demonstrated by a person seen by the cameras, learnt,
and reproduced by robots; its summary (``sewing.json``) and figures.

:func:`run_experiment` records the demonstrations in the demonstration variant of the simulated cell
(:mod:`~visuoteach.experiments.demonstrations`), learns the task, sets the robots cell up the one way every
run does (:class:`~visuoteach.experiments.session.CellSetup`, :func:`~visuoteach.experiments.session.
prepare`), and reproduces the stitches (:mod:`~visuoteach.experiments.stitches`), half of them in a worker
process (:mod:`~visuoteach.experiments.shares`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visuoteach.experiments.demonstrations import learn_demonstrations, record_demonstrations
from visuoteach.experiments.session import CellSetup, calibrate, open_cell, prepare, registration_error
from visuoteach.experiments.shares import run_stitches_shared
from visuoteach.experiments.stitches import SewingConfig, SewingResult, StitchOutcome
from visuoteach.learn.task import TaskModel

__all__ = ["ExperimentConfig", "plot_results", "run_experiment", "stitch_json", "summarise"]

ProgressFn = Callable[[str], None]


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
    setup : CellSetup
        How the cells are set up (their seed: the arms' as-built errors, the cameras' noise, the
        calibration views and registration poses).
    model_path : Path or None
        Reproduce this task model instead of recording and learning one.
    worker : bool
        Run half of the stitches in a second process (:func:`~visuoteach.experiments.shares.stitch_shares`),
        in chunks of ``worker_chunk``; False: all in this one, in order.
    worker_chunk : int
    """

    demos: int = 5
    sewing: SewingConfig = field(default_factory=SewingConfig)
    constant_stitches: int = 2
    setup: CellSetup = field(default_factory=CellSetup)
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

    from visuoteach.learn.plot import plot_task

    cfg = config or ExperimentConfig()
    setup = cfg.setup
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def say(msg: str) -> None:
        if progress is not None:
            progress(msg)

    recs, dropped, tools = [], {}, None
    if cfg.model_path is not None:
        model = TaskModel.load(cfg.model_path)
    else:
        say("demonstration cell: calibrating the rig")
        s = open_cell(setup, "demonstration")
        try:
            rig = calibrate(s, setup, out / "demonstration_cell", say=say)
            tools = s.calibration()  # the tools are calibrated once, before the robots hold them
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
    s = open_cell(setup, "robots")
    log = (out / "stitches.jsonl").open("w")
    try:
        if tools is not None:
            tools.apply_tools(s)
        prepare(s, setup, out / "robot_cell")
        reg = {a: registration_error(s, a) for a in s.roles.holders}

        def logged(schedule: str, outcome: StitchOutcome, results: list, truth: list) -> None:
            log.write(json.dumps({"schedule": schedule, **stitch_json(outcome)}, default=float) + "\n")
            log.flush()

        res, const = run_stitches_shared(
            s,
            model,
            cfg.sewing,
            cfg.constant_stitches,
            spec=setup.world.cell_spec("robots", seed=setup.seed),
            camera_config=setup.camera_config(),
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


def stitch_json(st: StitchOutcome) -> dict:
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
        "start_postures": st.start_postures,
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
        "reference_clearance_m": dict(res.reference_clearance_m),
        "learnt_clearance_m": dict(res.learnt_clearance_m),
        "design_hold": res.design_hold,
        "per_stitch": [stitch_json(s) for s in res.stitches],
        "per_stitch_constant": [] if const is None else [stitch_json(s) for s in const.stitches],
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
