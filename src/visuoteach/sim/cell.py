"""The simulated cell: a MuJoCo model generated in code from a :class:`~visuoteach.sim.layout.CellSpec`,
and its runtime (time, arm joint servos, jaws, the needle, hand-held tool poses, ground truth).

Physics model
-------------
Everything moves kinematically; nothing is integrated from forces. The arms are position-servoed: every
1 ms tick each joint moves towards its set-point at no more than its data-sheet speed (KUKA's FRI joint
position mode tracks set-points stiffly; the error that matters here is the kinematic model's, not the
servo's). Hand-held tools, the mandrel stand, the needle and the stereo rig are MuJoCo mocap bodies. Geoms
have no contacts: the sewing check is geometric (:mod:`visuoteach.sim.sewing_check`). The model is thus
only ever evaluated by ``mj_kinematics``, lazily, when someone renders or reads a pose.

The needle is attached kinematically to the driver that grips it: its pose is the driver's pose times a
fixed grasp transform, set at grasp. Chosen over a MuJoCo weld equality because a weld is a soft
constraint on a free body (it sags and lags by the solver's compliance, needs dynamics at a tiny mass and
the small time step), while a grasp in the task is rigid; the kinematic attachment is exact, costs
nothing, and switches at grasp and release the same way (``attach_needle`` / ``release_needle``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.sim.kinematics import DHTable, as_built, dh_table, solve_ik
from visuoteach.sim.layout import CellSpec
from visuoteach.sim.markers import TexturedMesh, board_mesh, mandrel_mesh, needle_mesh, prism_mesh
from visuoteach.vision.sewing import MandrelDesign, NeedleSpec, load_sewing_objects
from visuoteach.vision.tools import ToolBody, default_tools_path, load_tools

__all__ = ["DT_S", "ArmState", "Cell", "build_cell"]

DT_S = 0.001  # the control and physics tick: 1 kHz
# As-built errors: joint offsets and twists (rad) per metre of link length or offset error. Encoder zero
# offsets of a few mrad are what an uncalibrated arm mostly gets wrong; lengths are machined to ~1 mm.
ANGLE_PER_LENGTH = 1.0
JAW_OPEN_RAD = 0.35
JAW_SPEED_RAD_S = 3.5  # a motorised driver opens or closes in 0.1 s
GRASP_REACH_M = 0.0015  # closing jaws catch a free needle whose wire passes this close to the jaw tips
GROUP_SCENE, GROUP_STATIC, GROUP_BOARD = 0, 1, 3  # moving things, the table and floor, the board
_HIDDEN = np.array([0.0, 0.0, -10.0])  # where the calibration board waits, under the floor


def _quat_wxyz(R: NDArray[np.float64]) -> NDArray[np.float64]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _set_pose(el, T: NDArray[np.float64]) -> None:
    el.pos = T[:3, 3].tolist()
    el.quat = _quat_wxyz(T[:3, :3]).tolist()


class Listener(Protocol):
    """Something that acts at given simulated times (a camera's exposures)."""

    def next_due(self) -> float:
        """The next time (s) it wants :meth:`fire` called; ``inf`` for none."""
        ...

    def fire(self, t: float) -> None:
        """Called at the first tick at or after :meth:`next_due`."""
        ...


@dataclass
class ArmState:
    """One arm's kinematics (its own model and the simulated truth) and servo state."""

    name: str
    kind: str
    tool: str | None
    nominal: DHTable
    truth: DHTable
    T_world_base: NDArray[np.float64]
    T_world_base_nominal: NDArray[np.float64]
    T_ee_tool: NDArray[np.float64]
    q_home: NDArray[np.float64]
    q_ref: NDArray[np.float64]
    qpos_adr: NDArray[np.int64] = field(default_factory=lambda: np.zeros(7, np.int64))


@dataclass
class _Track:
    """A timestamped pose series played onto a mocap body (slerp + lerp between samples)."""

    times: NDArray[np.float64]
    slerp: Slerp
    positions: NDArray[np.float64]

    def at(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        tc = float(np.clip(t, self.times[0], self.times[-1]))
        p = np.array([np.interp(tc, self.times, self.positions[:, i]) for i in range(3)])
        return p, self.slerp([tc]).as_matrix()[0]


class Cell:
    """A running simulated cell. Build one with :func:`build_cell`.

    Attributes
    ----------
    spec : CellSpec
    model, data : mujoco.MjModel, mujoco.MjData
    tools : dict of str to ToolBody
        The tools of the tool file present in the cell.
    needle : NeedleSpec
    design : MandrelDesign
    arms : dict of str to ArmState
    """

    def __init__(
        self,
        spec: CellSpec,
        model: mujoco.MjModel,
        arms: dict[str, ArmState],
        tools: dict[str, ToolBody],
        needle: NeedleSpec,
        design: MandrelDesign,
    ):
        self.spec, self.model, self.arms, self.tools, self.needle, self.design = (
            spec,
            model,
            arms,
            tools,
            needle,
            design,
        )
        self.data = mujoco.MjData(model)
        self._tick = 0
        self._listeners: list[Listener] = []
        self._hooks: list[Callable[[float], None]] = []
        self._tracks: dict[str, _Track] = {}
        self._jaw_events: list[tuple[float, str, bool]] = []
        names = list(arms)
        self._arm_slices = {n: slice(7 * i, 7 * i + 7) for i, n in enumerate(names)}
        self._q = np.concatenate([arms[n].q_home for n in names]) if names else np.zeros(0)
        self._q_cmd = self._q.copy()
        self._vmax = np.concatenate([arms[n].truth.vmax for n in names]) if names else np.zeros(0)
        self._q_lo = np.concatenate([arms[n].truth.limits[:, 0] for n in names]) if names else np.zeros(0)
        self._q_hi = np.concatenate([arms[n].truth.limits[:, 1] for n in names]) if names else np.zeros(0)
        self._qpos_adr = np.concatenate([arms[n].qpos_adr for n in names]) if names else np.zeros(0, np.int64)
        self._dq_max = self._vmax * DT_S
        self._arms_moving = False
        self._jaws_moving = False
        self._jaw_names = [t for t in tools if t.startswith("driver")]
        self._jaw = np.zeros(len(self._jaw_names))  # 0 closed .. 1 open
        self._jaw_cmd = np.zeros(len(self._jaw_names))
        self._jaw_adr = np.array(
            [[model.jnt_qposadr[model.joint(f"{t}/jaw{k}").id] for k in (0, 1)] for t in self._jaw_names], np.int64
        ).reshape(-1, 2)
        self._needle_holder: str | None = None
        self._T_tool_needle = needle.T_tool_needle()
        self._T_world_needle = np.eye(4)
        self._dirty = True
        if "driver_a" in tools:
            self.attach_needle("driver_a", self._T_tool_needle)
        self._sync()

    # -- time -------------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time (s)."""
        return self._tick * DT_S

    def add_listener(self, listener: Listener) -> None:
        """Have ``listener.fire(t)`` called at the ticks it asks for (cameras)."""
        self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        self._listeners.remove(listener)

    def add_hook(self, fn: Callable[[float], None]) -> None:
        """Call ``fn(t)`` after every tick (e.g. a scripted person moving a tool)."""
        self._hooks.append(fn)

    def step(self) -> None:
        """Advance one 1 ms tick: joint and jaw servos, played tracks and events, listeners."""
        self._tick += 1
        t = self.t
        if self._arms_moving:
            # Targets are kept inside the limits (set_arm_target), so this never leaves them.
            dq = self._q_cmd - self._q
            if dq.any():
                np.minimum(dq, self._dq_max, out=dq)
                np.maximum(dq, -self._dq_max, out=dq)
                self._q += dq
                self._dirty = True
            else:
                self._arms_moving = False
        while self._jaw_events and self._jaw_events[0][0] <= t:
            _, tool, closed = self._jaw_events.pop(0)
            self.set_jaw(tool, closed)
        if self._jaws_moving:
            dj = self._jaw_cmd - self._jaw
            if dj.any():
                step = JAW_SPEED_RAD_S / JAW_OPEN_RAD * DT_S
                self._jaw += np.clip(dj, -step, step)
                self._dirty = True
            else:
                self._jaws_moving = False
        if self._tracks:
            self._dirty = True
        for fn in self._hooks:
            fn(t)
        for ls in self._listeners:
            if ls.next_due() <= t + 1e-9:
                ls.fire(t)

    def advance_to(self, t: float) -> None:
        """Step until the simulated time reaches ``t`` (s) (to the tick at or after it)."""
        n = int(np.ceil(round(t / DT_S, 6)))
        while self._tick < n:
            self.step()

    # -- arms -------------------------------------------------------------------------------------------
    def arm_q(self, name: str) -> NDArray[np.float64]:
        """True joint positions of an arm (rad), shape (7,) (what its encoders read)."""
        return self._q[self._arm_slices[name]].copy()

    def arm_target(self, name: str) -> NDArray[np.float64]:
        """The arm's current joint set-point (rad), shape (7,)."""
        return self._q_cmd[self._arm_slices[name]].copy()

    def set_arm_target(self, name: str, q: NDArray[np.float64]) -> None:
        """Set an arm's joint set-point; the servo moves there at the joints' speed limits (a set-point
        beyond the arm's hard limits is held at them)."""
        s = self._arm_slices[name]
        np.clip(q, self._q_lo[s], self._q_hi[s], out=self._q_cmd[s])
        self._arms_moving = True

    def set_arm_q(self, name: str, q: NDArray[np.float64]) -> None:
        """Put an arm at ``q`` at once (set-up, not control), set-point included."""
        s = self._arm_slices[name]
        self._q[s] = np.clip(q, self._q_lo[s], self._q_hi[s])
        self._q_cmd[s] = self._q[s]
        self._dirty = True

    # -- tools, needle ------------------------------------------------------------------------------------
    def set_jaw(self, tool: str, closed: bool) -> None:
        """Command a needle driver's jaws (they take 0.1 s to move), passing the needle on as the tools
        do: when its holder opens, the needle goes to the one other closed driver (where it is now), or
        is released if there is none (as :func:`visuoteach.demo.events.holder_timeline` replays it); a
        driver closing on a released needle within ``GRASP_REACH_M`` of its jaw tips grasps it."""
        i = self._jaw_names.index(tool)
        was_closed = self._jaw_cmd[i] == 0.0
        self._jaw_cmd[i] = 0.0 if closed else 1.0
        self._jaws_moving = True
        if not closed and was_closed and self._needle_holder == tool:
            others = [t for t in self._jaw_names if t != tool and self.jaw_closed(t)]
            if len(others) == 1:
                self.attach_needle(others[0])
            else:
                self.release_needle()
        elif closed and not was_closed and self._needle_holder is None and "needle" not in self._tracks:
            tip = self.pose(tool)[:3, 3]
            arc = se3.transform_points(self._T_world_needle, self.needle.points(64))
            if np.min(np.linalg.norm(arc - tip, axis=1)) <= GRASP_REACH_M:
                self.attach_needle(tool)

    def jaw_closed(self, tool: str) -> bool:
        """Whether the jaw is commanded closed."""
        return bool(self._jaw_cmd[self._jaw_names.index(tool)] == 0.0)

    def jaw_opening(self, tool: str) -> float:
        """Current opening of a jaw, 0 closed to 1 open."""
        return float(self._jaw[self._jaw_names.index(tool)])

    def set_pose(self, body: str, T_world_body: NDArray[np.float64]) -> None:
        """Place a free (mocap) body: a hand-held tool, the mandrel on its stand, the needle, the rig."""
        mid = self.model.body_mocapid[self.model.body(body).id]
        if mid < 0:
            raise InvalidInputError(f"cell: body {body!r} is not a free body (it is on an arm)")
        self.data.mocap_pos[mid] = T_world_body[:3, 3]
        self.data.mocap_quat[mid] = _quat_wxyz(T_world_body[:3, :3])
        self._dirty = True

    def play(self, body: str, times: NDArray[np.float64], T_world_body: NDArray[np.float64]) -> None:
        """Move a free body along a timestamped pose series, shapes (n,), (n, 4, 4), as time advances
        (held at the ends). Playing the needle overrides its attachment."""
        times = np.asarray(times, dtype=float)
        T_world_body = np.asarray(T_world_body, dtype=float)
        if times.ndim != 1 or len(times) < 2 or T_world_body.shape != (len(times), 4, 4):
            raise InvalidInputError(f"cell.play({body!r}): need n >= 2 times and (n, 4, 4) poses")
        if np.any(np.diff(times) <= 0):
            raise InvalidInputError(f"cell.play({body!r}): times must increase strictly")
        if self.model.body_mocapid[self.model.body(body).id] < 0:
            raise InvalidInputError(f"cell.play: body {body!r} is not a free body")
        self._tracks[body] = _Track(
            times, Slerp(times, Rotation.from_matrix(T_world_body[:, :3, :3])), T_world_body[:, :3, 3]
        )
        self._dirty = True

    def stop(self, body: str) -> None:
        """Stop playing a track onto ``body`` (it stays where it is)."""
        self._sync()
        self._tracks.pop(body, None)

    def schedule_jaws(self, events) -> None:
        """Apply tool events (:class:`~visuoteach.demo.events.ToolEvent`) to the jaws at their times."""
        self._jaw_events = sorted(self._jaw_events + [(e.t, e.tool, e.state == "closed") for e in events])

    @property
    def needle_holder(self) -> str | None:
        """The driver holding the needle, or None when released."""
        return self._needle_holder

    def attach_needle(self, tool: str, T_tool_needle: NDArray[np.float64] | None = None) -> None:
        """The needle is now held by ``tool``: at ``T_tool_needle``, or where it is now when None
        (a hand-over keeps the needle where it is)."""
        if tool not in self._jaw_names:
            raise InvalidInputError(f"cell: {tool!r} is not a needle driver ({self._jaw_names})")
        self._sync()
        if T_tool_needle is None:
            T_tool_needle = se3.inv(self.pose(tool)) @ self._T_world_needle
        self._needle_holder, self._T_tool_needle = tool, np.asarray(T_tool_needle, dtype=float)
        self._dirty = True
        self._sync()

    def release_needle(self) -> None:
        """Let go of the needle: it stays where it is (stuck in the fabric)."""
        self._sync()
        self._needle_holder = None

    # -- ground truth -------------------------------------------------------------------------------------
    def _sync(self) -> None:
        if not self._dirty:
            return
        d, m = self.data, self.model
        if self._q.size:
            d.qpos[self._qpos_adr] = self._q
        if self._jaw.size:
            d.qpos[self._jaw_adr[:, 0]] = JAW_OPEN_RAD * self._jaw
            d.qpos[self._jaw_adr[:, 1]] = -JAW_OPEN_RAD * self._jaw
        t = self.t
        for body, tr in self._tracks.items():
            p, R = tr.at(t)
            mid = m.body_mocapid[m.body(body).id]
            d.mocap_pos[mid] = p
            d.mocap_quat[mid] = _quat_wxyz(R)
        d.time = t
        mujoco.mj_kinematics(m, d)
        if "needle" not in self._tracks:
            if self._needle_holder is not None:
                self._T_world_needle = self._body_pose(self._needle_holder) @ self._T_tool_needle
            mid = m.body_mocapid[m.body("needle").id]
            d.mocap_pos[mid] = self._T_world_needle[:3, 3]
            d.mocap_quat[mid] = _quat_wxyz(self._T_world_needle[:3, :3])
            mujoco.mj_kinematics(m, d)
        else:
            self._T_world_needle = self._body_pose("needle")
        mujoco.mj_camlight(m, d)
        self._dirty = False

    def _body_pose(self, name: str) -> NDArray[np.float64]:
        i = self.model.body(name).id
        return se3.make(self.data.xmat[i].reshape(3, 3), self.data.xpos[i])

    def pose(self, body: str) -> NDArray[np.float64]:
        """True world pose of a body now, shape (4, 4). Tools' bodies are their tool frames
        (``driver_a``, ``mandrel``); also ``needle``, ``A/flange``, ``A/base``, ``stereo_rig`` (= T_world_cam)."""
        self._sync()
        try:
            return self._body_pose(body)
        except KeyError:
            raise InvalidInputError(f"cell: no body {body!r}") from None

    def poses(self) -> dict[str, NDArray[np.float64]]:
        """True world pose of every named body now."""
        self._sync()
        out = {}
        for i in range(1, self.model.nbody):
            name = self.model.body(i).name
            if name:
                out[name] = se3.make(self.data.xmat[i].reshape(3, 3), self.data.xpos[i])
        return out

    def T_world_cam(self) -> NDArray[np.float64]:
        """True pose of the left camera's optical frame in the world."""
        return self.pose("stereo_rig")

    def snapshot_state(self) -> NDArray[np.float64]:
        """Everything a render depends on, as one vector (to render this instant later)."""
        self._sync()
        return np.concatenate([self.data.qpos, self.data.mocap_pos.ravel(), self.data.mocap_quat.ravel()])

    def restore_into(self, state: NDArray[np.float64], data: mujoco.MjData) -> None:
        """Write a :meth:`snapshot_state` into another MjData of this model and evaluate it."""
        nq, nm = self.model.nq, self.model.nmocap
        data.qpos[:] = state[:nq]
        data.mocap_pos[:] = state[nq : nq + 3 * nm].reshape(nm, 3)
        data.mocap_quat[:] = state[nq + 3 * nm :].reshape(nm, 4)
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_camlight(self.model, data)

    def describe(self) -> dict:
        """What is in the cell: bodies, cameras, arms, tools and their marker ids."""
        m = self.model
        return {
            "bodies": [m.body(i).name for i in range(1, m.nbody) if m.body(i).name],
            "cameras": [m.camera(i).name for i in range(m.ncam)],
            "arms": {
                n: {"kind": a.kind, "tool": a.tool, "base_xyz_m": a.T_world_base[:3, 3].round(4).tolist()}
                for n, a in self.arms.items()
            },
            "tools": {n: {"dictionary": t.dictionary, "ids": t.ids.tolist()} for n, t in self.tools.items()},
            "needle_holder": self._needle_holder,
        }


# ---------------------------------------------------------------------------------------------------------
# Building the model


def _add_mesh_geom(spec: mujoco.MjSpec, body, name: str, mesh: TexturedMesh, textures: list, group: int, **mat) -> None:
    m = spec.add_mesh(name=name)
    m.uservert = mesh.vertices.ravel().tolist()
    m.userface = mesh.faces.ravel().tolist()
    m.usertexcoord = mesh.texcoords.ravel().tolist()
    material = spec.add_material(name=name, rgba=[1, 1, 1, 1], specular=0.1, shininess=0.1, **mat)
    textures.append((name, mesh.texture, material))
    body.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, material=name, contype=0, conaffinity=0, group=group
    )


def _finish_textures(spec: mujoco.MjSpec, textures: list) -> None:
    for name, img, material in textures:
        h, w = img.shape[:2]
        t = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
        t.data = np.ascontiguousarray(img).tobytes()
        material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name


def _geom(body, **kw):
    kw.setdefault("contype", 0)
    kw.setdefault("conaffinity", 0)
    kw.setdefault("group", GROUP_SCENE)
    return body.add_geom(**kw)


def _add_driver(spec, parent, tool: ToolBody, T_parent_tool, textures, mocap: bool) -> None:
    b = parent.add_body(name=tool.name, mocap=mocap)
    _set_pose(b, T_parent_tool)
    z_flange = tool.frames.get("flange", se3.make(t=[0, 0, -0.15]))[2, 3]
    grey, dark = [0.72, 0.74, 0.78, 1], [0.15, 0.15, 0.17, 1]
    C = mujoco.mjtGeom
    _geom(b, type=C.mjGEOM_CYLINDER, size=[0.011, 0.016], pos=[0, 0, z_flange + 0.016], rgba=dark)
    _geom(b, type=C.mjGEOM_CAPSULE, fromto=[0, 0, z_flange + 0.03, 0, 0, -0.011], size=[0.0025, 0, 0], rgba=grey)
    for k, sign in enumerate((1.0, -1.0)):
        jaw = b.add_body(name=f"{tool.name}/jaw{k}", pos=[0, 0, -0.010])
        jaw.add_joint(name=f"{tool.name}/jaw{k}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0], range=[-1, 1])
        _geom(jaw, type=C.mjGEOM_BOX, size=[0.0006, 0.0012, 0.005], pos=[sign * 0.0007, 0, 0.005], rgba=grey)
    prism = b.add_body(name=f"{tool.name}/prism")
    _set_pose(prism, tool.T_tool_body)
    _add_mesh_geom(
        spec, prism, f"{tool.name}/prism", prism_mesh(tool.prism, tool.dictionary), textures, GROUP_SCENE, emission=0.25
    )


def _add_mandrel(spec, parent, tool: ToolBody, design: MandrelDesign, T_parent_tool, textures, mocap, seed) -> None:
    b = parent.add_body(name=tool.name, mocap=mocap)
    _set_pose(b, T_parent_tool)
    z_flange = tool.frames.get("flange", se3.make(t=[0, 0, -0.12]))[2, 3]
    _add_mesh_geom(spec, b, "mandrel/tube", mandrel_mesh(design, seed=seed), textures, GROUP_SCENE, emission=0.15)
    C = mujoco.mjtGeom
    rod = [0.55, 0.56, 0.6, 1]
    _geom(b, type=C.mjGEOM_CYLINDER, fromto=[0, 0, z_flange, 0, 0, -design.length_m / 2], size=[0.004, 0, 0], rgba=rod)
    _geom(b, type=C.mjGEOM_CYLINDER, size=[0.02, 0.005], pos=[0, 0, z_flange + 0.005], rgba=rod)
    if tool.prism is not None:
        prism = b.add_body(name="mandrel/prism")
        _set_pose(prism, tool.T_tool_body)
        _add_mesh_geom(
            spec, prism, "mandrel/prism", prism_mesh(tool.prism, tool.dictionary), textures, GROUP_SCENE, emission=0.25
        )


def _add_arm(spec, arm: ArmState, tool: ToolBody | None, design, textures, seed) -> None:
    base = spec.worldbody.add_body(name=f"{arm.name}/base")
    _set_pose(base, arm.T_world_base)
    colour = [0.95, 0.45, 0.1, 1] if arm.kind == "lwr4+" else [0.85, 0.86, 0.88, 1]
    C = mujoco.mjtGeom
    tab = arm.truth
    _geom(base, type=C.mjGEOM_CYLINDER, size=[tab.radius[0] * 1.3, 0.02], pos=[0, 0, 0.02], rgba=[0.2, 0.2, 0.22, 1])
    parent, T_parent = base, np.eye(4)
    for i in range(7):
        link = parent.add_body(name=f"{arm.name}/link{i + 1}")
        _set_pose(link, T_parent)
        link.add_joint(
            name=f"{arm.name}/q{i + 1}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], range=tab.limits[i].tolist()
        )
        F = tab.fixed_transform(i)
        end = F[:3, 3]
        r = tab.radius[i]
        # One geom per link (the renderer's cost grows with the number of tessellated geoms).
        if np.linalg.norm(end) > 1e-6:
            _geom(link, type=C.mjGEOM_CAPSULE, fromto=[0, 0, 0, *end.tolist()], size=[r, 0, 0], rgba=colour)
        else:
            _geom(link, type=C.mjGEOM_SPHERE, size=[r * 1.05, 0, 0], rgba=[0.3, 0.3, 0.32, 1])
        parent, T_parent = link, F
    flange = parent.add_body(name=f"{arm.name}/flange")
    _set_pose(flange, T_parent)
    _geom(flange, type=C.mjGEOM_CYLINDER, size=[0.03, 0.004], pos=[0, 0, -0.004], rgba=[0.3, 0.3, 0.32, 1])
    if tool is not None:
        if tool.name == "mandrel":
            _add_mandrel(spec, flange, tool, design, arm.T_ee_tool, textures, False, seed)
        else:
            _add_driver(spec, flange, tool, arm.T_ee_tool, textures, False)


def _T_ee_tool(tool: ToolBody | None) -> NDArray[np.float64]:
    if tool is None:
        return np.eye(4)
    if "flange" not in tool.frames:
        raise InvalidInputError(f"tool {tool.name!r}: the tool file gives no 'flange' frame to mount it by")
    return se3.inv(tool.frames["flange"])


def _solve_home(
    table: DHTable, T_world_base, T_world_tool, T_ee_tool, q_seed, where: str, search: bool = True
) -> NDArray[np.float64]:
    """Joints putting the tool at a pose, over a few seeds the one farthest from the joint limits and from
    the singularities of the KUKA chain (joints 2, 4 or 6 at zero align the axes on either side)."""
    target = se3.inv(T_world_base) @ T_world_tool @ se3.inv(T_ee_tool)
    rng = np.random.default_rng(7)
    seeds = [np.asarray(q_seed, dtype=float)]
    if search:
        seeds += [q_seed + rng.uniform(-1.0, 1.0, 7) for _ in range(24)]
    best, best_margin, last = None, -np.inf, None
    for q0 in seeds:
        res = solve_ik(table, target, q0, max_iter=300)
        last = res
        if not res.ok(1e-5, 1e-4):
            continue
        margin = float(np.min(np.minimum(res.q - table.limits[:, 0], table.limits[:, 1] - res.q)))
        margin = min(margin, float(np.min(np.abs(res.q[[1, 3, 5]]))) - 0.1)
        if margin > best_margin:
            best, best_margin = res.q, margin
        if margin > 0.35:
            break
    if best is None or best_margin <= 0:
        raise InvalidInputError(
            f"{where}: the start pose is out of reach within the joint limits (last residual "
            f"{last.position_error_m * 1e3:.2f} mm, {np.degrees(last.rotation_error_rad):.2f} deg)"
        )
    return best


def build_cell(spec: CellSpec) -> Cell:
    """Generate the MuJoCo model of a cell and start it at time 0 with the arms at their start poses.

    Each arm's simulated ("true") kinematics is its data-sheet table perturbed (seeded by ``spec.seed``)
    so that its own model errs by ``spec.kinematic_error_m`` after registration, and its base sits off the
    layout's placement by ``spec.base_error_m`` / ``spec.base_error_rad``.
    """
    tools_path = spec.tools_path or default_tools_path()
    all_tools = load_tools(tools_path)
    design, needle = load_sewing_objects(tools_path)
    used = [a.tool for a in spec.arms if a.tool] + list(spec.hand_held)
    if spec.mandrel_stand is not None:
        used.append("mandrel")
    for name in used:
        if name not in all_tools:
            raise InvalidInputError(f"cell: tool {name!r} is not in the tool file {tools_path}")
    tools = {n: all_tools[n] for n in used}

    arms: dict[str, ArmState] = {}
    for i, a in enumerate(spec.arms):
        rng = np.random.default_rng([spec.seed, i])
        nominal = dh_table(a.kind)
        T_ee_tool = _T_ee_tool(tools.get(a.tool) if a.tool else None)
        home = (
            a.T_world_tool_home
            if a.T_world_tool_home is not None
            else a.T_world_base @ nominal.fk(a.q_seed) @ T_ee_tool
        )
        q_nom = _solve_home(nominal, a.T_world_base, home, T_ee_tool, a.q_seed, f"arm {a.name}")
        q_ref = q_nom + rng.uniform(-a.workspace_rad, a.workspace_rad, (40, 7))
        q_ref = np.clip(q_ref, nominal.limits[:, 0], nominal.limits[:, 1])
        truth = as_built(
            nominal, rng, spec.kinematic_error_m, q_ref, T_ee_tool, angle_per_length_rad_m=ANGLE_PER_LENGTH
        )
        dT = se3.from_rotvec(rng.normal(0, spec.base_error_rad, 3), rng.normal(0, spec.base_error_m, 3))
        T_world_base = a.T_world_base @ dT
        q_home = _solve_home(truth, T_world_base, home, T_ee_tool, q_nom, f"arm {a.name} (as built)", search=False)
        arms[a.name] = ArmState(
            a.name, a.kind, a.tool, nominal, truth, T_world_base, a.T_world_base, T_ee_tool, q_home, q_ref
        )

    s = mujoco.MjSpec()
    s.compiler.degree = False
    s.option.timestep = DT_S
    s.option.gravity = [0.0, 0.0, 0.0]
    s.visual.quality.offsamples = 0
    s.visual.quality.shadowsize = 0
    # Tessellation of capsules, spheres, cylinders: the CPU renderer's time grows with slices x stacks
    # (MuJoCo's default 28 x 16 costs 4x this in the stereo render, for no visible gain at 640 x 480).
    s.visual.quality.numslices, s.visual.quality.numstacks = 16, 8
    g = s.visual.global_
    g.offwidth, g.offheight = 1600, 1200
    s.visual.headlight.ambient = [0.35, 0.35, 0.35]
    s.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    s.visual.headlight.specular = [0.0, 0.0, 0.0]
    textures: list = []
    wb = s.worldbody
    C = mujoco.mjtGeom
    wb.add_light(name="top", pos=[0.0, -0.3, 1.8], dir=[0.0, 0.15, -1.0], diffuse=[0.5, 0.5, 0.5], castshadow=False)
    # A box, not a plane: MuJoCo draws a plane as a fine grid of quads, which costs the CPU renderer 3x.
    _geom(
        wb,
        name="floor",
        type=C.mjGEOM_BOX,
        size=[3, 3, 0.01],
        pos=[0, 0, -0.76],
        rgba=[0.5, 0.52, 0.55, 1],
        group=GROUP_STATIC,
    )
    _geom(
        wb,
        name="table",
        type=C.mjGEOM_BOX,
        size=[0.8, 0.6, 0.02],
        pos=[0, 0.05, -0.02],
        rgba=[0.32, 0.34, 0.4, 1],
        group=GROUP_STATIC,
    )
    for a in spec.arms:
        st = arms[a.name]
        _add_arm(s, st, tools.get(a.tool) if a.tool else None, design, textures, spec.seed)
    for name, T in zip(spec.hand_held, spec.T_world_hand_held, strict=True):
        if name == "mandrel":
            _add_mandrel(s, wb, tools[name], design, T, textures, True, spec.seed)
        else:
            _add_driver(s, wb, tools[name], T, textures, True)
    if spec.mandrel_stand is not None:
        _add_mandrel(s, wb, tools["mandrel"], design, spec.mandrel_stand, textures, True, spec.seed)
        # The stand: a post from the table to the mandrel's mounting point (the turning motor on top).
        T_mount = spec.mandrel_stand @ tools["mandrel"].frames.get("flange", se3.make(t=[0, 0, -0.12]))
        top = T_mount[:3, 3]
        stand = wb.add_body(name="mandrel_stand")
        _geom(
            stand,
            type=C.mjGEOM_CYLINDER,
            fromto=[top[0], top[1], 0.0, top[0], top[1], top[2] - 0.02],
            size=[0.012, 0, 0],
            rgba=[0.25, 0.25, 0.28, 1],
        )
        motor = T_mount @ se3.make(t=[0, 0, -0.025])
        _geom(
            stand,
            type=C.mjGEOM_CYLINDER,
            size=[0.022, 0.025],
            pos=motor[:3, 3].tolist(),
            quat=_quat_wxyz(motor[:3, :3]).tolist(),
            rgba=[0.15, 0.15, 0.17, 1],
        )
    # The needle: an arc of capsules, moved as a free body (attached kinematically to its holder).
    nb = wb.add_body(name="needle", mocap=True)
    nm = s.add_mesh(name="needle")
    verts, faces = needle_mesh(needle)
    nm.uservert, nm.userface = verts.ravel().tolist(), faces.ravel().tolist()
    _geom(nb, name="needle", type=C.mjGEOM_MESH, meshname="needle", rgba=[0.92, 0.92, 0.95, 1])
    # The stereo rig: the body is the left optical frame (OpenCV); MuJoCo cameras look along their -z, y up.
    rig = wb.add_body(name="stereo_rig", mocap=True)
    _set_pose(rig, spec.rig.T_world_cam)
    h = spec.rig.image_size[1]
    fovy = float(np.degrees(2.0 * np.arctan(h / 2.0 / spec.rig.fx_px)))
    for name, x in (("left", 0.0), ("right", spec.rig.baseline_m)):
        rig.add_camera(name=name, pos=[x, 0.0, 0.0], quat=[0.0, 1.0, 0.0, 0.0], fovy=fovy)
    _geom(
        rig,
        type=C.mjGEOM_BOX,
        size=[spec.rig.baseline_m / 2 + 0.02, 0.012, 0.012],
        pos=[spec.rig.baseline_m / 2, 0, -0.03],
        rgba=[0.1, 0.1, 0.1, 1],
    )
    over = wb.add_body(name="overview_rig")
    _set_pose(over, spec.third_person)
    over.add_camera(name="overview", quat=[0.0, 1.0, 0.0, 0.0], fovy=50.0)
    board = wb.add_body(name="board", mocap=True, pos=_HIDDEN.tolist())
    _add_mesh_geom(s, board, "board", board_mesh(spec.board), textures, GROUP_BOARD, emission=0.3)
    _finish_textures(s, textures)
    model = s.compile()
    for a in arms.values():
        a.qpos_adr = np.array([model.jnt_qposadr[model.joint(f"{a.name}/q{i + 1}").id] for i in range(7)], np.int64)
    return Cell(spec, model, arms, tools, needle, design)
