"""The needle's grasp measured by vision: where a driver shows the needle to the cameras, the detection
settings of the simulated renders, and the robot's own showing of it before a stitch.

The paper detects the needle in the jaws at the start of each cycle. Here the driver turns the needle
towards the cameras, away from the mandrel (whose slots' bright strips pass for wire), at
:func:`needle_view_pose`, and :func:`~visuoteach.vision.needle.detect_needle_grasp` fits it there.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from visuoteach.control.driver import JointLimitError, UnreachableError
from visuoteach.experiments.postures import go_to, wait
from visuoteach.experiments.session import Session, VisionSource
from visuoteach.geometry import se3
from visuoteach.vision.camera import StereoRig
from visuoteach.vision.needle import NeedleNotFoundError, detect_needle_grasp

__all__ = [
    "SIM_NEEDLE_DETECTION",
    "body_mask_m",
    "detect_grasp",
    "detect_grasp_frames",
    "needle_view_pose",
    "show_needle_by_robot",
    "viewing_postures",
]

#: Detector settings for the simulated cell's renders (sharp, one-pixel wire; the jaws' bright faces beside
#: it): see :func:`~visuoteach.vision.needle.detect_needle_grasp`.
SIM_NEEDLE_DETECTION = {"jaws_m": (0.0018, 0.012), "grow_threshold": 0.15}


def body_mask_m(tool, margin_m: float = 0.0) -> tuple[float, float, float] | None:
    """``(radius, near, far)`` (m) of a driver's marker prism about its axis behind the tool origin, for
    :func:`~visuoteach.vision.needle.detect_needle_grasp`'s ``body_m``: the prism's circumradius and extent
    along ``-z`` from its :class:`~visuoteach.vision.tools.ToolBody`, ``margin_m`` around (the mask adds
    2 px; 1 mm more hid wire near the tail: slip error median 0.038 rad against 0.024, 8 grasps). None for
    a tool without a prism on its axis."""
    prism = tool.prism
    if prism is None:
        return None
    centre = -float(tool.T_tool_body[2, 3])
    if centre <= 0.0 or np.linalg.norm(tool.T_tool_body[:2, 3]) > 1e-6:
        return None
    r = prism.apothem_m / np.cos(np.pi / prism.faces) + margin_m
    half = 0.5 * prism.length_m + margin_m
    return (float(r), max(centre - half, 0.0), centre + half)


def needle_view_pose(
    rig: StereoRig,
    distance_m: float = 0.14,
    below_rad: float = 0.1,
    from_edge_on_rad: float = float(np.radians(40.0)),
    shaft_azimuth_rad: float = float(np.radians(35.0)),
    needle_radius_m: float = 0.004,
) -> NDArray[np.float64]:
    """Where a driver shows its needle to the cameras (``T_cam_tool``, left camera frame), shape (4, 4).

    The needle's centre (of its nominal grasp, ``needle_radius_m`` from the jaws) sits on the rig's
    midline, ``distance_m`` from the cameras and ``below_rad`` below their axes, where both views see
    it against the table, away from the mandrel and the arms. The driver's axis (the needle's normal)
    is ``pi/2 + from_edge_on_rad`` from the line of sight, pointing towards the cameras, so that the
    marker body, 60 mm back along the shaft, is farther away than the needle and in both views; the
    shaft recedes to the left and up by ``shaft_azimuth_rad``; the needle hangs from the jaws across the
    line of sight. Close and oblique, the arc is ~35 px long, its tip end shows the slip and its plane's
    tilt moves the tip by about a pixel per degree. Chosen on the simulated cell (tilt and tip errors
    over 10-16 random grasps, tracked driver) against edge-on views at 0.14 m (slip unobserved: 0.035
    rad), 50 degrees from edge-on at 0.17 m (tilt p90 1.6 degrees), and views from the needle's front
    (the shaft towards the cameras: the markers then too close and lost).
    """
    mid_x = -0.5 * float(rig.T_right_left[0, 3])
    c = np.array([mid_x, below_rad * distance_m, distance_m])
    los = c / np.linalg.norm(c)
    side = np.array([np.cos(shaft_azimuth_rad), np.sin(shaft_azimuth_rad), 0.0])
    side -= (side @ los) * los
    side /= np.linalg.norm(side)
    a = 0.5 * np.pi + from_edge_on_rad
    z = np.cos(a) * los + np.sin(a) * side
    x = np.cross(los, z)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    # The needle's centre is at (-r, 0, 0) in the tool frame (the nominal grasp): the jaws are r along x.
    return se3.make(R, c + needle_radius_m * x)



def detect_grasp(rig: StereoRig, first_frame, tool: str, needle, body=None) -> tuple[NDArray[np.float64], str, float]:
    """``(T_tool_needle, source, residual_px)``: vision's grasp on the frame, or the nominal one. ``body``:
    the tool's :class:`~visuoteach.vision.tools.ToolBody`, whose prism is masked (:func:`body_mask_m`)."""
    if first_frame is None:
        return needle.T_tool_needle(), "nominal (no frame)", float("nan")
    frame, got = first_frame
    pose = got.get(tool)
    if pose is None or not pose.ok:
        return needle.T_tool_needle(), f"nominal ({tool} not tracked)", float("nan")
    try:
        g = detect_needle_grasp(
            rig,
            (frame.left.image, frame.right.image),
            pose.T_cam_tool,
            needle,
            tool_covariance=pose.covariance,
            body_m=None if body is None else body_mask_m(body),
            **SIM_NEEDLE_DETECTION,
        )
    except NeedleNotFoundError as exc:
        return needle.T_tool_needle(), f"nominal (vision: {exc})", float("nan")
    return g.T_tool_needle, "vision", float(g.residual_px)


