"""The learnt needle path held to the design's stitch placement: the clearance it gains, and what it keeps
(the motion away from the mandrel, the pace, the other robots' tracks)."""

import numpy as np
import pytest

from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack
from visuoteach.control.roles import Roles
from visuoteach.experiments.stitch_refinement import refine_on_design
from visuoteach.geometry import se3
from visuoteach.vision.mandrel_wall import arc_clearance
from visuoteach.vision.sewing import load_sewing_objects
from visuoteach.vision.stitch_geometry import plan_visible_stitch, solve_stitch_geometry

ROLES = Roles(
    holders={"A": "driver_a", "B": "driver_b"}, fixture=("C", "mandrel"), task_frame="mandrel", object="needle",
    initial_holder="driver_a",
)  # fmt: skip


@pytest.fixture(scope="module")
def objects():
    return load_sewing_objects()


def _insertion(design, needle, geom, aim_error, n=300):
    """A person's insertion, in the mandrel frame: from 15 mm above the slots down onto the placement
    ``geom`` (carried by ``aim_error``, the person's aim), then driven from before the entry to past the exit."""
    T_ms = design.T_mandrel_stitch(0)
    k = n // 3
    phi = np.concatenate([np.full(k, geom.phi_start), np.linspace(geom.phi_start, geom.phi_exit + 0.3, n - k)])
    T = aim_error @ T_ms @ geom.T_stitch_needle(phi)
    lift = np.concatenate([np.linspace(0.015, 0.0, k), np.zeros(n - k)])
    T[:, :3, 3] += lift[:, None] * (T_ms[:3, :3] @ [0.0, 0.0, 1.0])
    return T


def _reference(T_needle, n):
    t = np.linspace(0.0, 6.0, n)
    tool_b = np.broadcast_to(se3.make(t=[0.0, 0.05, 0.05]), (n, 4, 4)).copy()
    return TaskReference((
        PrimitiveReference("insert", (
            ToolTrack("A", t, T_needle, frame="mandrel", target="needle"),
            ToolTrack("B", t, tool_b, frame="mandrel"),
        )),
    ))  # fmt: skip


def test_the_persons_aim_is_corrected_where_the_needle_is_in_the_wall(objects):
    design, needle = objects
    solved = solve_stitch_geometry(design, needle)
    aim = se3.from_rotvec([0.0, 0.0, np.radians(1.0)], [0.25e-3, 0.0, -0.3e-3])  # tenths of a mm, a degree
    T = _insertion(design, needle, plan_visible_stitch(design, needle), aim)
    ref = _reference(T, len(T))
    learnt = arc_clearance(design, needle, T)[0]
    out, rep = refine_on_design(ref, design, needle, ROLES)
    T_new = out.primitives[0].tracks[0].T_frame_target
    refined = arc_clearance(design, needle, T_new)[0]
    assert rep.applied and learnt < 0.25e-3  # the visible plan, mis-aimed, nearly touches the wall
    assert refined == pytest.approx(solved.clearance_m, abs=0.02e-3) and rep.refined_clearance_m["insert"] == refined
    assert rep.learnt_clearance_m["insert"] == pytest.approx(learnt)
    # Far from the mandrel (the first samples, 15 mm up) the learnt motion is kept as it is.
    assert np.allclose(T_new[:5], T[:5], atol=1e-12)
    # The drive angle (the pace of the stitch) is the learnt one: the needle turns about its own axis as it did.
    R0 = design.T_mandrel_stitch(0)[:3, :3] @ solved.R_stitch_needle0
    phi = [np.arctan2(*(R0.T @ X[:, :3, :3])[:, [1, 0], 0].T) for X in (T, T_new)]
    assert np.max(np.abs(np.angle(np.exp(1j * (phi[1] - phi[0]))))) < np.radians(1.5)
    # What is not the passed object's path is left alone: the times, B's tool track.
    assert np.array_equal(out.primitives[0].tracks[0].times_s, ref.primitives[0].tracks[0].times_s)
    assert out.primitives[0].tracks[1] is ref.primitives[0].tracks[1]
    assert rep.max_shift_m["insert"] < 1e-3


def test_without_a_passed_object_or_near_the_wall_nothing_changes(objects):
    design, needle = objects
    T = _insertion(design, needle, solve_stitch_geometry(design, needle), np.eye(4))
    ref = _reference(T, len(T))
    no_object = Roles(holders={"A": "driver_a", "B": "driver_b"}, task_frame="mandrel")
    out, rep = refine_on_design(ref, design, needle, no_object)
    assert out is ref and not rep.applied and "no path of a passed object" in rep.why
    far = _reference(se3.make(t=[0.05, 0.0, 0.0]) @ T, len(T))  # 5 cm out from the slots: never near the wall
    out, rep = refine_on_design(far, design, needle, ROLES)
    assert out is far and not rep.applied and "never comes near" in rep.why
