"""Registration of a robot to the camera, its file, and the paper's measurement-noise experiment.

:func:`register_robot` is the whole ``visuoteach register`` step: it drives the robot through well-spread
poses that keep its tool in view (:func:`registration_poses`, around the tool's current pose), waits for
each to settle, averages a few vision poses of the tool, pairs them with the tool pose from the robot's
kinematics, and estimates ``T_cam_base`` with :func:`visuoteach.geometry.register_poses` in its robust
mode; poses the robot cannot reach, that vision does not see, or whose vision poses jitter, are skipped;
pairs the robust fit calls outliers are reported. :func:`save_registration` / :func:`load_registration`
keep ``T_cam_base`` per robot in a small YAML file. The noise experiments are in
:mod:`visuoteach.control.noise`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from visuoteach.control._so3 import rot_exp
from visuoteach.control.driver import Clock, JointLimitError, RobotDriver, UnreachableError
from visuoteach.errors import DataNotFoundError, DegenerateInputError, InvalidInputError, read_yaml
from visuoteach.geometry import PoseRegistration, register_poses, se3
from visuoteach.geometry.handeye import HandEyeRegistration, register_hand_eye
from visuoteach.vision.records import ToolPose

__all__ = [
    "REGISTRATION_KEYS",
    "PoseSource",
    "PoseSourceLike",
    "RegistrationCheck",
    "RegistrationFileError",
    "RegistrationVerdict",
    "RobotRegistration",
    "as_poll",
    "check_registration_file",
    "collect_pose_pairs",
    "load_registration",
    "register_robot",
    "registration_poses",
    "save_registration",
]

FILE_VERSION = 1


class RegistrationFileError(InvalidInputError):
    """A registration (cell) file is malformed; the message names the file and the field."""


@runtime_checkable
class PoseSource(Protocol):
    """Vision's output as the control loop reads it: the tool poses delivered since the previous call."""

    def poll(self) -> Sequence[ToolPose]:
        """Poses delivered since the last call, every tool, in delivery order (may be empty)."""
        ...


PoseSourceLike = PoseSource | Callable[[], Sequence[ToolPose]]


def as_poll(source: PoseSourceLike) -> Callable[[], Sequence[ToolPose]]:
    """The polling function of a :class:`PoseSource` or of a plain callable returning ToolPose lists."""
    if isinstance(source, PoseSource):
        return source.poll
    if callable(source):
        return source
    raise InvalidInputError(f"pose source must have poll() or be callable, got {type(source).__name__}")


# -- poses to register at -------------------------------------------------------------------------------
def registration_poses(
    T_base_tool_centre: ArrayLike,
    n: int = 12,
    *,
    radius_m: float = 0.06,
    tilt_rad: float = 0.35,
    seed: int | np.random.Generator = 0,
) -> NDArray[np.float64]:
    """Well-spread tool poses around a centre pose, for registration.

    Positions lie on two shells (radius and half radius) along Fibonacci-sphere directions, which spreads
    them evenly in every direction; each orientation is the centre's tilted by up to ``tilt_rad`` about a
    random axis perpendicular to the tool's z axis and turned about it by up to ``tilt_rad``, so a tool
    seen from the camera along z at the centre stays in view.

    Parameters
    ----------
    T_base_tool_centre : ndarray, shape (4, 4)
    n : int
        Number of poses (>= 4).
    radius_m, tilt_rad : float
        Spread of the positions (m) and orientations (rad).
    seed : int or Generator

    Returns
    -------
    ndarray, shape (n, 4, 4)
    """
    C = se3.as_pose(T_base_tool_centre, "T_base_tool_centre")
    if n < 4:
        raise InvalidInputError(f"registration_poses: need n >= 4 poses, got {n}")
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    d = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    r = np.where(np.arange(n) % 2 == 0, radius_m, 0.5 * radius_m)
    out = np.empty((n, 4, 4))
    for k in range(n):
        a = rng.uniform(0, 2 * np.pi)
        tilt = rng.uniform(0.3, 1.0) * tilt_rad * np.array([np.cos(a), np.sin(a), 0.0])
        spin = np.array([0.0, 0.0, rng.uniform(-1, 1) * tilt_rad])
        T = C.copy()
        T[:3, :3] = C[:3, :3] @ rot_exp(tilt) @ rot_exp(spin)
        T[:3, 3] = C[:3, 3] + r[k] * d[k]
        out[k] = T
    return out


