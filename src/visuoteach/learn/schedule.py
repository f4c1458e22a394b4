"""The task-context speed schedule: slow where the demonstrations agreed, fast where they varied.

Definitions (per reference sample, from the GMR covariance ``Sigma`` of the pose features, whose first
three coordinates are the position in metres and last three the rotation vector in radians):

- translation spread ``v_t = sqrt(lambda_max(Sigma[:3, :3]))`` (m): the standard deviation along the
  direction in which the demonstrated positions varied most;
- rotation spread ``v_r = sqrt(lambda_max(Sigma[3:, 3:]))`` (rad), likewise.

The sampling-rate ratio ``r`` (reproduction samples per demonstration sample) follows the paper:
``r = 0.5`` where ``v_t > 10 mm`` or ``v_r > 0.2 rad`` (end-point driven: down-sample, the robot moves
faster), ``r = 2`` where ``v_t < 5 mm`` or ``v_r < 0.1 rad`` (contact driven: slow down), ``r = 1``
otherwise. The paper's cases overlap (a small ``v_t`` with a large ``v_r``, or the reverse). With
``overlap="agreement"`` (the default) a sample is contact driven only where the demonstrations agreed in
both (``v_t < 5 mm`` and ``v_r < 0.1 rad``) and end-point driven where they varied in either: a hand
carrying a tool through free space varies in position by centimetres while keeping its orientation to a
few degrees, and reading the paper's "or" for the slow case would play every such move slowly.
``overlap="slowest"`` takes the slowest ratio that applies (accuracy first, the cycle slower).

Each tool gets its own schedule (its trajectory is relative to the object
or the task frame, so it may run at its own rate inside a primitive); for lock-step playback of a
primitive the slowest ratio over its moving tools is taken at each phase. The thresholds are
:class:`SpeedThresholds`.

Playback: the reference is indexed by the phase ``s`` in [0, 1]; the reproduction time ``tau`` obeys
``dtau/ds = r(s) * T`` with ``T`` the demonstrations' mean duration of the primitive. The step function
``r(s)`` is first smoothed with a Hann window (``transition`` wide in phase), so ``ds/dtau`` and hence the
reference velocity change continuously at a change of ratio: no velocity jumps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from visuoteach.errors import InvalidInputError

__all__ = ["DEFAULT_THRESHOLDS", "SpeedSchedule", "SpeedThresholds", "sampling_ratio", "speed_schedule", "spread"]


@dataclass(frozen=True)
class SpeedThresholds:
    """Thresholds of the speed schedule (m, rad); the paper's values by default."""

    fast_translation_m: float = 0.010
    fast_rotation_rad: float = 0.2
    slow_translation_m: float = 0.005
    slow_rotation_rad: float = 0.1
    overlap: str = "agreement"

    def __post_init__(self) -> None:
        if not (0 < self.slow_translation_m <= self.fast_translation_m) or not (
            0 < self.slow_rotation_rad <= self.fast_rotation_rad
        ):
            raise InvalidInputError(f"speed thresholds: need 0 < slow <= fast, got {self}")
        if self.overlap not in ("agreement", "slowest"):
            raise InvalidInputError(f"speed thresholds: overlap must be agreement or slowest, got {self.overlap!r}")


DEFAULT_THRESHOLDS = SpeedThresholds()


