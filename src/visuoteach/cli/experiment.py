"""``visuoteach experiment sewing``: the paper's Task 2 on the simulated cells."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click
from rich.table import Table

from visuoteach.cli._app import CommandProgress, FloatRange, app, console, world_option


@app.group()
def experiment() -> None:
    """The paper's experiments on the simulated cells."""


@experiment.command()
@click.option(
    "--stitches", type=click.IntRange(min=1), default=8, show_default=True, help="Stitches reproduced (the paper: 8)."
)
@click.option(
    "--first",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Index of the first stitch (0-based): run one stitch of a long run again with its own seeds.",
)
@click.option(
    "--demos", type=click.IntRange(min=2), default=5, show_default=True, help="Demonstrations recorded and learnt from."
)
@click.option(
    "--constant",
    type=click.IntRange(min=0),
    default=None,
    help="Stitches also run at constant demonstration speed (default 2; per cell with --cells, default 0).",
)
@click.option(
    "--seed", type=int, default=0, show_default=True, help="Seeds the demonstrations and the per-stitch draws."
)
@click.option(
    "--camera-rate", type=FloatRange(0, 1000, min_open=True), default=30.0, show_default=True,
    help="Camera frame rate (Hz).",
)  # fmt: skip
@click.option("--no-servo", is_flag=True, help="Open loop through the registration (the paper's baseline).")
@click.option(
    "--hold-to-design",
    is_flag=True,
    help="Where the needle is in the wall, hold it to the design's stitch placement with the most clearance, "
    "at the learnt pace; by default the learnt needle path is reproduced as it is (the paper's way).",
)
@click.option(
    "--no-worker", is_flag=True, help="Run every stitch in this process (by default half go to a second one)."
)
@click.option(
    "--model",
    type=click.Path(path_type=Path),
    default=None,
    help="Reproduce this task model (skip the demonstrations).",
)
@click.option(
    "--cells",
    default=None,
    help="Run the main job (Task 1 and Task 2) on several cells: a count N (seeds --seed .. --seed+N-1) or a "
    "list of cell seeds (1000-1009, 3,5,8); writes cell_<seed>/, cells.jsonl and sweep.json under -o.",
)
@world_option
@click.option("-o", "--output", type=click.Path(path_type=Path), default=Path("runs/sewing"), show_default=True)
def sewing(
    cells: str | None,
    world,
    stitches: int,
    first: int,
    demos: int,
    constant: int | None,
    seed: int,
    camera_rate: float,
    no_servo: bool,
    hold_to_design: bool,
    no_worker: bool,
    model: Path | None,
    output: Path,
) -> None:
    """Task 2: demonstrations seen by the cameras, learnt, and stitches reproduced by the robots."""
    if cells is not None:
        _sweep(cells, seed, stitches, 0 if constant is None else constant, output, world, hold_to_design)
        return
    constant = 2 if constant is None else constant
    from visuoteach.experiments.session import CellSetup
    from visuoteach.experiments.sewing import ExperimentConfig, run_experiment
    from visuoteach.experiments.stitches import SewingConfig

    cfg = ExperimentConfig(
        demos=demos,
        sewing=SewingConfig(
            stitches=stitches, first=first, seed=seed, servo=not no_servo, hold_to_design=hold_to_design
        ),
        constant_stitches=constant,
        setup=CellSetup(camera_rate_hz=camera_rate, world=world),
        model_path=model,
        worker=not no_worker,
    )
    with CommandProgress(transient=False) as bar:
        bar.stage("Task 2: sewing")
        summary = run_experiment(output, cfg, progress=bar.step)
    table = Table(title="Task 2: bimanual sewing")
    for col in ("stitch", "pair", "result", "where", "detail"):
        table.add_column(col)
    for st in summary["per_stitch"]:
        table.add_row(
            str(st["index"] + 1),
            str(st["pair"]),
            "success" if st["success"] else str(st["reason"]),
            st["failed_primitive"] or ("" if st["success"] else "sewing check"),
            (st["detail"] or "")[:80],
        )
    console.print(table)
    console.print(
        f"success {summary['successes']}/{summary['stitches']} (paper: 6/8); cycle time "
        f"{summary['cycle_time_s']:.2f} s with the schedule, {summary['cycle_time_constant_s']:.2f} s at "
        f"constant speed, demonstrations {summary['demo_duration_s']:.2f} s"
    )
    console.print(f"wrote {output / 'sewing.json'} and {len(summary['figures'])} figures")