# -- collecting pairs -----------------------------------------------------------------------------------
def _wait_for_poses(
    poll: Callable[[], Sequence[ToolPose]], clock: Clock, tool: str, t_from: float, n: int, max_wait_s: float
) -> list[ToolPose]:
    got: list[ToolPose] = []
    t_end = t_from + max_wait_s
    dt = 1e-3
    while True:
        got.extend(p for p in poll() if p.tool == tool and p.ok and p.t >= t_from)
        if len(got) >= n or clock.now() >= t_end:
            return got[:n]
        clock.sleep_until(clock.now() + dt)


def collect_pose_pairs(
    driver: RobotDriver,
    clock: Clock,
    source: PoseSourceLike,
    tool: str,
    T_base_tool_targets: ArrayLike,
    *,
    settle_s: float = 0.3,
    n_frames: int = 5,
    max_wait_s: float = 1.0,
    max_jitter_m: float = 2e-3,
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str | None]]:
    """Drive the robot to each target and pair its kinematic tool pose with the averaged vision pose.

    Parameters
    ----------
    driver, clock : RobotDriver, Clock
    source : PoseSource or callable
        Vision's tool poses.
    tool : str
        Name of the robot's tool in the vision records.
    T_base_tool_targets : ndarray, shape (n, 4, 4)
        Tool poses to visit (robot base frame, the robot's model).
    settle_s : float
        Wait after each move before reading vision (s).
    n_frames : int
        Vision poses averaged per target (robust L1 mean).
    max_wait_s : float
        Give up on a target when vision has not delivered ``n_frames`` poses in this time (s).
    max_jitter_m : float
        Skip a target whose vision poses spread more than this from their mean (m).

    Returns
    -------
    T_base_tool, T_cam_tool : ndarray, shape (m, 4, 4)
        The pairs collected.
    skipped : list of str or None, length n
        Per target, None if paired, else why not: ``"unreachable"``, ``"joint_limit"``, ``"not_seen"``,
        ``"jitter"``.
    """
    targets = se3.as_pose(T_base_tool_targets, "T_base_tool_targets")
    poll = as_poll(source)
    T_ee_tool = np.asarray(driver.T_ee_tool, dtype=float)
    T_tool_ee = se3.inv(T_ee_tool)
    pairs_b, pairs_c, skipped = [], [], []
    for T in targets:
        try:
            driver.command_flange(T @ T_tool_ee)
        except UnreachableError:
            skipped.append("unreachable")
            continue
        except JointLimitError:
            skipped.append("joint_limit")
            continue
        clock.sleep_until(clock.now() + settle_s)
        poll()  # drop what was captured while moving
        t0 = clock.now()
        poses = _wait_for_poses(poll, clock, tool, t0, n_frames, max_wait_s)
        if len(poses) < n_frames:
            skipped.append("not_seen")
            continue
        Ts = np.stack([p.T_cam_tool for p in poses])
        T_mean = se3.mean(Ts, robust=True)
        if se3.translation_distance(Ts, T_mean).max() > max_jitter_m:
            skipped.append("jitter")
            continue
        pairs_b.append(driver.state().T_base_ee @ T_ee_tool)
        pairs_c.append(T_mean)
        skipped.append(None)
    empty = np.empty((0, 4, 4))
    return (np.stack(pairs_b) if pairs_b else empty, np.stack(pairs_c) if pairs_c else empty, skipped)


