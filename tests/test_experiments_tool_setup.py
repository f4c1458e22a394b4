"""The set-up calibrates the tools as made (world ``tools``) and hands the result to a second session."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from visuoteach.errors import InvalidInputError
from visuoteach.experiments.session import (
    WEBCAM_BOARD_VIEWS,
    CellCalibration,
    CellSetup,
    calibrate,
    calibrate_tools,
    open_cell,
)
from visuoteach.sim.toolerrors import true_tools
from visuoteach.sim.world import World
from visuoteach.vision.toolcal import compare_layouts
from visuoteach.vision.tools import default_tools_path, load_tools


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A robots cell whose tools are made with errors, its rig and tools calibrated by the set-up's step."""
    setup = CellSetup(seed=3, calibration_views=6, world=World.parse("ideal+tools"), tool_views=32)
    session = open_cell(setup)
    work = tmp_path_factory.mktemp("setup")
    calibrate(session, setup, work)
    yield session, work
    session.close()


def test_the_set_up_recovers_a_tool_as_made_and_writes_its_file(calibrated):
    session, work = calibrated
    truths = true_tools(session.harness.cell.spec)
    files = load_tools(default_tools_path())
    written = load_tools(work / "tools.yaml")
    assert set(session.tool_calibrations) == set(session.tools) == {"driver_a", "driver_b", "mandrel"}
    for name, truth in truths.items():
        tr, rot, _ = compare_layouts(session.tools[name], truth)
        file_tr, file_rot, _ = compare_layouts(files[name], truth)
        # The tool file's faces are 0.1-0.5 mm / 0.3-1.4 deg off the tool as made; the calibrated ones are
        # within the 0.05 mm and close to its 0.1 deg.
        assert tr.max() < 0.05e-3 and np.degrees(rot.max()) < 0.15, name
        assert file_tr.max() > 3 * tr.max() and file_rot.max() > 3 * rot.max(), name
        report = session.tool_calibrations[name]
        assert report["views"] == 32 and report["frames"] >= 24 and report["rms_px"] < 0.2, report
        assert np.allclose(written[name].T_tool_marker(), session.tools[name].T_tool_marker(), atol=1e-9), name
    doc = yaml.safe_load((work / "tools.yaml").read_text())
    assert set(doc) >= {"tools"} and all("corrections" in str(doc["tools"][n]) for n in truths)


def test_a_second_session_starts_from_the_calibration(calibrated):
    session, _ = calibrated
    cal = session.calibration()
    assert set(cal.tools) == set(session.tools) and cal.rig is session.rig
    other = open_cell(CellSetup(seed=3, world=World.parse("ideal+tools")), "demonstration")
    try:
        assert other.rig is None
        CellCalibration(
            cal.rig, None, {"driver_a": cal.tools["driver_a"]}, {"driver_a": cal.tool_reports["driver_a"]}
        ).apply(other)
        assert other.rig is session.rig and set(other.tool_calibrations) == {"driver_a"}
        assert np.array_equal(other.tools["driver_a"].T_tool_marker(), session.tools["driver_a"].T_tool_marker())
        assert not np.array_equal(other.tools["driver_b"].T_tool_marker(), session.tools["driver_b"].T_tool_marker())
        # By default only what is not calibrated yet is calibrated: nothing is done twice.
        done = calibrate_tools(other, 16, seed=4)
        assert set(done) == {"driver_b", "mandrel"} and set(other.tool_calibrations) == set(other.tools)
    finally:
        other.close()
    with pytest.raises(InvalidInputError, match="no tool"):
        CellCalibration(session.rig, tools={"spoon": session.tools["driver_a"]}).apply(session)


def test_tool_and_board_views_follow_the_world_and_bad_counts_are_refused():
    assert CellSetup().tool_calibration_views == 0
    assert CellSetup(world=World.parse("ideal+tools")).tool_calibration_views == 48
    assert CellSetup(world=World.realistic(), tool_views=0).tool_calibration_views == 0
    with pytest.raises(InvalidInputError, match="tool_views"):
        CellSetup(tool_views=3)
    # The webcam model's rig needs more board pairs than the ideal camera's.
    assert CellSetup(calibration_views=8).board_views == 8
    assert CellSetup(calibration_views=8, world=World.parse("ideal+camera")).board_views == WEBCAM_BOARD_VIEWS
    assert CellSetup(calibration_views=40, world=World.realistic()).board_views == 40


def test_a_cell_that_cannot_show_its_tools_says_how_to_calibrate_them(calibrated):
    session, _ = calibrated
    harness = session.harness
    try:
        session.harness = object()
        with pytest.raises(InvalidInputError, match="calibrate-tool"):
            calibrate_tools(session, 16)
    finally:
        session.harness = harness
