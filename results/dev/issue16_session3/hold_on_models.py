import sys
import numpy as np
from visuoteach.learn.task import TaskModel
from visuoteach.control.taskref import task_reference
from visuoteach.control.roles import Roles
from visuoteach.vision.sewing import load_sewing_objects
from visuoteach.experiments.stitch_refinement import refine_on_design
design, needle = load_sewing_objects()
roles = Roles(holders={"A": "driver_a", "B": "driver_b"}, fixture=("C", "mandrel"), task_frame="mandrel", object="needle", initial_holder="driver_a")
for path in sys.argv[1:]:
    ref = task_reference(TaskModel.load(path), roles.robots_by_tool)
    out, rep = refine_on_design(ref, design, needle, roles)
    print(path.split('/')[3], rep.why)
    for k in rep.learnt_clearance_m:
        print("   ", k, "learnt %.3f refined %.3f shift %.3f mm turn %.2f deg" % (rep.learnt_clearance_m[k]*1e3, rep.refined_clearance_m[k]*1e3, rep.max_shift_m[k]*1e3, np.degrees(rep.max_turn_rad[k])))