@dataclass(frozen=True)
class RegistrationCheck:
    """What a registration's residuals are held against: the arm's expected kinematic error.

    A registration leaves residuals of the size of the arm's own model's error in the region it visited;
    far beyond that, something else is wrong (vision poses of the wrong face, a tool that slipped, an arm
    whose model is not the arm). The expected error comes from the cell (a cell file's arm entry; the
    simulated cell's as-built draw).

    Attributes
    ----------
    expected_m, expected_rad : float
        The arm's expected RMS tool error after registration: position (m) and orientation (rad).
    factor : float
        Residual RMS above ``factor`` times the expected is flagged.
    min_pairs : int
        Fewer inlier pairs than this is flagged.
    """

    expected_m: float = 0.00523
    expected_rad: float = float(np.radians(1.0))
    factor: float = 3.0
    min_pairs: int = 5

    def __post_init__(self) -> None:
        if not (self.expected_m > 0 and self.expected_rad > 0 and self.factor >= 1 and self.min_pairs >= 4):
            raise InvalidInputError(f"registration check: need positive expected errors, factor >= 1, got {self}")

    def judge(self, fit) -> RegistrationVerdict:
        """The verdict on a fit (:class:`~visuoteach.geometry.PoseRegistration` or a hand-eye fit)."""
        n = int(np.count_nonzero(fit.inliers))
        limit_m, limit_rad = self.factor * self.expected_m, self.factor * self.expected_rad
        reasons = []
        if n < self.min_pairs:
            reasons.append(f"only {n} inlier pairs (need {self.min_pairs})")
        if fit.rms_translation_m > limit_m:
            reasons.append(
                f"translation residual {fit.rms_translation_m * 1e3:.1f} mm RMS, over {self.factor:g}x the arm's "
                f"expected {self.expected_m * 1e3:.1f} mm"
            )
        if fit.rms_rotation_rad > limit_rad:
            reasons.append(
                f"rotation residual {np.degrees(fit.rms_rotation_rad):.2f} deg RMS, over {self.factor:g}x the arm's "
                f"expected {np.degrees(self.expected_rad):.2f} deg"
            )
        return RegistrationVerdict(
            not reasons, "; ".join(reasons) or None, fit.rms_translation_m / self.expected_m,
            fit.rms_rotation_rad / self.expected_rad,
        )  # fmt: skip


@dataclass(frozen=True)
class RegistrationVerdict:
    """A registration against its :class:`RegistrationCheck`.

    Attributes
    ----------
    ok : bool
    reason : str or None
        Why not, naming the figures.
    ratio_m, ratio_rad : float
        Residual RMS over the expected error (translation, rotation).
    attempts : int
        Registrations run (a flagged one is tried again with more poses).
    """

    ok: bool
    reason: str | None
    ratio_m: float
    ratio_rad: float
    attempts: int = 1


@dataclass(frozen=True)
class RobotRegistration:
    """Result of :func:`register_robot`.

    Attributes
    ----------
    robot, tool : str
    T_cam_base : ndarray, shape (4, 4)
    fit : PoseRegistration or HandEyeRegistration
        Residuals per pair and which pairs the robust fit kept.
    T_base_tool, T_cam_tool : ndarray, shape (m, 4, 4)
        The pairs collected (the tool through the tool file's mount, and as vision saw it).
    skipped : tuple of (str or None)
        Per target pose, why it gave no pair (None if it did); see :func:`collect_pose_pairs`.
    T_ee_tool : ndarray, shape (4, 4), or None
        The tool's mount on the flange as the registration measured it (``mount="fit"``), None where the
        tool file's was taken.
    verdict : RegistrationVerdict or None
        The residuals against the arm's expected error, when a :class:`RegistrationCheck` was given.
    """

    robot: str
    tool: str
    T_cam_base: NDArray[np.float64]
    fit: PoseRegistration | HandEyeRegistration
    T_base_tool: NDArray[np.float64]
    T_cam_tool: NDArray[np.float64]
    skipped: tuple[str | None, ...]
    T_ee_tool: NDArray[np.float64] | None = None
    verdict: RegistrationVerdict | None = None

    @property
    def n_rejected(self) -> int:
        """Pairs the robust fit rejected as outliers."""
        return int(np.count_nonzero(~self.fit.inliers))


