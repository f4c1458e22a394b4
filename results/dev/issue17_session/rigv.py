import sys, tempfile, json
from visuoteach.experiments.session import CellSetup, open_cell, calibrate_rig, rig_error
from visuoteach.sim.world import World
if __name__ == "__main__":
    world, seed = sys.argv[1], int(sys.argv[2])
    for n in map(int, sys.argv[3].split(",")):
        s = open_cell(CellSetup(seed=seed, world=World.parse(world)))
        with tempfile.TemporaryDirectory() as d:
            rig = calibrate_rig(s, d, n_views=n, seed=seed)
            e = rig_error(s)
        s.close()
        print(json.dumps({"world": world, "seed": seed, "views": n, "pairs_used": rig.meta.get("pairs_used"), "rms_px": round(rig.rms_px, 3), **{k: round(v, 5) for k, v in e.items()}}), flush=True)
