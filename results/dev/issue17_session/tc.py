import sys, time, tempfile
import numpy as np
from visuoteach.experiments.session import CellSetup, open_cell, calibrate
from visuoteach.sim.world import World
from visuoteach.sim.toolerrors import true_tools
from visuoteach.vision.toolcal import compare_layouts
if __name__ == "__main__":
    w = World.parse(sys.argv[1]); seed = int(sys.argv[2])
    setup = CellSetup(seed=seed, calibration_views=8, register_poses=8, world=w)
    s = open_cell(setup)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        calibrate(s, setup, d)
        print("calibrate s", round(time.perf_counter() - t0, 1))
        truth = true_tools(s.harness.cell.spec)
        for n, rep in s.tool_calibrations.items():
            tr, rot, _ = compare_layouts(s.tools[n], truth[n])
            print(n, rep["frames"], rep["rms_px"], "face err mm max", round(tr.max() * 1e3, 3), "deg max", round(np.degrees(rot.max()), 3))
    s.close()
