"""Figures of a task model: per primitive, the demonstrations, the GMR mean with its variance tube and
the speed ratio along the phase (the paper's figure of motion primitives), as PNG files."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial.transform import Rotation

from visuoteach.learn.task import PrimitiveModel, TaskModel

__all__ = ["display_coordinates", "plot_primitive", "plot_task"]

_AXES = ("x", "y", "z")
_COLOURS = ("tab:red", "tab:green", "tab:blue")


def display_coordinates(T: np.ndarray, R_start: np.ndarray) -> np.ndarray:
    """Poses ``(n, 4, 4)`` along a path to ``(n, 6)`` for display: position (m) and the rotation turned since
    ``R_start`` (rad): the rotation vector from ``R_start`` to the first pose plus the sum of each step's
    rotation vector about the moving frame's own axes (a turn of 400 degrees reads 400, not 40, and a
    moving axis does not make it jump)."""
    R = T[:, :3, :3]
    first = Rotation.from_matrix(R_start.T @ R[0]).as_rotvec()
    steps = Rotation.from_matrix(np.swapaxes(R[:-1], 1, 2) @ R[1:]).as_rotvec().reshape(-1, 3)
    return np.column_stack([T[:, :3, 3], first + np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])])


def plot_primitive(prim: PrimitiveModel, path: str | Path, *, n_sigma: float = 2.0) -> Path:
    """One PNG: a column per tool; rows: position (mm), rotation (deg, display only), speed ratio.

    Demonstrations are thin lines (DTW-aligned phase), the GMR mean a thick line, the tube the mean
    +- ``n_sigma`` standard deviations of each coordinate. The rotation is drawn as turned since the
    mean's start (:func:`display_coordinates`: a turn past 180 degrees goes on rising), its tube the
    standard deviation about the chart's reference.
    """
    tools = list(prim.streams)
    fig, axes = plt.subplots(3, len(tools), figsize=(4.2 * len(tools), 8.0), squeeze=False, sharex=True)
    for col, tool in enumerate(tools):
        st = prim.streams[tool]
        sd = np.sqrt(np.maximum(np.diagonal(st.cov, axis1=1, axis2=2), 0.0))
        R_start = st.T[0, :3, :3]
        demos = [(s_i, display_coordinates(st.chart.to_poses(x_i, s_i), R_start)) for s_i, x_i in st.demos]
        mean = display_coordinates(st.T, R_start)
        for row, (sl, scale, unit) in enumerate(((slice(0, 3), 1e3, "mm"), (slice(3, 6), np.degrees(1.0), "deg"))):
            ax = axes[row, col]
            for j, c in zip(range(sl.start, sl.stop), _COLOURS, strict=True):
                for s_i, x_i in demos:
                    ax.plot(s_i, x_i[:, j] * scale, color=c, lw=0.5, alpha=0.35)
                m = mean[:, j] * scale
                ax.fill_between(
                    st.s, m - n_sigma * sd[:, j] * scale, m + n_sigma * sd[:, j] * scale, color=c, alpha=0.2
                )
                ax.plot(st.s, m, color=c, lw=2.0, label=("" if row == 0 else "r") + _AXES[j - sl.start])
            what = "position" if row == 0 else "rotation turned"
            ax.set_ylabel(f"{what} ({unit})")
            ax.legend(loc="upper left", fontsize=7)
        title = f"{tool}: {st.subject} in {st.frame}" + (" (static)" if st.static else f", K={st.k}")
        axes[0, col].set_title(title, fontsize=9)
        ax = axes[2, col]
        sched = st.schedule or prim.schedule
        ax.step(sched.s, sched.ratio, where="mid", color="0.5", lw=1.0, label="ratio")
        ax.plot(sched.s, sched.ratio_smooth, color="k", lw=1.5, label="smoothed")
        ax.plot(prim.schedule.s, prim.schedule.ratio_smooth, color="tab:purple", lw=1.0, ls="--", label="lock-step")
        ax.set_ylim(0.3, 2.2)
        ax.set_yticks([0.5, 1.0, 2.0])
        ax.set_ylabel("sampling-rate ratio r")
        ax.set_xlabel("phase s")
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(f"primitive {prim.index + 1}: {prim.label}  (demonstrated {prim.demo_duration_s:.2f} s)", fontsize=10)
    # Fixed margins, not tight_layout: it draws the whole figure once more to measure the labels; that and
    # the legends' "best" placement were 43 % of a 3-tool figure's cost (2.1 s of CPU, benchmarks/figures.py).
    fig.subplots_adjust(left=0.055 * 3 / len(tools), right=0.99, bottom=0.06, top=0.93, wspace=0.22, hspace=0.08)
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_task(model: TaskModel, out_dir: str | Path) -> list[Path]:
    """``primitive_<i>.png`` for each primitive in ``out_dir`` (created); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_primitive(p, out / f"primitive_{p.index + 1}.png") for p in model.primitives]
