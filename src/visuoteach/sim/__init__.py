"""The simulated cell: MuJoCo arms with kinematic errors, marked tools, the mandrel and needle, and a
stereo camera with frame rate and latency, behind the same protocols as real hardware
(:class:`~visuoteach.vision.frames.FrameSource`, :class:`~visuoteach.control.driver.RobotDriver`,
:class:`~visuoteach.control.driver.Clock`).

Typical use::

    cell = build_cell(sewing_cell())            # the default three-arm sewing cell
    camera = SimCamera(cell)                    # 640 x 480 stereo, 30 Hz, 100 ms latency
    robots = {n: SimRobot(cell, n) for n in cell.arms}
    clock = SimClock(cell)
"""

from visuoteach.sim.builder import build_cell
from visuoteach.sim.camera import CalibrationViews, CameraConfig, SimCamera
from visuoteach.sim.cell import DT_S, Cell
from visuoteach.sim.kinematics import DHTable, dh_table
from visuoteach.sim.layout import ArmSpec, CellSpec, RigSpec, sewing_cell
from visuoteach.sim.markers import BoardSpec
from visuoteach.sim.robot import SimClock, SimRobot

__all__ = [
    "DT_S",
    "ArmSpec",
    "BoardSpec",
    "CalibrationViews",
    "CameraConfig",
    "Cell",
    "CellSpec",
    "DHTable",
    "RigSpec",
    "SimCamera",
    "SimClock",
    "SimRobot",
    "build_cell",
    "dh_table",
    "sewing_cell",
]
