"""Small, honest kinematic fakes for the control tests: a serial arm whose own model is wrong by a few mm,
a delayed noisy 30 Hz camera, and a cell that ties them to one simulated clock.

The arm is a PPP-RRR serial chain (three prismatic joints, a Z-Y-Z spherical wrist, a flange link), with
closed-form inverse kinematics for its *model*; the *truth* has joint offsets, a different flange link, a
base mounting error and a different tool offset, which together put the tool a few millimetres (and a
few tenths of a degree) away from where the model says, as a real arm's calibration error does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from visuoteach.control._so3 import pose_inv, rot_exp
from visuoteach.control.driver import JointLimitError, RobotState, UnreachableError
from visuoteach.geometry import se3
from visuoteach.vision.records import ToolPose


def _zyz(a: float, b: float, c: float) -> np.ndarray:
    """Rz(a) @ Ry(b) @ Rz(c), written out (scipy's Rotation costs ~60 us a call, too slow at 1 kHz)."""
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    return np.array(
        [
            [ca * cb * cc - sa * sc, -ca * cb * sc - sa * cc, ca * sb],
            [sa * cb * cc + ca * sc, -sa * cb * sc + ca * cc, sa * sb],
            [-sb * cc, sb * sc, cb],
        ]
    )


@dataclass
class ArmModel:
    """Kinematic parameters: base mount, joint offsets, flange link, tool offset."""

    T_mount: np.ndarray = field(default_factory=lambda: np.eye(4))
    q_offset: np.ndarray = field(default_factory=lambda: np.zeros(6))
    q_scale: np.ndarray = field(default_factory=lambda: np.ones(6))
    T_link: np.ndarray = field(default_factory=lambda: se3.make(None, [0.0, 0.0, 0.08]))
    T_ee_tool: np.ndarray = field(default_factory=lambda: se3.make(None, [0.0, 0.0, 0.12]))

    def fk(self, q: np.ndarray) -> np.ndarray:
        qq = (np.asarray(q, dtype=float) * self.q_scale + self.q_offset).tolist()
        T = np.eye(4)
        T[:3, :3] = _zyz(qq[3], qq[4], qq[5])
        T[:3, 3] = qq[:3]
        return self.T_mount @ T @ self.T_link


def perturbed(
    model: ArmModel, rng: np.random.Generator, scale_m: float = 2e-3, scale_rad: float = 3e-3, scale_ratio: float = 0.0
) -> ArmModel:
    """A 'true' arm: the model with errors of about ``scale_m`` and ``scale_rad`` in each parameter and
    ``scale_ratio`` in the prismatic joints' scale (a transmission error, growing with the travel)."""
    return ArmModel(
        T_mount=model.T_mount @ se3.from_rotvec(rng.normal(scale=scale_rad, size=3), rng.normal(scale=scale_m, size=3)),
        q_offset=model.q_offset
        + np.concatenate([rng.normal(scale=scale_m, size=3), rng.normal(scale=scale_rad, size=3)]),
        T_link=model.T_link @ se3.from_rotvec(rng.normal(scale=scale_rad, size=3), rng.normal(scale=scale_m, size=3)),
        T_ee_tool=model.T_ee_tool @ se3.make(None, rng.normal(scale=scale_m / 2, size=3)),
        q_scale=model.q_scale * (1.0 + np.concatenate([rng.normal(scale=scale_ratio, size=3), np.zeros(3)])),
    )


class FakeArm:
    """A :class:`~visuoteach.control.driver.RobotDriver`: commands execute at once (a kinematic arm)."""

    def __init__(self, name: str, cell: FakeCell, model: ArmModel, truth: ArmModel, q0: np.ndarray):
        self._name = name
        self.cell = cell
        self.model = model
        self.truth = truth
        self._mount_inv, self._link_inv = pose_inv(model.T_mount), pose_inv(model.T_link)
        self.q = np.array(q0, dtype=float)
        self.jaw_closed = False
        self.jaw_log: list[tuple[float, bool]] = []
        self.n_commands = 0
        lim = np.array([[-1.0, 1.0]] * 3 + [[-2 * np.pi, 2 * np.pi], [0.15, np.pi - 0.15], [-2 * np.pi, 2 * np.pi]])
        self._limits = lim

    @property
    def name(self) -> str:
        return self._name

    @property
    def joint_limits(self) -> np.ndarray:
        return self._limits

    @property
    def T_ee_tool(self) -> np.ndarray:
        return self.model.T_ee_tool

    def state(self) -> RobotState:
        return RobotState(
            t=self.cell.now(), q=self.q.copy(), T_base_ee=self.model.fk(self.q), jaw_closed=self.jaw_closed
        )

    def forward_kinematics(self, q: np.ndarray) -> np.ndarray:
        return self.model.fk(q)

    def command_joints(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=float)
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        bad = np.flatnonzero((q < lo) | (q > hi))
        if len(bad):
            j = int(bad[0])
            raise JointLimitError(self.name, j, float(q[j]), (float(lo[j]), float(hi[j])))
        self.q = q.copy()
        self.n_commands += 1

    def inverse_kinematics(self, T_base_ee: np.ndarray) -> np.ndarray:
        M = self._mount_inv @ T_base_ee @ self._link_inv
        R = M[:3, :3]
        b = math.atan2(math.hypot(R[0, 2], R[1, 2]), R[2, 2])
        if b < 1e-6:
            raise UnreachableError(f"robot {self.name}: wrist singularity")
        a = math.atan2(R[1, 2], R[0, 2])
        c = math.atan2(R[2, 1], -R[2, 0])
        q = (np.array([*M[:3, 3], a, b, c]) - self.model.q_offset) / self.model.q_scale
        # Stay on the revolution of the wrist angles nearest the current configuration.
        for j in (3, 5):
            q[j] += 2 * np.pi * np.round((self.q[j] - q[j]) / (2 * np.pi))
        return q

    def command_flange(self, T_base_ee: np.ndarray) -> None:
        self.command_joints(self.inverse_kinematics(T_base_ee))

    def set_jaw(self, closed: bool) -> None:
        self.jaw_closed = bool(closed)
        self.jaw_log.append((self.cell.now(), bool(closed)))

    # -- truth, for the cell and the tests ---------------------------------------------------------
    def true_T_base_tool(self) -> np.ndarray:
        return self.truth.fk(self.q) @ self.truth.T_ee_tool


@dataclass
class FakeCamera:
    """A camera seeing tools at ``rate_hz``, delivering each pose ``latency_s`` after capture, with noise.

    ``dropouts`` are (t0, t1) windows of captures that come back ``lost``; ``bias`` maps a capture time
    to a pose error (4x4) applied to every measurement, for scripted faults.
    """

    rate_hz: float = 30.0
    latency_s: float = 0.1
    noise_m: float = 0.2e-3
    noise_rad: float = 1e-3
    dropouts: list[tuple[float, float]] = field(default_factory=list)
    bias: object = None
    seed: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def measure(self, T_true: np.ndarray) -> np.ndarray:
        Z = T_true.copy()
        Z[:3, 3] += self.rng.normal(scale=self.noise_m, size=3)
        Z[:3, :3] = Z[:3, :3] @ rot_exp(self.rng.normal(scale=self.noise_rad, size=3))
        return Z


class FakeCell:
    """The simulated clock (a :class:`~visuoteach.control.driver.Clock`) and pose source of the fakes."""

    def __init__(self, camera: FakeCamera | None = None, dt_s: float = 1e-3):
        self.camera = camera or FakeCamera()
        self.dt_s = dt_s
        self._t = 0.0
        self._next_capture = 0.0
        self.arms: dict[str, FakeArm] = {}
        self.tools: dict[str, str] = {}  # tool name -> arm name
        self.T_cam_base: dict[str, np.ndarray] = {}
        self._queue: list[ToolPose] = []

    def add_arm(self, arm: FakeArm, tool: str, T_cam_base: np.ndarray) -> None:
        self.arms[arm.name] = arm
        self.tools[tool] = arm.name
        self.T_cam_base[arm.name] = T_cam_base

    def true_T_cam_tool(self, tool: str) -> np.ndarray:
        name = self.tools[tool]
        return self.T_cam_base[name] @ self.arms[name].true_T_base_tool()

    # Clock
    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        cam = self.camera
        while self._next_capture <= t + 1e-12:
            tc = self._next_capture
            for tool in self.tools:
                lost = any(a <= tc < b for a, b in cam.dropouts)
                if lost:
                    self._queue.append(ToolPose(t=tc, tool=tool, T_cam_tool=None, status="lost"))
                    continue
                T = self.true_T_cam_tool(tool)
                if cam.bias is not None:
                    T = T @ cam.bias(tc)
                self._queue.append(ToolPose(t=tc, tool=tool, T_cam_tool=cam.measure(T), status="detected"))
            self._next_capture = round((tc + 1.0 / cam.rate_hz) * 1e9) / 1e9
        self._t = max(self._t, t)

    # Pose source
    def poll(self) -> list[ToolPose]:
        q, horizon = self._queue, self._t + 1e-12 - self.camera.latency_s
        if not q or q[0].t > horizon:
            return []
        i = 0
        while i < len(q) and q[i].t <= horizon:
            i += 1
        self._queue = q[i:]
        return q[:i]


def make_cell(
    seed: int = 0,
    *,
    camera: FakeCamera | None = None,
    names: tuple[str, ...] = ("A",),
    error_m: float = 2e-3,
    error_rad: float = 3e-3,
    error_ratio: float = 0.0,
) -> FakeCell:
    """A cell with arms ``names`` (tools ``tool_<name>``), each with a few mm of kinematic error."""
    rng = np.random.default_rng(seed)
    cell = FakeCell(camera=camera or FakeCamera(seed=seed + 1))
    for i, name in enumerate(names):
        model = ArmModel()
        truth = perturbed(model, rng, error_m, error_rad, error_ratio)
        q0 = np.array([0.3 + 0.1 * i, 0.0, 0.2, 0.2, np.pi / 2, 0.1])
        arm = FakeArm(name, cell, model, truth, q0)
        T_cam_base = se3.from_rotvec([np.pi * 0.9, 0.1 * i, 0.2], [0.2 * i - 0.3, 0.1, 0.9])
        cell.add_arm(arm, f"tool_{name}", T_cam_base)
    return cell
