"""The multi-robot executor on the fake cell: primitives, jaws, speed schedule, and every safety check."""

from __future__ import annotations

import numpy as np
import pytest

from control_fakes import FakeCamera, make_cell
from visuoteach.control import noise_from_mm_rad
from visuoteach.control.driver import UnreachableError
from visuoteach.control.executor import ABORT_REASONS, Executor, SafetyConfig, reproduce
from visuoteach.control.pbvs import ServoLimits
from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack, time_warp
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3

R_CAM = noise_from_mm_rad(0.04, 1e-6)


def _cell(seed=0, names=("A",), **kw):
    return make_cell(seed, names=names, camera=FakeCamera(noise_m=0.2e-3, noise_rad=1e-3, seed=seed + 3, **kw))


def _executor(cell, **kw):
    names = list(cell.arms)
    return Executor(
        cell.arms, cell, cell,
        tools={n: f"tool_{n}" for n in names}, T_cam_base=dict(cell.T_cam_base), R=R_CAM, **kw,
    )  # fmt: skip


def _line(duration_s=1.5, length_m=0.03, n=31, direction=(1.0, 0.0, 0.0)):
    """Tool poses along a line in the task frame, from its origin, with a small turn."""
    s = np.linspace(0.0, 1.0, n)
    d = np.asarray(direction) / np.linalg.norm(direction)
    T = se3.from_rotvec(s[:, None] * [0.0, 0.0, 0.1], s[:, None] * length_m * d)
    return s * duration_s, T


def _true_errors(cell, result, robot):
    """True tool pose vs the reference, per logged tick (the cell is replayed from the trace's kinematics)."""
    tr = result.traces[robot]
    arm = cell.arms[robot]
    T_true = np.stack(
        [
            cell.T_cam_base[robot]
            @ arm.truth.fk(arm.inverse_kinematics(Tb @ se3.inv(arm.T_ee_tool)))
            @ arm.truth.T_ee_tool
            for Tb in tr.T_base_tool
        ]
    )
    return tr.t, se3.translation_distance(T_true, tr.T_cam_target)


def test_time_warp_of_the_speed_schedule():
    t = np.linspace(0.0, 2.0, 11)
    # A time scale of 2 plays the reference twice as slowly (the learnt ratio's sense), 0.5 twice as fast.
    np.testing.assert_allclose(time_warp(t, np.array([0.0]), np.array([2.0])), t * 2.0)
    np.testing.assert_allclose(time_warp(t, np.array([0.0]), np.array([0.5])), t / 2.0)
    # The speed r(t) = 1 + t on [0, 1] (time scale 1 / r): tau(1) = ln 2.
    tau = time_warp(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0]), np.array([1.0, 0.5]))
    np.testing.assert_allclose(tau, [0.0, np.log(2.0), np.log(2.0) + 0.5], rtol=1e-12)
    with pytest.raises(InvalidInputError, match="positive"):
        PrimitiveReference("p", (), np.array([0.0]), np.array([0.0]))


def test_reference_records_validate():
    t, T = _line()
    with pytest.raises(InvalidInputError, match="strictly increasing"):
        ToolTrack("A", t[::-1], T)
    with pytest.raises(InvalidInputError, match="jaw_end"):
        ToolTrack("A", t, T, jaw_end="shut")
    with pytest.raises(InvalidInputError, match="more than one track"):
        PrimitiveReference("p", (ToolTrack("A", t, T), ToolTrack("A", t, T)))


