import sys, json
def _p(*a, **k):
    k.pop("flush", None)
    open("/tmp/diag/spd_out.txt", "a").write(" ".join(map(str, a)) + "\n")

import numpy as np
sys.path.insert(0, "/work/main/benchmarks")
import visuoteach.control.executor as ex
log = []
orig = ex.Executor._sense
def sense(self, t):
    for r in self.robots.values():
        st = r.driver.state()
        p = (st.T_base_ee @ r.T_ee_tool)[:3, 3]
        if getattr(r, "_pp", None) is not None:
            log.append((len(_runs), t, float(np.linalg.norm(p - r._pp)) / self.dt, st.t))
        r._pp = p.copy()
    return orig(self, t)
ex.Executor._sense = sense
_p("patched", ex.Executor._sense is sense, flush=True)
_runs = []
orun = ex.Executor.run
def run(self, *a, **k):
    _runs.append(1)
    _p("run called", len(_runs), flush=True)
    for r in self.robots.values(): r._pp = None
    try:
        return orun(self, *a, **k)
    finally:
        L = [x for x in log if x[0] == len(_runs)]
        if L:
            v = np.array([x[2] for x in L]); i = int(v.argmax())
            _p("run", len(_runs), "ticks", len(L), "max v", round(v.max(), 4), "at tick", i, "t", round(L[i][1] - L[0][1], 3),
                  "v around", np.round(v[max(0, i - 5): i + 5], 3).tolist(), "p99", round(float(np.percentile(v, 99)), 4), flush=True)
ex.Executor.run = run
import error_budget as eb
if __name__ == "__main__":
    row = eb.run_cell(sys.argv[1], int(sys.argv[2]))
    _p(json.dumps(row, default=float))