def register_robot(
    driver: RobotDriver,
    clock: Clock,
    source: PoseSourceLike,
    tool: str,
    T_base_tool_targets: ArrayLike | None = None,
    *,
    n_poses: int = 12,
    radius_m: float = 0.06,
    tilt_rad: float = 0.35,
    orientation_lever_m: float = 0.05,
    seed: int | np.random.Generator = 0,
    return_to_start: bool = True,
    mount: str = "file",
    check: RegistrationCheck | None = None,
    **collect_kwargs: float,
) -> RobotRegistration:
    """Register a robot to the camera (``visuoteach register --robot NAME``): one call.

    Parameters
    ----------
    driver, clock, source, tool
        As in :func:`collect_pose_pairs`.
    T_base_tool_targets : ndarray, shape (n, 4, 4), optional
        Poses to visit; by default ``n_poses`` :func:`registration_poses` around the current tool pose.
    n_poses, radius_m, tilt_rad, seed
        For the default poses.
    orientation_lever_m : float
        Passed to :func:`~visuoteach.geometry.register_poses`.
    return_to_start : bool
        Move back to the starting joint positions at the end (a joint move: the flange pose alone could be
        reached with the wrist flipped after the visited tilts, leaving joint 5 near its limit).
    mount : {"file", "fit"}
        ``"file"``: ``T_cam_base`` alone, through the tool file's mount (the paper's registration);
        ``"fit"``: the mount too (:func:`~visuoteach.geometry.handeye.register_hand_eye`).
    check : RegistrationCheck, optional
        Hold the residuals against the arm's expected error. A flagged registration (default poses only)
        is run again once with twice the poses and another seed; the better of the two is returned with
        its verdict (which says what was wrong when it is still flagged: the caller decides).
    **collect_kwargs
        ``settle_s``, ``n_frames``, ``max_wait_s``, ``max_jitter_m`` of :func:`collect_pose_pairs`.

    Returns
    -------
    RobotRegistration

    Raises
    ------
    DegenerateInputError
        Fewer than 4 pairs could be collected, or the robust fit keeps fewer than 3.
    """
    if mount not in ("file", "fit"):
        raise InvalidInputError(f"register robot {driver.name}: mount must be 'file' or 'fit', got {mount!r}")
    start = driver.state().T_base_ee
    q_start = np.asarray(driver.state().q, dtype=float).copy()
    targets = T_base_tool_targets
    if targets is None:
        targets = registration_poses(start @ driver.T_ee_tool, n_poses, radius_m=radius_m, tilt_rad=tilt_rad, seed=seed)
    reg = _register_once(driver, clock, source, tool, targets, orientation_lever_m, seed, mount, collect_kwargs)
    if return_to_start:
        driver.command_joints(q_start)
    if check is None:
        return reg
    verdict = check.judge(reg.fit)
    if not verdict.ok and T_base_tool_targets is None:
        # Once more, from the start, with twice the poses and other ones: a registration that is off because
        # of a few bad views recovers; one whose arm is not its model stays flagged.
        if return_to_start:
            _settle_at(driver, clock, q_start)
        more = registration_poses(
            start @ driver.T_ee_tool, 2 * n_poses, radius_m=radius_m, tilt_rad=tilt_rad, seed=_reseeded(seed)
        )
        again = _register_once(driver, clock, source, tool, more, orientation_lever_m, seed, mount, collect_kwargs)
        if return_to_start:
            driver.command_joints(q_start)
        v2 = check.judge(again.fit)
        if v2.ok or max(v2.ratio_m, v2.ratio_rad) < max(verdict.ratio_m, verdict.ratio_rad):
            reg, verdict = again, v2
        verdict = RegistrationVerdict(verdict.ok, verdict.reason, verdict.ratio_m, verdict.ratio_rad, attempts=2)
    return RobotRegistration(
        reg.robot, reg.tool, reg.T_cam_base, reg.fit, reg.T_base_tool, reg.T_cam_tool, reg.skipped, reg.T_ee_tool,
        verdict,
    )  # fmt: skip