def detect_grasp_frames(
    rig: StereoRig, shown: list, tool: str, needle, body=None
) -> tuple[NDArray[np.float64], str, float]:
    """:func:`detect_grasp` on several frames of the same held pose, ``shown`` a list of ``(frame, poses)``
    (None entries skipped), and the robust mean of the grasps found (the median residual): each frame's
    pose of the driver and its wire's pixels carry their own noise, which the mean averages down. The first
    frame's nominal fallback, with why, when none is found."""
    found, residuals, why = [], [], None
    for item in shown:
        if item is None:
            continue
        T, source, res = detect_grasp(rig, item, tool, needle, body)
        if source == "vision":
            found.append(T)
            residuals.append(res)
        elif why is None:
            why = (T, source, res)
    if not found:
        return why if why is not None else (needle.T_tool_needle(), "nominal (no frame)", float("nan"))
    T = found[0] if len(found) == 1 else se3.mean(np.stack(found), robust=len(found) >= 3)
    return T, "vision", float(np.median(residuals))


def _fresh_poses(session: Session, tap, source: VisionSource, tool: str, timeout_s: float = 1.0):
    """Poll until a frame exposed from now on has ``tool`` tracked: ``(frame, poses)``, or None."""
    clock = session.clock
    t_from = clock.now()
    t_end = t_from + timeout_s
    while clock.now() < t_end:
        wait(clock, 0.01)
        if not source.poll():
            continue
        pose = source.latest.get(tool)  # of the last frame polled, tap.last
        if pose is not None and pose.ok and pose.t >= t_from and tap.last is not None:
            return tap.last, dict(source.latest)
    return None


