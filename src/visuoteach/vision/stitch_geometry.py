"""The nominal stitch: where the needle sits and how it turns to pass through a slot pair, by the design alone.

The simulated person places its needle with it (:mod:`visuoteach.sim.demonstrator`), and the stitch loop
holds a learnt needle path against it (:mod:`visuoteach.experiments.stitch_refinement`): it is the task
object's geometry (the tools file's mandrel and needle), which a real cell knows as well as the simulator.

A stitch is a rotation of the needle about its own axis through its centre: the tip follows the needle's
circle in through the entry slot, under the wall, and out through the exit slot; the handover moves the
grasp from driver A to driver B without the needle leaving that circle. Everything is expressed in the
stitch frame of a slot pair (:meth:`visuoteach.vision.sewing.MandrelDesign.T_mandrel_stitch`: origin on
the outer surface midway between the slots, ``z`` the outward normal, ``x`` from entry to exit, ``y = z x
x``), so one geometry serves every pair.

Geometry
--------
The needle's plane contains the stitch ``x`` axis and is tilted by ``tilt_rad`` from the stitch's ``xz``
plane about ``x``; its centre is ``(0, y_c, h)``. The needle frame at drive
angle ``phi`` is::

    T_stitch_needle(phi) = Trans(0, y_c, h) · Rx(tilt) · R0 · Rz(phi),   R0 = [x_s, z_s, -y_s] (columns)

so the needle's axis is ``-y_s`` tipped up by the tilt, the tail sits at circle angle ``phi`` and the tip at
``phi + pi`` (angles in the needle plane, from ``x_s`` towards ``z_s``), and increasing ``phi`` drives the
tip forward (the needle frame's convention). The drivers hold the needle with their shafts along the
needle's axis (:meth:`NeedleSpec.T_tool_needle`: A along it, B against it, from the other side), so the
tilt is also how steeply the shafts rise from, or fall towards, the mandrel surface.

As the needle turns, its arc sweeps its whole circle, so the wall clearance of the stitch is the smallest
distance from the circle to the wall (:func:`visuoteach.vision.mandrel_wall.wall_distance`) less the wire
radius, and it depends only on the centre: :func:`solve_stitch_geometry` maximises it over the height
``h`` above the outer surface (a bounded scalar search after a grid), subject to the circle dipping below
the inner surface, and sets ``y_c`` so the tip crosses the outer surface at the slots' mid-length.

The packaged design has axial pairs (outer radius 12 mm, wall 1 mm, 6 mm x 3 mm slots across the axis,
6 mm apart along it, 4 mm needle, 0.25 mm wire): the needle's plane contains the mandrel's axis, its
section of the wall is straight, and the drivers' shafts (along the needle's axis) cross over the
mandrel's top from either side, so no tilt is needed (``python -m visuoteach.vision.stitch_geometry`` prints the
table):

=========  ============  ==============  =======================
tilt       best height   clearance       visible plan clearance
=========  ============  ==============  =======================
0 deg      1.78 mm       0.590 mm        0.265 mm
10 deg     1.73 mm       0.581 mm        0.250 mm
20 deg     1.59 mm       0.552 mm        0.207 mm
30 deg     1.36 mm       0.502 mm        0.133 mm
=========  ============  ==============  =======================

The solved placement uses the wall's distance exactly (the sewing check's): knowledge a person does not have,
but a robot with the design does.
:func:`plan_visible_stitch` is the placement a person plans from what they see, the circle through the
middle of both slots (the last column: the clearance it happens to give, nearer the slot's inner corners).

A tilt lowers one driver's shaft towards the mandrel as it raises the other's. With circumferential pairs
(the needle's plane a cross-section of the mandrel) both shafts run along the mandrel from its free end,
through its body at 0 deg; a tilt of about 20 deg lifts them off it.

Drive angles (solved from the tip's crossings of the outer surface): ``phi_start`` the tip 1.5 mm of arc
before its entry; ``phi_entry`` / ``phi_exit`` the tip crossing the outer surface in the entry / exit slot;
``phi_release = pi``, the symmetric pose where A (near the tail) lets go and B (near the tip) holds on, both
grasp points above the surface; ``phi_pulled`` the tail 1.5 mm of arc past the exit slot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq, minimize_scalar
from scipy.spatial.transform import Rotation

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.mandrel_wall import wall_distance
from visuoteach.vision.sewing import MandrelDesign, NeedleSpec

__all__ = ["DEFAULT_TILT_RAD", "StitchGeometry", "plan_visible_stitch", "solve_stitch_geometry"]

DEFAULT_TILT_RAD = 0.0  # axial pairs: the shafts cross over the mandrel's top, clear of it (see above)
_R0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # columns x_s, z_s, -y_s
_LEAD_M = 0.0015  # arc the tip travels before its entry, and the tail after its exit


@dataclass(frozen=True)
class StitchGeometry:
    """The needle's placement for a stitch and the milestones of its drive angle.

    Attributes
    ----------
    needle : NeedleSpec
    tilt_rad : float
        Tilt of the needle plane from the mandrel cross-section, about the stitch ``x`` axis (rad).
    centre_m : ndarray, shape (3,)
        Needle centre in the stitch frame (m).
    phi_start, phi_entry, phi_exit, phi_release, phi_pulled : float
        Drive angles (rad): insertion start, tip in the entry slot, tip in the exit slot, handover to B,
        tail clear of the exit slot.
    clearance_m : float
        Smallest gap between the wire's surface and the wall as the needle sweeps its circle (m).
    """

    needle: NeedleSpec
    tilt_rad: float
    centre_m: NDArray[np.float64]
    phi_start: float
    phi_entry: float
    phi_exit: float
    phi_release: float
    phi_pulled: float
    clearance_m: float

    @property
    def R_stitch_needle0(self) -> NDArray[np.float64]:
        """Needle orientation at ``phi = 0`` in the stitch frame, shape (3, 3)."""
        return Rotation.from_rotvec([self.tilt_rad, 0.0, 0.0]).as_matrix() @ _R0

    def T_stitch_needle(self, phi: ArrayLike) -> NDArray[np.float64]:
        """Needle pose(s) in the stitch frame at drive angle(s) ``phi`` (rad), shape (4, 4) or (n, 4, 4)."""
        phi = np.asarray(phi, dtype=float)
        Rz = Rotation.from_rotvec(np.outer(np.atleast_1d(phi), [0.0, 0.0, 1.0])).as_matrix()
        T = se3.make(self.R_stitch_needle0 @ Rz, self.centre_m)
        return T[0] if phi.ndim == 0 else T


def _circle(centre, R_needle, radius, psi):
    return centre + radius * np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], -1) @ R_needle.T


def solve_stitch_geometry(
    design: MandrelDesign,
    needle: NeedleSpec,
    tilt_rad: float = DEFAULT_TILT_RAD,
    pair_index: int = 0,
    n_circle: int = 1440,
) -> StitchGeometry:
    """Place the needle for a stitch so its circle passes through both slots with the most wall clearance.

    Parameters
    ----------
    design, needle
        The sewing objects.
    tilt_rad : float
        Tilt of the needle plane from the mandrel cross-section (rad), see the module docstring.
    pair_index : int
        The slot pair to solve on (all pairs of a regular design give the same answer).
    n_circle : int
        Samples on the circle (1440: 0.017 mm apart for the 4 mm needle).

    Raises
    ------
    InvalidInputError
        If no height lets the needle pass under the wall through both slots without touching it.
    """
    T_ms = design.T_mandrel_stitch(pair_index)
    Ri = design.outer_radius_m - design.wall_m
    r, w = needle.radius_m, needle.wire_radius_m
    R_n = Rotation.from_rotvec([tilt_rad, 0.0, 0.0]).as_matrix() @ _R0
    psi = np.linspace(0.0, 2 * np.pi, n_circle, endpoint=False)

    def circle_m(h, y_c=0.0):
        return (T_ms[:3, :3] @ _circle(np.array([0.0, y_c, h]), R_n, r, psi).T).T + T_ms[:3, 3]

    def y_centre(h):
        # Centre the tip's crossing of the outer surface (mid-height of the circle's low part) on the slots'
        # mid-length: the crossing's axial offset is the needle-plane point's y_s component.
        pts = _circle(np.array([0.0, 0.0, h]), R_n, r, psi)
        pm = (T_ms[:3, :3] @ pts.T).T + T_ms[:3, 3]
        rho = np.hypot(pm[:, 0], pm[:, 1])
        below = rho < design.outer_radius_m
        if not below.any():
            return 0.0
        k = np.flatnonzero(below)
        edge = k[np.argmin(np.abs(rho[k] - design.outer_radius_m))]
        return -float(pts[edge, 1])

    def score(h):
        pm = circle_m(h, y_centre(h))
        if np.hypot(pm[:, 0], pm[:, 1]).min() >= Ri - w:  # must pass under the wall, not over it
            return -1.0
        return float(wall_distance(design, pm).min()) - w

    hs = np.linspace(0.0, r, 41)  # the centre above the outer surface: the arc dips in from above
    scores = np.array([score(h) for h in hs])
    i = int(np.argmax(scores))
    lo, hi = hs[max(i - 1, 0)], hs[min(i + 1, len(hs) - 1)]
    res = minimize_scalar(lambda h: -score(h), bounds=(lo, hi), method="bounded", options={"xatol": 1e-7})
    h = float(res.x) if -res.fun >= scores[i] else float(hs[i])
    clearance = score(h)
    if clearance <= 0:
        raise InvalidInputError(
            f"stitch geometry: a {r * 1e3:.1f} mm needle tilted {np.degrees(tilt_rad):.0f} deg cannot pass through "
            f"the slots without touching the wall (best clearance {clearance * 1e3:.3f} mm)"
        )
    centre = np.array([0.0, y_centre(h), h])
    return _geometry(design, needle, tilt_rad, pair_index, centre, clearance)


def plan_visible_stitch(
    design: MandrelDesign,
    needle: NeedleSpec,
    tilt_rad: float = DEFAULT_TILT_RAD,
    pair_index: int = 0,
    n_circle: int = 1440,
) -> StitchGeometry:
    """The stitch a person plans from what they see: the needle's circle through the middle of both slots.

    A person sees the slots' openings on the mandrel's surface and, at their cut edges, the wall's
    thickness; they aim the wire through the middle of each hole (the slot's centre, half the wall below
    the outer surface), in the plane through both holes tilted by ``tilt_rad``, the arc dipping under the
    wall between them. Nothing here asks how near the circle comes to the wall: the clearance it happens
    to give (``clearance_m``, from :func:`~visuoteach.vision.mandrel_wall.wall_distance`) is recorded for the
    reader, not used to place the needle (:func:`solve_stitch_geometry` maximises it instead). The
    milestones of the drive angle are the tip's crossings of the outer surface, as there.

    Raises
    ------
    InvalidInputError
        If the holes are further apart than the needle's diameter, or the planned circle misses a slot.
    """
    T_ms = design.T_mandrel_stitch(pair_index)
    T_sm = se3.inv(T_ms)
    holes = [
        se3.transform_points(T_sm @ design.slot(i).T_mandrel_slot, np.array([0.0, 0.0, -design.wall_m / 2]))
        for i in design.pairs[pair_index]
    ]
    mid, chord = 0.5 * (holes[0] + holes[1]), holes[1] - holes[0]
    half = 0.5 * float(np.linalg.norm(chord))
    r = needle.radius_m
    if half >= r:
        raise InvalidInputError(
            f"visible stitch: the slots' middles are {2 * half * 1e3:.1f} mm apart, more than the "
            f"{2 * r * 1e3:.1f} mm needle spans"
        )
    R_n = Rotation.from_rotvec([tilt_rad, 0.0, 0.0]).as_matrix() @ _R0
    axis = R_n[:, 2]
    up = np.cross(axis, chord / (2 * half))  # in the needle plane, across the chord
    up *= np.sign(up[2]) or 1.0  # outwards: the centre above the holes, the arc dips under the wall
    centre = mid + np.sqrt(r**2 - half**2) * up
    psi = np.linspace(0.0, 2 * np.pi, n_circle, endpoint=False)
    pm = se3.transform_points(T_ms, _circle(centre, R_n, r, psi))
    clearance = float(wall_distance(design, pm).min()) - needle.wire_radius_m
    return _geometry(design, needle, tilt_rad, pair_index, centre, clearance)


def _geometry(design, needle, tilt_rad, pair_index, centre, clearance) -> StitchGeometry:
    """The drive-angle milestones of a needle placed with its centre at ``centre`` (stitch frame)."""
    T_ms = design.T_mandrel_stitch(pair_index)
    r, w = needle.radius_m, needle.wire_radius_m
    R_n = Rotation.from_rotvec([tilt_rad, 0.0, 0.0]).as_matrix() @ _R0

    # The tip's crossings of the outer surface, as drive angles (the tip is at circle angle phi + pi).
    def tip_rho(phi):
        p = se3.transform_points(T_ms, _circle(centre, R_n, r, np.array([phi + np.pi]))[0])
        return float(np.hypot(p[0], p[1]) - design.outer_radius_m)

    grid = np.linspace(0.0, 2 * np.pi, 721)
    vals = np.array([tip_rho(p) for p in grid])
    down = np.flatnonzero((vals[:-1] > 0) & (vals[1:] <= 0))
    up = np.flatnonzero((vals[:-1] < 0) & (vals[1:] >= 0))
    if len(down) != 1 or len(up) != 1:
        raise InvalidInputError("stitch geometry: the needle's circle does not cross the wall exactly twice")
    phi_entry = float(brentq(tip_rho, grid[down[0]], grid[down[0] + 1], xtol=1e-12))
    phi_exit = float(brentq(tip_rho, grid[up[0]], grid[up[0] + 1], xtol=1e-12))
    if phi_exit < phi_entry:
        phi_exit += 2 * np.pi
    for phi, slot_id, name in (
        (phi_entry, design.pairs[pair_index][0], "entry"),
        (phi_exit, design.pairs[pair_index][1], "exit"),
    ):
        slot = design.slot(slot_id)
        p = se3.transform_points(
            se3.inv(slot.T_mandrel_slot) @ T_ms, _circle(centre, R_n, r, np.array([phi + np.pi]))[0]
        )
        if not slot.contains(p[None], w)[0]:
            raise InvalidInputError(f"stitch geometry: the needle placement misses the {name} slot")
    lead = _LEAD_M / r
    return StitchGeometry(
        needle=needle,
        tilt_rad=float(tilt_rad),
        centre_m=centre,
        phi_start=phi_entry - lead,
        phi_entry=phi_entry,
        phi_exit=phi_exit,
        phi_release=float(np.pi),
        phi_pulled=phi_exit + np.pi + lead,
        clearance_m=clearance,
    )


if __name__ == "__main__":  # pragma: no cover - prints the table of the module docstring
    from visuoteach.vision.sewing import load_sewing_objects

    d, n = load_sewing_objects()
    for deg in (0, 10, 20, 30, 40):
        g = solve_stitch_geometry(d, n, np.radians(deg))
        v = plan_visible_stitch(d, n, np.radians(deg))
        print(
            f"tilt {deg:2d} deg: centre height {g.centre_m[2] * 1e3:.3f} mm, y_c {g.centre_m[1] * 1e3:+.3f} mm, "
            f"clearance {g.clearance_m * 1e3:.3f} mm, entry {np.degrees(g.phi_entry):.1f} deg, "
            f"exit {np.degrees(g.phi_exit):.1f} deg; visible plan: clearance {v.clearance_m * 1e3:.3f} mm"
        )
