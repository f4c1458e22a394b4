"""The click group that every command module registers on, and the consoles commands print to."""

from __future__ import annotations

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

import visuoteach

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)


def progress_bar(label: str) -> Progress:
    """The commands' progress bar: label, bar, done/total, elapsed time; shown on a terminal only."""
    return Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )


@click.group(
    name="visuoteach",
    context_settings={"help_option_names": ["-h", "--help"]},
)
@click.version_option(visuoteach.__version__, "--version", prog_name="visuoteach", message="%(prog)s %(version)s")
@click.option("--debug", is_flag=True, help="Show the full traceback of an error.")
def app(debug: bool) -> None:
    """Teach a cell of robots a cooperative task by showing it (Huang et al., IROS 2017)."""
