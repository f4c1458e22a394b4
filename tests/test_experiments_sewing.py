"""Task 2 end to end, small: three demonstrations seen by the cameras (10 Hz to keep it short), learnt, and
single stitches reproduced by the robots, normally and under forced faults."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.control.taskref import task_reference
from visuoteach.demo.recording import read_recording
from visuoteach.experiments.demonstrations import learn_demonstrations, record_demonstrations
from visuoteach.experiments.harness import Fault, LabHarness
from visuoteach.experiments.postures import flange_roll_range, joint7_room, nominal_grasp, start_posture, task_start_q
from visuoteach.experiments.session import VisionSource, open_session, register_robots
from visuoteach.experiments.sewing import plot_results, summarise
from visuoteach.experiments.stitches import (
    EXECUTOR_REASONS,
    SEWING_JAW_WAIT_S,
    SEWING_SERVO_LIMITS,
    SewingConfig,
    executor_settings,
    run_stitches,
)
from visuoteach.geometry import se3
from visuoteach.learn.task import TaskModel
from visuoteach.sim import REASONS, CameraConfig, sewing_cell

CAMERA = CameraConfig(rate_hz=10.0)


@pytest.fixture(scope="module")
def learnt(tmp_path_factory):
    out = tmp_path_factory.mktemp("sewing")
    s = open_session(sewing_cell("demonstration"), CAMERA)
    try:
        # Three demonstrations: in seed 0's the two drivers line up along the view while A re-grasps and
        # vision loses A for that whole (short) primitive; the pipeline must drop it and say why.
        recs = record_demonstrations(s, s.harness.true_rig(), out / "demos", 3, seed=0, measure_grasp=True)
    finally:
        s.close()
    model, dropped = learn_demonstrations([r.path for r in recs], out / "task.json", k_values=range(1, 3))
    return recs, model, dropped, out


@pytest.fixture(scope="module")
def robots():
    s = open_session(sewing_cell("robots"), CAMERA)
    s.rig = s.harness.true_rig()
    src = VisionSource(s.camera, s.rig, [s.tools["driver_a"], s.tools["driver_b"]])
    register_robots(s, src, ["A", "B"], n_poses=6, settle_s=0.6)
    src.close()
    yield s
    s.close()


def test_demonstrations_are_tracked_recorded_and_learnt(learnt):
    recs, model, dropped, out = learnt
    assert len(dropped) <= 1
    for path, why in dropped.items():
        assert "tracked in 0 frames of primitive" in why, (path, why)
    for r in recs:
        d = read_recording(r.path)
        assert d.object_name == "needle" and d.task_frame == "mandrel"
        assert d.initial_holder == "driver_a"
        assert len(d.events) == 4  # B closes, A opens, A closes, B opens
        assert d.metadata["grasps"][0]["tool"] == "driver_a"
        # The tracker saw the tools to within a millimetre of the truth (median).
        assert max(r.tracking_error_m.values()) < 1e-3
        # The person showed the needle to the cameras first: the grasp recorded is vision's, the needle's
        # centre to within half a millimetre and its orientation (slip included) to a couple of degrees.
        assert r.grasp_source == "vision", r.grasp_source
        assert d.metadata["grasp_source"] == "vision"
        assert r.grasp_error_m < 0.5e-3 and r.grasp_error_rad < np.radians(2.5)
    assert len(model.primitives) == 5
    assert TaskModel.load(out / "task.json").tools == model.tools


def test_sewing_servo_limits_are_what_the_arms_can_do():
    from visuoteach.control.pbvs import ServoLimits
    from visuoteach.sim.cell import JAW_OPEN_RAD, JAW_SPEED_RAD_S
    from visuoteach.sim.kinematics import dh_table

    kinds = {arm.name: arm.kind for arm in sewing_cell("robots").arms}
    assert kinds["A"] == kinds["B"] == "iiwa14"
    w7 = dh_table("iiwa14").vmax[6]  # joint 7 turns the driver about its shaft: 135 deg/s
    kw = executor_settings(SewingConfig(), 30.0)
    lim = kw["limits"]
    assert lim is SEWING_SERVO_LIMITS and ServoLimits().max_angular_speed_rad_s < lim.max_angular_speed_rad_s < w7
    assert lim.max_speed_m_s < kw["safety"].max_tool_speed_m_s  # the servo never trips the speed stop
    assert kw["safety"].camera_period_s == pytest.approx(1 / 30)
    assert kw["jaw_wait_s"] == SEWING_JAW_WAIT_S == pytest.approx(JAW_OPEN_RAD / JAW_SPEED_RAD_S)
    # The configuration's executor settings win.
    mine = ServoLimits(max_speed_m_s=0.05)
    assert executor_settings(SewingConfig(executor_kwargs={"limits": mine}), 30.0)["limits"] is mine


def test_start_posture_flips_the_wrist_only_when_it_gives_joint_7_room(robots):
    r = robots.robots["A"]
    q = robots.layout.home("A")
    same, flipped = start_posture(r, q, (0.0, 0.0))
    assert not flipped and np.allclose(same, q)
    # A posture whose joint 7 has 0.5 rad of room upwards, for a roll of 1 rad: the flipped wrist has room.
    hi7 = r.joint_limits[6, 1]
    q1 = np.array([0.0, 0.6, 0.0, -1.5, 1.6, 0.8, hi7 - 0.5])
    q2, flipped = start_posture(r, q1, (0.0, 1.0))
    assert flipped
    assert se3.translation_distance(r.forward_kinematics(q2), r.forward_kinematics(q1)) < 1e-9
    assert se3.rotation_angle(r.forward_kinematics(q2), r.forward_kinematics(q1)) < 1e-9
    assert q2[6] + 1.0 < hi7
    # Arm A's own home: its flipped wrist would leave joint 5 a quarter radian from its limit: not taken.
    _, flipped = start_posture(r, q, (0.0, 1.0))
    assert not flipped


def test_task_start_puts_each_tool_at_its_first_reference_pose_with_joint_7_room(robots, learnt):
    from visuoteach.sim.layout import T_WORLD_MANDREL

    ref = task_reference(learnt[1], {"driver_a": "A", "driver_b": "B"})
    lay = robots.layout
    for a in ("A", "B"):
        r = robots.robots[a]
        grasp = nominal_grasp(robots.needle, receiver=a == "B")
        roll = flange_roll_range(ref, a, r.T_ee_tool, grasp)
        q = task_start_q(r, ref, grasp, lay.home(a), roll, lay.T_world_base[a], lay.T_world_task)
        tr = next(t for t in ref.primitives[0].tracks if t.robot == a)
        T = tr.T_frame_target[0] if tr.target == "tool" else tr.T_frame_target[0] @ se3.inv(grasp)
        T_want = se3.inv(r.nominal_T_world_base()) @ T_WORLD_MANDREL @ T
        T_got = r.forward_kinematics(q) @ r.T_ee_tool
        assert se3.translation_distance(T_got, T_want) < 1e-4 and se3.rotation_angle(T_got, T_want) < 1e-3
        assert joint7_room(r, q, roll) > -0.5  # joint 7 itself has room (the margin counts joint 5 too)
        assert r.joint_limits[6, 0] < q[6] + roll[0] and q[6] + roll[1] < r.joint_limits[6, 1]


def test_the_registered_start_is_used_or_the_plan_kept_with_its_reason(robots, learnt):
    from visuoteach.experiments.postures import registered_start_q

    ref = task_reference(learnt[1], {"driver_a": "A", "driver_b": "B"})
    lay, r = robots.layout, robots.robots["A"]
    grasp = nominal_grasp(robots.needle)
    roll = flange_roll_range(ref, "A", r.T_ee_tool, grasp)
    q_plan = task_start_q(r, ref, grasp, lay.home("A"), roll, lay.T_world_base["A"], lay.T_world_task)
    # The task frame in the camera where the layout puts it, through A's registration.
    T_cam_base = robots.T_cam_base("A")
    T_cam_task = T_cam_base @ se3.inv(lay.T_world_base["A"]) @ lay.T_world_task
    # The task frame 2 mm off where the layout puts it: a small move of the planned posture.
    shifted = T_cam_task @ se3.make(t=[0.002, 0.0, 0.0])
    q, how = registered_start_q(r, ref, grasp, q_plan, T_cam_base, r.T_ee_tool, shifted)
    assert how == "registered" and 0 < np.max(np.abs(q - q_plan)) < 0.1
    tr = next(t for t in ref.primitives[0].tracks if t.robot == "A")
    T_want = (
        se3.inv(T_cam_base)
        @ shifted
        @ (tr.T_frame_target[0] if tr.target == "tool" else tr.T_frame_target[0] @ se3.inv(grasp))
    )
    assert se3.translation_distance(r.forward_kinematics(q) @ r.T_ee_tool, T_want) < 1e-4
    # Two metres off: out of reach, the plan is kept and the reason named.
    q, how = registered_start_q(r, ref, grasp, q_plan, T_cam_base, r.T_ee_tool, T_cam_task @ se3.make(t=[2.0, 0, 0]))
    assert np.array_equal(q, q_plan) and how.startswith("planned (") and "reach" in how


@pytest.fixture(scope="module")
def one_stitch(robots, learnt):
    return run_stitches(robots, learnt[1], SewingConfig(stitches=1, seed=3, measure_grasp=True))


def test_a_stitch_reports_success_or_a_reason(one_stitch):
    (st,) = one_stitch.stitches
    assert st.success == (st.reason is None)
    if not st.success:
        assert st.reason in REASONS or st.reason in EXECUTOR_REASONS.values()
        assert st.detail
    assert st.seeds == {"stitch": [3, 0]}
    assert st.grasp_source == "vision", st.grasp_source  # A showed the needle to the cameras
    assert set(st.start_postures) == {"A", "B"} and all(
        h.startswith(("registered", "planned (")) for h in st.start_postures.values()
    )
    assert np.isfinite(st.cycle_time_s) and st.cycle_time_s > 0


def test_camera_blackout_mid_primitive_fails_the_stitch_as_tracking_lost(robots, learnt):
    _, model, _, _ = learnt
    cfg = SewingConfig(stitches=1, fault=Fault("blackout", at_s=0.3))
    (st,) = run_stitches(robots, model, cfg).stitches
    assert not st.success
    assert st.reason == "tracking lost"
    assert st.failed_primitive is not None and st.failed_primitive.startswith("1:")


def test_a_share_of_the_stitches_runs_in_a_worker_on_a_fresh_cell(robots, learnt):
    """``run_stitches_fresh`` in the worker process: the cell built again from its spec, with the calibration
    and registrations of the calibrated session, runs stitch 1 (0-based) with that stitch's own seeds; the
    forced blackout falls on the share's first stitch and is reported as in the calibrated session."""
    from visuoteach.experiments.shares import run_stitches_fresh
    from visuoteach.experiments.worker import Worker, report

    *_, out = learnt
    cfg = SewingConfig(stitches=1, first=1, fault=Fault("blackout", at_s=0.3))
    w = Worker()
    lines: list[str] = []
    try:
        job = w.submit(
            run_stitches_fresh,
            sewing_cell("robots"),
            CAMERA,
            robots.calibration(),
            robots.registrations,
            out / "task.json",
            cfg,
            report,
        )
        (st,) = w.wait(job, lines.append).stitches
    finally:
        w.close()
    assert st.index == 1 and st.pair == 1 and st.seeds == {"stitch": [0, 1]}
    assert not st.success and st.reason == "tracking lost"
    assert st.failed_primitive is not None and st.failed_primitive.startswith("1:")
    assert any("index 1" in line for line in lines), lines


