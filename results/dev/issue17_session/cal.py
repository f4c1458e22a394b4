import os, sys
os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np, cv2
from visuoteach.sim import SimCamera, build_cell
from visuoteach.sim.world import World
seed, n = int(sys.argv[1]), int(sys.argv[2])
w = World.ideal()
cell = build_cell(w.cell_spec("robots", seed=seed))
cam = SimCamera(cell, w.camera_config(seed=seed), streaming=False)
v = cam.calibration_views(n, seed=seed)
true = cam.true_rig()
cols, rows = v.board.inner_corners
obj = np.zeros((cols * rows, 3), np.float32); obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * v.board.square_m
for side, imgs, K in (("left", v.left, true.left.K), ("right", v.right, true.right.K)):
    O, I = [], []
    for im in imgs:
        g = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im
        ok, c = cv2.findChessboardCornersSB(g, (cols, rows), flags=cv2.CALIB_CB_ACCURACY)
        if ok:
            O.append(obj); I.append(c.astype(np.float32))
    fl = int(os.environ.get("FL", "0")); rms, Kc, dist, r, t, sdi, sde, pve = cv2.calibrateCameraExtended(O, I, g.shape[::-1], None, None, flags=fl, criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, int(os.environ.get("IT","30")), 1e-16))
    print(side, len(O), "rms", round(rms, 3), "fx err %", round(100 * (Kc[0, 0] / K[0, 0] - 1), 3), "+-", round(100 * sdi[0, 0] / K[0, 0], 3),
          "cx,cy err", np.round(Kc[:2, 2] - K[:2, 2], 2), "+-", np.round(sdi[2:4, 0], 2), "dist", np.round(dist.ravel()[:3], 4))
    # tilt spread of views
    ang = [np.degrees(np.arccos(abs(cv2.Rodrigues(rv)[0][2, 2]))) for rv in r]
    print("  view tilts deg", np.round(sorted(ang), 0))
cam.close()
