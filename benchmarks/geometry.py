"""Geometry benchmarks: batched compose + inverse, and registration, against plain numpy/scipy.

Run: ``python benchmarks/geometry.py``. Prints medians and ratios measured in the same process.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from _timing import median_time_s, report
from visuoteach.geometry import register_poses, se3


def main() -> None:
    rng = np.random.default_rng(0)
    n = 1000
    A = se3.from_rotvec(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    B = se3.from_rotvec(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    rA, tA = Rotation.from_matrix(A[:, :3, :3]), A[:, :3, 3]
    rB, tB = Rotation.from_matrix(B[:, :3, :3]), B[:, :3, 3]

    def ours():
        return se3.inv(se3.compose(A, B))

    def numpy_way():
        return np.linalg.inv(A @ B)

    def scipy_way():
        # The Rotation + translation-vector way: (rA, tA) * (rB, tB), then inverted.
        r = rA * rB
        t = tA + rA.apply(tB)
        r_inv = r.inv()
        return r_inv, -r_inv.apply(t)

    with threadpool_limits(1):
        t_ours = median_time_s(ours, repeat=50)
        report(
            "compose + inverse, 1000 poses",
            t_ours,
            median_time_s(numpy_way, repeat=50),
            "numpy matmul + linalg.inv",
        )
        report("compose + inverse, 1000 poses", t_ours, median_time_s(scipy_way, repeat=50), "scipy Rotation")

        T_cam_base = se3.from_rotvec([0.3, -0.4, 2.0], [0.2, 0.1, 0.9])
        T_bt = se3.from_rotvec(rng.normal(size=(50, 3)), rng.uniform(0.2, 0.6, size=(50, 3)))
        T_ct = T_cam_base @ T_bt
        p_b, p_c = T_bt[:, :3, 3].copy(), T_ct[:, :3, 3].copy()

        def reg_ours():
            return register_poses(T_bt, T_ct, orientation_lever_m=0.0)

        def reg_cv():
            return cv2.estimateAffine3D(p_b, p_c, force_rotation=True)

        def reg_numpy():
            cb, cc = p_b.mean(0), p_c.mean(0)
            U, _, Vt = np.linalg.svd((p_b - cb).T @ (p_c - cc))
            D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
            R = Vt.T @ D @ U.T
            return R, cc - R @ cb

        t_reg = median_time_s(reg_ours, repeat=50)
        report("register 50 pose pairs", t_reg, median_time_s(reg_numpy, repeat=50), "bare numpy SVD (no checks)")
        report("register 50 pose pairs", t_reg, median_time_s(reg_cv, repeat=50), "cv2.estimateAffine3D")
        t_rob = median_time_s(lambda: register_poses(T_bt, T_ct, robust=True), repeat=20)
        report("register 50 pairs, robust LMedS", t_rob, t_reg, "plain fit (ours)")


if __name__ == "__main__":
    main()
