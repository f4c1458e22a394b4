import sys, json
import numpy as np
sys.path.insert(0, "/work/main/benchmarks")
def _p(*a):
    open("/tmp/diag/spd2_out.txt", "a").write(" ".join(map(str, a)) + "\n")
import visuoteach.control.executor as ex
LOG = []
orig_sense = ex.Executor._sense
def sense(self, t):
    for r in self.robots.values():
        st = r.driver.state()
        LOG.append(("s", t, (st.T_base_ee @ r.T_ee_tool)[:3, 3].copy(), np.asarray(st.q).copy(), np.asarray(r.driver.cell.arm_target(r.driver.name)).copy()))
    return orig_sense(self, t)
orig_cmd = ex.Executor._command
def command(self, r, T_base_ee):
    LOG.append(("c", self.clock.now(), (T_base_ee @ r.T_ee_tool)[:3, 3].copy(), None))
    return orig_cmd(self, r, T_base_ee)
ex.Executor._sense = sense
ex.Executor._command = command
orun = ex.Executor.run
k = [0]
def run(self, *a, **kw):
    LOG.clear(); k[0] += 1
    try:
        return orun(self, *a, **kw)
    finally:
        s = [x for x in LOG if x[0] == "s"]; c = [x for x in LOG if x[0] == "c"]
        if len(s) > 3 and len(c) > 3:
            ps = np.stack([x[2] for x in s]); pc = np.stack([x[2] for x in c]); qs = np.stack([x[3] for x in s])
            n = min(len(ps), len(pc))
            vs = np.linalg.norm(np.diff(ps, axis=0), axis=1) / 1e-3
            vc = np.linalg.norm(np.diff(pc, axis=0), axis=1) / 1e-3
            qd = np.abs(np.diff(qs, axis=0)) / 1e-3
            gap = np.linalg.norm(pc[:n] - ps[:n], axis=1)
            i = int(vs.argmax())
            _p(f"run {k[0]} n={len(s)} actual v max {vs.max():.3f} at {i} | cmd v there {vc[min(i, len(vc)-1)]:.3f}, cmd v max {vc.max():.3f} | gap cmd-actual there {gap[min(i,n-1)]*1e3:.2f} mm, max {gap.max()*1e3:.2f} mm | joint speeds there {np.round(qd[i],2).tolist()}")
            qt = np.stack([x[4] for x in s])
            qtd = np.diff(qt, axis=0) / 1e-3
            for j in range(0, min(i + 20, len(vs)), max(1, (i + 20) // 15)):
                _p(f"   tick {j}: actual v {vs[j]:.3f} cmd v {vc[min(j, len(vc)-1)]:.3f} gap {gap[min(j,n-1)]*1e3:.2f} mm | j2 q {qs[j,1]:.5f} set {qt[j,1]:.5f} err {1e3*(qt[j,1]-qs[j,1]):.2f} mrad, v {qd[j,1] if j < len(qd) else 0:.3f} set v {qtd[j,1] if j < len(qtd) else 0:.3f}")
ex.Executor.run = run
import os
import visuoteach.experiments.trajectory as tj
if os.environ.get("ACC"):
    a, w = map(float, os.environ["ACC"].split(","))
    _SL = tj.ServoLimits
    tj.ServoLimits = lambda **kw: _SL(**kw, max_accel_m_s2=a, max_angular_accel_rad_s2=w)
import error_budget as eb
if __name__ == "__main__":
    row = eb.run_cell(sys.argv[1], int(sys.argv[2]))
    _p(json.dumps(row, default=float))