def test_joint_7_started_against_its_limit_fails_the_stitch_as_joint_limit(robots, learnt):
    _, model, _, _ = learnt
    ref = task_reference(model, {"driver_a": "A", "driver_b": "B"})
    lo, hi = flange_roll_range(ref, "A", robots.robots["A"].T_ee_tool, robots.needle.T_tool_needle())
    assert hi - lo > np.radians(90)  # the insert rolls the driver about its shaft by a large angle
    (st,) = run_stitches(robots, model, SewingConfig(stitches=1, fault=Fault("joint_limit"))).stitches
    assert not st.success
    assert st.reason == "joint limit"
    assert "robot A: joint 7" in st.detail
    assert st.failed_primitive is not None and st.failed_primitive.startswith("1:")


def test_summary_and_figures(one_stitch, learnt, tmp_path):
    import json

    recs = learnt[0]
    summary = summarise(one_stitch, one_stitch, recs, {}, {"A": (0.001, 0.01)})
    json.dumps(summary)  # machine-readable as it is
    assert summary["stitches"] == 1 and summary["successes"] == int(one_stitch.stitches[0].success)
    assert sum(summary["failure_reasons"].values()) == 1 - summary["successes"]
    assert len(summary["per_stitch"]) == 1 and len(summary["demonstrations"]) == len(recs) == 3
    # The learnt needle path's own clearance (the design alone), per primitive that moves the needle: the
    # insertion by driver A and the pull by driver B at least.
    margin, learnt = summary["reference_clearance_m"], summary["learnt_clearance_m"]
    assert all(np.isfinite(v) for v in margin.values()), margin
    assert any("holder driver_a" in k for k in margin) and any("holder driver_b" in k for k in margin), margin
    # By default the learnt path is reproduced as it is (refine_on_design's own tests hold one to the design),
    # and the report says so.
    assert summary["design_hold"].startswith("not asked"), summary["design_hold"]
    assert learnt == margin, (learnt, margin)
    for p in plot_results(one_stitch, one_stitch, tmp_path):
        assert (tmp_path / p.split("/")[-1]).stat().st_size > 1000


