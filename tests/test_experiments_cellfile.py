"""The cell file: a real cell described once (cameras, robots and their adapters, tools, roles), read and
checked with one-line errors, and the registration written beside its robots."""

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from visuoteach.bus.robots.settings import BusRobotSettings, LbrFriSettings
from visuoteach.control.registration import save_registration
from visuoteach.errors import DataNotFoundError, InvalidInputError
from visuoteach.experiments.cellfile import load_cell
from visuoteach.geometry import se3
from visuoteach.vision.camera import CameraModel, StereoRig
from visuoteach.vision.rigfile import save_rig

CAM = CameraModel(np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]]), np.zeros(5), (320, 240))


def _cell(tmp_path, **changes) -> dict:
    save_rig(StereoRig(CAM, CAM, se3.make(None, [-0.1, 0.0, 0.0])), tmp_path / "rig.yaml")
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        (tmp_path / side).mkdir(exist_ok=True)
        for i in range(3):
            cv2.imwrite(str(tmp_path / side / f"{i:03d}.png"), rng.integers(0, 255, (240, 320), dtype=np.uint8))
    doc = {
        "version": 1,
        "cameras": {"rig": "rig.yaml", "left": "left", "right": "right", "rate_hz": 30},
        "robots": {
            "A": {"adapter": "lbr_fri", "settings": {"namespace": "/lbr_a"}, "arm": "iiwa14", "tool": "driver_a",
                  "base": {"xyz_m": [0.0, -0.45, 0.0], "rpy_deg": [0, 0, 90]},
                  "home_deg": [0, 30, 0, -90, 0, 60, 0], "expected_error": {"m": 0.005, "deg": 1.0}},
            "B": {"adapter": "lbr_fri", "settings": {"namespace": "/lbr_b", "limit_margin_deg": 2.0}, "arm": "iiwa14",
                  "tool": "driver_b", "base": {"xyz_m": [0.0, 0.45, 0.0], "rpy_deg": [0, 0, -90]}},
            "C": {"adapter": "bus", "arm": "lwr4+", "tool": "mandrel", "base": {"xyz_m": [0.8, 0.0, 0.0]}},
        },
        "roles": {"holders": {"A": "driver_a", "B": "driver_b"}, "fixture": ["C", "mandrel"],
                  "task_frame": "mandrel", "object": "needle", "initial_holder": "driver_a"},
    }  # fmt: skip
    for key, value in changes.items():  # "robots.A.arm": "ur5" sets one field, None deletes it
        *parents, last = key.split(".")
        node = doc
        for p in parents:
            node = node[p]
        if value is None:
            del node[last]
        else:
            node[last] = value
    return doc


def _write(tmp_path, doc) -> str:
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_a_cell_file_gives_its_cameras_robots_tools_and_roles(tmp_path):
    cell = load_cell(_write(tmp_path, _cell(tmp_path)))
    assert cell.roles.holders == {"A": "driver_a", "B": "driver_b"} and cell.roles.fixture == ("C", "mandrel")
    assert cell.roles.object == "needle" and cell.roles.initial_holder == "driver_a"
    a, b, c = cell.robots["A"], cell.robots["B"], cell.robots["C"]
    assert isinstance(a.settings, LbrFriSettings) and a.settings.namespace == "/lbr_a"
    assert b.settings.limit_margin_deg == 2.0 and isinstance(c.settings, BusRobotSettings)
    assert np.allclose(a.T_world_base[:3, 3], [0.0, -0.45, 0.0])
    assert np.allclose(a.T_world_base[:3, :3], Rotation.from_euler("z", 90, degrees=True).as_matrix())
    assert np.allclose(a.q_home, np.radians([0, 30, 0, -90, 0, 60, 0])) and b.q_home is None
    assert a.expected_error == pytest.approx((0.005, np.radians(1.0)))
    layout = cell.layout()
    assert set(layout.T_world_base) == {"A", "B", "C"} and set(layout.q_home) == {"A"}
    assert set(layout.expected_error) == {"A"}
    assert {"driver_a", "driver_b", "mandrel"} <= set(cell.tools())
    assert cell.cameras.load_rig().T_right_left[0, 3] == pytest.approx(-0.1)
    source = cell.open_cameras()
    try:
        assert source.image_size == (320, 240)
        assert source.read() is not None
    finally:
        source.close()
    assert cell.registrations() == {} and cell.stamp_correction is None