def test_two_robots_primitives_jaws_and_synchronisation():
    cell = _cell(1, names=("A", "B"))
    ex = _executor(cell)
    T_cam_slot = cell.true_T_cam_tool("tool_A") @ se3.make(None, [0.0, 0.0, 0.01])
    T_cam_B0 = cell.true_T_cam_tool("tool_B")
    T_tool_needle = se3.from_rotvec([0.0, 0.3, 0.0], [0.0, 0.0, 0.02])
    t, T = _line(1.5)
    tB, TB = _line(1.0, 0.02, direction=(0.0, 1.0, 0.0))
    task = TaskReference((
        PrimitiveReference("reach", (
            ToolTrack("A", t, T, frame="slot", jaw_end="closed"),
            ToolTrack("B", np.array([0.0]), T_cam_B0[None], static=True, jaw_start="closed"),
        )),
        PrimitiveReference("pass", (
            ToolTrack("A", np.array([0.0]), T[-1:], frame="slot", static=True),
            ToolTrack("B", tB, (T_cam_B0 @ TB) @ T_tool_needle, target="needle", jaw_end="open"),
        )),
    ))  # fmt: skip
    seen = []
    res = ex.run(task, frames={"slot": lambda: T_cam_slot}, grasps={"B": T_tool_needle}, on_primitive=seen.append)
    assert res.ok and [o.name for o in res.outcomes] == ["reach", "pass"] and seen == list(res.outcomes)
    o1, o2 = res.outcomes
    assert o2.t_start >= o1.t_end  # synchronised: the second starts when both finished the first
    assert o1.settled and o2.settled
    assert o1.final_error_m["A"] < 0.5e-3 and np.isnan(o1.final_error_m["B"])
    assert o1.n_frames["A"] > 30
    # The fused vision poses are kept with the kinematic pose at their capture times.
    m = res.measurements["A"]
    assert len(m.t) == o1.n_frames["A"] + o2.n_frames["A"]
    np.testing.assert_array_less(se3.translation_distance(cell.T_cam_base["A"] @ m.T_base_tool, m.T_cam_tool), 8e-3)
    # Jaws: B closes at the start of "reach", A closes at its end, B opens at the end of "pass".
    assert [(r, j) for _, r, j in res.jaw_events] == [("B", "closed"), ("A", "closed"), ("B", "open")]
    assert cell.arms["A"].jaw_closed and not cell.arms["B"].jaw_closed
    # The true tool follows the reference while tracking.
    tA, eA = _true_errors(cell, res, "A")
    track_A = (tA > o1.t_start + 0.6) & (tA < o1.t_end)
    assert eA[track_A].mean() < 0.6e-3
    # The static robot held still during "reach".
    trB = res.traces["B"]
    held = trB.T_base_tool[trB.primitive == 0]
    assert se3.translation_distance(held, held[0]).max() < 1e-9
    # B's tool went where the needle reference puts it.
    tB_, eB = _true_errors(cell, res, "B")
    assert eB[tB_ > o2.t_end - 0.2].mean() < 0.6e-3


def test_speed_schedule_shortens_the_tracking():
    durations = {}
    for ratio in (1.0, 2.0):
        cell = _cell(2)
        ex = _executor(cell)
        t, T = _line(2.0)
        prim = PrimitiveReference(
            "p", (ToolTrack("A", t, T, frame="slot"),), speed_times_s=np.array([0.0]), time_scale=np.array([1 / ratio])
        )
        T_cam_slot = cell.true_T_cam_tool("tool_A")
        res = ex.run(TaskReference((prim,)), frames={"slot": T_cam_slot})
        assert res.ok
        durations[ratio] = res.outcomes[0].duration_s
    # Twice the sampling rate halves the 2 s of tracking; approach and settle are about the same.
    assert durations[1.0] - durations[2.0] == pytest.approx(1.0, abs=0.15)


def test_watchdog_holds_through_a_dropout_and_resumes():
    cell = _cell(3)
    t0 = cell.now()
    cell.camera.dropouts.append((t0 + 0.8, t0 + 1.4))
    ex = _executor(cell)
    t, T = _line(2.0)
    res = ex.run(TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),)),)),
                 frames={"slot": cell.true_T_cam_tool("tool_A")})  # fmt: skip
    o = res.outcomes[0]
    assert o.ok and o.settled
    # Held from 5 frames (167 ms) after the last fresh pose until poses came back (+ latency).
    assert o.hold_s == pytest.approx(0.6 - 5 / 30, abs=0.07)
    tr = res.traces["A"]
    mid = (tr.t > t0 + 0.8 + 0.1 + 5 / 30 + 0.02) & (tr.t < t0 + 1.4 + 0.1 - 0.02)
    assert mid.sum() > 300
    assert se3.translation_distance(tr.T_base_tool[mid], tr.T_base_tool[mid][0]).max() < 1e-9  # held still
    assert o.final_error_m["A"] < 0.5e-3


