"""Where the real data sets live (``../shared/data`` beside the project, or ``$VISUOTEACH_DATA``)."""

from __future__ import annotations

import os
from pathlib import Path

from visuoteach.errors import DataNotFoundError

__all__ = ["data_dir", "find_data_dir"]

_ENV = "VISUOTEACH_DATA"


def _candidates() -> list[Path]:
    out = []
    if os.environ.get(_ENV):
        out.append(Path(os.environ[_ENV]))
    out.append(Path.cwd() / ".." / "shared" / "data")
    # Source checkout: src/visuoteach/datasets.py -> project root is three levels up.
    out.append(Path(__file__).resolve().parents[2] / ".." / "shared" / "data")
    return out


def find_data_dir() -> Path | None:
    """The data folder if one is found, else ``None``: ``$VISUOTEACH_DATA``, then ``../shared/data``
    relative to the working directory, then relative to the source checkout."""
    for c in _candidates():
        if c.is_dir():
            return c.resolve()
    return None


def data_dir(name: str | None = None) -> Path:
    """The data folder, or its subfolder ``name``.

    Raises
    ------
    DataNotFoundError
        If neither is found; the message lists where it looked.
    """
    root = find_data_dir()
    if root is None:
        looked = ", ".join(str(c) for c in _candidates())
        raise DataNotFoundError(f"data folder not found (looked in {looked}; set ${_ENV})")
    path = root / name if name else root
    if not path.is_dir():
        raise DataNotFoundError(f"data set {name!r} not found in {root}")
    return path