def _reseeded(seed: int | np.random.Generator) -> int | np.random.Generator:
    return seed + 1000 if isinstance(seed, int | np.integer) else seed


def _settle_at(driver: RobotDriver, clock: Clock, q: NDArray[np.float64], timeout_s: float = 10.0) -> None:
    """Joint move to ``q`` and wait until the arm has stopped there."""
    driver.command_joints(q)
    t_end = clock.now() + timeout_s
    while clock.now() < t_end and np.max(np.abs(driver.state().q - q)) > 1e-5:
        clock.sleep_until(clock.now() + 0.01)


def _register_once(driver, clock, source, tool, targets, lever_m, seed, mount, collect_kwargs) -> RobotRegistration:
    T_bt, T_ct, skipped = collect_pose_pairs(driver, clock, source, tool, targets, **collect_kwargs)
    if len(T_bt) < 4:
        reasons = {r: skipped.count(r) for r in set(skipped) if r is not None}
        raise DegenerateInputError(
            f"register robot {driver.name}: only {len(T_bt)} usable pose pairs of {len(skipped)} (skipped: {reasons})"
        )
    if mount == "fit":
        T_ee_tool = np.asarray(driver.T_ee_tool, dtype=float)
        fit = register_hand_eye(T_bt @ se3.inv(T_ee_tool), T_ct, T_ee_tool, orientation_lever_m=lever_m, seed=seed)
        return RobotRegistration(driver.name, tool, fit.T_cam_base, fit, T_bt, T_ct, tuple(skipped), fit.T_ee_tool)
    fit = register_poses(T_bt, T_ct, orientation_lever_m=lever_m, robust=True, seed=seed)
    return RobotRegistration(driver.name, tool, fit.T_cam_base, fit, T_bt, T_ct, tuple(skipped))


# -- the registration file ------------------------------------------------------------------------------
def _read_doc(path: Path) -> dict:
    """The YAML mapping in ``path``; a file that is not one is a :class:`RegistrationFileError`."""
    doc = read_yaml(path, RegistrationFileError)
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise RegistrationFileError(f"{path}: expected a mapping at the top level")
    return doc


def check_registration_file(path: str | Path) -> None:
    """Check that :func:`save_registration` can write ``path`` (before a run whose result goes there).

    A missing file is fine when its folder exists; an existing one must be a registration file that
    :func:`save_registration` can add a robot to (a YAML mapping whose ``robots``, if any, is a mapping).

    Raises
    ------
    RegistrationFileError
        The existing file cannot take a robot; the message names the file and the field.
    InvalidInputError
        ``path`` is a folder, or its folder does not exist.
    """
    path = Path(path)
    if path.is_dir():
        raise InvalidInputError(f"registration file {path}: is a folder")
    if not path.absolute().parent.is_dir():
        raise InvalidInputError(f"registration file {path}: folder {path.absolute().parent} does not exist")
    if path.exists():
        robots = _read_doc(path).get("robots")
        if robots is not None and not isinstance(robots, dict):
            raise RegistrationFileError(f"{path}: field 'robots' is not a mapping")


#: The keys :func:`save_registration` writes in a robot's entry but ``tool`` (a cell file's too): the rest of
#: the entry is a cell file's.
REGISTRATION_KEYS = frozenset({
    "T_cam_base", "n_pairs", "n_inliers", "rms_translation_m", "max_translation_m", "rms_rotation_rad",
    "max_rotation_rad", "T_ee_tool", "check",
})  # fmt: skip


