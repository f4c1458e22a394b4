import sys, json, os
sys.path.insert(0, "/work/main/benchmarks")
import visuoteach.experiments.trajectory as tj
if os.environ.get("DRIFT"):
    _TC = tj.TrajectoryConfig
    tj.TrajectoryConfig = lambda **kw: _TC(**kw, offset_drift=True)
if os.environ.get("ACC"):
    a, w = map(float, os.environ["ACC"].split(","))
    tj.TASK1_ACCEL_LIMITS = {"max_accel_m_s2": a, "max_angular_accel_rad_s2": w}
import error_budget as eb
if __name__ == "__main__":
    row = eb.run_cell(sys.argv[1], int(sys.argv[2]))
    row["drift"] = bool(os.environ.get("DRIFT")); row["acc"] = os.environ.get("ACC")
    open("/tmp/diag/eb2_rows.jsonl", "a").write(json.dumps(row, default=float) + "\n")