def _noisy(rng, T, sigma_m, sigma_rad):
    return se3.from_rotvec(rng.normal(0, sigma_rad, 3), rng.normal(0, sigma_m, 3)) @ T


def test_the_handover_grasp_is_averaged_over_the_frames_both_jaws_held_the_needle():
    from types import SimpleNamespace

    from visuoteach.control.executor import ExecutionResult, Measurements
    from visuoteach.experiments.stitches import handover_grasps

    rng = np.random.default_rng(3)
    G_a = se3.from_rotvec([0.0, 0.0, 0.3], [0.004, 0.0, 0.0])  # T_A_needle
    G_b = se3.from_rotvec([np.pi, 0.0, 2.8], [0.004, 0.001, 0.0])  # T_B_needle, the truth
    t = np.arange(0.0, 2.0, 1.0 / 30.0)
    t_close = 1.0
    T_cam_a = np.stack([se3.from_rotvec([0.0, 0.1 * k, 0.2], [0.1, 0.0, 0.3]) for k in t])
    # B is elsewhere before it closes on the needle, then rigidly with A through it.
    T_cam_b = np.stack(
        [
            Ta @ G_a @ se3.inv(G_b) if k >= t_close else se3.make(None, [0.0, 0.05, 0.3])
            for Ta, k in zip(T_cam_a, t, strict=True)
        ]
    )
    meas_a = np.stack([_noisy(rng, T, 3e-4, np.radians(0.3)) for T in T_cam_a])
    meas_b = np.stack([_noisy(rng, T, 3e-4, np.radians(0.3)) for T in T_cam_b])
    res = ExecutionResult((), {}, (), {"A": Measurements(t, meas_a, T_cam_a), "B": Measurements(t, meas_b, T_cam_b)})
    prim = SimpleNamespace(tracks=(SimpleNamespace(robot="B", jaw_start="closed", jaw_end=None),))
    jaws = {"A": "closed", "B": "open"}
    out = handover_grasps(prim, res, [(t_close - 0.1, "B", "closed")], None, {"A": G_a}, jaws, 0.1, 2.0)
    assert jaws == {"A": "closed", "B": "closed"}
    assert set(out) == {"A", "B"} and np.array_equal(out["A"], G_a)
    tip = np.array([-0.004, 0.0, 0.0])
    err = np.linalg.norm(se3.transform_points(out["B"], tip) - se3.transform_points(G_b, tip))
    # One frame's grasp errs by the two tools' errors (about 0.5 mm here); 27 frames average them down.
    single = [
        np.linalg.norm(se3.transform_points(se3.inv(mb) @ ma @ G_a, tip) - se3.transform_points(G_b, tip))
        for ma, mb in zip(meas_a[t >= t_close], meas_b[t >= t_close], strict=True)
    ]
    assert err < 0.35 * np.median(single)
    # A primitive that leaves only one jaw closed keeps the grasps as they were.
    prim_open = SimpleNamespace(tracks=(SimpleNamespace(robot="A", jaw_start="open", jaw_end=None),))
    kept = handover_grasps(prim_open, res, [], None, out, {"A": "closed", "B": "closed"}, 0.1, 2.0)
    assert kept is out


