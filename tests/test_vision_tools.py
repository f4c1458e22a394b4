"""Tool bodies and the tool file: prism geometry, ids, round trip, and errors that name the field."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.errors import DataNotFoundError, InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision import CameraModel, StereoRig
from visuoteach.vision.tools import PrismSpec, load_tools, prism_markers, save_tools


def test_default_sewing_tools():
    tools = load_tools()
    assert set(tools) == {"driver_a", "driver_b", "mandrel"}
    assert [t.prism.faces for t in tools.values()] == [5, 5, 8]
    all_ids = np.concatenate([t.ids for t in tools.values()])
    assert len(set(all_ids.tolist())) == len(all_ids) == 18
    assert tools["driver_a"].prism.marker_size_m == pytest.approx(0.010)


@pytest.mark.parametrize("faces", [5, 8])
def test_prism_geometry(faces):
    spec = PrismSpec(faces=faces, marker_size_m=0.010, quiet_zone_m=0.001, ids=tuple(range(faces)))
    markers = prism_markers(spec)
    a = spec.apothem_m
    for k, m in enumerate(markers):
        c = m.corners_body()
        # Square of the marker's side, in the plane of its face, centred on the face.
        sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
        np.testing.assert_allclose(sides, 0.010, atol=1e-12)
        normal = m.T_body_marker[:3, 2]
        np.testing.assert_allclose(c @ normal, a, atol=1e-12)
        phi = 2 * np.pi * k / faces
        np.testing.assert_allclose(normal, [np.cos(phi), np.sin(phi), 0.0], atol=1e-12)
        # OpenCV corner order: clockwise seen from outside the face (normal towards the viewer).
        cross = np.cross(c[1] - c[0], c[3] - c[0])
        assert cross @ normal < 0
        # The marker fits its face: corners within the face half-width around the prism.
        tangent = m.T_body_marker[:3, 0]
        assert np.all(np.abs(c @ tangent) <= spec.face_width_m / 2 + 1e-12)
    # Adjacent faces meet at the polygon's edge: the face width is the polygon side.
    np.testing.assert_allclose(2 * a * np.tan(np.pi / faces), spec.face_width_m)


def test_round_trip(tmp_path):
    tools = load_tools()
    path = tmp_path / "tools.yaml"
    save_tools(tools, path)
    again = load_tools(path)
    for name, t in tools.items():
        np.testing.assert_allclose(again[name].corners_tool(), t.corners_tool(), atol=1e-12)
        np.testing.assert_allclose(again[name].frames["flange"], t.frames["flange"], atol=1e-12)


def test_general_layout_and_corners_in_tool_frame(tmp_path):
    path = tmp_path / "custom.yaml"
    path.write_text(
        "tools:\n  probe:\n    dictionary: DICT_4X4_50\n    markers:\n"
        "      - {id: 30, size_m: 0.02, T_body_marker: {translation: [0, 0, 0.01], quat_xyzw: [0, 0, 0, 1]}}\n"
        "    T_tool_body: {translation: [0.1, 0, 0]}\n"
    )
    probe = load_tools(path)["probe"]
    np.testing.assert_allclose(
        probe.corners_tool()[0],
        [[0.09, 0.01, 0.01], [0.11, 0.01, 0.01], [0.11, -0.01, 0.01], [0.09, -0.01, 0.01]],
    )
    assert probe.marker_index(30) == 0
    with pytest.raises(KeyError):
        probe.marker_index(31)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("tools: {}", "non-empty 'tools'"),
        ("tools:\n  a: {dictionary: DICT_4X4_50}", "exactly one of 'prism' or 'markers'"),
        ("tools:\n  a: {dictionary: X, prism: {faces: 5, ids: [0,1,2,3,4]}}", "tools.a.dictionary"),
        ("tools:\n  a: {dictionary: DICT_4X4_50, prism: {faces: 5, ids: [0,1,2]}}", "5 faces need 5 ids"),
        ("tools:\n  a: {dictionary: DICT_4X4_50, prism: {ids: [0,1,2]}}", "missing field 'faces'"),
        (
            "tools:\n  a: {dictionary: DICT_4X4_50, prism: {faces: 3, ids: [0,1,2], marker_size_m: -1}}",
            "marker_size_m",
        ),
        (
            "tools:\n  a: {dictionary: DICT_4X4_50, prism: {faces: 3, ids: [0,1,2]}, T_tool_body: {translation: [1]}}",
            "T_tool_body",
        ),
        (
            "tools:\n  a: {dictionary: DICT_4X4_50, prism: {faces: 3, ids: [0,1,2]}}\n"
            "  b: {dictionary: DICT_4X4_50, prism: {faces: 3, ids: [2,3,4]}}",
            "marker 2 of DICT_4X4_50 is on both a and b",
        ),
        ("tools: [unclosed", "not valid YAML"),
    ],
)
def test_malformed_tool_files(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InvalidInputError, match=r"bad\.yaml") as info:
        load_tools(path)
    assert message in str(info.value)


def test_missing_tool_file(tmp_path):
    with pytest.raises(DataNotFoundError):
        load_tools(tmp_path / "nope.yaml")


def test_camera_projection_matches_pinhole():
    cam = CameraModel.ideal(600.0, (640, 480))
    px = cam.project([[0.01, -0.02, 0.3]])
    np.testing.assert_allclose(px, [[319.5 + 600 * 0.01 / 0.3, 239.5 - 600 * 0.02 / 0.3]])
    np.testing.assert_allclose(cam.undistort_pixels(px), px, atol=1e-9)
    rig = StereoRig(cam, cam, se3.make(None, [-0.1, 0.0, 0.0]))
    assert rig.baseline_m == pytest.approx(0.1)
    left, right = rig.project([[0.0, 0.0, 0.3]])
    assert left[0, 0] - right[0, 0] == pytest.approx(600 * 0.1 / 0.3)
    with pytest.raises(InvalidInputError):
        CameraModel(np.eye(3) * 0, np.zeros(5), (640, 480))