def _base_x_in_slot(cell):
    """The robot's first (x) axis, expressed in the task frame of :func:`_fault_run`."""
    arm = cell.arms["A"]
    d_cam = (cell.T_cam_base["A"] @ arm.model.T_mount)[:3, 0]
    return cell.true_T_cam_tool("tool_A")[:3, :3].T @ d_cam


def _fault_run(cell, prim, **kw):
    ex = _executor(cell, **kw)
    return ex.run(TaskReference((prim, prim)), frames={"slot": cell.true_T_cam_tool("tool_A")})


def test_watchdog_aborts_after_its_timeout():
    cell = _cell(4)
    cell.camera.dropouts.append((cell.now() + 0.5, 1e9))
    t, T = _line(3.0)
    res = _fault_run(
        cell,
        PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),)),
        safety=SafetyConfig(watchdog_timeout_s=0.5),
    )
    assert len(res.outcomes) == 1 and not res.ok  # stopped at the first failure
    o = res.outcomes[0]
    assert (o.reason, o.robot) == ("vision_watchdog", "A") and "tool_A" in o.detail
    assert o.hold_s == pytest.approx(0.5, abs=0.01)


def test_joint_limit_margin_fires():
    cell = _cell(5)
    arm = cell.arms["A"]
    arm._limits[0, 1] = arm.q[0] + 0.02  # 2 cm of travel left on the first axis
    t, T = _line(2.0, 0.05, direction=_base_x_in_slot(cell))
    res = _fault_run(
        cell,
        PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),)),
        safety=SafetyConfig(joint_margin_rad=0.005),
    )
    o = res.outcomes[0]
    assert o.reason == "joint_limit" and "joint 1" in o.detail
    assert arm.q[0] <= arm._limits[0, 1] - 0.005 + 1e-3


def test_workspace_box_fires():
    cell = _cell(6)
    arm = cell.arms["A"]
    p0 = (arm.state().T_base_ee @ arm.T_ee_tool)[:3, 3]
    box = np.stack([p0 - 0.015, p0 + 0.015])
    t, T = _line(2.0, 0.05)
    res = _fault_run(
        cell,
        PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),)),
        safety=SafetyConfig(workspace_m={"A": box}),
    )
    o = res.outcomes[0]
    assert o.reason == "workspace" and o.robot == "A"
    p_end = (arm.state().T_base_ee @ arm.T_ee_tool)[:3, 3]
    assert np.all(p_end >= box[0]) and np.all(p_end <= box[1])  # the offending command was not sent


def test_speed_limit_fires():
    cell = _cell(7)
    T_goal = se3.make(None, [0.06, 0.0, 0.0])
    prim = PrimitiveReference("p", (ToolTrack("A", np.array([0.0]), T_goal[None], frame="slot"),))
    res = _fault_run(
        cell,
        prim,
        limits=ServoLimits(max_speed_m_s=0.5, max_accel_m_s2=20.0),
        safety=SafetyConfig(max_tool_speed_m_s=0.2),
    )
    o = res.outcomes[0]
    assert o.reason == "speed_limit" and "m/s" in o.detail


def test_divergence_fires_on_a_reversed_axis():
    """A wrongly configured axis (the robot moves -x when its model says +x) makes the servo push away."""
    cell = _cell(8)
    arm = cell.arms["A"]
    arm.truth.q_scale = arm.truth.q_scale * np.array([-1.0, 1, 1, 1, 1, 1])
    arm.truth.q_offset = arm.truth.q_offset + np.array([2 * arm.q[0], 0, 0, 0, 0, 0])  # same pose at the start
    T_goal = se3.make(None, 0.008 * _base_x_in_slot(cell))
    prim = PrimitiveReference("p", (ToolTrack("A", np.array([0.0]), T_goal[None], frame="slot"),))
    res = _fault_run(cell, prim)
    o = res.outcomes[0]
    assert o.reason == "divergence" and "above its minimum" in o.detail
    assert set(ABORT_REASONS) >= {"joint_limit", "workspace", "speed_limit", "vision_watchdog", "divergence"}


