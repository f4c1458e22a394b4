"""Orientation charts: the reference chart along the phase against the fixed chart about the mean.

Run: ``PYTHONPATH=src python benchmarks/learn.py [--quick]``. Prints medians and ratios measured in the
same process, and the accuracy figures behind them.

1. Five demonstrations of one tool turning 400 degrees about z (each with its own timing, an offset and
   noise): ``fit_task`` in the reference chart (the default for a stream that leaves 90 degrees of its
   mean) against the fixed chart about the mean (``fixed_chart_max_rad=pi``); CPU time, and the largest
   angle between the GMR mean and the demonstrations' DTW-aligned mean.
2. One query of a stream's reference at a phase, ``StreamModel.at(s)`` (GMR mean and covariance, then the
   pose): reference chart against fixed chart.
3. Chart maps alone, 200 poses: ``ReferenceChart.to_features`` / ``to_poses`` against ``TangentChart``'s.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from _timing import median_time_s, report
from visuoteach.demo import Demonstration
from visuoteach.geometry import se3
from visuoteach.learn import fit_task


def _cpu_s(fn, repeat: int = 3) -> float:
    """Median CPU time of this process for one call (s): steadier than wall time on a shared machine."""
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return sorted(out)[len(out) // 2]


def _turning_demos(n_demos: int, turn_rad: float, seed: int = 0) -> list[Demonstration]:
    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n_demos):
        n = int(rng.integers(250, 350))
        u = np.linspace(0, 1, n)
        w = u + 0.15 * np.sin(np.pi * u) * (1 - u) * rng.uniform(-1, 1)
        R = Rotation.from_rotvec(np.outer(turn_rad * w, [0.0, 0.0, 1.0])) * Rotation.from_rotvec(rng.normal(0, 0.01, 3))
        R = R * Rotation.from_rotvec(rng.normal(0, 0.002, (n, 3)))
        p = np.column_stack([0.2 * w, 0.05 * np.sin(np.pi * w), np.full(n, 0.4)]) + rng.normal(0, 1e-4, (n, 3))
        T = se3.make(R.as_matrix(), p)
        demos.append(
            Demonstration({"tool": u * 2.5}, {"tool": T}, (), {"tools": ["tool"], "task": "turn"}, f"turn[{i}]")
        )
    return demos


def _aligned_mean(stream) -> np.ndarray:
    per = []
    for s_i, x_i in stream.demos:
        T_i = stream.chart.to_poses(x_i, s_i)
        u, k = np.unique(s_i, return_index=True)
        per.append(se3.resample(u, T_i[k], stream.s))
    return np.stack([se3.mean(np.stack([p[j] for p in per])) for j in range(len(stream.s))])


def main(quick: bool = False) -> None:
    demos = _turning_demos(5, np.radians(400.0))
    kw = {"k_values": range(1, 6 if quick else 11)}
    ref = fit_task(demos, **kw)
    fixed = fit_task(demos, fixed_chart_max_rad=np.pi, **kw)
    st_r, st_f = ref.primitives[0].streams["tool"], fixed.primitives[0].streams["tool"]
    truth = _aligned_mean(st_r)
    print("1. five demonstrations turning 400 deg about z")
    for name, st in (("reference chart", st_r), ("fixed chart about the mean", st_f)):
        err = np.degrees(se3.rotation_angle(st.T, truth))
        print(
            f"   {name:<28} K={st.k:2d}  GMR mean vs aligned mean: max {err.max():6.2f} deg, mean {err.mean():6.2f} deg"
        )
    repeat = 1 if quick else 3
    t_r = _cpu_s(lambda: fit_task(demos, **kw), repeat)
    t_f = _cpu_s(lambda: fit_task(demos, fixed_chart_max_rad=np.pi, **kw), repeat)
    report("fit_task (CPU)", t_r, t_f, "fixed chart")
    print("2. one reference query at a phase")
    st_r.at(0.3), st_f.at(0.3)  # build the GMR once
    n = 200 if quick else 2000
    report(
        "StreamModel.at(s)",
        median_time_s(lambda: st_r.at(0.37), number=n),
        median_time_s(lambda: st_f.at(0.37), number=n),
        "fixed chart",
    )
    print("3. chart maps, 200 poses")
    s = np.linspace(0, 1, 200)
    T = st_r.T
    x_r, x_f = st_r.chart.to_features(T, s), st_f.chart.to_features(T)
    report(
        "to_features",
        median_time_s(lambda: st_r.chart.to_features(T, s), number=20),
        median_time_s(lambda: st_f.chart.to_features(T), number=20),
        "TangentChart",
    )
    report(
        "to_poses",
        median_time_s(lambda: st_r.chart.to_poses(x_r, s), number=20),
        median_time_s(lambda: st_f.chart.to_poses(x_f), number=20),
        "TangentChart",
    )


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
