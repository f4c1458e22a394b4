"""3-D replays of runs as Rerun recordings (``.rrd``), written headless and opened with ``rerun FILE``.

Each body is an entity ``world/<name>`` whose pose over time is sent as one column batch (Rerun's
``send_columns``, which keeps 1 kHz trajectories cheap), with small coordinate axes that move with it and
its whole path drawn as a static line strip under ``paths/<name>``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

__all__ = ["Trajectory", "write_replay"]

_AXIS_COLORS = np.array([[230, 60, 60], [60, 200, 60], [60, 90, 230]], dtype=np.uint8)


@dataclass(frozen=True)
class Trajectory:
    """A body's poses over time.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Times (s), increasing.
    T_world_body : ndarray, shape (n, 4, 4)
        Poses in the replay's world frame.
    color : tuple of int
        RGB of its path, 0-255.
    """

    t: NDArray[np.float64]
    T_world_body: NDArray[np.float64]
    color: tuple[int, int, int] = (200, 200, 200)


def write_replay(
    path: str | Path,
    trajectories: Mapping[str, Trajectory],
    *,
    axis_length_m: float = 0.01,
    points: Mapping[str, NDArray[np.float64]] | None = None,
    application_id: str = "visuoteach",
) -> Path:
    """Write a Rerun recording of bodies moving along their trajectories.

    Parameters
    ----------
    path : str or Path
        Output ``.rrd`` file.
    trajectories : mapping of str to Trajectory
        One entity per name.
    axis_length_m : float
        Length of the axes drawn at each body (m).
    points : mapping of str to ndarray (m, 3), optional
        Static point sets in the world frame (e.g. the slot centres).

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id)
    rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, traj in trajectories.items():
        t = np.asarray(traj.t, dtype=float)
        T = np.asarray(traj.T_world_body, dtype=float)
        if t.ndim != 1 or T.shape != (len(t), 4, 4) or len(t) == 0:
            raise InvalidInputError(f"replay {name!r}: need n times and (n, 4, 4) poses, got {t.shape}, {T.shape}")
        if not (np.isfinite(t).all() and np.isfinite(T).all()):
            raise InvalidInputError(f"replay {name!r}: NaN or infinite poses")
        rr.send_columns(
            f"world/{name}",
            indexes=[rr.TimeColumn("time", duration=t)],
            columns=rr.Transform3D.columns(translation=T[:, :3, 3], quaternion=se3.to_quat(T)),
            recording=rec,
        )
        rec.log(
            f"world/{name}/axes",
            rr.Arrows3D(vectors=np.eye(3) * axis_length_m, colors=_AXIS_COLORS),
            static=True,
        )
        rec.log(f"paths/{name}", rr.LineStrips3D([T[:, :3, 3]], colors=[traj.color]), static=True)
    for name, pts in (points or {}).items():
        rec.log(f"points/{name}", rr.Points3D(np.asarray(pts, dtype=float).reshape(-1, 3)), static=True)
    rec.flush()
    rec.disconnect()
    return path