def test_open_loop_replay_uses_no_vision():
    cell = _cell(9)
    cell.camera.dropouts.append((0.0, 1e9))  # blind: the open-loop replay does not care
    t, T = _line(1.0)
    task = TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),)),))
    res = reproduce(
        cell.arms, cell, cell, task, tools={"A": "tool_A"}, T_cam_base=cell.T_cam_base, servo=False,
        frames={"slot": cell.true_T_cam_tool("tool_A")},
    )  # fmt: skip
    o = res.outcomes[0]
    assert o.ok and o.n_frames["A"] == 0 and o.hold_s == 0.0
    _, e = _true_errors(cell, res, "A")
    assert e[-1] > 1e-3  # the kinematic error stays in open loop


def test_missing_frame_or_grasp_is_a_clear_error():
    cell = _cell(10)
    ex = _executor(cell)
    t, T = _line()
    with pytest.raises(InvalidInputError, match="frame 'slot'"):
        ex.run(TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),)),)))
    with pytest.raises(InvalidInputError, match="grasp"):
        ex.run(TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T, target="needle"),)),)))


def test_unreachable_command_aborts():
    """A driver whose inverse kinematics gives up beyond 1 cm (a reach limit, scripted)."""
    cell = _cell(11)
    arm = cell.arms["A"]
    x0 = arm.q[0]
    ik = arm.inverse_kinematics

    def limited_ik(T_base_ee):
        q = ik(T_base_ee)
        if q[0] > x0 + 0.01:
            raise UnreachableError(f"robot {arm.name}: out of reach")
        return q

    arm.inverse_kinematics = limited_ik
    t, T = _line(2.0, 0.05, direction=_base_x_in_slot(cell))
    o = _fault_run(cell, PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot"),))).outcomes[0]
    assert (o.reason, o.robot) == ("unreachable", "A") and "out of reach" in o.detail


def test_reference_faster_than_the_servo_limits_is_slowed_not_lagged():
    # A 1.2 rad turn in 0.6 s peaks near 3.75 rad/s, well above the 1 rad/s servo limit: the speed override
    # slows the reference clock so the tool follows (small true error); without it the tool lags behind.
    s = np.linspace(0.0, 1.0, 61)
    turn = 1.2 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    T = se3.from_rotvec(turn[:, None] * [0.0, 0.0, 1.0], np.zeros((len(s), 3)))
    prim = PrimitiveReference("turn", (ToolTrack("A", s * 0.6, T, frame="slot"),))
    out = {}
    for fraction in (0.8, None):
        cell = _cell(4)
        ex = _executor(cell, limits=ServoLimits(max_angular_speed_rad_s=1.0), speed_fraction=fraction)
        plan = ex._plan(prim, {"slot": cell.true_T_cam_tool("tool_A")}, {})
        omega = np.linalg.norm(plan["A"]["twists"][:, 3:], axis=1)
        res = ex.run(TaskReference((prim,)), frames={"slot": cell.true_T_cam_tool("tool_A")})
        tr = res.traces["A"]
        lag = max(se3.rotation_angle(a, b) for a, b in zip(tr.T_cam_tool, tr.T_cam_target, strict=True))
        out[fraction] = (omega.max(), res.outcomes[0].duration_s, lag)
    (w_slow, d_slow, e_slow), (w_raw, d_raw, e_raw) = out[0.8], out[None]
    assert w_raw > 3.0 and w_slow <= 0.8 * 1.0 * 1.05  # the planned reference obeys the limit
    assert d_slow > d_raw + 0.5  # it took longer ...
    assert e_slow < 0.5 * e_raw  # ... and the tool's orientation kept up with it
    with pytest.raises(InvalidInputError, match="speed_fraction"):
        _executor(_cell(), speed_fraction=1.5)


def test_jaws_already_in_the_commanded_state_cost_no_dwell():
    durations = {}
    for want in ("open", "closed"):  # the fake arm's jaw starts open
        for wait in (0.3, 1.0):
            cell = _cell(4)
            ex = _executor(cell, jaw_wait_s=wait)
            t, T = _line(1.0)
            prim = PrimitiveReference("p", (ToolTrack("A", t, T, frame="slot", jaw_start=want),))
            res = ex.run(TaskReference((prim,)), frames={"slot": cell.true_T_cam_tool("tool_A")})
            assert res.ok and [(r, j) for _, r, j in res.jaw_events] == [("A", want)]
            durations[want, wait] = res.outcomes[0].duration_s
    # Opening an open jaw is commanded (and logged) but nothing moves, so nothing is waited for; closing it
    # waits jaw_wait_s.
    assert durations["open", 1.0] == pytest.approx(durations["open", 0.3], abs=1e-9)
    assert durations["closed", 1.0] - durations["closed", 0.3] == pytest.approx(0.7, abs=0.05)


def test_speed_override_costs_the_same_clock_time_at_any_reference_speed():
    # A 20 mm dash in 0.1 s of a 1 s reference asks for 0.2 m/s, 2.5 times the override's 0.08 m/s (and 5
    # times at the speed schedule's ratio 2): it is slowed to the limit, with 0.2 s ramps on the clock, and
    # costs the same clock time however fast the reference runs around it.
    s = np.linspace(0.0, 1.0, 301)
    x = 0.02 * np.clip((s - 0.45) / 0.1, 0.0, 1.0)
    T = se3.from_rotvec(np.zeros((len(s), 3)), np.column_stack([x, 0 * x, 0 * x]))
    tracking = {}
    for ratio in (1.0, 2.0):
        cell = _cell(5)
        ex = _executor(cell, limits=ServoLimits(max_speed_m_s=0.1))
        prim = PrimitiveReference(
            "p", (ToolTrack("A", s, T, frame="slot"),), speed_times_s=np.array([0.0]), time_scale=np.array([1 / ratio])
        )
        res = ex.run(TaskReference((prim,)), frames={"slot": cell.true_T_cam_tool("tool_A")})
        assert res.ok
        tracking[ratio] = len(ex._plan(prim, {"slot": cell.true_T_cam_tool("tool_A")}, {})["A"]["targets"]) * ex.dt
    # The still parts take 0.9 s and 0.45 s; the dash at least 0.25 s on the clock at either speed, its
    # ramps the same. (With the slow-down smoothed over reference samples, the twice-as-fast reference
    # took longer: 2.19 s of tracking against 1.75 s.)
    assert tracking[1.0] - tracking[2.0] == pytest.approx(0.45, abs=0.08)


def _start_here_task(cell):
    """A reference in the camera frame that starts where the registration predicts the tool is now."""
    arm = cell.arms["A"]
    T0 = cell.T_cam_base["A"] @ arm.state().T_base_ee @ arm.T_ee_tool
    t, T = _line(1.0, 0.01)
    return TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T0 @ T),)),))


