"""The simulated cell's :class:`~visuoteach.experiments.harness.CellHarness`: the scene set by the
simulator, its ground truth, and forced faults.

Besides the harness protocol it gives what only the simulator knows, for measuring the set-up and for
reports: the true camera and base poses (:meth:`SimHarness.T_cam_world`,
:meth:`SimHarness.truth_metadata`), how far the calibrated rig and the registrations are from the truth
(:meth:`SimHarness.rig_error`, :meth:`SimHarness.registration_error`), the calibration board shown to
the cameras (:meth:`SimHarness.calibration_views`), and a per-tick log of true body poses
(:meth:`SimHarness.log_bodies`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from visuoteach.control.roles import Roles
from visuoteach.demo.events import ToolEvent
from visuoteach.experiments.harness import Fault, GraspScatter, TruthLog
from visuoteach.geometry import se3
from visuoteach.sim.camera import CalibrationViews, SimCamera
from visuoteach.sim.cell import Cell
from visuoteach.sim.sewing_check import SewingTolerances, StitchResult, check_stitch
from visuoteach.sim.world import World
from visuoteach.vision.camera import StereoRig
from visuoteach.vision.frames import Frame, StereoFrame

__all__ = ["SimHarness"]


class _NeedleHands:
    """Cell hook: the needle passes to the other driver when its holder opens while the other is closed,
    stays where it is (in the fabric) when no driver holds it, and is taken by a driver closing within
    ``grab_m`` of the wire. Logs the ground truth every tick while ``logging``."""

    def __init__(self, cell: Cell, drivers: Sequence[str], task_frame: str, grab_m: float = 0.0015):
        self.cell, self.grab_m = cell, grab_m
        self.drivers = tuple(drivers)
        self.task_frame = task_frame
        self.log: TruthLog = []
        self.logging = False

    def __call__(self, t: float) -> None:
        c = self.cell
        h = c.needle_holder
        if h is not None and not c.jaw_closed(h):
            other = [d for d in self.drivers if d != h and c.jaw_closed(d)]
            if other:
                c.attach_needle(other[0])
            else:
                c.release_needle()
        elif h is None:
            for d in self.drivers:
                if c.jaw_closed(d) and self._near(d):
                    c.attach_needle(d)
                    break
        if self.logging:
            self.log.append((t, c.pose("needle"), c.pose(self.task_frame), *(c.pose(d) for d in self.drivers)))

    def _near(self, d: str) -> bool:
        c = self.cell
        p = se3.inv(c.pose("needle")) @ c.pose(d)
        rho = float(np.hypot(p[0, 3], p[1, 3]))
        return abs(rho - c.needle.radius_m) < self.grab_m and abs(p[2, 3]) < self.grab_m


class _Blackout:
    """The camera as vision sees it under a forced blackout: frames exposed inside ``window`` are black."""

    def __init__(self, camera: SimCamera):
        self.camera = camera
        self.blur_sigma_px = getattr(camera, "blur_sigma_px", None)  # for VisionSource's templates
        self.window: tuple[float, float] | None = None

    @property
    def rate_hz(self) -> float:
        return self.camera.rate_hz

    @property
    def image_size(self) -> tuple[int, int]:
        return self.camera.image_size

    def read(self):
        return self._black(self.camera.read())

    def poll(self):
        return self._black(self.camera.poll())

    def close(self) -> None:
        return None  # the session closes the camera

    def _black(self, f):
        if f is None or self.window is None or not (self.window[0] <= f.left.t_capture < self.window[1]):
            return f
        black = [dataclasses.replace(fr, image=np.zeros_like(fr.image)) for fr in (f.left, f.right)]
        return dataclasses.replace(f, left=black[0], right=black[1])


class SimHarness:
    """The scene of a simulated cell (see the module docstring).

    Parameters
    ----------
    cell : Cell
    camera : SimCamera
    world : World, optional
        The error sources the cell and camera were made with (the ideal world when not given).
    """

    def __init__(self, cell: Cell, camera: SimCamera, world: World | None = None):
        self.cell, self.camera = cell, camera
        #: The error sources the cell and camera were made with.
        self.world = world if world is not None else World.ideal()
        self.scatter = GraspScatter()
        self.fault: Fault | None = None
        self._hands: _NeedleHands | None = None
        self._blackout: _Blackout | None = None
        self._roles: Roles | None = None
        self._first_stitch = True

    # -- the run --------------------------------------------------------------------------------------
    def begin_run(self, roles: Roles, scatter: GraspScatter, fault: Fault | None = None) -> None:
        self._roles, self.scatter, self.fault = roles, scatter, fault
        self._hands = _NeedleHands(self.cell, roles.tools, roles.task_frame)
        self.cell.add_hook(self._hands)
        self._first_stitch = True

    def end_run(self) -> None:
        if self._hands is not None:
            self.cell.remove_hook(self._hands)
        self._hands = None
        if self._blackout is not None:
            self._blackout.window = None

    def vision_frames(self, camera):
        self._blackout = _Blackout(camera)
        return self._blackout

    def begin_stitch(self, seed: int, index: int) -> None:
        self.camera.reseed(seed, index)  # this stitch's sensor noise

    def clear_object(self) -> None:
        self.cell.release_needle()

    def load_object(self, tool: str, rng: np.random.Generator) -> tuple[float, float]:
        needle = self.cell.needle
        slip, tilt = rng.normal(0, self.scatter.slip_rad), rng.normal(0, self.scatter.tilt_rad)
        T_grasp = se3.from_rotvec([0.0, tilt, 0.0]) @ needle.T_tool_needle(needle.grasp_angle_rad + slip)
        self.cell.attach_needle(tool, T_grasp)
        return float(slip), float(tilt)

    # -- faults ---------------------------------------------------------------------------------------
    def start_postures(
        self, q_start: Mapping[str, NDArray[np.float64]], rolls: Mapping[str, tuple[float, float]]
    ) -> dict[str, NDArray[np.float64]]:
        q = {r: np.array(v, dtype=float) for r, v in q_start.items()}
        if self.fault is not None and self.fault.kind == "joint_limit" and self._roles is not None:
            # The initial holder's joint 7 started where the task's roll drives it through its limit.
            arm = self._roles.robot_of(self._roles.initial_holder or self._roles.tools[0])
            lo7, hi7 = self.cell.arms[arm].nominal.limits[6]
            lo, hi = rolls[arm]
            q[arm][6] = hi7 - self.fault.q7_margin_rad if hi > -lo else lo7 + self.fault.q7_margin_rad
        return q

    def task_started(self, index: int, t_s: float) -> None:
        if self.fault is not None and self.fault.kind == "blackout" and self._first_stitch:
            if self._blackout is not None:
                self._blackout.window = (t_s + self.fault.at_s, np.inf)
        self._first_stitch = False

    # -- ground truth -----------------------------------------------------------------------------------
    def truth_start(self) -> None:
        if self._hands is not None:
            self._hands.log.clear()
            self._hands.logging = True

    def truth_stop(self) -> TruthLog | None:
        if self._blackout is not None:
            self._blackout.window = None
        if self._hands is None:
            return None
        self._hands.logging = False
        return list(self._hands.log)

    def judge(
        self,
        truth: TruthLog | None,
        events: Sequence[ToolEvent],
        pair: int,
        tolerances: SewingTolerances | None = None,
    ) -> StitchResult | None:
        if truth is None or len(truth) < 2 or self._roles is None:
            return None
        roles = self._roles
        cols = list(zip(*truth, strict=True))
        t, Tn, Tm = np.array(cols[0]), np.stack(cols[1]), np.stack(cols[2])
        tools = {tool: np.stack(cols[3 + k]) for k, tool in enumerate(roles.tools)}
        return check_stitch(
            t,
            Tn,
            Tm,
            pair,
            self.cell.design,
            self.cell.needle,
            tool_poses=tools,
            events=events,
            initial_states=roles.initial_states(),
            initial_holder=roles.initial_holder,
            tolerances=tolerances,
        )

    # -- what only the simulator knows (set-up, reports) --------------------------------------------------
    def calibration_views(self, n: int, seed: int = 0) -> CalibrationViews:
        """The cell's chessboard shown to the cameras at ``n`` poses (rendered pairs)."""
        return self.camera.calibration_views(n, seed=seed)

    def tool_views(self, tool: str, n: int, seed: int = 0) -> list[StereoFrame]:
        """Stereo pairs of one of the cell's tools, as made, turned by hand before the same rig (the input
        of its layout calibration, :func:`~visuoteach.vision.toolcal.calibrate_tool`).

        A tool is calibrated before it is mounted: the pairs are rendered in the demonstration variant of
        this cell (the same rig, camera settings and tools as made, the drivers hand-held and the mandrel
        on its stand) by :func:`~visuoteach.sim.toolviews.tool_views`, ``n`` pairs of one slow turn."""
        from visuoteach.sim import SimCamera, build_cell
        from visuoteach.sim.layout import sewing_cell
        from visuoteach.sim.toolviews import tool_views

        spec = self.cell.spec
        hand = dataclasses.replace(
            sewing_cell("demonstration", seed=spec.seed, tools_path=spec.tools_path, robots=spec.robots),
            rig=spec.rig,
            board=spec.board,
            tool_errors=spec.tool_errors,
        )
        camera = SimCamera(build_cell(hand), self.camera.config, streaming=False)
        try:
            views = tool_views(camera, tool, n, seed)
        finally:
            camera.close()
        period = 1.0 / self.camera.rate_hz
        return [
            StereoFrame(Frame(a, k * period, k * period), Frame(b, k * period, k * period), k)
            for k, (a, b) in enumerate(zip(views.left, views.right, strict=True))
        ]

    def T_cam_world(self) -> NDArray[np.float64]:
        """The world in the true left camera frame."""
        return se3.inv(self.camera.T_world_camera("left"))

    def T_cam_body(self, body: str) -> NDArray[np.float64]:
        """A body's true pose in the left camera frame, now."""
        return self.T_cam_world() @ self.cell.pose(body)

    def log_bodies(self, bodies: Sequence[str]) -> _BodyLog:
        """A per-tick log of the bodies' true world poses while its ``logging`` is on (a cell hook until
        :meth:`_BodyLog.close`)."""
        return _BodyLog(self.cell, bodies)

    def true_rig(self) -> StereoRig:
        return self.camera.true_rig()

    def truth_metadata(self, robots: Sequence[str]) -> dict:
        """The true camera and base poses, for a log's metadata."""
        return {
            "T_world_cam": self.camera.T_world_camera("left"),
            "T_world_base": {r: self.cell.arms[r].T_world_base.copy() for r in robots},
        }

    def rig_error(self, rig: StereoRig) -> dict[str, float]:
        """How far a calibrated rig is from the true one: focal length (relative), principal point (px),
        baseline (relative), extrinsic rotation (rad) and translation (m)."""
        true = self.camera.true_rig()
        return {
            "focal_rel": float(abs(rig.left.K[0, 0] / true.left.K[0, 0] - 1.0)),
            "principal_point_px": float(np.linalg.norm(rig.left.K[:2, 2] - true.left.K[:2, 2])),
            "baseline_rel": float(abs(rig.baseline_m / true.baseline_m - 1.0)),
            "extrinsic_rotation_rad": float(se3.rotation_angle(rig.T_right_left, true.T_right_left)),
            "extrinsic_translation_m": float(se3.translation_distance(rig.T_right_left, true.T_right_left)),
        }

    def registration_error(self, robot: str, T_cam_base: NDArray[np.float64]) -> tuple[float, float]:
        """Distance (m) and angle (rad) between a registered ``T_cam_base`` and the true one."""
        true = self.T_cam_world() @ self.cell.arms[robot].T_world_base
        return float(se3.translation_distance(T_cam_base, true)), float(se3.rotation_angle(T_cam_base, true))


class _BodyLog:
    """True world poses of some bodies at every tick while :attr:`logging` is on."""

    def __init__(self, cell: Cell, bodies: Sequence[str]):
        self.cell, self.bodies = cell, tuple(bodies)
        self.rows: list[tuple[NDArray[np.float64], ...]] = []
        self.logging = False
        cell.add_hook(self)

    def __call__(self, t: float) -> None:
        if self.logging:
            self.rows.append(tuple(self.cell.pose(b) for b in self.bodies))

    def close(self) -> None:
        self.cell.remove_hook(self)
