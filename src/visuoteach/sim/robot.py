"""The simulated robots: :class:`SimRobot` implements :class:`~visuoteach.control.driver.RobotDriver` on an
arm of the cell, :class:`SimClock` implements :class:`~visuoteach.control.driver.Clock` on its time.

A SimRobot knows only what a real controller knows: its measured joint positions (the motor-side
positions its servo holds, as its encoders report them: quantised in the realistic world, while the links
sag past them under gravity) and its data-sheet kinematics, which differ from the simulated arm's (see
:func:`visuoteach.sim.builder.build_cell`). Its reported flange pose, its inverse kinematics and
therefore its open-loop accuracy carry that error; visual servoing is what removes it. The ground truth
(:meth:`SimRobot.true_q`, :meth:`SimRobot.true_T_world_base`) is there for measuring, never for control.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from visuoteach.control.driver import JointLimitError, RobotState, UnreachableError
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.sim.cell import Cell
from visuoteach.sim.kinematics import solve_ik

__all__ = ["SimClock", "SimRobot", "open_loop_replay_errors_m"]


class SimClock:
    """The cell's simulated time as a control loop's clock: ``sleep_until`` runs the simulation (physics
    ticks and camera exposures) up to that time."""

    def __init__(self, cell: Cell):
        self.cell = cell

    def now(self) -> float:
        return self.cell.t

    def sleep_until(self, t: float) -> None:
        self.cell.advance_to(t)


class SimRobot:
    """One arm of a simulated cell, driven like a real one.

    Parameters
    ----------
    cell : Cell
    arm : str
        The arm's name in the cell (``"A"``).
    ik_tol_m, ik_tol_rad : float
        Largest inverse-kinematics residual accepted by :meth:`command_flange`.

    Attributes
    ----------
    rest_q : ndarray, shape (7,)
        Posture towards which :meth:`command_flange` resolves the arm's redundancy (the elbow's
        self-motion; its joint 7 is not used: the flange's spin is the command's); the joints at
        construction, settable.
    """

    def __init__(self, cell: Cell, arm: str, ik_tol_m: float = 1e-4, ik_tol_rad: float = 1e-3):
        if arm not in cell.arms:
            raise InvalidInputError(f"sim robot: the cell has no arm {arm!r} (arms: {sorted(cell.arms)})")
        self.cell = cell
        self._arm = cell.arms[arm]
        self._model = self._arm.nominal
        self.ik_tol_m, self.ik_tol_rad = ik_tol_m, ik_tol_rad
        self.rest_q = cell.arm_q(arm)  # the redundancy is resolved towards the posture it starts in
        # Bound on the self-motion per IK iteration (rad): far from rest_q, a servo's small pose commands
        # drift the posture back slowly instead of jumping (None: no bound, for programmed moves).
        self.max_self_motion_step_rad: float | None = 2e-4
        self._lo, self._hi = self._model.limits[:, 0].copy(), self._model.limits[:, 1].copy()

    @property
    def name(self) -> str:
        return self._arm.name

    @property
    def joint_limits(self) -> NDArray[np.float64]:
        return self._model.limits.copy()

    @property
    def joint_speed_limits(self) -> NDArray[np.float64]:
        """Data-sheet joint speed limits (rad/s), shape (7,); the servo moves no faster."""
        return self._model.vmax.copy()

    @property
    def joint_acceleration_limits(self) -> NDArray[np.float64] | None:
        """The joint servo's acceleration limits (rad/s^2), shape (7,), where it has some (the realistic
        world's FRI servo, :mod:`visuoteach.sim.dynamics`); None for the ideal world's, which reaches any
        set-point within its tick."""
        dyn = self._arm.dynamics
        if dyn is None or dyn.servo is None:
            return None
        return np.asarray(dyn.servo.accel_max_rad_s2, dtype=float).copy()

    @property
    def T_ee_tool(self) -> NDArray[np.float64]:
        return self._arm.T_ee_tool.copy()

    @property
    def tool(self) -> str | None:
        """Name of the tool on the flange."""
        return self._arm.tool

    def state(self) -> RobotState:
        """What the driver reports: the encoders' joint positions and the flange pose by the robot's own
        forward kinematics of them."""
        q = self.cell.arm_q(self.name)
        tool = self._arm.tool
        closed = bool(tool is not None and tool.startswith("driver") and self.cell.jaw_closed(tool))
        return RobotState(self.cell.t, q, self._model.fk(q), closed)

    def forward_kinematics(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._model.fk(np.asarray(q, dtype=float))

    def _check_limits(self, q: NDArray[np.float64]) -> None:
        lo, hi = self._lo, self._hi
        bad = (q < lo) | (q > hi)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise JointLimitError(self.name, j, float(q[j]), (float(lo[j]), float(hi[j])))

    def command_joints(self, q: NDArray[np.float64]) -> None:
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.isfinite(q.sum()):
            raise InvalidInputError(f"robot {self.name}: a joint command must be 7 finite numbers, got {q}")
        self._check_limits(q)
        self.cell.set_arm_target(self.name, q)

    def command_flange(self, T_base_ee: NDArray[np.float64]) -> None:
        self.command_joints(self.flange_solution(T_base_ee))

    def flange_solution(self, T_base_ee: NDArray[np.float64]) -> NDArray[np.float64]:
        """The joint set-point :meth:`command_flange` would command for ``T_base_ee`` now (from the last
        set-point, the redundancy resolved towards :attr:`rest_q`), without commanding it; raises as it."""
        T = se3.as_pose(T_base_ee, f"robot {self.name}: flange command")
        q0 = self.cell.arm_target(self.name)
        # The rest posture shapes the elbow, not the flange's spin: joint 7 is left where the last command
        # put it, so a roll about the flange axis (a driver turning the needle) stays on joint 7 instead of
        # being shared out over the arm and drifting the posture towards other joints' limits.
        q_rest = np.asarray(self.rest_q, dtype=float).copy()
        q_rest[6] = q0[6]
        res = solve_ik(
            self._model, T, q0, q_rest=q_rest, max_step_rad=self.max_self_motion_step_rad,
        )  # fmt: skip
        if not res.ok(self.ik_tol_m, self.ik_tol_rad):
            raise UnreachableError(
                f"robot {self.name}: flange pose out of reach (inverse kinematics residual "
                f"{res.position_error_m * 1e3:.2f} mm, {np.degrees(res.rotation_error_rad):.2f} deg)"
            )
        self._check_limits(res.q)
        return res.q

    @property
    def joint_set_point(self) -> NDArray[np.float64]:
        """The joint set-point last commanded (rad), shape (7,)."""
        return np.asarray(self.cell.arm_target(self.name), dtype=float).copy()

    def inverse_kinematics(self, T_base_ee: NDArray[np.float64], q_seed: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint positions (rad, shape (7,)) that put the flange at ``T_base_ee`` by the robot's own model,
        from ``q_seed`` and pulled towards it in the null space; the robot does not move.

        Raises
        ------
        UnreachableError
            If the pose is out of reach.
        JointLimitError
            If the solution is outside the joint limits.
        """
        T = se3.as_pose(T_base_ee, f"robot {self.name}: flange pose")
        q_seed = np.asarray(q_seed, dtype=float)
        res = solve_ik(self._model, T, q_seed, q_rest=q_seed)
        if not res.ok(self.ik_tol_m, self.ik_tol_rad):
            raise UnreachableError(
                f"robot {self.name}: flange pose out of reach (inverse kinematics residual "
                f"{res.position_error_m * 1e3:.2f} mm, {np.degrees(res.rotation_error_rad):.2f} deg)"
            )
        self._check_limits(res.q)
        return res.q

    def set_jaw(self, closed: bool) -> None:
        tool = self._arm.tool
        if tool is None or not tool.startswith("driver"):
            raise InvalidInputError(f"robot {self.name}: its tool {tool!r} has no jaw")
        self.cell.set_jaw(tool, closed)

    # -- ground truth (tests and experiments only) ------------------------------------------------------
    def true_q(self) -> NDArray[np.float64]:
        """The true link angles (rad), shape (7,), the sag under gravity included."""
        return self.cell.arm_q_true(self.name)

    def true_T_world_base(self) -> NDArray[np.float64]:
        """Where the base really is in the world."""
        return self._arm.T_world_base.copy()

    def nominal_T_world_base(self) -> NDArray[np.float64]:
        """Where the layout says the base is."""
        return self._arm.T_world_base_nominal.copy()