def _sweep(
    cells: str, seed: int, stitches: int, constant: int, output: Path, world, hold_to_design: bool = False
) -> None:
    """``experiment sewing --cells``: the main job on each cell, one line per cell as it ends."""
    import os
    import time

    os.environ.setdefault("MUJOCO_GL", "egl")
    from visuoteach.experiments.sweep import SweepConfig, parse_seeds, run_sweep

    seeds = tuple(range(seed, seed + int(cells))) if cells.isdigit() else parse_seeds(cells)
    from visuoteach.experiments.demo import DemoConfig

    quick = DemoConfig.quick()
    demo = dataclasses.replace(
        quick, setup=dataclasses.replace(quick.setup, world=world), hold_to_design=hold_to_design
    )
    cfg = SweepConfig(seeds=seeds, stitches=stitches, constant_stitches=constant, demo=demo)
    t0 = time.perf_counter()

    def on_cell(line: dict) -> None:
        console.print(
            f"[{time.perf_counter() - t0:7.0f} s] cell {line['seed']}: Task 2 {line['successes']}/{line['stitches']}"
            f", Task 1 servo {line['task1_servo_mm']:.3f} mm",
            highlight=False,
            markup=False,
        )

    def on_stage(name: str, index: int, total: int) -> None:
        console.print(f"[{time.perf_counter() - t0:7.0f} s]   stage {index + 1}/{total}: {name}", highlight=False)

    doc = run_sweep(output, cfg, on_cell=on_cell, on_stage=on_stage)
    t2 = doc["summary"]["task2"]
    t1 = doc["summary"]["task1"]
    lo, hi = t2["wilson95"]
    console.print(
        f"{len(seeds)} cells: Task 2 {t2['successes']}/{t2['stitches']} stitches ({100 * t2['success_rate']:.1f} %, "
        f"95 % {100 * lo:.1f}-{100 * hi:.1f} %); Task 1 servo {t1['servo_mm_mean']:.3f} mm mean, worst cell "
        f"{t1['servo_mm_max']:.3f} mm; grasp measured by vision in {t2['grasps_by_vision']} of {t2['stitches']}",
        highlight=False,
        markup=False,
    )
    console.print(f"wrote {output / 'sweep.json'}", highlight=False, markup=False)


@experiment.command()
@click.option(
    "--trials", type=click.IntRange(min=1), default=5, show_default=True,
    help="Trials with and as many without servoing.",
)  # fmt: skip
@click.option("--speeds", default="0.5,1,2,3", show_default=True, help="Sampling-rate ratios of the speed sweep.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the cell, cameras and demonstration.")
@world_option
@click.option("-o", "--output", type=click.Path(path_type=Path), default=Path("runs"), show_default=True)
def trajectory(trials: int, speeds: str, seed: int, world, output: Path) -> None:
    """Task 1 with its own trials and speed sweep: a demonstrated trajectory reproduced with and without visual
    servoing (the main job runs whole, Task 2 too)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from visuoteach.cli.demo import _run
    from visuoteach.experiments.demo import DemoConfig
    from visuoteach.experiments.session import CellSetup
    from visuoteach.experiments.trajectory import TrajectoryConfig

    try:
        ratios = tuple(FloatRange(min=0, min_open=True).convert(x, None, None) for x in speeds.split(","))
    except click.BadParameter:
        msg = f"expected comma-separated positive numbers, got {speeds!r}"
        raise click.BadParameter(msg, param_hint="'--speeds'") from None
    traj = TrajectoryConfig(trials=trials, speeds=ratios, demo_seed=seed)
    _run(DemoConfig(setup=CellSetup(seed=seed, world=world), trajectory=traj), output)
