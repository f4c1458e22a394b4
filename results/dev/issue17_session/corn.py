import os, sys
os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np, cv2
from visuoteach.sim import SimCamera, build_cell
from visuoteach.sim.world import World
from visuoteach.geometry import se3
seed, n = int(sys.argv[1]), int(sys.argv[2])
w = World.ideal()
cell = build_cell(w.cell_spec("robots", seed=seed))
cam = SimCamera(cell, w.camera_config(seed=seed), streaming=False)
v = cam.calibration_views(n, seed=seed)
true = cam.true_rig()
obj = v.board.object_points()
cols, rows = v.board.inner_corners
print("obj first/last", obj[0], obj[-1], obj.shape)
for k in range(n):
    g = cv2.cvtColor(v.left[k], cv2.COLOR_BGR2GRAY)
    ok, c = cv2.findChessboardCornersSB(g, (cols, rows), flags=cv2.CALIB_CB_ACCURACY)
    P = se3.transform_points(v.T_cam_board[k], obj)
    p = (true.left.K @ (P / P[:, 2:3]).T).T[:, :2]
    c = c.reshape(-1, 2)
    # order may be reversed
    if np.linalg.norm(c[0] - p[0]) > np.linalg.norm(c[-1] - p[0]): c = c[::-1]
    d = c - p
    cen = p - true.left.K[:2, 2]
    # fit d = s*cen + t
    A = np.concatenate([cen.reshape(-1, 1), np.tile(np.eye(2), (len(p), 1))], 1)
    sol = np.linalg.lstsq(A, d.reshape(-1), rcond=None)[0]
    res = d.reshape(-1) - A @ sol
    print(k, "mean d", np.round(d.mean(0), 3), "scale %", round(sol[0] * 100, 3), "shift", np.round(sol[1:], 3), "res rms", round(float(np.sqrt((res**2).mean())), 3), "Z", round(float(P[:, 2].mean()), 3))
