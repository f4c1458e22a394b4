"""Held-out evaluation of a learnt task: leave-one-demonstration-out reproduction error."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from visuoteach.demo.demonstration import Demonstration
from visuoteach.demo.frames import grasps, object_centric
from visuoteach.demo.segment import segment
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.learn.align import standardisation, warp_to
from visuoteach.learn.features import alignment_features
from visuoteach.learn.task import TaskModel, alignment_series, fit_task

__all__ = ["HeldOutError", "held_out_error", "leave_one_out"]


@dataclass(frozen=True)
class HeldOutError:
    """Error of a model's reference against one demonstration it was not fitted to.

    Attributes
    ----------
    source : str
        The held-out demonstration.
    position_rmse_m : float
        RMS distance between the demonstration's positions and the GMR mean at their DTW phases, over
        every moving tool and primitive (m).
    rotation_rmse_rad : float
        RMS angle between the demonstration's orientations and the GMR mean's (rad).
    """

    source: str
    position_rmse_m: float
    rotation_rmse_rad: float


def held_out_error(model: TaskModel, demo: Demonstration) -> HeldOutError:
    """Compare ``demo`` with ``model``: per primitive and moving tool, DTW onto the reference, then RMSE.

    The demonstration is expressed in the model's frames (:func:`~visuoteach.demo.frames.object_centric`,
    with the model's static tools), aligned to the reference mean by DTW over the primitive's moving tools
    together (positions and rotation matrices, as when fitting), and compared with the GMR mean at the
    phases found.
    """
    segs = segment(demo)
    if len(segs) != len(model.primitives):
        raise InvalidInputError(f"{demo.source}: {len(segs)} primitives, the model has {len(model.primitives)}")
    grs = grasps(demo, segs)
    d_pos, d_rot = [], []
    for prim, seg, g in zip(model.primitives, segs, grs, strict=True):
        static = {t: st.static for t, st in prim.streams.items()}
        streams = object_centric(demo, seg, g, static=static)
        moving = [t for t, st in prim.streams.items() if not st.static] or list(prim.streams)
        base = moving[0]
        tb = streams[base].times
        xd, blocks = alignment_series(streams, moving)
        xr = np.hstack([alignment_features(prim.streams[tool].T) for tool in moving])
        mu, sd = standardisation(xr, blocks)
        phase, _ = warp_to((xr - mu) / sd, (xd - mu) / sd)
        for tool in moving:
            T_hat, _ = prim.streams[tool].at(phase)
            T_obs = se3.resample(streams[tool].times, streams[tool].T, tb)
            d_pos.append(np.linalg.norm(T_hat[:, :3, 3] - T_obs[:, :3, 3], axis=1))
            R = np.swapaxes(T_hat[:, :3, :3], 1, 2) @ T_obs[:, :3, :3]
            d_rot.append(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)))
    dp, dr = np.concatenate(d_pos), np.concatenate(d_rot)
    return HeldOutError(demo.source, float(np.sqrt(np.mean(dp**2))), float(np.sqrt(np.mean(dr**2))))


def leave_one_out(demos: Sequence[Demonstration], **fit_kwargs) -> list[HeldOutError]:
    """Fit on all demonstrations but one, evaluate on that one (:func:`held_out_error`), for each one.

    Needs at least three demonstrations (two to fit). ``fit_kwargs`` go to :func:`fit_task`.
    """
    if len(demos) < 3:
        raise InvalidInputError(f"leave_one_out: needs at least 3 demonstrations, got {len(demos)}")
    out = []
    for i in range(len(demos)):
        model = fit_task([d for j, d in enumerate(demos) if j != i], **fit_kwargs)
        out.append(held_out_error(model, demos[i]))
    return out