def spread(cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Translation and rotation spread ``v_t`` (m), ``v_r`` (rad) of covariances ``(..., 6, 6)``."""
    cov = np.asarray(cov, dtype=float)
    lt = np.linalg.eigvalsh(cov[..., :3, :3])[..., -1]
    lr = np.linalg.eigvalsh(cov[..., 3:, 3:])[..., -1]
    return np.sqrt(np.maximum(lt, 0.0)), np.sqrt(np.maximum(lr, 0.0))


def sampling_ratio(
    v_t: NDArray[np.float64], v_r: NDArray[np.float64], thresholds: SpeedThresholds | None = None
) -> NDArray[np.float64]:
    """The paper's ratio r in {0.5, 1, 2} per sample, overlaps resolved by ``thresholds.overlap`` (see the
    module docstring)."""
    thresholds = DEFAULT_THRESHOLDS if thresholds is None else thresholds
    v_t, v_r = np.asarray(v_t, dtype=float), np.asarray(v_r, dtype=float)
    r = np.ones(np.broadcast(v_t, v_r).shape)
    fast = (v_t > thresholds.fast_translation_m) | (v_r > thresholds.fast_rotation_rad)
    if thresholds.overlap == "slowest":
        r[fast] = 0.5
        r[(v_t < thresholds.slow_translation_m) | (v_r < thresholds.slow_rotation_rad)] = 2.0
    else:
        r[(v_t < thresholds.slow_translation_m) & (v_r < thresholds.slow_rotation_rad)] = 2.0
        r[fast] = 0.5
    return r


@dataclass(frozen=True)
class SpeedSchedule:
    """Ratio and playback time along a primitive's phase.

    Attributes
    ----------
    s : ndarray, shape (n,)
        Phases, uniform on [0, 1].
    ratio : ndarray, shape (n,)
        The paper's ratio (0.5, 1 or 2), slowest over the primitive's moving tools.
    ratio_smooth : ndarray, shape (n,)
        ``ratio`` smoothed (what the playback uses).
    tau_s : ndarray, shape (n,)
        Reproduction time at each phase (s), from 0.
    demo_duration_s : float
        The demonstrations' mean duration of the primitive (s).
    """

    s: NDArray[np.float64]
    ratio: NDArray[np.float64]
    ratio_smooth: NDArray[np.float64]
    tau_s: NDArray[np.float64]
    demo_duration_s: float

    @property
    def duration_s(self) -> float:
        """Reproduction duration of the primitive (s)."""
        return float(self.tau_s[-1])

    def phase_at(self, tau_s: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Phase at reproduction time(s) ``tau_s`` (held at the ends)."""
        return np.interp(tau_s, self.tau_s, self.s)

    def playback_phases(self, dt_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Times ``k * dt_s`` covering the primitive (the last one at its end) and their phases."""
        n = max(2, int(np.ceil(self.duration_s / dt_s)) + 1)
        tau = np.minimum(np.arange(n) * dt_s, self.duration_s)
        return tau, self.phase_at(tau)


def speed_schedule(
    s: NDArray[np.float64],
    spreads: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
    demo_duration_s: float,
    thresholds: SpeedThresholds = DEFAULT_THRESHOLDS,
    *,
    transition: float = 0.05,
) -> SpeedSchedule:
    """Build a primitive's schedule from the spreads ``(v_t, v_r)`` of each of its moving tools.

    Parameters
    ----------
    s : ndarray, shape (n,)
        Uniform phases on [0, 1].
    spreads : sequence of (v_t, v_r), each shape (n,)
        Per moving tool; with none, r = 1 throughout.
    demo_duration_s : float
        Mean demonstrated duration (s).
    transition : float
        Width (in phase) of the Hann window that smooths the ratio steps.
    """
    s = np.asarray(s, dtype=float)
    r = np.ones_like(s)
    if spreads:
        r = np.max([sampling_ratio(vt, vr, thresholds) for vt, vr in spreads], axis=0)
    n_win = max(3, round(transition * (len(s) - 1)) | 1)
    if n_win >= 3 and len(s) > n_win:
        w = np.hanning(n_win + 2)[1:-1]
        w /= w.sum()
        pad = n_win // 2
        r_s = np.convolve(np.pad(r, pad, mode="edge"), w, mode="valid")
    else:
        r_s = r.copy()
    dtau = 0.5 * (r_s[1:] + r_s[:-1]) * np.diff(s) * demo_duration_s
    tau = np.concatenate([[0.0], np.cumsum(dtau)])
    return SpeedSchedule(s, r, r_s, tau, float(demo_duration_s))
