"""The sewing check: wall distance against a sampled oracle, scripted stitches that succeed and fail."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from visuoteach.demo.events import ToolEvent
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.sim.sewing_check import REASONS, SewingTolerances, StitchResult, check_stitch, wall_distance
from visuoteach.sim.stitch import solve_stitch_geometry
from visuoteach.vision.sewing import MandrelDesign, NeedleSpec

DESIGN = MandrelDesign.regular()
NEEDLE = NeedleSpec()
GEO = solve_stitch_geometry(DESIGN, NEEDLE)
PAIR = 3
T_MS = DESIGN.T_mandrel_stitch(PAIR)
G_A = NEEDLE.T_tool_needle()
G_B = NEEDLE.T_tool_needle(np.pi - NEEDLE.grasp_angle_rad)


def _boundary_samples(slot_id: int, step: float = 1e-5, half_z: float = 1.5e-3) -> np.ndarray:
    """Dense samples of the wall's boundary around a slot (its mid-length), in the mandrel frame."""
    s = DESIGN.slot(slot_id)
    a = np.arctan2(s.T_mandrel_slot[1, 2], s.T_mandrel_slot[0, 2])
    z0 = s.T_mandrel_slot[2, 3]
    R, Ri, hw = DESIGN.outer_radius_m, DESIGN.outer_radius_m - DESIGN.wall_m, s.width_m / 2
    pts2 = []
    for rc in (R, Ri):
        ang = np.arange(-0.3, 0.3, step / rc)
        u, v = rc * np.cos(ang), rc * np.sin(ang)
        keep = np.abs(v) >= hw
        pts2.append(np.stack([u[keep], v[keep]], 1))
    for sgn in (-1, 1):
        u = np.arange(np.sqrt(Ri**2 - hw**2), np.sqrt(R**2 - hw**2), step)
        pts2.append(np.stack([u, np.full_like(u, sgn * hw)], 1))
    p2 = np.concatenate(pts2)
    c, sn = np.cos(a), np.sin(a)
    xy = np.stack([c * p2[:, 0] - sn * p2[:, 1], sn * p2[:, 0] + c * p2[:, 1]], 1)
    zs = z0 + np.arange(-half_z, half_z, 2 * step)
    return np.concatenate([np.column_stack([xy, np.full(len(xy), z)]) for z in zs])


def test_wall_distance_matches_sampled_oracle(rng):
    slot_id = DESIGN.pairs[PAIR][0]
    s = DESIGN.slot(slot_id)
    a = np.arctan2(s.T_mandrel_slot[1, 2], s.T_mandrel_slot[0, 2])
    tree = cKDTree(_boundary_samples(slot_id))
    n = 3000
    rho = rng.uniform(10.4e-3, 12.6e-3, n)
    ang = a + rng.uniform(-0.2, 0.2, n)
    z = s.T_mandrel_slot[2, 3] + rng.uniform(-0.5e-3, 0.5e-3, n)
    q = np.column_stack([rho * np.cos(ang), rho * np.sin(ang), z])
    d = wall_distance(DESIGN, q, reach_m=0.001)
    oracle, _ = tree.query(q)
    # Inside the material: within the annulus and outside the slot's strip.
    v = rho * np.sin(ang - a)
    inside = (rho >= DESIGN.outer_radius_m - DESIGN.wall_m) & (rho <= DESIGN.outer_radius_m) & (np.abs(v) >= 1e-3)
    oracle = np.where(inside, -oracle, oracle)
    ok = np.abs(oracle) < 0.9e-3
    assert ok.sum() > 1000
    np.testing.assert_array_equal(np.sign(d[ok]), np.sign(oracle[ok]))
    assert np.abs(d[ok] - oracle[ok]).max() < 2e-5  # the oracle's sampling is 10-20 um
    # Beyond the reach the value is capped, never an underestimate of "far".
    assert np.all(d[~ok & (oracle > 0)] >= 0.9e-3 - 2e-5)


def test_wall_distance_away_from_slots_is_the_tube():
    R = DESIGN.outer_radius_m
    a = np.pi / 8  # midway between pair 0 (at 0 rad) and pair 1 (at pi / 4)
    for rho, want in ((R + 0.002, 0.002), (R - 0.0005, -0.0005), (R - 0.0015, 0.0005), (R - 0.0003, -0.0003)):
        d = wall_distance(DESIGN, np.array([[rho * np.cos(a), rho * np.sin(a), 0.0]]))[0]
        assert d == pytest.approx(want, abs=1e-12)