def test_the_stitch_loop_runs_on_a_cell_without_ground_truth(robots, learnt):
    """The loop talks to the cell through its protocols and a harness: with a real cell's harness (an
    operator loads the needle; no ground truth, no forced faults) it runs the stitch to its end and reports
    it completed, not judged. The simulated cell stands in for the lab; the "operator" loads the needle."""
    _, model, _, _ = learnt
    cell = robots.harness.cell
    told: list[str] = []

    def operator(text: str) -> None:
        told.append(text)
        if text.startswith("take the needle out"):
            cell.release_needle()
        elif text.startswith("load the needle"):
            cell.attach_needle("driver_a")

    sim = robots.harness
    robots.harness = LabHarness(operator)
    try:
        with pytest.raises(Exception, match="forces no faults"):
            run_stitches(robots, model, SewingConfig(stitches=1, fault=Fault("blackout")))
        (st,) = run_stitches(robots, model, SewingConfig(stitches=1, seed=5)).stitches
    finally:
        robots.harness = sim
    assert told == ["take the needle out of the jaws", "load the needle in the jaws of driver_a"]
    assert st.check is None and np.isnan(st.grasp_offset_rad[0])
    if st.failed_primitive is None:
        assert st.success and not st.judged and "not judged" in st.detail
    else:
        assert not st.success and st.judged


