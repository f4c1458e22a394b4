"""Figures of the experiments (PNG, matplotlib's Agg backend): the counterparts of the paper's.

- :func:`plot_trajectory_errors`: Task 1's per-trial errors with and without servoing (the paper's
  Table II), beside the paper's figures;
- :func:`plot_speed_sweep`: error against task duration over the reference sampling rates (the paper's
  velocity figure);
- :func:`plot_paths`: the reference and executed tool paths, seen from the camera.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from visuoteach.experiments.trajectory import TrajectoryResult

__all__ = ["PAPER", "plot_paths", "plot_speed_sweep", "plot_trajectory_errors", "save_figure"]

# The paper's Task 1 (Table II): mean translation error with visual servoing 0.80-1.11 mm, without 5.23 mm.
PAPER = {"servo_mm": (0.80, 1.11), "open_loop_mm": 5.23}


def save_figure(fig: plt.Figure, path: str | Path, dpi: int = 110) -> Path:
    """Lay out, write as PNG and close a figure; returns the path."""
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _groups(result: TrajectoryResult) -> list[tuple[str, list]]:
    out = []
    for reg in ("home", "task"):
        for servo in (True, False):
            trials = [t for t in result.trials if t.servo == servo and t.registration == reg]
            if trials:
                out.append((f"{'servo' if servo else 'open loop'}\n{reg} registration", trials))
    return out


def plot_trajectory_errors(result: TrajectoryResult, path: str | Path) -> Path:
    """Per-trial DTW errors (translation mm, rotation deg) by mode, with the paper's figures."""
    groups = _groups(result)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, what, scale, unit in (
        (axes[0], "translation_error_m", 1e3, "mm"),
        (axes[1], "rotation_error_rad", np.degrees(1.0), "deg"),
    ):
        for g, (label, trials) in enumerate(groups):
            vals = np.array([getattr(t, what) for t in trials]) * scale
            x = g + np.linspace(-0.2, 0.2, len(vals)) if len(vals) > 1 else np.array([g])
            ax.bar(g, vals.mean(), width=0.6, alpha=0.35, color="C0" if "servo" in label.split()[0] else "C3")
            ax.plot(x, vals, "ko", ms=4)
        ax.set_xticks(range(len(groups)), [g[0] for g in groups], fontsize=8)
        ax.set_ylabel(f"mean error ({unit})")
        ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3, which="both")
    lo, hi = PAPER["servo_mm"]
    axes[0].axhspan(lo, hi, color="C0", alpha=0.15, label="paper, servo (0.80-1.11 mm)")
    axes[0].axhline(PAPER["open_loop_mm"], color="C3", ls="--", label="paper, open loop (5.23 mm)")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Task 1: translation error per trial (DTW)")
    axes[1].set_title("rotation error per trial (DTW)")
    return save_figure(fig, path)


def plot_speed_sweep(result: TrajectoryResult, path: str | Path) -> Path:
    """Mean translation error against the task's duration over the sweep's speed ratios."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for servo in (True, False):
        pts = sorted((t.duration_s, t.translation_error_m * 1e3, t.speed) for t in result.sweep if t.servo == servo)
        if not pts:
            continue
        d, e, _ = zip(*pts, strict=True)
        ax.plot(d, e, "o-", label="servo" if servo else "open loop")
        for di, ei, ri in pts:
            ax.annotate(f"x{ri:g}", (di, ei), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("task duration (s)")
    ax.set_ylabel("mean translation error (mm)")
    ax.set_title(f"Speed sweep (demonstration: {result.reference_duration_s:.2f} s)")
    ax.grid(alpha=0.3)
    ax.legend()
    return save_figure(fig, path)


def plot_paths(result: TrajectoryResult, path: str | Path) -> Path:
    """The reference tool path and one executed path per mode, in the camera's image plane (x, y)."""
    fig, ax = plt.subplots(figsize=(6, 5))
    ref = result.T_cam_reference[:, :3, 3] * 1e3
    ax.plot(ref[:, 0], ref[:, 1], "k-", lw=2.5, label="reference (demonstrated)")
    for i, (name, T) in enumerate(result.executed.items()):
        p = T[:, :3, 3] * 1e3
        ax.plot(p[:, 0], p[:, 1], lw=1, color=f"C{i}", label=name)
    ax.set_xlabel("x in camera frame (mm)")
    ax.set_ylabel("y in camera frame (mm)")
    ax.invert_yaxis()
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Task 1: tool paths (ground truth)")
    return save_figure(fig, path)