def test_wall_distance_has_the_designs_symmetry(rng):
    # Turning the points by the pairs' spacing, or moving them from one ring to the next, changes nothing.
    p = np.column_stack(
        [rng.uniform(-0.013, 0.013, 500), rng.uniform(-0.013, 0.013, 500), rng.uniform(-0.005, 0.005, 500)]
    )
    d = wall_distance(DESIGN, p)
    turn = se3.from_rotvec([0.0, 0.0, 2 * np.pi / 8])
    np.testing.assert_allclose(wall_distance(DESIGN, se3.transform_points(turn, p)), d, atol=1e-12)
    np.testing.assert_allclose(wall_distance(DESIGN, p + np.array([0.0, 0.0, 0.015])), d, atol=1e-12)


# ---------------------------------------------------------------------------------------------------------
# Scripted stitches in the mandrel frame (the mandrel at the identity), 200 Hz.


def _script(shift_m=(0.0, 0.0, 0.0), bump_up_m=0.0, reverse_after_bottom=False, b_offset_m=(0.0, 0.0, 0.0)):
    """Insert (A), handover, pull (B), lift, re-grasp (A), release (B). Returns the check's inputs."""
    rate = 200.0
    phis_ins = np.linspace(GEO.phi_start, GEO.phi_release, 200)
    if reverse_after_bottom:  # drive in to the bottom, then back out the way it came
        half = np.linspace(GEO.phi_start, np.pi / 2, 100)
        phis_ins = np.concatenate([half, half[::-1]])
    phis_pull = np.linspace(GEO.phi_release, GEO.phi_pulled, 200)
    phis = np.concatenate([phis_ins, np.full(40, phis_ins[-1]), phis_pull])
    T_sn = GEO.T_stitch_needle(phis)
    # A push along the stitch normal while the tip is under the wall (zero at both crossings).
    if bump_up_m:
        tau = np.clip((phis_ins - np.radians(60)) / np.radians(60), 0, 1)
        T_sn[: len(phis_ins), 2, 3] += bump_up_m * np.sin(np.pi * tau) ** 2
    T_sn[:, :3, 3] += np.asarray(shift_m)
    T_mn = T_MS @ T_sn
    # Then B lifts the needle 20 mm along the stitch normal.
    lift = T_mn[-1] @ np.eye(4)
    ups = np.stack([se3.make(None, T_MS[:3, 2] * 0.02 * s) @ lift for s in np.linspace(0, 1, 60)])
    T_mn = np.concatenate([T_mn, ups, np.repeat(ups[-1:], 60, axis=0)])
    n = len(T_mn)
    times = np.arange(n) / rate
    i_bclose = len(phis_ins) + 10
    i_aopen = len(phis_ins) + 30
    i_aclose = n - 40
    i_bopen = n - 20
    A = T_mn @ se3.inv(G_A)
    B = T_mn @ se3.inv(G_B)
    B[: i_bclose + 1, :3, 3] += B[: i_bclose + 1, :3, :3] @ np.asarray(b_offset_m)
    events = [
        ToolEvent(times[i_bclose], "driver_b", "closed"),
        ToolEvent(times[i_aopen], "driver_a", "open"),
        ToolEvent(times[i_aclose], "driver_a", "closed"),
        ToolEvent(times[i_bopen], "driver_b", "open"),
    ]
    return dict(
        times=times,
        T_world_needle=T_mn,
        T_world_mandrel=np.eye(4),
        pair_index=PAIR,
        design=DESIGN,
        needle=NEEDLE,
        tool_poses={"driver_a": A, "driver_b": B},
        events=events,
        initial_states={"driver_a": "closed", "driver_b": "open"},
        initial_holder="driver_a",
    )


def test_ground_truth_stitch_succeeds():
    r = check_stitch(**_script())
    assert r.success and r.reason is None, r.detail
    # Clearance: the solved geometry's (the path is the nominal circle).
    assert r.min_clearance_m == pytest.approx(GEO.clearance_m, abs=5e-6)
    assert np.hypot(*r.entry_offset_m) < 0.5e-3 and np.hypot(*r.exit_offset_m) < 0.5e-3
    assert len(r.handover_offsets_m) == 2 and max(r.handover_offsets_m) < 1e-9
    assert r.t_entry < r.t_exit


def test_ground_truth_stitch_in_a_moved_mandrel_succeeds():
    kw = _script()
    M = se3.from_rotvec([0.3, -0.2, 1.0], [0.1, -0.05, 0.3])
    kw["T_world_needle"] = M @ kw["T_world_needle"]
    kw["tool_poses"] = {k: M @ v for k, v in kw["tool_poses"].items()}
    kw["T_world_mandrel"] = np.broadcast_to(M, kw["T_world_needle"].shape)
    assert check_stitch(**kw).success


