"""Where a reported figure comes from: the command, the commit (and whether the tree had changes), the
date and the machine, written into every results file so that a figure can be traced and run again."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from pathlib import Path

__all__ = ["provenance"]


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parents[3]
    try:
        out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _program() -> str:
    """This process's program as a user types it: ``visuoteach`` for ``python -m visuoteach`` too (whose
    ``argv[0]`` is the package's ``__main__.py``)."""
    path = Path(sys.argv[0])
    return path.parent.name if path.name == "__main__.py" else path.name


def provenance(command: str | None = None) -> dict:
    """``{"command", "commit", "dirty", "date", "machine"}`` of this run (``command`` defaults to this
    process's command line)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "command": command if command is not None else " ".join([_program(), *sys.argv[1:]]),
        "commit": _git("rev-parse", "HEAD"),
        "dirty": None if status is None else bool(status),
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        },
    }
