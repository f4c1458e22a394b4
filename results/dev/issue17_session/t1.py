import json, sys, time
import numpy as np
sys.path.insert(0, "/work/main/benchmarks")
import visuoteach.experiments.trajectory as tj
from visuoteach.geometry import se3

rec = {}
orig = tj.measure_pose
def mp(session, source, tool, *a, **k):
    T = orig(session, source, tool, *a, **k)
    if tool == "mandrel" and "meas" not in rec:
        rec["meas"] = T
        rec["true"] = session.harness.T_cam_body("mandrel")
        rec["Tcw"] = session.harness.T_cam_world()
    return T
tj.measure_pose = mp
orig_run = tj.run_trajectory_trials
def rtt(*a, **k):
    r = orig_run(*a, **k)
    rec["res"] = r
    return r
tj.run_trajectory_trials = rtt
import error_budget as eb
import visuoteach.experiments.simharness as sh
from visuoteach.control.executor import Executor
_ticks = []
_oc = sh._BodyLog.__call__
def _call(self, t):
    _ticks.append((t, self.cell.pose(self.bodies[0])))
    _oc(self, t)
sh._BodyLog.__call__ = _call
_runs = []
_orun = Executor.run
def _erun(self, *a, **k):
    r = _orun(self, *a, **k)
    _runs.append(r)
    return r
Executor.run = _erun

eb_run = eb.run_cell

if __name__ == "__main__":
    world, seed = sys.argv[1], int(sys.argv[2])
    import visuoteach.experiments.trajectory  # noqa
    # patch the name imported inside run_cell
    import os, dataclasses
    import visuoteach.experiments.session as ses
    nv = int(os.environ.get("NV", "8"))
    Orig = ses.CellSetup
    def CS(**kw):
        kw["calibration_views"] = nv
        return Orig(**kw)
    ses.CellSetup = CS
    orig_cal = ses.calibrate
    def cal(session, *a, **k):
        r = orig_cal(session, *a, **k)
        rec["rig"] = ses.rig_error(session)
        if os.environ.get("TRUERIG"):
            session.rig = session.harness.true_rig(); return session.rig
        return r
    ses.calibrate = cal
    if os.environ.get("DRIFT"):
        _TC = tj.TrajectoryConfig
        tj.TrajectoryConfig = lambda **kw: _TC(**kw, offset_drift=True)
    row = eb.run_cell(world, seed)
    r = rec["res"]
    D = rec["meas"] @ se3.inv(rec["true"])
    out = {"seed": seed, "world": world, "servo_mm": row.get("servo_mm"), "servo_deg": row.get("servo_deg")}
    dT = se3.inv(rec["true"]) @ rec["meas"]
    out["mandrel_err_mm"] = float(np.linalg.norm(dT[:3, 3]) * 1e3)
    out["mandrel_err_deg"] = float(np.degrees(se3.rotation_angle(dT[None], np.eye(4)[None])[0]))
    ref_meas = D @ r.T_cam_reference
    out["ref_shift_mm"] = float(np.mean(se3.translation_distance(ref_meas, r.T_cam_reference)) * 1e3)
    for k, T in r.executed.items():
        e_true = tj.dtw_errors(r.T_cam_reference, T)
        e_meas = tj.dtw_errors(ref_meas, T)
        out[k] = {"vs_truth_mm": e_true[0] * 1e3, "vs_measured_ref_mm": e_meas[0] * 1e3,
                  "vs_truth_deg": np.degrees(e_true[1]), "vs_measured_ref_deg": np.degrees(e_meas[1])}
    tt = np.array([t for t, _ in _ticks]); TT = np.stack([T for _, T in _ticks])
    import visuoteach.experiments.trajectory as tj2
    Tcw = rec["true"] @ np.linalg.inv(rec["true"])  # placeholder
    rel = []
    for r_ in _runs:
        for name, m in r_.measurements.items():
            idx = np.searchsorted(tt, m.t).clip(0, len(tt) - 1)
            rel.append((idx, m.T_cam_tool))
    out["vision"] = []
    out["rig"] = rec.get("rig")
    rec["ticks"] = (tt, TT); rec["runs"] = _runs
    import pickle; pickle.dump({"tt": tt, "TT": TT, "meas": [(r_.measurements) for r_ in _runs], "traces": [r_.traces for r_ in _runs], "mand_meas": rec["meas"], "mand_true": rec["true"], "Tcw": rec["Tcw"]}, open(f"/tmp/diag/vis_{seed}_{nv}{os.environ.get('TAG','')}.pkl", "wb")); out["nv"] = nv
    print(json.dumps(out, indent=1, default=float))