def open_loop_replay_errors_m(
    cell: Cell, robot: SimRobot, *, n_register: int = 20, n_path: int = 40, seed: int = 0, settle_s: float = 0.1
) -> NDArray[np.float64]:
    """Tool-position errors (m) of replaying a camera-frame trajectory open loop, as the paper's "no visual
    servoing" experiment does.

    The robot is registered to the camera from ``n_register`` poses of its workspace (tool positions from
    its own kinematics against the true ones in the camera frame: a perfect tracker, so only the
    kinematic error remains; the paper's positions-only absolute orientation). Then it is commanded, by
    its own inverse kinematics through that registration, to ``n_path`` camera-frame tool poses that the
    true arm reaches elsewhere in the same workspace. Returns, per path pose, the distance of the true
    tool origin from the commanded one, ``settle_s`` after the command, shape (<= n_path,): poses the robot
    refuses (a joint limit on its own model) are left out. The registration poses are read at rest (the
    arm is put there), so a servo's lag does not enter it.
    """
    from visuoteach.geometry.registration import register_poses

    arm = cell.arms[robot.name]
    rng = np.random.default_rng(seed)
    T_cam_world = se3.inv(cell.T_world_cam())
    q0 = cell.arm_q(robot.name)
    T_base_tool, T_cam_tool = [], []
    for q in arm.q_ref[rng.permutation(len(arm.q_ref))[:n_register]]:
        cell.set_arm_q(robot.name, q)
        T_base_tool.append(robot.state().T_base_ee @ robot.T_ee_tool)
        T_cam_tool.append(T_cam_world @ cell.pose(arm.tool))
    T_cam_base = register_poses(np.stack(T_base_tool), np.stack(T_cam_tool), orientation_lever_m=0.0).T_cam_base
    # The path: true tool poses at fresh configurations of the workspace.
    w = (arm.q_ref.max(axis=0) - arm.q_ref.min(axis=0)) / 2
    q_path = arm.q_home + rng.uniform(-1.0, 1.0, (n_path, 7)) * w
    lim = arm.truth.limits
    q_path = np.clip(q_path, lim[:, 0] + 0.15, lim[:, 1] - 0.15)
    targets = [T_cam_world @ arm.T_world_base @ arm.truth.fk(q) @ arm.T_ee_tool for q in q_path]
    errors = []
    for q, T_target in zip(q_path, targets, strict=True):
        cell.set_arm_q(robot.name, q)  # start near the answer, as along a continuous path
        try:
            robot.command_flange(se3.inv(T_cam_base) @ T_target @ se3.inv(robot.T_ee_tool))
        except (JointLimitError, UnreachableError):
            continue  # the robot refuses this pose (reported, not executed): no error to measure
        cell.advance_to(cell.t + settle_s)
        errors.append(se3.translation_distance(T_cam_world @ cell.pose(arm.tool), T_target))
    cell.set_arm_q(robot.name, q0)
    return np.asarray(errors)
