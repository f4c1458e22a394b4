"""The simulated demonstrator and the sewing check: speed, and the task's figures.

Run: ``PYTHONPATH=src python benchmarks/sim_sewing.py [--seeds 20]``. Prints median times (against the
plain way where there is one) and, over seeded 5-stitch demonstrations, the check's verdicts, the wall
clearance and handover offsets, and the spread of the demonstrations approaching vs piercing.
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
from scipy.spatial import cKDTree

from _timing import median_time_s, report
from visuoteach.geometry import se3
from visuoteach.sim.demonstrator import DemonstratorConfig, demonstrate, presenting_mandrel_poses
from visuoteach.sim.sewing_check import wall_distance
from visuoteach.vision.sewing import load_sewing_objects


def _sampled_wall(design, step=1e-5):
    """The plain way: the wall around slot pair 0 sampled at 10 um, for a KD-tree (see the tests)."""
    R, Ri = design.outer_radius_m, design.outer_radius_m - design.wall_m
    pts = []
    z0 = design.slot(0).T_mandrel_slot[2, 3]
    zs = z0 + np.arange(-1.5e-3, 1.5e-3, 2 * step)
    for rc in (R, Ri):
        ang = np.arange(-0.5, 0.5, step / rc)
        xy = rc * np.stack([np.cos(ang), np.sin(ang)], 1)
        pts.append(np.concatenate([np.column_stack([xy, np.full(len(xy), z)]) for z in zs]))
    return np.concatenate(pts)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    design, needle = load_sewing_objects()
    T_world_stitch = se3.from_rotvec([0.0, 0.0, 0.4], [0.05, -0.02, 0.25])
    pairs = [0, 1, 2, 3, 4]
    M = presenting_mandrel_poses(design, T_world_stitch, pairs)

    print("speed (medians)")
    t0 = time.perf_counter()
    demo = demonstrate(design, needle, 5, M, seed=0, pairs=pairs)
    t_gen = time.perf_counter() - t0
    print(f"  demonstrate 5 stitches at 1 kHz ({demo.times[-1]:.1f} s, {len(demo.times)} samples): {t_gen:.2f} s")
    t_check = median_time_s(lambda: demo.check(), repeat=3)
    print(f"  check 5 stitches at 1 kHz: {t_check:.2f} s")
    q = np.sort(np.random.default_rng(0).uniform(0, demo.times[-1], 60))  # 1 s of 30 Hz stereo frame times
    ours = median_time_s(lambda: demo.poses_at(q), repeat=10)
    base = median_time_s(lambda: {k: se3.resample(demo.times, T, q) for k, T in demo.bodies().items()}, repeat=3)
    report("poses_at, 60 camera times", ours, base, "se3.resample, whole series")
    rng = np.random.default_rng(1)
    a = rng.uniform(-0.45, 0.45, 20000)
    rho = rng.uniform(10.5e-3, 12.5e-3, 20000)
    pts = np.column_stack([rho * np.cos(a), rho * np.sin(a), design.slot(0).T_mandrel_slot[2, 3] + np.zeros_like(a)])
    tree = cKDTree(_sampled_wall(design))
    ours = median_time_s(lambda: wall_distance(design, pts), repeat=10)
    base = median_time_s(lambda: tree.query(pts), repeat=10)
    report("wall_distance, 20k points", ours, base, "KD-tree on a 10 um sampling")

    print(f"\ntask figures over {args.seeds} seeds x 5 stitches (200 Hz)")
    cfg = DemonstratorConfig(rate_hz=200.0)
    verdicts: collections.Counter[str] = collections.Counter()
    clear, offs, spread_ap, spread_in = [], [], [], []
    phase = np.linspace(0.05, 0.95, 40)
    for seed in range(args.seeds):
        d = demonstrate(design, needle, 5, M, seed=seed, pairs=pairs, config=cfg)
        for r in d.check():
            verdicts[r.reason or "success"] += 1
            clear.append(r.min_clearance_m)
            offs.extend(r.handover_offsets_m)

        def tip(i, t, d=d):
            P = d.poses_at(t)
            T = se3.inv(P["mandrel"] @ design.T_mandrel_stitch(int(d.pairs[i]))) @ P["needle"]
            return se3.transform_points(T, needle.tip)

        ap_ = np.stack([tip(i, d.step_bounds[i, 0] + phase * np.diff(d.step_bounds[i, :2])) for i in range(5)])
        in_ = np.stack([tip(i, d.insert_bounds[i, 0] + phase * np.diff(d.insert_bounds[i])) for i in range(5)])
        spread_ap.append(np.linalg.norm(ap_.std(axis=0), axis=1).mean())
        spread_in.append(np.linalg.norm(in_.std(axis=0), axis=1).mean())
    clear_mm, offs_mm = np.array(clear) * 1e3, np.array(offs) * 1e3
    print(f"  verdicts: {dict(verdicts)}")
    print(
        f"  wall clearance: nominal {demo.geometry.clearance_m * 1e3:.3f} mm, demonstrated min {clear_mm.min():.3f} / "
        f"median {np.median(clear_mm):.3f} mm"
    )
    print(f"  handover jaw offset from the wire: median {np.median(offs_mm):.3f} / max {offs_mm.max():.3f} mm")
    print(
        f"  tip spread across 5 stitches (std, stitch frame): approach {np.median(spread_ap) * 1e3:.2f} mm, "
        f"insertion {np.median(spread_in) * 1e3:.4f} mm, ratio x{np.median(np.array(spread_ap) / spread_in):.0f}"
    )


if __name__ == "__main__":
    main()