def test_a_cell_without_a_start_posture_inside_the_limits_is_refused(robots, learnt):
    """The start postures are chosen by a dry run of the whole reference on the arm's own model; a cell
    in which no candidate keeps every joint the required margin inside its limits is refused before the
    first stitch, naming the robot and the joint (here: a margin no arm has, 2 rad)."""
    from visuoteach.errors import TaskRefused
    from visuoteach.experiments.postures import StartPostureError, task_margins

    ref = task_reference(learnt[1], {"driver_a": "A", "driver_b": "B"})
    lay, r = robots.layout, robots.robots["A"]
    grasp = nominal_grasp(robots.needle)
    roll = flange_roll_range(ref, "A", r.T_ee_tool, grasp)
    q = task_start_q(r, ref, grasp, lay.home("A"), roll, lay.T_world_base["A"], lay.T_world_task)
    m = task_margins(r, ref, grasp, q, lay.T_world_base["A"], lay.T_world_task)
    assert m.shape == (7,) and m[:6].min() > np.radians(2.9)  # the chosen posture keeps its joints inside
    with pytest.raises(StartPostureError, match=r"robot A: no start posture .* joint \d") as exc:
        task_start_q(r, ref, grasp, lay.home("A"), roll, lay.T_world_base["A"], lay.T_world_task, min_margin_rad=2.0)
    assert isinstance(exc.value, TaskRefused)
