"""The sewing objects: needle arc, grasp transform, mandrel slots and stitch frames."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.sewing import MandrelDesign, NeedleSpec, load_sewing_objects


def test_packaged_objects():
    design, needle = load_sewing_objects()
    assert needle.radius_m == pytest.approx(0.004) and needle.arc_rad == pytest.approx(np.pi)
    assert len(design.slots) == 48 and len(design.pairs) == 24
    assert design.outer_radius_m == pytest.approx(0.012)


def test_needle_geometry_and_grasp():
    needle = NeedleSpec()
    pts = needle.points(5)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 0.004)
    np.testing.assert_allclose(needle.tip, [-0.004, 0.0, 0.0], atol=1e-15)
    T = needle.T_tool_needle()
    grasp = needle.points(theta=np.array([needle.grasp_angle_rad]))[0]
    # The grasp point is at the jaws (tool origin) and the wire crosses them along tool y.
    np.testing.assert_allclose(se3.transform_points(T, grasp), 0.0, atol=1e-15)
    tangent = np.array([-np.sin(needle.grasp_angle_rad), np.cos(needle.grasp_angle_rad), 0.0])
    np.testing.assert_allclose(T[:3, :3] @ tangent, [0.0, 1.0, 0.0], atol=1e-15)


def test_slots_on_surface_and_stitch_frames():
    d = MandrelDesign.regular()
    for s in d.slots:
        p = s.T_mandrel_slot[:3, 3]
        assert np.hypot(p[0], p[1]) == pytest.approx(d.outer_radius_m)
        np.testing.assert_allclose(s.T_mandrel_slot[:3, 2], np.append(p[:2], 0) / d.outer_radius_m, atol=1e-12)
    for k, (a, b) in enumerate(d.pairs):
        T = d.T_mandrel_stitch(k)
        pa, pb = d.slots[a].T_mandrel_slot[:3, 3], d.slots[b].T_mandrel_slot[:3, 3]
        # Entry and exit lie along -x and +x of the stitch frame, symmetric, just below its surface plane.
        qa, qb = se3.transform_points(se3.inv(T), np.stack([pa, pb]))
        assert qa[0] < 0 < qb[0] and qa[0] == pytest.approx(-qb[0])
        assert np.linalg.norm(pb - pa) == pytest.approx(2 * d.outer_radius_m * np.sin(0.005 / 0.024), rel=1e-9)
        np.testing.assert_allclose(qa[1:], qb[1:], atol=1e-12)
        assert d.slots[a].contains(np.zeros((1, 3)))[0]
    assert not d.slots[0].contains(np.array([[0.0, 0.0011, 0.0]]))[0]


def test_bad_designs():
    with pytest.raises(InvalidInputError, match="overlap"):
        MandrelDesign.regular(pair_spacing_m=0.001)
    with pytest.raises(InvalidInputError, match="does not fit"):
        MandrelDesign.regular(rings_z_m=(0.029,))
    with pytest.raises(InvalidInputError, match="unknown keys"):
        MandrelDesign.from_yaml({"radius": 1})


def test_axial_pairs_and_the_packaged_design():
    d = MandrelDesign.regular(pair_direction="axial", slot_length_m=0.006, slot_width_m=0.003, pair_spacing_m=0.006)
    for k, (a, b) in enumerate(d.pairs):
        Ta, Tb = d.slots[a].T_mandrel_slot, d.slots[b].T_mandrel_slot
        # One behind the other along the axis, the entry towards +z; long sides around the circumference.
        np.testing.assert_allclose(Ta[:3, 2], Tb[:3, 2], atol=1e-12)
        assert Ta[2, 3] - Tb[2, 3] == pytest.approx(0.006)
        assert abs(Ta[2, 0]) < 1e-12 and Ta[:3, 1] @ [0, 0, 1] == pytest.approx(1.0)
        T = d.T_mandrel_stitch(k)
        np.testing.assert_allclose(T[:3, 0], [0.0, 0.0, -1.0], atol=1e-12)  # entry to exit
        np.testing.assert_allclose(T[:3, 2], Ta[:3, 2], atol=1e-12)
    with pytest.raises(InvalidInputError, match="overlap"):
        MandrelDesign.regular(pair_direction="axial", slot_length_m=0.012)  # neighbours around a ring touch
    with pytest.raises(InvalidInputError, match="pair_direction"):
        MandrelDesign.regular(pair_direction="diagonal")
    design, _ = load_sewing_objects()
    assert np.abs(design.T_mandrel_stitch(0)[2, 0]) == pytest.approx(1.0)  # the packaged design is axial


def test_flipped_grasp_holds_the_needle_from_the_other_side():
    needle = NeedleSpec()
    th = np.pi - needle.grasp_angle_rad
    T, F = needle.T_tool_needle(th), needle.T_tool_needle(th, flipped=True)
    grasp = needle.points(theta=np.array([th]))[0]
    np.testing.assert_allclose(se3.transform_points(F, grasp), 0.0, atol=1e-15)  # still at the jaws
    np.testing.assert_allclose(F[:3, 2], -T[:3, 2], atol=1e-15)  # the needle's axis against the shaft
    np.testing.assert_allclose(F[:3, 3], T[:3, 3], atol=1e-15)  # its centre on the same side of the jaws
    tangent = np.array([-np.sin(th), np.cos(th), 0.0])
    assert abs(F[:3, :3] @ tangent @ [0.0, 1.0, 0.0]) == pytest.approx(1.0)  # the wire crosses the jaws