def show_needle_by_robot(
    session: Session,
    tap,
    source: VisionSource,
    q_start: NDArray[np.float64],
    needle,
    corrections: int = 2,
    n_frames: int = 5,
    min_room_rad: float = 0.15,
) -> tuple[NDArray[np.float64], str]:
    """The needle's holder (the roles' initial holder) turns it in its jaws towards the cameras at
    :func:`needle_view_pose` (through a waypoint 3 cm back along the shaft from its start, clear of the
    mandrel), corrects its pose there from the tracked driver (look and move, up to ``corrections``
    times), the grasp is measured on ``n_frames`` frames there (:func:`detect_grasp_frames`), and it
    returns to ``q_start``. ``tap``: the frames vision reads, with the ``last`` one kept.

    The arm can take the viewing pose with its elbow in several places (joint 7 turned from its start by
    0, -/+1.5, -/+3 rad, resolved in the null space): those with every joint ``min_room_rad`` inside its
    limits are tried first, in that order, then the others; when vision does not find the needle in one
    (the correction out of reach, the driver's faces hidden by the arm), the next is tried. (Cell 7200:
    the first posture left joint 6 2 deg from its limit, the 26 mm correction the registration needed
    there was out of reach, the needle stayed out of the left view, and every stitch took the design's
    grasp.) Returns ``(T_tool_needle, source)``; the nominal grasp, with the first posture's reason, when
    the pose is out of reach or vision finds the needle in none."""
    tool = session.roles.initial_holder or session.roles.tools[0]
    arm = session.roles.robot_of(tool)
    robot, rig, clock = session.robots[arm], session.rig, session.clock
    T_base_cam = se3.inv(session.T_cam_base(arm))
    T_view = needle_view_pose(rig)
    T_tool_ee = se3.inv(session.T_ee_tool(arm))

    def solve(T_cam_tool, q0):
        try:
            return robot.inverse_kinematics(T_base_cam @ T_cam_tool @ T_tool_ee, q0)
        except (JointLimitError, UnreachableError):
            return None

    T_start = se3.inv(T_base_cam) @ robot.forward_kinematics(q_start) @ se3.inv(T_tool_ee)
    q_back = solve(T_start @ se3.make(t=[0.0, 0.0, -0.03]), q_start)
    views = viewing_postures(robot, T_base_cam @ T_view @ T_tool_ee, q_start, min_room_rad)
    if q_back is None or not views:
        return needle.T_tool_needle(), "nominal (the needle's viewing pose is out of reach)"
    first = None
    try:
        go_to(robot, clock, q_back)
        for q_view in views:
            grasp, why = _show_at(session, tap, source, tool, q_view, T_view, solve, needle, corrections, n_frames)
            if why == "vision":
                return grasp, why
            first = first or (grasp, why)
            go_to(robot, clock, q_back)
    finally:
        go_to(robot, clock, q_back)
        go_to(robot, clock, q_start)
    return first


def viewing_postures(
    robot, T_base_ee: NDArray[np.float64], q_start: NDArray[np.float64], min_room_rad: float = 0.15
) -> list[NDArray[np.float64]]:
    """The postures that put the flange at ``T_base_ee`` by the robot's own model, from ``q_start`` with
    joint 7 turned by 0, -/+1.5 and -/+3 rad (the elbow then settles elsewhere in the null space): those
    with every joint ``min_room_rad`` inside its limits first, then the others, each group in that order."""
    lim = robot.joint_limits
    found = []
    for d in (0.0, -1.5, 1.5, -3.0, 3.0):
        try:
            q = robot.inverse_kinematics(T_base_ee, np.asarray(q_start, dtype=float) + np.eye(7)[6] * d)
        except (JointLimitError, UnreachableError):
            continue
        found.append((float(np.min(np.minimum(q - lim[:, 0], lim[:, 1] - q))), q))
    return [q for r, q in found if r >= min_room_rad] + [q for r, q in found if r < min_room_rad]


def _show_at(session, tap, source, tool: str, q_view, T_view, solve, needle, corrections: int, n_frames: int):
    """:func:`show_needle_by_robot` at one posture of the viewing pose: move there, look and move, measure."""
    robot, clock = session.robots[session.roles.robot_of(tool)], session.clock
    go_to(robot, clock, q_view)
    shown = _fresh_poses(session, tap, source, tool)
    T_cmd = T_view
    for _ in range(corrections):
        if shown is None:
            break
        T_seen = shown[1][tool].T_cam_tool
        if se3.translation_distance(T_seen, T_view) < 1e-3 and se3.rotation_angle(T_seen, T_view) < 0.02:
            break
        T_cmd = T_view @ se3.inv(T_seen) @ T_cmd
        q = solve(T_cmd, q_view)
        if q is None:
            break
        go_to(robot, clock, q)
        shown = _fresh_poses(session, tap, source, tool)
    frames = [shown] + [_fresh_poses(session, tap, source, tool) for _ in range(n_frames - 1)]
    grasp, why, _ = detect_grasp_frames(session.rig, frames, tool, needle, session.tools[tool])
    return grasp, why