def _track_start(result):
    tr = result.traces["A"]
    moved = np.flatnonzero(se3.translation_distance(tr.T_cam_target, tr.T_cam_target[0]) > 0)
    return int(moved[0])


def test_approach_waits_for_vision_frames_when_asked():
    # The reference starts where the registration's prediction puts the tool: within tolerance at once,
    # so without a frame count the track starts on the prior (the registration's few mm of error).
    off = {}
    for n_frames in (0, 3):
        cell = _cell(7)
        res = _executor(cell, approach_min_frames=n_frames).run(_start_here_task(cell))
        assert res.ok
        k = _track_start(res)
        tr = res.traces["A"]
        _, e_true = _true_errors(cell, res, "A")
        off[n_frames] = (tr.t[k] - tr.t[0], e_true[k])
    assert off[0][0] < 0.01
    assert off[3][0] >= 0.1 + 2 / 30 - 1e-3  # the latency, then three frames
    assert off[3][1] < 0.3 * off[0][1]  # the true tool was brought to the reference first
    with pytest.raises(InvalidInputError, match="approach_min_frames"):
        _executor(_cell(7), approach_min_frames=-1)


def test_prior_covariance_sets_the_filters_start():
    cell = _cell(8)
    P0 = np.diag([4e-6] * 3 + [1e-4] * 3)
    ex = _executor(cell, prior_covariance={"A": P0})
    ex._start()
    np.testing.assert_allclose(ex.robots["A"].kf.P, P0, atol=1e-15)
    ex = _executor(_cell(8))
    ex._start()
    np.testing.assert_allclose(ex.robots["A"].kf.P, R_CAM, atol=1e-15)


