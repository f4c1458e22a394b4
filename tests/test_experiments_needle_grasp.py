"""Where a robot shows the needle to the cameras: a posture with room to correct the pose, and the next
posture when vision does not find the needle in one."""

import types

import numpy as np
import pytest

from visuoteach.control.driver import JointLimitError
from visuoteach.experiments import needle_grasp as ng
from visuoteach.geometry import se3
from visuoteach.sim import SimRobot, build_cell
from visuoteach.sim.layout import sewing_cell


def _room(robot, q) -> float:
    lim = robot.joint_limits
    return float(np.min(np.minimum(q - lim[:, 0], lim[:, 1] - q)))


@pytest.fixture(scope="module")
def arm_a():
    spec = sewing_cell("robots", seed=0)
    cell = build_cell(spec)
    arm = cell.arms["A"]
    rig = types.SimpleNamespace(T_right_left=se3.make(t=[-spec.rig.baseline_m, 0.0, 0.0]))
    T_base_ee = se3.inv(arm.T_world_base) @ cell.T_world_cam() @ ng.needle_view_pose(rig) @ se3.inv(arm.T_ee_tool)
    return SimRobot(cell, "A"), T_base_ee, arm.q_home.copy(), se3.inv(cell.T_world_cam()) @ arm.T_world_base


def test_the_viewing_posture_leaves_the_joints_room_where_the_plain_solution_has_none(arm_a):
    robot, T_base_ee, q_home, _ = arm_a
    # From the home posture the inverse kinematics puts joint 6 at (or past) its limit: a correction of the
    # pose there (what the registration misses, centimetres at the viewing pose) would be out of reach.
    try:
        plain = _room(robot, robot.inverse_kinematics(T_base_ee, q_home))
    except JointLimitError:
        plain = -1.0
    assert plain < np.radians(1.0)
    postures = ng.viewing_postures(robot, T_base_ee, q_home, min_room_rad=0.15)
    assert postures and _room(robot, postures[0]) >= 0.15
    rooms = [_room(robot, q) for q in postures]
    assert rooms[0] == max(rooms)
    for q in postures:
        T = robot.forward_kinematics(q)
        assert se3.translation_distance(T, T_base_ee) < 1e-4 and se3.rotation_angle(T, T_base_ee) < 1e-4


def test_when_vision_misses_the_needle_in_one_posture_the_next_is_tried(arm_a, monkeypatch):
    robot, _, q_home, T_cam_base = arm_a
    session = types.SimpleNamespace(
        roles=types.SimpleNamespace(initial_holder="driver_a", tools=("driver_a",), robot_of=lambda t: "A"),
        robots={"A": robot},
        rig=types.SimpleNamespace(T_right_left=se3.make(t=[-0.1, 0.0, 0.0])),
        clock=None,
        T_cam_base=lambda a: T_cam_base,
        T_ee_tool=lambda a: robot.T_ee_tool,
    )
    moves, tried = [], []
    monkeypatch.setattr(ng, "go_to", lambda r, clock, q: moves.append(np.array(q)))
    monkeypatch.setattr(ng, "viewing_postures", lambda *a, **k: [np.full(7, 0.1), np.full(7, 0.2), np.full(7, 0.3)])
    measured = se3.make(t=[0.001, 0.0, 0.0])

    def show_at(session, tap, source, tool, q_view, *args):
        tried.append(float(q_view[0]))
        if len(tried) == 1:
            return np.eye(4), "nominal (driver_a not tracked)"
        return measured, "vision"

    monkeypatch.setattr(ng, "_show_at", show_at)
    grasp, why = ng.show_needle_by_robot(session, None, None, q_home, needle=None)
    assert why == "vision" and np.allclose(grasp, measured)
    assert tried == [0.1, 0.2]  # the third posture is not needed
    assert np.allclose(moves[-1], q_home)  # and the arm goes back to its start