def save_registration(path: str | Path, registrations: Mapping[str, RobotRegistration | ArrayLike]) -> None:
    """Write ``T_cam_base`` per robot to a YAML file, keeping the other robots and keys already in it.

    The file::

        version: 1
        units: SI (m, rad)
        robots:
          A:
            T_cam_base: [[r00, r01, r02, x], [.., .., .., y], [.., .., .., z], [0, 0, 0, 1]]
            tool: tool_A               # when registered by register_robot
            n_pairs: 12                # pairs collected
            n_inliers: 12              # pairs the robust fit kept
            rms_translation_m: 0.0002  # over the inliers
            max_translation_m: 0.0004
            rms_rotation_rad: 0.001
            max_rotation_rad: 0.002
            T_ee_tool: [[...]]         # the tool's mount as the registration measured it (mount="fit")
            check: {ok: true, reason: null, attempts: 1}  # against the arm's expected error
    """
    path = Path(path)
    check_registration_file(path)
    doc = _read_doc(path) if path.exists() else {}
    doc["version"] = FILE_VERSION
    doc["units"] = "SI (m, rad)"
    robots = doc.get("robots") or {}
    for name, reg in registrations.items():
        if isinstance(reg, RobotRegistration):
            f = reg.fit
            entry = {
                "T_cam_base": se3.as_pose(reg.T_cam_base).tolist(),
                "tool": reg.tool,
                "n_pairs": len(reg.T_base_tool),
                "n_inliers": int(np.count_nonzero(f.inliers)),
                "rms_translation_m": f.rms_translation_m,
                "max_translation_m": f.max_translation_m,
                "rms_rotation_rad": f.rms_rotation_rad,
                "max_rotation_rad": f.max_rotation_rad,
            }
            if reg.T_ee_tool is not None:
                entry["T_ee_tool"] = se3.as_pose(reg.T_ee_tool).tolist()
            if reg.verdict is not None:
                entry["check"] = {"ok": reg.verdict.ok, "reason": reg.verdict.reason, "attempts": reg.verdict.attempts}
        else:
            entry = {"T_cam_base": se3.as_pose(reg, f"T_cam_base of {name}").tolist()}
        # A cell file's own keys of the robot (adapter, arm, tool, base...) stay; a registration's replace
        # the last one's whole (a stale T_ee_tool or check must not outlive it).
        old = robots.get(str(name))
        kept = {k: v for k, v in old.items() if k not in REGISTRATION_KEYS} if isinstance(old, dict) else {}
        robots[str(name)] = {**kept, **entry}
    doc["robots"] = robots
    # Beside the target, then renamed over it: a failed write never destroys the robots already in it.
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    os.replace(tmp, path)


def load_registration(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """``T_cam_base`` per robot from a file written by :func:`save_registration`.

    Raises
    ------
    DataNotFoundError
        The file does not exist.
    RegistrationFileError
        It is not such a file; the message names the file and the field.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"registration file {path} does not exist")
    doc = _read_doc(path)
    if not isinstance(doc.get("robots"), dict):
        raise RegistrationFileError(f"{path}: field 'robots' is missing or not a mapping")
    if isinstance(doc.get("version"), bool) or doc.get("version") != FILE_VERSION:
        raise RegistrationFileError(f"{path}: field 'version' is {doc.get('version')!r}, expected {FILE_VERSION}")
    out = {}
    for name, entry in doc["robots"].items():
        field = f"robots.{name}.T_cam_base"
        if not isinstance(entry, dict) or "T_cam_base" not in entry:
            raise RegistrationFileError(f"{path}: field '{field}' is missing")
        try:
            out[str(name)] = se3.as_pose(np.array(entry["T_cam_base"], dtype=float), field)
        except (InvalidInputError, ValueError, TypeError, RecursionError) as e:
            raise RegistrationFileError(f"{path}: field '{field}': {e}") from None
        if out[str(name)].shape != (4, 4):
            raise RegistrationFileError(f"{path}: field '{field}' must be one 4x4 pose")
    return out
