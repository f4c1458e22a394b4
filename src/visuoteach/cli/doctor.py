"""``visuoteach doctor``: what works on this machine."""

from __future__ import annotations

import click

from visuoteach.cli._app import app, console
from visuoteach.doctor import healthy, run_checks


@app.command()
@click.option("--no-render", is_flag=True, help="Skip the offscreen rendering checks.")
def doctor(no_render: bool) -> None:
    """Check Python, OpenCV/ArUco, MuJoCo offscreen rendering and the data folder, one line each."""
    checks = run_checks(render=not no_render)
    width = max(len(c.name) for c in checks)
    for c in checks:
        tag = "[green]OK  [/green]" if c.ok else ("[red]FAIL[/red]" if c.required else "[yellow]FAIL[/yellow]")
        console.print(f"{tag} {c.name:<{width}}  {c.detail}", highlight=False, soft_wrap=True)
    if not healthy(checks):
        console.print("[red]doctor: a required check failed[/red]")
        raise SystemExit(1)