def test_shifted_2mm_at_entry_misses_the_entry_slot():
    r = check_stitch(**_script(shift_m=(-0.002, 0.0, 0.0)))
    assert not r.success and r.reason == "missed entry slot"
    nominal = check_stitch(**_script())
    # The crossing moved across the slot, out of it (half width 1 mm, 0.75 mm with the wire): by less than
    # the 2 mm shift, since the shifted circle meets the wall further along; not along the slot.
    moved = abs(r.entry_offset_m[1] - nominal.entry_offset_m[1])
    assert 1.2e-3 < moved < 2e-3 and abs(r.entry_offset_m[1]) > 0.75e-3
    assert abs(r.entry_offset_m[0] - nominal.entry_offset_m[0]) < 0.3e-3  # (the tilted plane: a little)
    assert "entered" in r.detail


def test_shift_along_the_slot_is_harmless_but_across_it_is_not():
    assert check_stitch(**_script(shift_m=(0.0, 0.003, 0.0))).success  # 3 mm along the 10 mm slot
    r = check_stitch(**_script(shift_m=(-0.0004, 0.0, 0.0)))  # 0.4 mm across: grazes a slot edge
    assert r.reason == "collision" and r.min_clearance_m < 0


def test_needle_driven_into_the_wall_between_slots_collides():
    r = check_stitch(**_script(bump_up_m=0.0008))
    assert not r.success and r.reason == "collision"
    assert r.min_clearance_m < -0.1e-3
    assert np.isfinite(r.t_entry) and np.isfinite(r.t_exit)  # both slots were hit: only the wall failed


def test_contact_tolerance_lets_a_graze_pass():
    kw = _script(shift_m=(-0.0004, 0.0, 0.0))
    depth = -check_stitch(**kw).min_clearance_m
    assert 0 < depth < 0.3e-3
    assert check_stitch(**kw, tolerances=SewingTolerances(contact_tol_m=depth + 1e-6)).success
    assert check_stitch(**kw, tolerances=SewingTolerances(contact_tol_m=depth - 1e-6)).reason == "collision"
    with pytest.raises(InvalidInputError, match="handover_tol_m"):
        SewingTolerances(handover_tol_m=0.0)


def test_tip_back_out_of_the_entry_slot_misses_the_exit():
    r = check_stitch(**_script(reverse_after_bottom=True))
    assert not r.success and r.reason == "missed exit slot"


def test_handover_3mm_off_the_needle_is_missed():
    r = check_stitch(**_script(b_offset_m=(0.003, 0.0, 0.0)))
    assert not r.success and r.reason == "handover missed"
    assert r.handover_offsets_m[0] == pytest.approx(0.003, abs=1e-6)
    assert "driver_b" in r.detail
    # Within the 1 mm tolerance it holds.
    assert check_stitch(**_script(b_offset_m=(0.0008, 0.0, 0.0))).success


def test_handover_on_the_tip_is_missed():
    kw = _script()
    # B closes at the very tip instead of 20 deg back from it.
    G_tip = NEEDLE.T_tool_needle(NEEDLE.arc_rad - 0.05)
    kw["tool_poses"]["driver_b"] = kw["T_world_needle"] @ se3.inv(G_tip)
    r = check_stitch(**kw)
    assert r.reason == "handover missed" and "tip" in r.detail


def test_result_reasons():
    assert set(REASONS) == {
        "missed entry slot",
        "missed exit slot",
        "collision",
        "handover missed",
        "joint limit",
        "tracking lost",
    }
    r = StitchResult.failure("joint limit", 2, "robot A joint 4")
    assert not r.success and r.reason == "joint limit" and r.pair_index == 2
    with pytest.raises(InvalidInputError, match="unknown reason"):
        StitchResult(False, "fell over", 0)
    with pytest.raises(InvalidInputError):
        StitchResult(True, "collision", 0)


def test_bad_inputs():
    kw = _script()
    with pytest.raises(InvalidInputError, match="pair index"):
        check_stitch(**{**kw, "pair_index": 99})
    with pytest.raises(InvalidInputError, match="must agree"):
        check_stitch(**{**kw, "T_world_needle": kw["T_world_needle"][:-1]})
    with pytest.raises(InvalidInputError, match="tool_poses"):
        check_stitch(**{**kw, "tool_poses": None})


# ---------------------------------------------------------------------------------------------------------
# The solved stitch geometry (visuoteach.sim.stitch), judged by the same wall distance.


