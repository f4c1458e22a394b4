"""The learnt needle path held to the design: where the needle is in the wall, it follows the stitch placement
with the most clearance, driven at the learnt pace.

A robot reproducing a person's stitch inherits the person's placement of the needle, and a person aims from
what they see: the circle through the middle of both holes leaves 0.265 mm between wire and wall where the
placement solved on the design leaves 0.590 mm (``results/stitch_margin.json``), and the realistic person's
own takes go through it in 82 of 200. The learnt mean of those takes keeps their aim, so in the realistic
world the learnt insertion cleared the wall by 0.12-0.33 mm and every stitch hit it. The robot knows the
design (the tools file's mandrel and needle: what :mod:`~visuoteach.vision.mandrel_wall` measures against),
so it need not copy the aim. This goes beyond the paper, which reproduces the learnt motion as it is.

:func:`refine_on_design` takes each primitive's path of the passed object (the needle) in the task frame and,
sample by sample,

1. reads the learnt drive angle ``phi``: the needle's turn about its own axis, from its orientation against
   the solved placement's (:func:`~visuoteach.vision.stitch_geometry.solve_stitch_geometry`, at the tilt
   of the learnt needle plane);
2. takes the pose of the solved placement at that angle;
3. moves the learnt pose towards it by a weight that is 1 where any part of the arc is within
   ``engage_m[0]`` of the mandrel's outer surface (or inside it) and falls smoothly to 0 at ``engage_m[1]``:
   away from the mandrel the learnt motion is kept as it is, and the correction fades in over the last
   millimetres of the approach.

The pace of the stitch (the learnt timing, the speed schedule) is untouched: the refinement only moves the
needle's placement, by the person's aiming error (tenths of a millimetre). Where the design admits no stitch
(:func:`solve_stitch_geometry` raises), or the task has no passed object, the reference is left as it is
and the report says why.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from visuoteach.control.reference import TaskReference
from visuoteach.control.roles import Roles
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.mandrel_wall import arc_clearance
from visuoteach.vision.sewing import MandrelDesign, NeedleSpec
from visuoteach.vision.stitch_geometry import StitchGeometry, solve_stitch_geometry

__all__ = ["ENGAGE_M", "MAX_CORRECTION", "Refinement", "reference_clearance", "refine_on_design"]

#: Where the correction is whole (the arc within 0.5 mm of the outer surface, or inside it) and where it
#: has faded out (3 mm): the needle's last approach is a few millimetres, its correction tenths of one.
ENGAGE_M = (0.5e-3, 3e-3)
#: The largest correction of a sample that is still a correction of the person's aim (m, rad). The
#: realistic person's learnt insertions needed up to 0.7 mm and 4 deg (development cells 7100-7102); a path
#: that needs more is another motion than the design's stitch (a model learnt from three demonstrations whose
#: needle wanders by millimetres), and holding it there would move it through the wall on the way.
MAX_CORRECTION = (1.5e-3, float(np.radians(6.0)))


@dataclass(frozen=True)
class Refinement:
    """What :func:`refine_on_design` did.

    Attributes
    ----------
    applied : bool
        Whether the reference was changed.
    why : str
        What was done, or why nothing was.
    tilt_rad : float
        The learnt needle plane's tilt the placement was solved at (rad; NaN when not applied).
    placement_clearance_m : float
        The solved placement's own wall clearance (m; NaN when not applied).
    learnt_clearance_m, refined_clearance_m : dict of str to float
        Per primitive moving the object, the wall clearance of its path before and after (m).
    max_shift_m, max_turn_rad : dict of str to float
        Per primitive, the largest correction of a sample (m, rad).
    """

    applied: bool
    why: str
    tilt_rad: float = float("nan")
    placement_clearance_m: float = float("nan")
    learnt_clearance_m: dict[str, float] | None = None
    refined_clearance_m: dict[str, float] | None = None
    max_shift_m: dict[str, float] | None = None
    max_turn_rad: dict[str, float] | None = None


def _engagement(design: MandrelDesign, needle: NeedleSpec, T_mandrel_needle, engage_m) -> NDArray[np.float64]:
    """Per pose, the correction's weight: 1 with the arc within ``engage_m[0]`` of the mandrel's outer
    surface (or inside it), 0 beyond ``engage_m[1]``, a smoothstep between. (The distance to the solid
    cylinder, about the mandrel's ``z`` and centred on its origin, as :mod:`~visuoteach.vision.mandrel_wall`
    has it; beyond its ends the axial distance counts.)"""
    arc = se3.transform_points(T_mandrel_needle[:, None], needle.points(48)[None])  # (n, 48, 3)
    out_r = np.hypot(arc[..., 0], arc[..., 1]) - design.outer_radius_m
    out_z = np.abs(arc[..., 2]) - 0.5 * design.length_m
    gap = np.maximum(out_r, out_z).min(axis=1)
    s = np.clip((engage_m[1] - gap) / (engage_m[1] - engage_m[0]), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _tilt(normals_stitch: NDArray[np.float64]) -> float:
    """The needle plane's tilt about the stitch ``x`` from the mean of its axes in the stitch frame (the
    placement's axis at tilt ``t`` is ``(0, -cos t, -sin t)``, :mod:`~visuoteach.vision.stitch_geometry`)."""
    n = normals_stitch.mean(axis=0)
    return float(np.arctan2(-n[2], -n[1]))


def _on_placement(geom: StitchGeometry, T_ms, T_mandrel_needle) -> NDArray[np.float64]:
    """The placement's pose at each learnt pose's drive angle (its turn about the placement's axis)."""
    R_n = geom.R_stitch_needle0
    M = R_n.T @ T_ms[:3, :3].T @ T_mandrel_needle[:, :3, :3]
    phi = np.arctan2(M[:, 1, 0], M[:, 0, 0])
    return T_ms @ geom.T_stitch_needle(phi)


