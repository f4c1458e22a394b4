"""Task 1 (the error budget's run_cell) on one cell with the filter's offset drift on or off (DRIFT=0|1)."""
import sys, json, os
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
import visuoteach.experiments.trajectory as tj
drift = os.environ["DRIFT"] == "1"
_TC = tj.TrajectoryConfig
tj.TrajectoryConfig = lambda **kw: _TC(**kw, offset_drift=drift)
import error_budget as eb
if __name__ == "__main__":
    row = eb.run_cell(sys.argv[1], int(sys.argv[2]))
    row["offset_drift"] = drift
    open(sys.argv[3], "a").write(json.dumps(row, default=float) + "\n")