def _arc_in_mandrel(geo, phi, theta):
    return se3.transform_points(T_MS @ geo.T_stitch_needle(phi), NEEDLE.points(theta=np.atleast_1d(theta)))


def test_solved_geometry_passes_both_slots_at_its_milestones():
    entry, exit_ = (DESIGN.slot(k) for k in DESIGN.pairs[PAIR])
    R = DESIGN.outer_radius_m
    tip = NEEDLE.arc_rad
    p_in = _arc_in_mandrel(GEO, GEO.phi_entry, tip)[0]
    p_out = _arc_in_mandrel(GEO, GEO.phi_exit, tip)[0]
    assert np.hypot(*p_in[:2]) == pytest.approx(R, abs=1e-9) and np.hypot(*p_out[:2]) == pytest.approx(R, abs=1e-9)
    assert entry.contains(se3.transform_points(se3.inv(entry.T_mandrel_slot), p_in)[None], NEEDLE.wire_radius_m)[0]
    assert exit_.contains(se3.transform_points(se3.inv(exit_.T_mandrel_slot), p_out)[None], NEEDLE.wire_radius_m)[0]
    # Before the insertion the tip is still out; after the pull the tail is out.
    assert np.hypot(*_arc_in_mandrel(GEO, GEO.phi_start, tip)[0, :2]) > R
    assert np.hypot(*_arc_in_mandrel(GEO, GEO.phi_pulled, 0.0)[0, :2]) > R
    # At the handover both nominal grasp points are clear of the surface by more than a millimetre.
    grasps = _arc_in_mandrel(GEO, GEO.phi_release, [NEEDLE.grasp_angle_rad, np.pi - NEEDLE.grasp_angle_rad])
    assert np.all(wall_distance(DESIGN, grasps, reach_m=0.01) > 1e-3)


def test_solved_height_maximises_the_clearance():
    circle = NEEDLE.points(2000, theta=np.linspace(0, 2 * np.pi, 2000))

    def clearance(dh):
        T = GEO.T_stitch_needle(0.0)
        T[2, 3] += dh
        return wall_distance(DESIGN, se3.transform_points(T_MS @ T, circle)).min() - NEEDLE.wire_radius_m

    c0 = clearance(0.0)
    assert c0 == pytest.approx(GEO.clearance_m, abs=2e-6) and c0 > 0.1e-3
    assert clearance(-5e-5) < c0 and clearance(5e-5) < c0
    # The tilt (how steeply the drivers' shafts rise) costs clearance.
    tilts = np.radians([0.0, 20.0, 40.0])
    c = [solve_stitch_geometry(DESIGN, NEEDLE, t).clearance_m for t in tilts]
    assert c[0] > c[1] > c[2] > 0


def test_a_needle_too_small_for_the_slots_is_refused():
    # 2 mm across cannot reach from one slot to the other (their near edges are 3 mm apart).
    with pytest.raises(InvalidInputError, match=r"cannot pass|misses"):
        solve_stitch_geometry(DESIGN, NeedleSpec(radius_m=0.001))


AXIAL = MandrelDesign.regular(pair_direction="axial", slot_length_m=0.006, slot_width_m=0.003, pair_spacing_m=0.006)


def test_wall_distance_over_slots_across_the_axis_matches_sampled_oracle(rng):
    # An axial pair's slots run around the circumference: their side walls are the planes z = z_s +- hw.
    s = AXIAL.slot(AXIAL.pairs[2][0])
    a = np.arctan2(s.T_mandrel_slot[1, 2], s.T_mandrel_slot[0, 2])
    z0, hw = s.T_mandrel_slot[2, 3], s.width_m / 2
    R, Ri, step = AXIAL.outer_radius_m, AXIAL.outer_radius_m - AXIAL.wall_m, 2e-5
    pts = []
    zz = np.arange(z0 - 3e-3, z0 + 3e-3, step)
    for rc in (R, Ri):  # the two surfaces, outside the slot's strip
        ang = np.arange(a - 0.15, a + 0.15, step / rc)
        A, Z = np.meshgrid(ang, zz[np.abs(zz - z0) >= hw])
        pts.append(np.column_stack([rc * np.cos(A.ravel()), rc * np.sin(A.ravel()), Z.ravel()]))
    for zs in (z0 - hw, z0 + hw):  # the side walls
        ang = np.arange(a - 0.15, a + 0.15, step / R)
        A, Rho = np.meshgrid(ang, np.arange(Ri, R, step))
        pts.append(
            np.column_stack([Rho.ravel() * np.cos(A.ravel()), Rho.ravel() * np.sin(A.ravel()), np.full(A.size, zs)])
        )
    tree = cKDTree(np.concatenate(pts))
    n = 3000
    rho = rng.uniform(10.4e-3, 12.6e-3, n)
    ang = a + rng.uniform(-0.05, 0.05, n)
    z = z0 + rng.uniform(-2.5e-3, 2.5e-3, n)
    q = np.column_stack([rho * np.cos(ang), rho * np.sin(ang), z])
    d = wall_distance(AXIAL, q, reach_m=0.001)
    oracle, _ = tree.query(q)
    inside = (rho >= Ri) & (rho <= R) & (np.abs(z - z0) >= hw)
    oracle = np.where(inside, -oracle, oracle)
    ok = np.abs(oracle) < 0.9e-3
    assert ok.sum() > 1000 and (oracle[ok] < 0).sum() > 100 and (oracle[ok] > 0).sum() > 100
    np.testing.assert_array_equal(np.sign(d[ok]), np.sign(oracle[ok]))
    assert np.abs(d[ok] - oracle[ok]).max() < 3e-5  # the oracle's sampling is 20 um