def refine_on_design(
    reference: TaskReference,
    design: MandrelDesign,
    needle: NeedleSpec,
    roles: Roles,
    pair_index: int = 0,
    engage_m: tuple[float, float] = ENGAGE_M,
    max_correction: tuple[float, float] = MAX_CORRECTION,
) -> tuple[TaskReference, Refinement]:
    """The reference with the passed object's paths held to the design's stitch placement where the needle
    is in the wall (see the module docstring), and what was done. The paths are in the frame of slot pair
    ``pair_index`` (the task is learnt in pair 0's, the stitch loop carries every pair onto it). Where a
    sample would move by more than ``max_correction`` (m, rad), or the held path would clear the wall by
    no more than the learnt one, nothing is changed, and the report says by how much."""
    if not 0 <= engage_m[0] < engage_m[1]:
        raise InvalidInputError(f"refine_on_design: engage_m must be 0 <= full < none, got {engage_m}")
    obj = roles.object
    moving = [
        (k, j)
        for k, prim in enumerate(reference.primitives)
        for j, tr in enumerate(prim.tracks)
        if obj is not None and tr.target == obj and tr.frame == roles.task_frame and not tr.static
    ]
    if not moving:
        return reference, Refinement(False, "no path of a passed object in the task frame")
    T_ms = design.T_mandrel_stitch(pair_index)
    T_sm = se3.inv(T_ms)
    paths = {kj: reference.primitives[kj[0]].tracks[kj[1]].T_frame_target for kj in moving}
    weights = {kj: _engagement(design, needle, T, engage_m) for kj, T in paths.items()}
    engaged = [T[w > 0.5] for kj, T in paths.items() if (w := weights[kj]).max() > 0.5]
    if not engaged:
        return reference, Refinement(False, "the learnt needle never comes near the mandrel's wall")
    normals = np.concatenate([(T_sm[:3, :3] @ T[:, :3, 2].T).T for T in engaged])
    tilt = _tilt(normals)
    try:
        geom = solve_stitch_geometry(design, needle, tilt, pair_index)
    except InvalidInputError as exc:
        return reference, Refinement(False, f"no stitch placement at the learnt tilt: {exc}", tilt)
    prims = [list(p.tracks) for p in reference.primitives]
    learnt, refined, shift, turn = {}, {}, {}, {}
    for (k, j), T in paths.items():
        dT = _on_placement(geom, T_ms, T) @ se3.inv(T)  # the left correction, mandrel frame
        T_new = se3.exp(weights[(k, j)][:, None] * se3.log(dT)) @ T
        prims[k][j] = replace(prims[k][j], T_frame_target=T_new)
        name = reference.primitives[k].name
        learnt[name] = min(learnt.get(name, np.inf), arc_clearance(design, needle, T)[0])
        refined[name] = min(refined.get(name, np.inf), arc_clearance(design, needle, T_new)[0])
        shift[name] = max(shift.get(name, 0.0), float(se3.translation_distance(T_new, T).max()))
        turn[name] = max(turn.get(name, 0.0), float(se3.rotation_angle(T_new, T).max()))
    worst_m, worst_rad = max(shift.values()), max(turn.values())
    if worst_m > max_correction[0] or worst_rad > max_correction[1] or min(refined.values()) <= min(learnt.values()):
        return reference, Refinement(
            False,
            f"held to the design's placement the needle would move by up to {worst_m * 1e3:.2f} mm and "
            f"{np.degrees(worst_rad):.1f} deg (at most {max_correction[0] * 1e3:.1f} mm and "
            f"{np.degrees(max_correction[1]):.0f} deg), its clearance {min(learnt.values()) * 1e3:.3f} mm -> "
            f"{min(refined.values()) * 1e3:.3f} mm: reproduced as learnt",
            tilt, geom.clearance_m, learnt, learnt, {}, {},
        )  # fmt: skip
    held = tuple(replace(p, tracks=tuple(t)) for p, t in zip(reference.primitives, prims, strict=True))
    why = (
        f"the needle held to the design's placement (tilt {np.degrees(tilt):.1f} deg, clearance "
        f"{geom.clearance_m * 1e3:.3f} mm) where it is in the wall; largest correction {worst_m * 1e3:.3f} mm, "
        f"{np.degrees(worst_rad):.2f} deg"
    )
    out = replace(reference, primitives=held)
    return out, Refinement(True, why, tilt, geom.clearance_m, learnt, refined, shift, turn)


def reference_clearance(session, reference) -> dict[str, float]:
    """Per primitive that moves the grasped object (the needle), the smallest distance between the wire's
    surface and the mandrel's wall along the learnt path itself (m; negative: the reference goes through
    the wall), by the design alone (:func:`~visuoteach.vision.mandrel_wall.arc_clearance`).

    It is what a perfect reproduction would clear: a reproduction's needle error must fit in it. No
    ground truth is read, so a real cell knows it before its first stitch. The task is learnt in the
    frame of pair 0 (the stitch frame of any pair is carried onto it, :func:`_stitch`), so the paths are
    checked there. ``session``: anything with the task's ``roles``, ``design`` and ``needle`` (a
    :class:`~visuoteach.experiments.session.Session`).
    """
    roles = session.roles
    out: dict[str, float] = {}
    for prim in reference.primitives:
        paths = [
            tr.T_frame_target
            for tr in prim.tracks
            if tr.target == roles.object and tr.frame == roles.task_frame and not tr.static
        ]
        if paths:
            out[prim.name] = min(arc_clearance(session.design, session.needle, T)[0] for T in paths)
    return out
