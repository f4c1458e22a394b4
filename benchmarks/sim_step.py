"""Per-tick costs of the simulated cell outside the inverse kinematics (``benchmarks/kinematics.py``): the
flange command's pose validation, a body's true pose (the sewing experiment logs four every tick), the
camera's ``next_due`` (asked by the cell at every tick); and per frame, the sensor noise added to a view
(measured after evicting the caches, as the render before it does).

Run: ``MUJOCO_GL=egl PYTHONPATH=src python benchmarks/sim_step.py``. Medians; each baseline is the previous
implementation, kept below and run in the same process; the last line checks both give the same values.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import time

import cv2
import numpy as np

from _timing import median_time_s, report
from visuoteach.geometry import se3
from visuoteach.sim import CameraConfig, SimCamera, build_cell, sewing_cell


def ref_body_pose(cell, name: str) -> np.ndarray:
    """The previous ``Cell._body_pose``: a named lookup and se3.make."""
    i = cell.model.body(name).id
    return se3.make(cell.data.xmat[i].reshape(3, 3), cell.data.xpos[i])


def ref_next_due(cam: SimCamera) -> float:
    """The previous ``SimCamera.next_due``: through the exposure's sample times."""
    return float(cam._sample_times(cam._k)[cam._sub])


def _cold_median_s(fn, n: int = 100) -> float:
    """Median time of ``fn`` right after reading 64 MB (what a render does to the caches)."""
    junk = np.ones(8 * 2**20)
    ts = []
    for _ in range(n):
        junk.sum()
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return sorted(ts)[n // 2]


def main() -> None:
    cell = build_cell(sewing_cell("robots"))
    cam = SimCamera(cell, CameraConfig(noise_std=2.0), streaming=False)
    bodies = ("needle", "mandrel", "driver_a", "driver_b")
    T = cell.pose("driver_a")
    T1 = T[None]
    n = 200

    t_new = median_time_s(lambda: [se3.as_pose(T, "flange command") for _ in range(n)], repeat=20) / n
    t_old = median_time_s(lambda: [se3.as_pose(T1, "flange command") for _ in range(n)], repeat=20) / n
    report("as_pose, one (4, 4) pose", t_new, t_old, "batched checks")
    cell.pose("needle")  # synchronised: the figures are the lookups and copies alone
    t_new = median_time_s(lambda: [cell._body_pose(b) for b in bodies for _ in range(n)], repeat=20) / n
    t_old = median_time_s(lambda: [ref_body_pose(cell, b) for b in bodies for _ in range(n)], repeat=20) / n
    report("four body poses (one tick's log)", t_new, t_old, "named lookup + se3.make")
    t_new = median_time_s(lambda: [cam.next_due() for _ in range(n)], repeat=20) / n
    t_old = median_time_s(lambda: [ref_next_due(cam) for _ in range(n)], repeat=20) / n
    report("camera next_due", t_new, t_old, "through the sample times")
    rgb = cam._render_one(cam._cam_ids[0]).copy()
    h, w = rgb.shape[:2]
    rng = np.random.default_rng(0)
    bank16 = np.round(rng.normal(0.0, 2.0, (h + 16, w + 16, 3))).astype(np.int16)
    plus, minus = np.clip(bank16, 0, 255).astype(np.uint8), np.clip(-bank16, 0, 255).astype(np.uint8)

    def ours():
        img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        return cv2.subtract(cv2.add(img, plus[3 : 3 + h, 5 : 5 + w], dst=img), minus[3 : 3 + h, 5 : 5 + w], dst=img)

    def previous():
        img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        return np.clip(img + bank16[3 : 3 + h, 5 : 5 + w], 0, 255).astype(np.uint8)

    report("noise + RGB->BGR, one view", _cold_median_s(ours), _cold_median_s(previous), "int16 add and clip")
    same_noise = np.array_equal(ours(), previous())
    same = all(np.array_equal(cell._body_pose(b), ref_body_pose(cell, b)) for b in bodies)
    print(f"same values: body poses {same}, next_due {cam.next_due() == ref_next_due(cam)}, noisy image {same_noise}")
    cam.close()


if __name__ == "__main__":
    main()
