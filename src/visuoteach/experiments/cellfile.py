"""A cell file: what a real cell is made of, in one YAML file (``cell.yaml``).

A lab describes its cell once: the cameras (the rig file and where the images come from), the robots
(each one's adapter and its settings, its arm type, the tool it holds, a rough base pose and a home
posture), the tools file, and the roles (which robot holds which tool, which body carries the task
frame, which object is passed between the holders). ``visuoteach register`` adds each robot's
registration to the same file, beside its entry::

    version: 1
    cameras:
      rig: rig.yaml                  # the stereo rig file (``visuoteach calibrate``), relative to this file
      left: 0                        # device indices, two video files or two image folders
      right: 1
      rate_hz: 30                    # files only: their frame rate (videos; folders without stamps)
      timestamps: [left.csv, right.csv]   # folders only: per-frame capture stamps
      tolerance_s: 0.004             # pair by stamp within this (unsynchronised files); frame by frame if absent
    tools: tools.yaml                # the tools file (``visuoteach markers``); the packaged sewing tools if absent
    camera_timing: {stamp_delay_s: 0.031, ...}   # written by visuoteach estimate-latency
    robots:
      A:
        adapter: lbr_fri             # bus | lbr_fri | ros2_control (their settings: visuoteach.bus.robots.settings)
        settings: {namespace: /lbr_a}
        arm: iiwa14                  # the arm type, whose datasheet kinematics the loop plans with
        tool: driver_a
        base: {xyz_m: [0.0, -0.45, 0.0], rpy_deg: [0, 0, 90]}   # rough, in the cell's world frame
        home_deg: [0, 30, 0, -90, 0, 60, 0]
        expected_error: {m: 0.005, deg: 1.0}   # what the registration's residuals are held against
        T_cam_base: [[...]]          # written by visuoteach register
    roles:
      holders: {A: driver_a, B: driver_b}
      fixture: [C, mandrel]          # the robot that presents the task frame's body, if one does
      task_frame: mandrel
      object: needle
      initial_holder: driver_a

Paths are relative to the cell file. :func:`load_cell` reads and checks it: every problem is an
:class:`~visuoteach.errors.InvalidInputError` (a missing file a
:class:`~visuoteach.errors.DataNotFoundError`) whose one line names the file and the field. Nothing is
opened while loading: :meth:`CellFile.open_cameras` opens the cameras, the adapters are opened on a bus
(:func:`~visuoteach.bus.robots.settings.open_robot`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from visuoteach.bus.robots.settings import adapter_settings
from visuoteach.control.registration import REGISTRATION_KEYS
from visuoteach.control.roles import Layout, Roles
from visuoteach.errors import DataNotFoundError, InvalidInputError, read_yaml
from visuoteach.geometry import se3

__all__ = ["FILE_VERSION", "CameraEntry", "CellFile", "RobotEntry", "load_cell"]

FILE_VERSION = 1

_TOP = {"version", "units", "cameras", "tools", "robots", "roles", "camera_timing"}
_CAMERA_KEYS = {"rig", "left", "right", "rate_hz", "timestamps", "tolerance_s"}
#: Keys of a robot's entry a cell file gives; the registration's (``visuoteach register``,
#: :data:`~visuoteach.control.registration.REGISTRATION_KEYS`) are kept beside.
_ROBOT_KEYS = {"adapter", "settings", "arm", "tool", "base", "home_deg", "expected_error"}
_ROLE_KEYS = {"holders", "fixture", "task_frame", "object", "initial_holder"}


@dataclass(frozen=True)
class CameraEntry:
    """The cell's stereo cameras: the rig file and the two image sources (device indices, video files or
    image folders, as :func:`~visuoteach.vision.sources.open_stereo` takes them)."""

    rig: Path
    left: int | Path
    right: int | Path
    rate_hz: float | None = None
    timestamps: tuple[Path, Path] | None = None
    tolerance_s: float | None = None

    def open(self):
        """The cameras as a :class:`~visuoteach.vision.frames.FrameSource`."""
        from visuoteach.vision.sources import open_stereo

        return open_stereo(
            self.left, self.right, rate_hz=self.rate_hz, timestamps=self.timestamps, tolerance_s=self.tolerance_s
        )

    def load_rig(self):
        """The calibrated :class:`~visuoteach.vision.camera.StereoRig` of the rig file."""
        from visuoteach.vision.rigfile import load_rig

        return load_rig(self.rig)


@dataclass(frozen=True)
class RobotEntry:
    """One robot of the cell (see the module docstring).

    Attributes
    ----------
    name : str
    adapter : str
    settings : object
        The adapter's settings dataclass (:func:`~visuoteach.bus.robots.settings.adapter_settings`).
    arm : str
        The arm type (``"iiwa14"``, ``"lwr4+"``).
    tool : str or None
        The tool it holds (None for an arm without one).
    T_world_base : ndarray, shape (4, 4)
        Its base, roughly, in the cell's world frame.
    q_home : ndarray, shape (7,) or None
        Its home posture (rad).
    expected_error : (float, float) or None
        RMS tool error (m, rad) its own model is expected to leave after registration.
    T_cam_base : ndarray, shape (4, 4), or None
        Its registration, once ``visuoteach register`` wrote it.
    """

    name: str
    adapter: str
    settings: Any
    arm: str
    tool: str | None
    T_world_base: NDArray[np.float64]
    q_home: NDArray[np.float64] | None = None
    expected_error: tuple[float, float] | None = None
    T_cam_base: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class CellFile:
    """A cell as its file describes it (:func:`load_cell`). ``stamp_correction``: the cameras'
    :class:`~visuoteach.vision.stamps.StampCorrection` once ``visuoteach estimate-latency`` wrote it
    (the file's ``camera_timing``), else None."""

    path: Path
    cameras: CameraEntry
    robots: Mapping[str, RobotEntry]
    roles: Roles
    tools_path: Path | None = None
    stamp_correction: Any = None
    _tools: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def tools(self) -> dict[str, Any]:
        """The tools (:class:`~visuoteach.vision.tools.ToolBody` by name), as the file's tools file has them."""
        return dict(self._tools)

    def open_cameras(self):
        """The cameras as a :class:`~visuoteach.vision.frames.FrameSource`."""
        return self.cameras.open()

    def layout(self, T_world_task: NDArray[np.float64] | None = None) -> Layout:
        """The rough placements: each robot's base and home posture (robots without a home posture are left
        out of ``q_home``), its expected error where the file gives one."""
        return Layout(
            T_world_base={n: r.T_world_base for n, r in self.robots.items()},
            q_home={n: r.q_home for n, r in self.robots.items() if r.q_home is not None},
            T_world_task=np.eye(4) if T_world_task is None else T_world_task,
            expected_error={n: r.expected_error for n, r in self.robots.items() if r.expected_error is not None},
        )

    def registrations(self) -> dict[str, NDArray[np.float64]]:
        """``T_cam_base`` of each registered robot."""
        return {n: r.T_cam_base for n, r in self.robots.items() if r.T_cam_base is not None}


def load_cell(path: str | Path) -> CellFile:
    """Read and check a cell file (see the module docstring).

    Raises
    ------
    DataNotFoundError
        The cell file, its rig file, its tools file or a camera's file or folder does not exist.
    InvalidInputError
        Anything else wrong with it, named by file and field on one line.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"cell file {path} not found")
    doc = read_yaml(path)
    if not isinstance(doc, dict):
        raise InvalidInputError(f"{path}: expected a mapping with cameras, robots and roles")
    _known(doc, _TOP, str(path))
    version = doc.get("version", FILE_VERSION)
    if isinstance(version, bool) or version != FILE_VERSION:
        raise InvalidInputError(f"{path}: field 'version' is {version!r} (this reads {FILE_VERSION})")
    for key in ("cameras", "robots", "roles"):
        if not isinstance(doc.get(key), dict) or not doc[key]:
            raise InvalidInputError(f"{path}: field '{key}' is missing or not a mapping")
    base = path.parent
    cameras = _cameras(doc["cameras"], f"{path}: cameras", base)
    tools_path = None if doc.get("tools") is None else _path(doc["tools"], f"{path}: tools", base)
    from visuoteach.vision.tools import load_tools

    tools = load_tools(tools_path)
    robots = {str(n): _robot(str(n), e, f"{path}: robots.{n}") for n, e in doc["robots"].items()}
    roles = _roles(doc["roles"], f"{path}: roles")
    _check_roles(roles, robots, tools, f"{path}: roles")
    for r in robots.values():
        if r.tool is not None and r.tool not in tools:
            raise InvalidInputError(
                f"{path}: robots.{r.name}.tool: {r.tool!r} is not in the tools file ({', '.join(tools)})"
            )
    correction = None
    if doc.get("camera_timing") is not None:
        from visuoteach.control.latency import load_stamp_correction

        correction = load_stamp_correction(path)
    return CellFile(
        path=path, cameras=cameras, robots=robots, roles=roles, tools_path=tools_path, stamp_correction=correction,
        _tools=tools,
    )  # fmt: skip


# -- the parts ------------------------------------------------------------------------------------------------
def _known(entry: Mapping, keys: set[str], where: str) -> None:
    unknown = sorted(set(map(str, entry)) - keys)
    if unknown:
        raise InvalidInputError(f"{where}: unknown field {unknown[0]!r} (known: {', '.join(sorted(keys))})")


def _path(value: Any, where: str, base: Path, *, exists: bool = True) -> Path:
    if not isinstance(value, str) or not value:
        raise InvalidInputError(f"{where}: expected a file name, got {value!r}")
    p = Path(value) if Path(value).is_absolute() else base / value
    if exists and not p.exists():
        raise DataNotFoundError(f"{where}: {p} not found")
    return p


def _number(value: Any, where: str, *, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise InvalidInputError(f"{where}: expected a number, got {value!r}")
    if (positive and value <= 0) or (minimum is not None and value < minimum):
        raise InvalidInputError(f"{where}: must be {'> 0' if positive else f'>= {minimum}'}, got {value!r}")
    return float(value)


def _numbers(value: Any, n: int, where: str) -> NDArray[np.float64]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise InvalidInputError(f"{where}: expected {n} numbers, got {value!r}")
    return np.array([_number(v, where) for v in value])


def _cameras(entry: Mapping, where: str, base: Path) -> CameraEntry:
    _known(entry, _CAMERA_KEYS, where)
    for key in ("rig", "left", "right"):
        if key not in entry:
            raise InvalidInputError(f"{where}.{key}: missing")
    rig = _path(entry["rig"], f"{where}.rig", base)

    def source(key: str) -> int | Path:
        v = entry[key]
        if isinstance(v, int) and not isinstance(v, bool):
            if v < 0:
                raise InvalidInputError(f"{where}.{key}: a device index is >= 0, got {v}")
            return v
        return _path(v, f"{where}.{key}", base)

    left, right = source("left"), source("right")
    if isinstance(left, int) != isinstance(right, int):
        raise InvalidInputError(f"{where}: left and right must both be device indices or both files or folders")
    live = isinstance(left, int)
    rate = entry.get("rate_hz")
    stamps = entry.get("timestamps")
    tol = entry.get("tolerance_s")
    if live and (rate is not None or stamps is not None or tol is not None):
        raise InvalidInputError(f"{where}: rate_hz, timestamps and tolerance_s apply to recorded files only")
    if stamps is not None:
        if not isinstance(stamps, list | tuple) or len(stamps) != 2:
            raise InvalidInputError(f"{where}.timestamps: expected [left file, right file], got {stamps!r}")
        stamps = (_path(stamps[0], f"{where}.timestamps", base), _path(stamps[1], f"{where}.timestamps", base))
    return CameraEntry(
        rig=rig,
        left=left,
        right=right,
        rate_hz=None if rate is None else _number(rate, f"{where}.rate_hz", positive=True),
        timestamps=stamps,
        tolerance_s=None if tol is None else _number(tol, f"{where}.tolerance_s", minimum=0.0),
    )


def _robot(name: str, entry: Any, where: str) -> RobotEntry:
    from visuoteach.sim.kinematics import ARM_TYPES

    if not isinstance(entry, dict):
        raise InvalidInputError(f"{where}: expected a mapping (adapter, settings, arm, tool, base, home_deg)")
    _known(entry, _ROBOT_KEYS | REGISTRATION_KEYS, where)
    for key in ("adapter", "arm", "base"):
        if key not in entry:
            raise InvalidInputError(f"{where}.{key}: missing")
    settings = entry.get("settings")
    if settings is not None and not isinstance(settings, dict):
        raise InvalidInputError(f"{where}.settings: expected a mapping, got {settings!r}")
    adapter = str(entry["adapter"])
    parsed = adapter_settings(adapter, settings, f"{where}.settings")
    arm = entry["arm"]
    if arm not in ARM_TYPES:
        raise InvalidInputError(f"{where}.arm: unknown arm type {arm!r} (known: {', '.join(sorted(ARM_TYPES))})")
    n = ARM_TYPES[arm].n_joints
    tool = entry.get("tool")
    if tool is not None and (not isinstance(tool, str) or not tool):
        raise InvalidInputError(f"{where}.tool: expected a tool name, got {tool!r}")
    b = entry["base"]
    if not isinstance(b, dict):
        raise InvalidInputError(f"{where}.base: expected {{xyz_m: [x, y, z], rpy_deg: [r, p, y]}}, got {b!r}")
    _known(b, {"xyz_m", "rpy_deg"}, f"{where}.base")
    xyz = _numbers(b.get("xyz_m"), 3, f"{where}.base.xyz_m")
    rpy = _numbers(b.get("rpy_deg", [0.0, 0.0, 0.0]), 3, f"{where}.base.rpy_deg")
    T_world_base = se3.make(Rotation.from_euler("xyz", rpy, degrees=True).as_matrix(), xyz)
    q_home = None
    if entry.get("home_deg") is not None:
        q_home = np.radians(_numbers(entry["home_deg"], n, f"{where}.home_deg"))
        lim = ARM_TYPES[arm].limits
        bad = np.flatnonzero((q_home < lim[:, 0]) | (q_home > lim[:, 1]))
        if len(bad):
            j = int(bad[0])
            raise InvalidInputError(
                f"{where}.home_deg: joint {j + 1} at {np.degrees(q_home[j]):.1f} deg is outside the {arm}'s limits "
                f"[{np.degrees(lim[j, 0]):.0f}, {np.degrees(lim[j, 1]):.0f}] deg"
            )
    expected = None
    if entry.get("expected_error") is not None:
        e = entry["expected_error"]
        if not isinstance(e, dict) or set(e) != {"m", "deg"}:
            raise InvalidInputError(f"{where}.expected_error: expected {{m: ..., deg: ...}}, got {e!r}")
        expected = (
            _number(e["m"], f"{where}.expected_error.m", positive=True),
            np.radians(_number(e["deg"], f"{where}.expected_error.deg", positive=True)),
        )
    T_cam_base = None
    if entry.get("T_cam_base") is not None:
        try:
            T_cam_base = se3.as_pose(np.array(entry["T_cam_base"], dtype=float), f"{where}.T_cam_base")
        except (ValueError, TypeError) as exc:
            raise InvalidInputError(f"{where}.T_cam_base: not a 4x4 pose ({exc})") from None
    return RobotEntry(name, adapter, parsed, arm, tool, T_world_base, q_home, expected, T_cam_base)


def _roles(entry: Mapping, where: str) -> Roles:
    _known(entry, _ROLE_KEYS, where)
    holders = entry.get("holders")
    if not isinstance(holders, dict) or not holders:
        raise InvalidInputError(f"{where}.holders: expected a mapping of robot to tool, got {holders!r}")
    fixture = entry.get("fixture")
    if fixture is not None:
        if not isinstance(fixture, list | tuple) or len(fixture) != 2 or not all(isinstance(v, str) for v in fixture):
            raise InvalidInputError(f"{where}.fixture: expected [robot, tool], got {fixture!r}")
        fixture = (fixture[0], fixture[1])
    kwargs = {k: entry[k] for k in ("task_frame", "object", "initial_holder") if entry.get(k) is not None}
    for k, v in kwargs.items():
        if not isinstance(v, str) or not v:
            raise InvalidInputError(f"{where}.{k}: expected a name, got {v!r}")
    try:
        return Roles(holders={str(r): str(t) for r, t in holders.items()}, fixture=fixture, **kwargs)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{where}: {str(exc).removeprefix('roles: ')}") from None


def _check_roles(roles: Roles, robots: Mapping[str, RobotEntry], tools: Mapping[str, Any], where: str) -> None:
    parts = [(r, t) for r, t in roles.holders.items()] + ([roles.fixture] if roles.fixture is not None else [])
    for robot, tool in parts:
        if robot not in robots:
            raise InvalidInputError(f"{where}: robot {robot!r} is not in robots ({', '.join(robots)})")
        if robots[robot].tool != tool:
            raise InvalidInputError(
                f"{where}: robot {robot} holds {tool!r} in the roles but {robots[robot].tool!r} in robots.{robot}.tool"
            )
    if roles.task_frame not in tools:
        raise InvalidInputError(
            f"{where}.task_frame: {roles.task_frame!r} is not in the tools file ({', '.join(tools)})"
        )