@pytest.mark.parametrize("world", ["ideal", "realistic"])
def test_the_executor_drives_the_simulated_arm_in_either_robot_world(world):
    """Flange commands every tick on a SimRobot (its servo dynamics, sag and encoders in the realistic world),
    servoing on exact poses delivered 100 ms late with their capture times: the true tool follows the
    reference to a tenth of a millimetre, where the open-loop replay keeps the arm's kinematic error. The
    realistic servo trails its set-points, so the commands step from the previous command."""
    from visuoteach.sim import SimClock, SimRobot, build_cell, sewing_cell
    from visuoteach.sim.dynamics import RobotWorld
    from visuoteach.vision.records import ToolPose

    robots = RobotWorld.ideal() if world == "ideal" else RobotWorld.realistic()
    cell = build_cell(sewing_cell("robots", seed=3, robots=robots))
    robot, clock = SimRobot(cell, "A"), SimClock(cell)
    T_cam_world = se3.inv(cell.T_world_cam())
    T_cam_base = T_cam_world @ robot.true_T_world_base()  # a perfect registration: the arm's own errors remain
    truth: list[tuple[float, np.ndarray]] = []
    cell.add_hook(lambda t: truth.append((t, T_cam_world @ cell.pose("driver_a"))))
    sent = [0]

    def poll():  # a 30 Hz tracker with exact poses, 100 ms late
        out = []
        while sent[0] < len(truth):
            t, T = truth[sent[0]]
            if t > clock.now() - 0.1:
                break
            if round(t * 1000) % 33 == 0:
                out.append(ToolPose(t, "driver_a", T, "detected"))
            sent[0] += 1
        return out

    T_start = T_cam_world @ cell.pose("driver_a")
    t, T = _line(1.5, 0.03)
    task = TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T, frame="start"),)),))
    errors = {}
    for servo in (True, False):
        ex = Executor(
            {"A": robot}, clock, poll, tools={"A": "driver_a"}, T_cam_base={"A": T_cam_base}, servo=servo,
            R=noise_from_mm_rad(0.01, 1e-4), step_from_command=world == "realistic",
        )  # fmt: skip
        n0 = len(truth)
        res = ex.run(task, frames={"start": T_start})
        assert res.ok, res.outcomes[0].detail
        tr = res.traces["A"]
        T_true = np.stack([T for _, T in truth[n0 : n0 + len(tr.t)]])
        e = se3.translation_distance(T_true, tr.T_cam_target[: len(T_true)])
        errors[servo] = float(np.median(e[-300:]))  # the last 0.3 s: tracking's end and the settle
    assert errors[True] < 1.5e-4, errors
    assert errors[False] > 10 * errors[True], errors


def test_a_slower_approach_turn_keeps_a_trailing_servo_under_the_speed_stop():
    """Why ``approach_angular_speed_rad_s``: an approach that turns the tool 1 rad at the servo's 1 rad/s
    asks the realistic FRI servo's joints for more acceleration than they have (it grows with the square
    of the turn's speed); they fall behind and catch up faster than the tool was commanded to move, past
    the 0.25 m/s speed stop, though the tool frame only turns about itself. At half the speed the tool
    stays well under the stop."""
    from visuoteach.sim import SimClock, SimRobot, build_cell, sewing_cell
    from visuoteach.sim.dynamics import RobotWorld

    peak = {}
    for w in (None, 0.5):
        cell = build_cell(sewing_cell("robots", seed=3, robots=RobotWorld(servo=True)))
        robot, clock = SimRobot(cell, "A"), SimClock(cell)
        T_cam_base = se3.inv(cell.T_world_cam()) @ robot.true_T_world_base()
        T_start = T_cam_base @ robot.state().T_base_ee @ robot.T_ee_tool
        T = np.stack([se3.from_rotvec([0.7, 0.7, 0.0], [0.0, 0.0, 0.0])] * 11)  # a turn, the tool frame fixed
        task = TaskReference((PrimitiveReference("p", (ToolTrack("A", np.linspace(0, 0.5, 11), T, frame="start"),)),))
        ex = Executor(
            {"A": _WithoutJointBound(robot)}, clock, lambda: [], tools={"A": "driver_a"}, T_cam_base={"A": T_cam_base},
            servo=False,
            step_from_command=True, approach_angular_speed_rad_s=w, approach_timeout_s=6.0,
            safety=SafetyConfig(max_tool_speed_m_s=10.0),  # measure the speed instead of stopping on it
        )  # fmt: skip
        res = ex.run(task, frames={"start": T_start})
        assert res.ok, res.outcomes[0].detail
        p = res.traces["A"].T_base_tool[:, :3, 3]
        peak[w] = float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) / ex.dt)
    assert peak[0.5] < 0.15 < 0.25 < peak[None], peak
    with pytest.raises(InvalidInputError, match="approach_angular_speed_rad_s"):
        Executor(
            {"A": robot}, clock, lambda: [], tools={"A": "driver_a"}, T_cam_base={"A": T_cam_base},
            approach_angular_speed_rad_s=0.0,
        )  # fmt: skip


