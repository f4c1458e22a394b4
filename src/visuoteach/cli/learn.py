"""``visuoteach learn`` (demonstrations to a task model) and ``visuoteach plot`` (its figures)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from visuoteach.cli._app import app, console


@app.command()
@click.argument("demos", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Task model file to write (JSON).")
@click.option(
    "--annotations",
    multiple=True,
    type=click.Path(path_type=Path),
    help="Tool-state annotation file (t, tool, open|closed), one per demonstration in order; replaces its events.",
)
@click.option("--k-max", default=10, show_default=True, help="Largest number of GMM components tried.")
@click.option("--folds", default=5, show_default=True, help="Cross-validation folds (grouped by demonstration).")
@click.option("--reg", default=1e-2, show_default=True, help="GMM covariance regularisation (standardised units).")
@click.option("--full-scan", is_flag=True, help="Try every K up to --k-max (default: stop after 3 K without gain).")
def learn(
    demos: tuple[Path, ...],
    output: Path,
    annotations: tuple[Path, ...],
    k_max: int,
    folds: int,
    reg: float,
    full_scan: bool,
) -> None:
    """Learn a task model from recorded demonstrations (rosbag2/MCAP recordings)."""
    from visuoteach.demo import read_annotations, read_recording
    from visuoteach.learn import fit_task

    if annotations and len(annotations) != len(demos):
        raise click.UsageError(f"--annotations: {len(annotations)} files for {len(demos)} demonstrations")
    loaded = []
    for i, path in enumerate(demos):
        d = read_recording(path)
        if annotations:
            events, initial = read_annotations(annotations[i])
            d = d.with_events(events, {**initial, **(d.metadata.get("initial_states") or {})})
        if d.truncated:
            console.print(f"[yellow]{path}: cut off (no footer); read up to its last complete chunk[/yellow]")
        loaded.append(d)
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console
    ) as bar:
        job = bar.add_task("learning", total=None)

        def progress(done: int, total: int, what: str) -> None:
            bar.update(job, completed=done, total=total, description=what)

        model = fit_task(
            loaded,
            k_values=range(1, k_max + 1),
            n_folds=folds,
            reg_covar=reg,
            k_patience=None if full_scan else 3,
            progress=progress,
        )
    model.save(output)
    for p in model.primitives:
        ks = ", ".join(f"{t} K={s.k}" + (" static" if s.static else "") for t, s in p.streams.items())
        console.print(f"primitive {p.index + 1} ({p.label}): {ks}; reproduction {p.schedule.duration_s:.2f} s")
    console.print(f"wrote {output} ({len(model.primitives)} primitives, {len(loaded)} demonstrations)")


@app.command()
@click.argument("task", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Folder for the PNG files.")
def plot(task: Path, output: Path) -> None:
    """Draw a task model: per primitive, demonstrations, GMR mean with variance tube, speed ratio."""
    from visuoteach.learn import TaskModel
    from visuoteach.learn.plot import plot_task

    for path in plot_task(TaskModel.load(task), output):
        console.print(f"wrote {path}")
