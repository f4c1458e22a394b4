import sys, tempfile, time
from dataclasses import replace
from visuoteach.experiments.demo import DemoConfig
from visuoteach.experiments.session import calibrate, open_cell
from visuoteach.sim.world import World
NS = (8, 16, 32)
for seed in map(int, sys.argv[1:]):
    for n in NS:
        setup = replace(DemoConfig.quick().setup, seed=seed, world=World.ideal(), calibration_views=n)
        s = open_cell(setup); t = time.perf_counter()
        rig = calibrate(s, setup, tempfile.mkdtemp())
        e = s.harness.rig_error(rig)
        print(seed, n, {k: round(v, 5) for k, v in e.items()}, "%.1f s" % (time.perf_counter() - t), flush=True)
        s.close()