class _WithoutJointBound:
    """A robot that does not give its joint acceleration limits (the executor's approaches then have only the
    tool's bounds)."""

    joint_acceleration_limits = None

    def __init__(self, robot):
        self._robot = robot

    def __getattr__(self, name):
        return getattr(self._robot, name)


def _turn_near_the_wrists_singularity(bound: bool, T_start_target, times, **executor_kwargs):
    """Arm A of the realistic FRI servo with joint 6 at 0.15 rad (the wrist nearly stretched) runs a reference
    of the tool in its start frame, open loop, with the joint bound or without (``_WithoutJointBound``);
    returns the run's result, its executor and every joint set-point commanded."""
    from visuoteach.experiments.postures import go_to
    from visuoteach.sim import SimClock, SimRobot, build_cell, sewing_cell
    from visuoteach.sim.dynamics import RobotWorld

    cell = build_cell(sewing_cell("robots", seed=3, robots=RobotWorld(servo=True)))
    robot, clock = SimRobot(cell, "A"), SimClock(cell)
    q = cell.arms["A"].q_home.copy()
    q[5] = 0.15
    go_to(robot, clock, q)
    clock.sleep_until(clock.now() + 0.5)
    T_cam_base = se3.inv(cell.T_world_cam()) @ robot.true_T_world_base()
    T_start = T_cam_base @ robot.state().T_base_ee @ robot.T_ee_tool
    task = TaskReference((PrimitiveReference("p", (ToolTrack("A", times, T_start_target, frame="start"),)),))
    set_points = []
    command = robot.command_joints  # flange commands end here too

    def recorded(q):
        command(q)
        set_points.append(np.asarray(q, dtype=float).copy())

    robot.command_joints = recorded
    ex = Executor(
        {"A": robot if bound else _WithoutJointBound(robot)}, clock, lambda: [], tools={"A": "driver_a"},
        T_cam_base={"A": T_cam_base}, servo=False, step_from_command=True, approach_angular_speed_rad_s=0.5,
        safety=SafetyConfig(max_tool_speed_m_s=10.0), **executor_kwargs,
    )  # fmt: skip
    return ex.run(task, frames={"start": T_start}), ex, np.array(set_points), robot.joint_acceleration_limits


def test_near_the_wrists_singularity_an_approach_keeps_the_joints_inside_their_limits():
    """Why the joint-space bound of approaches (``APPROACH_JOINT_SHARE``): near the wrist's singularity a
    turn of the tool about its ``x`` at the approach's 0.5 rad/s asks joints 5 and 7 to turn against each
    other with set-point accelerations several times the realistic FRI servo's limits; the joints fall
    behind and the tool catches up fast. Bounded by the arm's own limits through its inverse kinematics,
    the set-points stay near them and the tool stays slow (the turn takes longer)."""
    got = {}
    for bound in (False, True):
        T = np.stack([se3.from_rotvec([0.8, 0.0, 0.0])] * 11)
        res, ex, set_points, amax = _turn_near_the_wrists_singularity(
            bound, T, np.linspace(0, 0.5, 11), approach_timeout_s=8.0
        )
        assert res.ok, res.outcomes[0].detail
        acc = np.abs(np.diff(set_points, 2, axis=0)) / ex.dt**2
        p = res.traces["A"].T_base_tool[:, :3, 3]
        got[bound] = (float((acc / amax).max()), float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) / ex.dt))
    (acc_free, peak_free), (acc_bound, peak_bound) = got[False], got[True]
    assert acc_free > 4.0 and acc_bound < 2.0, got  # the driver's own IK resolves the elbow a little otherwise
    assert peak_bound < 0.02 < 0.1 < peak_free, got