def test_axial_stitch_geometry_passes_both_slots_with_clearance():
    geo = solve_stitch_geometry(AXIAL, NEEDLE, 0.0)
    assert geo.clearance_m > 0.5e-3  # 3 mm slots: over twice the circumferential design's
    T_ms = AXIAL.T_mandrel_stitch(5)
    for phi, slot_id in ((geo.phi_entry, AXIAL.pairs[5][0]), (geo.phi_exit, AXIAL.pairs[5][1])):
        tip = se3.transform_points(T_ms @ geo.T_stitch_needle(phi), NEEDLE.tip)
        slot = AXIAL.slot(slot_id)
        assert slot.contains(se3.transform_points(se3.inv(slot.T_mandrel_slot), tip)[None], NEEDLE.wire_radius_m)[0]


def test_arc_clearance_of_a_placement_is_the_clearance_it_was_planned_with():
    """The design alone judges a needle path: swept through the slots at the placement solved for the most
    clearance, and at the person's visible plan, the wire keeps the clearance each placement computed on
    its full circle; moved 0.4 mm outwards, the visible plan goes into the wall. And the learnt
    reference of a task is checked the same way, per primitive that moves the needle."""
    from types import SimpleNamespace

    from visuoteach.control.reference import PrimitiveReference, TaskReference, ToolTrack
    from visuoteach.experiments.session import SEWING_ROLES
    from visuoteach.experiments.stitch_refinement import reference_clearance
    from visuoteach.sim.stitch import plan_visible_stitch
    from visuoteach.vision.mandrel_wall import arc_clearance
    from visuoteach.vision.sewing import load_sewing_objects

    design, needle = load_sewing_objects()
    paths = {}
    for name, plan in (("solved", solve_stitch_geometry), ("visible", plan_visible_stitch)):
        g = plan(design, needle, pair_index=0)
        phi = np.linspace(g.phi_start, g.phi_pulled, 400)
        paths[name] = design.T_mandrel_stitch(0) @ g.T_stitch_needle(phi)
        clearance, k, theta = arc_clearance(design, needle, paths[name])
        assert clearance == pytest.approx(g.clearance_m, abs=0.01e-3), name
        assert 0 <= k < len(phi) and 0.0 <= theta <= needle.arc_rad
    assert arc_clearance(design, needle, paths["solved"])[0] > 2 * arc_clearance(design, needle, paths["visible"])[0]
    shifted = se3.make(None, 0.4e-3 * design.T_mandrel_stitch(0)[:3, 2]) @ paths["visible"]  # outwards
    assert arc_clearance(design, needle, shifted)[0] < 0.0
    far = se3.make(None, [0.1, 0.0, 0.0]) @ paths["solved"]  # nowhere near the mandrel
    assert arc_clearance(design, needle, far)[1] is None

    t = np.linspace(0.0, 2.0, 400)
    reference = TaskReference(
        (
            PrimitiveReference("insert", (ToolTrack("A", t, paths["visible"], frame="mandrel", target="needle"),)),
            PrimitiveReference("away", (ToolTrack("A", t, far, frame="mandrel", target="needle"),)),
            PrimitiveReference("tool", (ToolTrack("A", t, paths["visible"], frame="mandrel"),)),  # not the needle
        )
    )
    session = SimpleNamespace(roles=SEWING_ROLES, design=design, needle=needle)
    margin = reference_clearance(session, reference)
    assert set(margin) == {"insert", "away"}
    assert margin["insert"] == pytest.approx(0.265e-3, abs=0.01e-3)
    assert margin["away"] == SewingTolerances().reach_m
