import pickle, sys, numpy as np
from visuoteach.geometry import se3
d = pickle.load(open(sys.argv[1], "rb"))
tt, TT, Tcw = d["tt"], d["TT"], d["Tcw"]
for k, tr in enumerate(d["traces"]):
    for name, T in tr.items():
        if len(T.t) < 10: continue
        moved = np.flatnonzero(np.any(np.abs(np.diff(T.T_cam_target[:, :3, 3], axis=0)) > 0, axis=1))
        if moved.size == 0: continue
        w = slice(int(moved[0]), int(moved[-1]) + 2)
        t = T.t[w]; idx = np.searchsorted(tt, t - 1e-9).clip(0, len(tt) - 1)
        Ttrue = Tcw @ TT[idx]
        Tc, Tg = T.T_cam_tool[w], T.T_cam_target[w]
        es = np.linalg.norm(Tg[:, :3, 3] - Tc[:, :3, 3], axis=1) * 1e3
        ee = np.linalg.norm(Tc[:, :3, 3] - Ttrue[:, :3, 3], axis=1) * 1e3
        et = np.linalg.norm(Tg[:, :3, 3] - Ttrue[:, :3, 3], axis=1) * 1e3
        # error vectors in the target frame, mean
        vs = np.einsum("nji,nj->ni", Tg[:, :3, :3], (Tg[:, :3, 3] - Tc[:, :3, 3])) * 1e3
        ve = np.einsum("nji,nj->ni", Tg[:, :3, :3], (Tc[:, :3, 3] - Ttrue[:, :3, 3])) * 1e3
        v = np.linalg.norm(np.diff(Tg[:, :3, 3], axis=0), axis=1).mean() / np.diff(t).mean() * 1e3
        print(f"run {k} {name} n={len(t)} ref speed {v:.1f} mm/s | servo err (target-est) mean {es.mean():.3f} mean vec {np.round(vs.mean(0),3)} | "
              f"estimate err (est-truth) mean {ee.mean():.3f} vec {np.round(ve.mean(0),3)} | total (target-truth) {et.mean():.3f}")
