"""Dev: the needle grasp measured by the robot's showing (show_needle_by_robot) across cells, against truth.

Run: python results/dev/issue16_session3/grasp_cells.py --cells 7200,7202 --world ideal --grasps 6
Not a reported figure (dev seeds)."""
import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))
from vision import _grasp_errors  # noqa: E402

from visuoteach.experiments import needle_grasp as ng  # noqa: E402
from visuoteach.experiments.demo import DemoConfig  # noqa: E402
from visuoteach.experiments.session import VisionSource, calibrate, open_cell, register  # noqa: E402
from visuoteach.experiments.stitches import _FrameTap  # noqa: E402
from visuoteach.geometry import se3  # noqa: E402
from visuoteach.sim.world import World  # noqa: E402


SHOWN = []
SESSION = []
_orig = ng.detect_grasp_frames


def _keep(rig, shown, tool, needle, body=None):
    SHOWN[:] = [shown, SESSION[0].harness.T_cam_body("driver_a")]
    return _orig(rig, shown, tool, needle, body)


ng.detect_grasp_frames = _keep
_orig_at = ng._show_at


def _at(session, tap, source, tool, q_view, *args):
    lim = session.robots["A"].joint_limits
    g, why = _orig_at(session, tap, source, tool, q_view, *args)
    room = np.degrees(np.min(np.minimum(q_view - lim[:, 0], lim[:, 1] - q_view)))
    print(f"  posture q7 {q_view[6]:.2f} room {room:.1f} deg: {why[:70]}", flush=True)
    return g, why


ng._show_at = _at


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", default="7200")
    ap.add_argument("--world", default="ideal")
    ap.add_argument("--grasps", type=int, default=6)
    ap.add_argument("--out", default="/tmp/grasp_cells")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in [int(s) for s in a.cells.split(",")]:
        setup = replace(DemoConfig.quick().setup, seed=seed, world=getattr(World, a.world)())
        s = open_cell(setup)
        SESSION[:] = [s]
        try:
            rig = calibrate(s, setup, tempfile.mkdtemp())
            src = VisionSource(s.camera, rig, list(s.tools.values()))
            regs = register(s, setup, src)
            src.close()
            tap = _FrameTap(s.camera)
            source = VisionSource(tap, rig, list(s.tools.values()))
            spec = s.needle
            rng = np.random.default_rng(seed)
            q_start = s.layout.home("A")
            for k in range(a.grasps):
                slip, tilt = rng.normal(0, 0.03), rng.normal(0, np.radians(1.5))
                T_true = se3.from_rotvec([0.0, tilt, 0.0]) @ spec.T_tool_needle(spec.grasp_angle_rad + slip)
                s.cell.set_jaw("driver_a", True)
                s.cell.attach_needle("driver_a", T_true)
                g, why = ng.show_needle_by_robot(s, tap, source, q_start, spec)
                e = _grasp_errors(g, T_true, spec)
                # The same frames with the driver's true pose (dev only): what the tool pose's error costs.
                import dataclasses
                T_true_tool = SHOWN[1]
                fixed = [None if it is None else (it[0], {**it[1], "driver_a": dataclasses.replace(it[1]["driver_a"], T_cam_tool=T_true_tool)}) for it in (SHOWN[0] if SHOWN else [])]
                g_t, why_t, _ = _orig(rig, fixed, "driver_a", spec, s.tools["driver_a"]) if fixed else (g, why, 0)
                et = _grasp_errors(g_t, T_true, spec)
                pose_err = [1e3 * se3.translation_distance(it[1]["driver_a"].T_cam_tool, T_true_tool) for it in SHOWN[0] if it is not None] if SHOWN else []
                en = _grasp_errors(spec.T_tool_needle(), T_true, spec)
                row = {"seed": seed, "k": k, "why": why, "tip_mm": e[0], "tilt_deg": e[1], "yaw_deg": e[2],
                       "slip_rad": e[3], "nominal_tip_mm": en[0], "truepose_tip_mm": et[0], "truepose_tilt_deg": et[1], "truepose_yaw_deg": et[2], "truepose_slip": et[3], "tool_pose_err_mm": float(np.median(pose_err)) if pose_err else None,
                       "reg_A_mm": regs["A"].rms_translation_mm if hasattr(regs["A"], "rms_translation_mm") else None}
                print(json.dumps(row), flush=True)
                rows.append(row)
                if (why != "vision" or k == 0) and SHOWN and SHOWN[0] and SHOWN[0][0] is not None:
                    fr = SHOWN[0][0][0]
                    cv2.imwrite(str(out / f"{seed}_{k}_left.png"), fr.left.image)
                    cv2.imwrite(str(out / f"{seed}_{k}_right.png"), fr.right.image)
            source.close()
        finally:
            s.close()
    (out / "rows.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
