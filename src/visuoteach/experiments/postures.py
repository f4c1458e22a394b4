"""The robots' postures and programmed moves of a task: start postures with room for the task's rolls,
joint moves, and the fixture's presentation of a slot pair.

Everything here plans on the robots' own kinematic models (:class:`~visuoteach.control.driver.PlanningRobot`)
through the cell's rough :class:`~visuoteach.control.roles.Layout`, but for :func:`registered_start_q`,
which moves a planned start posture onto the measured frames (the arm's registration, the task frame's
measured pose); vision corrects the rest when the task runs.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from visuoteach.control.driver import Clock, JointLimitError, PlanningRobot, UnreachableError
from visuoteach.errors import TaskRefused
from visuoteach.geometry import se3
from visuoteach.vision.sewing import MandrelDesign

__all__ = [
    "StartPostureError",
    "T_tool_presented",
    "flange_roll_range",
    "go_to",
    "joint7_room",
    "nominal_grasp",
    "present_slot_pair",
    "registered_start_q",
    "start_posture",
    "task_margins",
    "task_start_q",
    "wait",
]


def wait(clock: Clock, dt_s: float) -> None:
    """Let ``dt_s`` of the clock pass."""
    clock.sleep_until(clock.now() + dt_s)


def go_to(robot: PlanningRobot, clock: Clock, q: NDArray[np.float64], timeout_s: float = 4.0) -> None:
    """Joint move to a posture (the arm's servo limits the speed), which becomes the posture its flange
    commands resolve the redundancy towards."""
    robot.command_joints(q)
    t_end = clock.now() + timeout_s
    while clock.now() < t_end and np.max(np.abs(robot.state().q - q)) > 1e-5:
        wait(clock, 0.01)
    robot.rest_q = q.copy()


def nominal_grasp(needle, receiver: bool = False) -> NDArray[np.float64]:
    """The design grasp ``T_tool_needle`` of a driver: the initial holder's near the tail, the receiver's
    near the tip from the other side of the needle's plane (as the simulated person holds them)."""
    if not receiver:
        return needle.T_tool_needle()
    return needle.T_tool_needle(np.pi - needle.grasp_angle_rad, flipped=True)


def task_start_q(
    robot: PlanningRobot,
    reference,
    grasp: NDArray[np.float64],
    q_seed: NDArray[np.float64],
    roll_range: tuple[float, float],
    T_world_base: NDArray[np.float64],
    T_world_task: NDArray[np.float64],
    grasps: Mapping[int, NDArray[np.float64]] | None = None,
    min_margin_rad: float = 0.05,
) -> NDArray[np.float64]:
    """The start posture of a robot for a task: joint positions that put its tool at its first reference
    pose, through the rough layout (the robot's base at ``T_world_base``, the task frame at
    ``T_world_task``: arm C presents every slot pair where pair 0 sits there), with the most room for the
    task: the candidates (solved from ``q_seed`` with joint 7 seeded 1.5 and 3 rad either way, and each
    solution's wrist flip, :func:`start_posture`) are run through the whole reference on the robot's own
    model (:func:`task_margins`, joints 1-6; joint 7's room for the flange's roll ``roll_range``,
    :func:`flange_roll_range`), and the one that keeps every joint farthest from its limits wins, then the
    one nearest the seed.
    ``start_posture(q_seed)`` when no pose is reachable inside the limits.

    Raises
    ------
    StartPostureError
        No candidate runs the reference with every joint ``min_margin_rad`` inside its limits (the
        executor's servo corrections and the arm's as-built error take a few degrees more): the cell cannot
        do the task from here.
    """
    q_seed = np.asarray(q_seed, dtype=float)
    T = _first_tool_pose(reference, robot.name, grasp)
    candidates = []
    if T is not None:
        T_base_ee = se3.inv(T_world_base) @ T_world_task @ T @ se3.inv(robot.T_ee_tool)
        for dq7 in (0.0, -1.5, 1.5, -3.0, 3.0):
            try:
                q = robot.inverse_kinematics(T_base_ee, q_seed + np.eye(7)[6] * dq7)
            except (JointLimitError, UnreachableError):
                continue
            candidates += [q, *_wrist_flips(robot, q)]
    if not candidates:
        return start_posture(robot, q_seed, roll_range)[0]

    def room(q) -> tuple[float, NDArray[np.float64]]:
        # Joints 1-6 from the dry run; joint 7 from the flange's cumulative roll, which is what the executor's
        # flange commands put on it (they keep the spin on joint 7), where the dry run's inverse kinematics
        # may share a roll out over the wrist (seed 4242: the dry run left joint 7 36 deg, the roll 1 deg).
        margins = task_margins(robot, reference, grasp, q, T_world_base, T_world_task, grasps)
        margins[6] = joint7_room(robot, q, roll_range)
        return float(margins.min()), margins

    def score(q):
        r, margins = room(q)
        # Room for every joint over the task first (saturating at 0.3 rad: beyond that all are good), then
        # near the seed (the home posture's elbow).
        return (min(r, 0.3) - 0.01 * float(np.linalg.norm(q - q_seed)), r, margins)

    scored = [(score(q), q) for q in candidates]
    (_, best_margin, margins), best = max(scored, key=lambda sq: sq[0][0])
    if best_margin < min_margin_rad:
        j = int(np.argmin(margins))
        raise StartPostureError(
            f"robot {robot.name}: no start posture runs the task {np.degrees(min_margin_rad):.1f} deg inside the "
            f"joint limits (of {len(candidates)} tried, the best leaves joint {j + 1} at "
            f"{np.degrees(margins[j]):.1f} deg from its limit)"
        )
    return best


def _first_tool_pose(reference, robot: str, grasp: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The tool pose in its task frame at which a robot's first moving track starts (through ``grasp``
    when the track's target is the grasped object); None when the robot has none."""
    track = next(
        (tr for prim in reference.primitives for tr in prim.tracks if tr.robot == robot and not tr.static),
        None,
    )
    if track is None:
        return None
    return track.T_frame_target[0] if track.target == "tool" else track.T_frame_target[0] @ se3.inv(grasp)


def registered_start_q(
    robot: PlanningRobot,
    reference,
    grasp: NDArray[np.float64],
    q_plan: NDArray[np.float64],
    T_cam_base: NDArray[np.float64],
    T_ee_tool: NDArray[np.float64],
    T_cam_task: NDArray[np.float64],
    max_step_rad: float = 0.5,
) -> tuple[NDArray[np.float64], str]:
    """A planned start posture (:func:`task_start_q`, through the rough layout) moved onto the measured
    frames: the joint positions, solved from ``q_plan`` on the robot's own model, that put its tool at its
    first reference pose through its registration ``T_cam_base``, its mount ``T_ee_tool`` and the task
    frame's measured pose ``T_cam_task``. The layout is rough (a cell file's base poses; the simulated
    arms' nominal bases): at cell seed 1000 its start put the needle's tip 30 mm from the reference's first
    pose, inside the mandrel's wall, and the approach swept it through the wall on every stitch.

    Returns the posture and how it was found: ``"registered"``, or ``"planned (why)"`` where ``q_plan`` is
    kept because the pose is out of reach or the solution leaves the planned branch (a joint more than
    ``max_step_rad`` away: the plan's margins would no longer hold). The stitch reports it
    (:attr:`~visuoteach.experiments.stitches.StitchOutcome.start_postures`): the approach then starts
    from the layout's posture, which may be far from the reference's first pose."""
    q_plan = np.asarray(q_plan, dtype=float)
    T = _first_tool_pose(reference, robot.name, grasp)
    if T is None:
        return q_plan, "planned (the robot does not move in the task)"
    T_base_ee = se3.inv(T_cam_base) @ T_cam_task @ T @ se3.inv(T_ee_tool)
    try:
        q = robot.inverse_kinematics(T_base_ee, q_plan)
    except (JointLimitError, UnreachableError) as exc:
        return q_plan, f"planned (the registered start is out of reach: {exc})"
    step = float(np.max(np.abs(q - q_plan)))
    if step > max_step_rad:
        j = int(np.argmax(np.abs(q - q_plan)))
        return q_plan, f"planned (the registered start moves joint {j + 1} by {step:.2f} rad off the planned branch)"
    return q, "registered"


class StartPostureError(TaskRefused):
    """No start posture of a robot runs the task inside its joint limits (the cell is refused)."""


def task_margins(
    robot: PlanningRobot,
    reference,
    grasp: NDArray[np.float64],
    q_start: NDArray[np.float64],
    T_world_base: NDArray[np.float64],
    T_world_task: NDArray[np.float64],
    grasps: Mapping[int, NDArray[np.float64]] | None = None,
    samples_per_primitive: int = 25,
) -> NDArray[np.float64]:
    """Per joint, the smallest distance from its limits (rad, negative past them) over the task's reference
    run from ``q_start`` on the robot's own model through the rough layout: a dry run of the flange
    targets (``samples_per_primitive`` per primitive, each solved from the last). A target out of reach ends
    the dry run with margins of ``-inf``."""
    lim = robot.joint_limits
    q = np.asarray(q_start, dtype=float)
    worst = np.minimum(q - lim[:, 0], lim[:, 1] - q)
    T_base_task = se3.inv(T_world_base) @ T_world_task
    T_tool_ee = se3.inv(robot.T_ee_tool)
    for k, prim in enumerate(reference.primitives):
        g = grasp if grasps is None else grasps.get(k, grasp)
        for tr in prim.tracks:
            if tr.robot != robot.name or tr.static:
                continue
            idx = np.unique(np.linspace(0, len(tr.T_frame_target) - 1, samples_per_primitive).round().astype(int))
            for i in idx:
                T = tr.T_frame_target[i] if tr.target == "tool" else tr.T_frame_target[i] @ se3.inv(g)
                try:
                    q = robot.inverse_kinematics(T_base_task @ T @ T_tool_ee, q)
                except JointLimitError as exc:  # past the limit: by how much (the dry run goes on from q)
                    lo, hi = exc.limits_rad
                    worst[exc.joint] = min(worst[exc.joint], exc.value_rad - lo, hi - exc.value_rad)
                    continue
                except UnreachableError:
                    return np.full_like(worst, -np.inf)
                worst = np.minimum(worst, np.minimum(q - lim[:, 0], lim[:, 1] - q))
    return worst


def flange_roll_range(
    reference,
    robot: str,
    T_ee_tool: NDArray[np.float64],
    grasp: NDArray[np.float64],
    grasps: Mapping[int, NDArray[np.float64]] | None = None,
) -> tuple[float, float]:
    """The lowest and highest cumulative roll of a robot's flange about its own axis over a task, from
    its start (rad): what its last joint must have room for.

    The flange poses are the reference's tool targets (object targets through the grasp: ``grasps[k]``
    in primitive ``k`` when given, e.g. the learnt ones, else the nominal ``grasp``); the roll is the sum
    of the relative rotations' components about the flange's ``z``.
    """
    rolls = [0.0]
    T_prev = None
    for k, prim in enumerate(reference.primitives):
        g = grasp if grasps is None else grasps.get(k, grasp)
        for tr in prim.tracks:
            if tr.robot != robot or tr.static:
                continue
            T = tr.T_frame_target if tr.target == "tool" else tr.T_frame_target @ se3.inv(g)
            T_fl = T @ se3.inv(T_ee_tool)
            seq = T_fl if T_prev is None else np.concatenate([T_prev[None], T_fl])
            dR = np.swapaxes(seq[:-1, :3, :3], 1, 2) @ seq[1:, :3, :3]
            dz = Rotation.from_matrix(dR).as_rotvec()[:, 2]
            rolls.extend(rolls[-1] + np.cumsum(dz))
            T_prev = T_fl[-1]
    return float(min(rolls)), float(max(rolls))


def start_posture(
    robot, q_home: NDArray[np.float64], roll_range: tuple[float, float], margin_rad: float = 0.1
) -> tuple[NDArray[np.float64], bool]:
    """The start posture of an arm whose last joint must turn over ``roll_range`` (rad) during the task:
    its home posture, or the same flange pose with the spherical wrist flipped (``q5 -/+ pi``,
    ``q6 -> -q6``, ``q7 -/+ pi``) when that leaves joint 7 room for the whole range and joint 5 half a
    radian from its limits (home otherwise); returns it and whether it is the flipped one. (The insert
    rolls the driver about its shaft by a large angle; from the home posture arm A's joint 7 can run
    into its limit.)
    """
    candidates = [np.asarray(q_home, dtype=float).copy(), *_wrist_flips(robot, q_home, margin_rad)]
    best = max(range(len(candidates)), key=lambda k: joint7_room(robot, candidates[k], roll_range))
    if best > 0 and joint7_room(robot, candidates[best], roll_range) <= 0:
        best = 0  # neither fits: keep the home posture (and let the executor's check say where it fails)
    return candidates[best], best > 0


def _wrist_flips(robot, q: NDArray[np.float64], margin_rad: float = 0.1) -> list[NDArray[np.float64]]:
    """The same flange pose with the spherical wrist flipped (``q5 -/+ pi``, ``q6 -> -q6``, ``q7 -/+ pi``),
    those inside the joint limits by ``margin_rad``."""
    lim = robot.joint_limits
    q = np.asarray(q, dtype=float)
    out = []
    for sign in (-1.0, 1.0):
        f = q.copy()
        f[4] += sign * np.pi
        f[5] = -f[5]
        f[6] += sign * np.pi
        if np.all(f >= lim[:, 0] + margin_rad) and np.all(f <= lim[:, 1] - margin_rad):
            T, T0 = robot.forward_kinematics(f), robot.forward_kinematics(q)
            if se3.translation_distance(T, T0) < 1e-6 and se3.rotation_angle(T, T0) < 1e-6:
                out.append(f)
    return out


def joint7_room(robot, q: NDArray[np.float64], roll_range: tuple[float, float]) -> float:
    """Joint 7's room beyond a roll range from ``q`` (rad); a posture with joint 5 near its limit is no better."""
    lim, (lo, hi) = robot.joint_limits, roll_range
    wrist = min(q[4] - lim[4, 0], lim[4, 1] - q[4]) - 0.5
    return float(min(q[6] + lo - lim[6, 0], lim[6, 1] - (q[6] + hi), wrist))



def T_tool_presented(design: MandrelDesign, pair_index: int, home_pair: int = 0) -> NDArray[np.float64]:
    """The motion of the mandrel, in its own (tool) frame, that brings slot pair ``pair_index`` to where
    pair ``home_pair`` is: ``T_mandrel_stitch(home) @ inv(T_mandrel_stitch(pair))``, a turn about the
    mandrel's axis and a shift along it (shape (4, 4))."""
    return design.T_mandrel_stitch(home_pair) @ se3.inv(design.T_mandrel_stitch(pair_index))


def present_slot_pair(
    robot: PlanningRobot,
    clock: Clock,
    design: MandrelDesign,
    pair_index: int,
    T_base_ee_home: NDArray[np.float64],
    duration_s: float = 1.0,
) -> None:
    """Arm C's programmed motion before a stitch: turn (and shift) the mandrel so that slot pair
    ``pair_index`` faces where pair 0 faced at the home flange pose ``T_base_ee_home``.

    The trajectory is computed from the design alone and run open loop on the robot's own model (1 kHz
    flange set-points), as the paper's third arm does; its kinematic error therefore shows in where the
    pair ends up. The mandrel turns about its axis the way that keeps joint 7 (the flange's spin)
    inside its limits, taking at least ``duration_s`` and as long as joint 7's speed limit needs.
    """
    M = T_tool_presented(design, pair_index)
    turn = float(np.arctan2(M[1, 0], M[0, 0]))
    shift = float(M[2, 3])
    q = robot.state().q
    T_now = robot.state().T_base_ee
    # Where the mandrel is now, as a turn about its axis from home (the flange spins with joint 7).
    D = se3.inv(T_base_ee_home) @ T_now
    turned = float(np.arctan2(D[1, 0], D[0, 0]))
    lo, hi = robot.joint_limits[6]
    options = [turn - turned, turn - turned - 2 * np.pi, turn - turned + 2 * np.pi]
    inside = [d for d in options if lo + 0.05 < q[6] + d < hi - 0.05] or options
    delta = min(inside, key=lambda d: abs(d))
    T_ee_tool = robot.T_ee_tool
    t0 = clock.now()
    # Slow enough for joint 7 (the smooth profile peaks at 1.5 times the mean speed).
    duration_s = max(duration_s, 1.6 * abs(delta) / robot.joint_speed_limits[6])
    n = max(1, round(duration_s * 1000))
    shift_now = float(D[2, 3])
    rest, bound = robot.rest_q.copy(), robot.max_self_motion_step_rad
    robot.max_self_motion_step_rad = None  # the rest posture below moves with the turn: follow it at once
    try:
        for i in range(1, n + 1):
            s = i / n
            s = s * s * (3.0 - 2.0 * s)  # smooth start and stop
            a = turned + s * delta
            z = shift_now + s * (shift - shift_now)
            c, sn = np.cos(a), np.sin(a)
            Rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
            # The spin is joint 7's job: resolve the redundancy towards the start posture with joint 7 turned.
            robot.rest_q = q + np.eye(7)[6] * (s * delta)
            robot.command_flange(T_base_ee_home @ T_ee_tool @ se3.make(Rz, [0.0, 0.0, z]) @ se3.inv(T_ee_tool))
            clock.sleep_until(t0 + i * 1e-3)
    finally:
        robot.rest_q = rest
        robot.max_self_motion_step_rad = bound
