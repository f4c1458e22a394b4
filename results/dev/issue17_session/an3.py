import pickle, sys, numpy as np
from visuoteach.geometry import se3
d = pickle.load(open(sys.argv[1], "rb"))
tt, TT, Tcw = d["tt"], d["TT"], d["Tcw"]
k = int(sys.argv[2])
T = d["traces"][k]["A"]
moved = np.flatnonzero(np.any(np.abs(np.diff(T.T_cam_target[:, :3, 3], axis=0)) > 0, axis=1))
w = slice(int(moved[0]), int(moved[-1]) + 2)
t = T.t[w]; idx = np.searchsorted(tt, t - 1e-9).clip(0, len(tt) - 1)
Ttrue = Tcw @ TT[idx]
Tc = T.T_cam_tool[w]
e = (Tc[:, :3, 3] - Ttrue[:, :3, 3]) * 1e3
n = np.linalg.norm(e, axis=1)
print("mean |e|", n.mean().round(3), "time span", round(t[-1]-t[0],2))
# smooth with 100 ms window
from scipy.ndimage import uniform_filter1d
es = uniform_filter1d(e, 100, axis=0)
print("after 100ms moving average, mean |e|", np.linalg.norm(es, axis=1).mean().round(3), " residual fast part", np.linalg.norm(e-es, axis=1).mean().round(3))
for i in range(0, len(t), len(t)//25):
    print(f"{t[i]-t[0]:6.2f}s |e|={n[i]:.3f} e={np.round(e[i],3)}")
# also vision measurement error at fusion times
m = d["meas"][k]["A"]
idm = np.searchsorted(tt, m.t - 1e-9).clip(0, len(tt)-1)
em = (m.T_cam_tool[:, :3, 3] - (Tcw @ TT[idm])[:, :3, 3]) * 1e3
print("vision meas err mean |e|", np.linalg.norm(em, axis=1).mean().round(3), "mean vec", em.mean(0).round(3))
p = Ttrue[:, :3, 3] * 1e3
dt = np.gradient(t)
v = np.gradient(p, axis=0) / dt[:, None]
from scipy.ndimage import uniform_filter1d
v = uniform_filter1d(v, 20, axis=0)
tau = -(e * v).sum() / (v * v).sum()
print("lag fit tau (s)", round(tau, 4), "residual after lag", np.linalg.norm(e + tau * v, axis=1).mean().round(3), "mean speed mm/s", np.linalg.norm(v, axis=1).mean().round(1))
# in target frame? also fit lag per axis
for ax in range(3):
    ta = -(e[:, ax] * v[:, ax]).sum() / (v[:, ax] ** 2).sum()
    print(" axis", ax, "tau", round(ta, 4), "std v", v[:, ax].std().round(1))
# compare with the kinematic estimate (T_cam_base true? no) : the estimate-truth vs the kinematic pose's drift
Tb = T.T_base_tool[w]
M = Ttrue @ np.linalg.inv(Tb)
X = se3.mean(M, robust=False) if hasattr(se3, "mean") else M[0]
pk = (X @ Tb)[:, :3, 3] * 1e3
delta = p - pk  # truth minus the kinematic prediction through one fixed T_cam_base
pe = Tc[:, :3, 3] * 1e3 - pk
print("kinematic offset variation along the path (mm): range per axis", np.round(delta.max(0) - delta.min(0), 3))
for i in range(0, len(t), len(t)//12):
    print(f"{t[i]-t[0]:5.2f}s truth-kin {np.round(delta[i]-delta.mean(0),3)}  est-kin {np.round(pe[i]-delta.mean(0),3)}")
