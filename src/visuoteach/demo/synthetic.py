"""Synthetic sewing-like demonstrations: two needle drivers and a mandrel, events as in Table I.

For testing segmentation and learning without the simulator (which emits the same ToolPose and
ToolEvent records). One stitch, five primitives (see :mod:`visuoteach.demo.segment`):

1. driver A (holding the needle) inserts it along a circular arc about the mandrel's x axis while B
   approaches its grasp on the needle;
2. B closes; both hold the needle, which advances a little;
3. A opens; B pulls the needle through along the arc while A moves away and back to regrasp;
4. A closes; both hold, the needle barely moves;
5. B opens; A carries the needle back to the start while B retreats.

The mandrel is static in the camera frame. Each demonstration varies the arc angles, the approach
poses and the timing (durations +-15 %, a smooth random time warp within each primitive) and adds pose
noise. Motions between key poses follow minimum-jerk profiles.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from visuoteach.demo.demonstration import Demonstration
from visuoteach.demo.events import ToolEvent
from visuoteach.geometry import se3

__all__ = ["T_A_NEEDLE", "T_B_NEEDLE", "T_CAM_MANDREL", "sewing_demo", "sewing_demos"]

T_CAM_MANDREL = se3.make(Rotation.from_euler("xyz", [2.4, 0.1, 0.3]).as_matrix(), [0.02, -0.01, 0.35])
T_A_NEEDLE = se3.make(Rotation.from_euler("xyz", [0.0, 0.3, 0.0]).as_matrix(), [0.0, 0.0, 0.01])
T_B_NEEDLE = se3.make(Rotation.from_euler("xyz", [0.5, -0.2, 3.0]).as_matrix(), [0.004, 0.002, 0.009])
_RADIUS_M = 0.012
_CENTRE = np.array([0.0, 0.0, 0.02])


def _minjerk(u: NDArray[np.float64]) -> NDArray[np.float64]:
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _needle_on_arc(alpha: NDArray[np.float64], offset: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T_mandrel_needle`` at arc angles ``alpha`` (rad)."""
    R = Rotation.from_rotvec(np.outer(alpha, [1.0, 0.0, 0.0])).as_matrix()
    return se3.make(R, _CENTRE + offset) @ se3.make(None, [0.0, 0.0, -_RADIUS_M])


def _away(rng: np.random.Generator, scale: float) -> NDArray[np.float64]:
    rv = np.array([0.3, -0.2, 0.1]) + rng.normal(0, 0.25, 3)
    return se3.from_rotvec(rv, np.array([0.02, 0.01, 0.03]) * scale + rng.normal(0, 0.012, 3))


