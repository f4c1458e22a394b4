"""The protocol every robot implements (a real arm's driver adapter, or a simulated arm), and the clock
the control loop runs on.

A driver reports the robot's state by the robot's *own* kinematic model (which may be wrong: that is what
visual servoing corrects) and takes joint or flange commands. Commands are set-points for the robot's
controller at its rate (1 kHz for KUKA FRI); a command that would leave the joint limits raises
:class:`JointLimitError` instead of being executed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from visuoteach.errors import VisuoteachError

__all__ = ["Clock", "JointLimitError", "PlanningRobot", "RobotDriver", "RobotState", "UnreachableError"]


class JointLimitError(VisuoteachError):
    """A command would drive a joint beyond its limit (or its safety margin)."""

    def __init__(self, robot: str, joint: int, value_rad: float, limits_rad: tuple[float, float]):
        self.robot, self.joint, self.value_rad, self.limits_rad = robot, joint, value_rad, limits_rad
        lo, hi = limits_rad
        super().__init__(
            f"robot {robot}: joint {joint + 1} at {np.degrees(value_rad):.1f} deg is outside its limits "
            f"[{np.degrees(lo):.1f}, {np.degrees(hi):.1f}] deg"
        )


class UnreachableError(VisuoteachError):
    """No joint configuration reaches the commanded flange pose (inverse kinematics residual too large)."""


@dataclass(frozen=True)
class RobotState:
    """A robot's state as its controller reports it.

    Attributes
    ----------
    t : float
        Time of the reading (s, the clock shared with the cameras).
    q : ndarray, shape (n_joints,)
        Joint positions (rad).
    T_base_ee : ndarray, shape (4, 4)
        Flange pose in the robot base frame by the robot's own forward kinematics.
    jaw_closed : bool
        Whether the tool's jaw (gripper) is closed.
    """

    t: float
    q: NDArray[np.float64]
    T_base_ee: NDArray[np.float64]
    jaw_closed: bool


@runtime_checkable
class RobotDriver(Protocol):
    """A robot arm with a tool, commanded in joint space or by flange pose."""

    @property
    def name(self) -> str:
        """The robot's name in the cell (e.g. ``"A"``)."""
        ...

    @property
    def joint_limits(self) -> NDArray[np.float64]:
        """Joint position limits (rad), shape (n_joints, 2): lower, upper."""
        ...

    @property
    def T_ee_tool(self) -> NDArray[np.float64]:
        """Pose of the tool frame in the flange frame (the tool's mounting), shape (4, 4)."""
        ...

    def state(self) -> RobotState:
        """The latest state."""
        ...

    def forward_kinematics(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """``T_base_ee`` for joint positions ``q`` by the robot's own model, shape (4, 4)."""
        ...

    def command_joints(self, q: NDArray[np.float64]) -> None:
        """Set the joint position set-point (rad); raises :class:`JointLimitError` outside the limits."""
        ...

    def command_flange(self, T_base_ee: NDArray[np.float64]) -> None:
        """Set a flange pose set-point (by the robot's own inverse kinematics).

        Raises :class:`UnreachableError` if it cannot be reached, :class:`JointLimitError` if reaching it
        needs a joint beyond its limits.
        """
        ...

    def set_jaw(self, closed: bool) -> None:
        """Close or open the tool's jaw."""
        ...


@runtime_checkable
class PlanningRobot(RobotDriver, Protocol):
    """A robot driver that also lets the task loop plan with its own kinematic model: start postures and
    programmed moves are solved by the inverse kinematics its flange commands use, and its redundancy (a
    7-joint arm's elbow) is resolved towards a rest posture the loop may set. A real arm's adapter that
    takes flange commands has this model already (the KUKA LBR's through our DH table and IK).

    Optionally, a robot whose servo accelerates within limits (a real arm's) also gives
    ``joint_acceleration_limits`` (rad/s^2, shape (n_joints,)), ``flange_solution(T_base_ee)`` (the joints
    ``command_flange`` would set, without moving) and ``joint_set_point`` (the last commanded joints): the
    executor then keeps its approaches and its references' clocks inside the joints' limits
    (:data:`~visuoteach.control.executor.APPROACH_JOINT_SHARE`). :class:`~visuoteach.sim.robot.SimRobot`
    gives them in the realistic world."""

    #: Posture towards which flange commands resolve the redundancy (rad), shape (n_joints,).
    rest_q: NDArray[np.float64]
    #: Bound on the self-motion per flange command (rad), None for none (programmed moves).
    max_self_motion_step_rad: float | None

    @property
    def joint_speed_limits(self) -> NDArray[np.float64]:
        """Joint speed limits (rad/s), shape (n_joints,)."""
        ...

    def inverse_kinematics(self, T_base_ee: NDArray[np.float64], q_seed: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joints that put the flange at ``T_base_ee`` by the robot's own model, from ``q_seed``; the robot
        does not move. Raises :class:`UnreachableError` or :class:`JointLimitError`."""
        ...


@runtime_checkable
class Clock(Protocol):
    """The time base of a control loop: wall time on hardware, simulated time in the sim."""

    def now(self) -> float:
        """Current time (s)."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return at time ``t`` (on hardware: sleep; in the sim: advance the simulation to ``t``)."""
        ...