def test_a_registration_is_written_beside_the_cell_files_robot_and_read_back(tmp_path):
    path = _write(tmp_path, _cell(tmp_path))
    T = se3.make(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [0.1, 0.2, 0.9])
    save_registration(path, {"B": T})
    cell = load_cell(path)
    assert np.allclose(cell.registrations()["B"], T)
    assert cell.robots["B"].settings.namespace == "/lbr_b" and cell.robots["B"].tool == "driver_b"
    save_registration(path, {"B": np.eye(4)})  # registered again: the new one replaces the old
    assert np.allclose(load_cell(path).registrations()["B"], np.eye(4))


def test_the_latency_estimate_is_written_into_the_cell_file_and_read_with_it(tmp_path):
    from visuoteach.control.latency import LatencyEstimate, save_camera_timing

    path = _write(tmp_path, _cell(tmp_path))
    est = LatencyEstimate(
        stamp_delay_s=0.031,
        std_s=3e-4,
        coarse_delay_s=0.03,
        peak_correlation=0.99,
        n_pairs=200,
        rms_angle_error_rad=1e-3,
    )
    save_camera_timing(path, est, nominal_latency_s=0.1, robot="A", tool="driver_a")
    cell = load_cell(path)
    assert cell.stamp_correction.stamp_delay_s == pytest.approx(0.031)
    assert cell.robots["A"].settings.namespace == "/lbr_a"


BAD = [
    ({"robots.A.arm": "ur5"}, "robots.A.arm: unknown arm type 'ur5'"),
    ({"robots.A.adapter": "fanuc"}, "unknown adapter 'fanuc'"),
    ({"robots.A.settings": {"namespase": "/x"}}, "unknown settings ['namespase']"),
    ({"robots.A.home_deg": [0, 30, 0, -130, 0, 60, 0]}, "robots.A.home_deg: joint 4 at -130.0 deg"),
    ({"robots.A.home_deg": [0, 30]}, "robots.A.home_deg: expected 7 numbers"),
    ({"robots.A.base": {"xyz_m": [0, 0]}}, "robots.A.base.xyz_m: expected 3 numbers"),
    ({"robots.A.colour": "orange"}, "robots.A: unknown field 'colour'"),
    ({"robots.A.tool": "scalpel"}, "roles: robot A holds 'driver_a' in the roles but 'scalpel'"),
    ({"robots.B": None}, "roles: robot 'B' is not in robots"),
    ({"roles.task_frame": "table"}, "roles.task_frame: 'table' is not in the tools file"),
    ({"roles.initial_holder": "driver_c"}, "roles: initial holder 'driver_c' is not a held tool"),
    ({"cameras.left": 0}, "cameras: left and right must both be device indices"),
    ({"cameras.left": 0, "cameras.right": 1}, "cameras: rate_hz, timestamps and tolerance_s apply to recorded"),
    ({"cameras.rate_hz": -5}, "cameras.rate_hz: must be > 0"),
    ({"cameras.rig": None}, "cameras.rig: missing"),
    ({"cameras.exposure": 3}, "cameras: unknown field 'exposure'"),
    ({"version": 2}, "field 'version' is 2"),
    ({"roles": None}, "field 'roles' is missing"),
]


@pytest.mark.parametrize(("change", "message"), BAD, ids=[m.split(":")[0] + f"-{i}" for i, (_, m) in enumerate(BAD)])
def test_a_bad_cell_file_is_one_line_naming_the_field(tmp_path, change, message):
    path = _write(tmp_path, _cell(tmp_path, **change))
    with pytest.raises(InvalidInputError) as exc:
        load_cell(path)
    text = str(exc.value)
    assert message in text and "\n" not in text and str(path) in text


def test_missing_files_are_named(tmp_path):
    with pytest.raises(DataNotFoundError, match="cell file"):
        load_cell(tmp_path / "nowhere.yaml")
    path = _write(tmp_path, _cell(tmp_path, **{"cameras.rig": "gone.yaml"}))
    with pytest.raises(DataNotFoundError, match=r"cameras.rig: .*gone.yaml not found"):
        load_cell(path)
    (tmp_path / "cell.yaml").write_text("cameras: [unclosed\n")
    with pytest.raises(InvalidInputError, match="not valid YAML") as exc:
        load_cell(tmp_path / "cell.yaml")
    assert "\n" not in str(exc.value)