def sewing_demo(
    rng: np.random.Generator,
    *,
    n_per_primitive: int = 300,
    dt_s: float = 0.01,
    noise_m: float = 2e-4,
    noise_rad: float = 2e-3,
    t_start_s: float = 1.0,
    source: str = "synthetic",
) -> Demonstration:
    """One synthetic stitch with tools ``A``, ``B`` (drivers) and ``mandrel``; object ``needle``.

    Parameters
    ----------
    rng : numpy.random.Generator
    n_per_primitive : int
        Mean number of samples per primitive.
    dt_s : float
        Sample period (s).
    noise_m, noise_rad : float
        Standard deviation of the pose noise added to the drivers (m, rad per axis).

    Returns
    -------
    Demonstration
        Metadata: ``task`` "sewing", ``object`` "needle", ``task_frame`` "mandrel", initial states A
        closed / B open, holder A, and A's grasp ``T_A_NEEDLE`` in ``grasps``.
    """
    a1, a2, a3 = np.array([1.0, 1.25, 2.6]) * (1.0 + rng.normal(0, 0.04, 3))
    offset = rng.normal(0, 0.0005, 3)
    B_away, A_away = _away(rng, 1.0), _away(rng, -1.0)
    T_nB_grasp, T_nA_grasp = se3.inv(T_B_NEEDLE), se3.inv(T_A_NEEDLE)
    counts = np.maximum(20, np.round(n_per_primitive * (1.0 + rng.uniform(-0.15, 0.15, 5)))).astype(int)
    T_mn, T_nother, holders = [], [], []
    for p, n in enumerate(counts):
        u = np.linspace(0.0, 1.0, n, endpoint=False) if p < 4 else np.linspace(0.0, 1.0, n)
        a = rng.uniform(-0.6, 0.6)
        s = _minjerk(np.clip(u + a * np.sin(2 * np.pi * u) / (2 * np.pi), 0.0, 1.0))
        if p == 0:  # A inserts; B approaches its grasp from away
            T_mn.append(_needle_on_arc(a1 * s, offset))
            T_nother.append(np.stack([se3.interpolate(T_nB_grasp @ B_away, T_nB_grasp, x) for x in s]))
        elif p == 1:  # both hold; the needle advances a little
            T_mn.append(_needle_on_arc(a1 + (a2 - a1) * s, offset))
            T_nother.append(np.broadcast_to(T_nB_grasp, (n, 4, 4)))
        elif p == 2:  # B pulls through; A leaves and comes back to regrasp (a bump in the needle frame)
            T_mn.append(_needle_on_arc(a2 + (a3 - a2) * s, offset))
            bump = np.sin(np.pi * s)
            T_nother.append(np.stack([se3.interpolate(T_nA_grasp, T_nA_grasp @ A_away, b) for b in bump]))
        elif p == 3:  # both hold; almost still
            T_mn.append(_needle_on_arc(a3 + 0.02 * s, offset))
            T_nother.append(np.broadcast_to(T_nA_grasp, (n, 4, 4)))
        else:  # A carries the needle back; B retreats
            T_end = _needle_on_arc(np.array([a3 + 0.02]), offset)[0]
            T_mn.append(np.stack([se3.interpolate(T_end, _needle_on_arc(np.zeros(1), offset)[0], x) for x in s]))
            T_nother.append(np.stack([se3.interpolate(T_nB_grasp, T_nB_grasp @ B_away, x) for x in s]))
        holders.append("B" if p in (2, 3) else "A")
    n_all = int(counts.sum())
    times = t_start_s + np.arange(n_all) * dt_s
    T_cam_needle = T_CAM_MANDREL @ np.concatenate(T_mn)
    other = np.concatenate(T_nother)
    holder = np.concatenate([[h] * n for h, n in zip(holders, counts, strict=True)])
    T_A = np.empty((n_all, 4, 4))
    T_B = np.empty((n_all, 4, 4))
    isA = holder == "A"
    T_A[isA] = T_cam_needle[isA] @ se3.inv(T_A_NEEDLE)
    T_B[isA] = T_cam_needle[isA] @ other[isA]
    T_B[~isA] = T_cam_needle[~isA] @ se3.inv(T_B_NEEDLE)
    T_A[~isA] = T_cam_needle[~isA] @ other[~isA]

    def noisy(T: NDArray[np.float64]) -> NDArray[np.float64]:
        return T @ se3.from_rotvec(rng.normal(0, noise_rad, (len(T), 3)), rng.normal(0, noise_m, (len(T), 3)))

    bounds = times[np.cumsum(counts)[:-1]]
    events = (
        ToolEvent(float(bounds[0]), "B", "closed"),
        ToolEvent(float(bounds[1]), "A", "open"),
        ToolEvent(float(bounds[2]), "A", "closed"),
        ToolEvent(float(bounds[3]), "B", "open"),
    )
    meta = {
        "task": "sewing",
        "tools": ["A", "B", "mandrel"],
        "rig": "synthetic",
        "date": "2026-01-01",
        "object": "needle",
        "task_frame": "mandrel",
        "initial_states": {"A": "closed", "B": "open"},
        "initial_holder": "A",
        "grasps": [{"t": 0.0, "tool": "A", "T_tool_object": T_A_NEEDLE.tolist()}],
    }
    T_M = np.broadcast_to(T_CAM_MANDREL, (n_all, 4, 4)).copy()
    poses = {"A": noisy(T_A), "B": noisy(T_B), "mandrel": T_M}
    return Demonstration({k: times for k in poses}, poses, events, meta, source)


def sewing_demos(n_demos: int, seed: int = 0, **kwargs) -> list[Demonstration]:
    """``n_demos`` synthetic stitches from one seed (sources ``synthetic[i]``)."""
    rng = np.random.default_rng(seed)
    return [sewing_demo(rng, source=f"synthetic[{i}]", **kwargs) for i in range(n_demos)]