def test_a_reference_that_turns_the_wrist_fast_is_slowed_to_the_joints_limits():
    """Why the reference's clock also slows for the joints (``Executor._joint_ratio``): near the wrist's
    singularity a reference that turns the tool 0.8 rad about its ``x`` in 0.8 s is slow for the tool's
    bounds but asks joints 5 and 7 for accelerations far beyond the realistic FRI servo's: the joints fall
    centimetres behind and the executor stops. A robot that gives its limits has the reference played
    slower there, and its set-points stay near them."""
    got = {}
    for bound in (False, True):
        t = np.linspace(0.0, 0.8, 81)
        res, ex, set_points, amax = _turn_near_the_wrists_singularity(bound, se3.from_rotvec(np.outer(t, [1, 0, 0])), t)
        # After the first ticks (where the flange commands' null-space pull starts the elbow, bound or not).
        acc = np.abs(np.diff(set_points[20:], 2, axis=0)) / ex.dt**2
        got[bound] = (res.outcomes[0], float((acc / amax).max()))
    (free, _), (held, acc_held) = got[False], got[True]
    assert not free.ok and free.reason == "divergence", free.detail
    # Near the bound's half of the limits: its joints are the robot's inverse kinematics', the driver's
    # flange commands resolve the elbow a little otherwise.
    assert held.ok and acc_held < 2.0, (held.detail, acc_held)
    assert held.t_end - held.t_start > 0.8 + 0.3  # the turn took longer: its clock slowed for the joints


def test_the_joint_share_keeps_the_velocity_change_and_the_speed_inside_their_bounds():
    from visuoteach.control.executor import _joint_share

    dv, vmax = np.array([0.1, 0.1]), np.array([2.0, 2.0])
    assert _joint_share(np.array([1.05, 0.05]), np.array([1.0, 0.0]), dv, vmax) == 1.0  # within both: unchanged
    s = _joint_share(np.array([0.1, 0.4]), np.zeros(2), dv, vmax)  # joint 2 may gain 0.1 rad/s: a quarter
    assert s == pytest.approx(0.25)
    assert _joint_share(np.array([8.0, 0.0]), np.zeros(2), np.array([9.0, 9.0]), vmax) == 0.25  # the speed bound
    # Joint 1 must keep most of its 1 rad/s, joint 2 may not gain 0.4: no share meets both; the one that
    # exceeds them least (relative to the allowed change), 1/1.4 on the grid of 1/40.
    assert _joint_share(np.array([1.0, 0.4]), np.array([1.0, 0.0]), dv, vmax) == pytest.approx(0.725)


def test_stepping_from_the_measured_pose_rings_on_a_trailing_servo():
    """Why ``step_from_command``: the realistic FRI servo trails its set-points, and commands made from the
    measured pose plus one tick's motion feed that trail back: the tool overshoots the reference by
    millimetres where stepping from the previous command follows it."""
    from visuoteach.sim import SimClock, SimRobot, build_cell, sewing_cell
    from visuoteach.sim.dynamics import RobotWorld

    worst = {}
    for from_command in (False, True):
        cell = build_cell(sewing_cell("robots", seed=3, robots=RobotWorld(servo=True)))
        robot, clock = SimRobot(cell, "A"), SimClock(cell)
        T_cam_base = se3.inv(cell.T_world_cam()) @ robot.true_T_world_base()
        t, T = _line(1.0, 0.02)
        T_start = T_cam_base @ robot.state().T_base_ee @ robot.T_ee_tool
        task = TaskReference((PrimitiveReference("p", (ToolTrack("A", t, T, frame="start"),)),))
        ex = Executor(
            {"A": robot}, clock, lambda: [], tools={"A": "driver_a"}, T_cam_base={"A": T_cam_base}, servo=False,
            step_from_command=from_command,
        )  # fmt: skip
        res = ex.run(task, frames={"start": T_start})
        tr = res.traces["A"]
        worst[from_command] = float(
            np.max(se3.translation_distance(tr.T_base_tool, se3.inv(T_cam_base) @ tr.T_cam_target))
        )
    assert worst[True] < 0.5e-3 < 2e-3 < worst[False], worst
