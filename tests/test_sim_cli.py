"""``visuoteach sim snapshot`` and ``visuoteach sim info``."""

from __future__ import annotations

import cv2

from visuoteach.cli import main


def test_snapshot_writes_the_stereo_pair_and_an_overview(tmp_path, capsys):
    assert main(["sim", "snapshot", "-o", str(tmp_path / "snap")]) == 0
    shapes = {n: cv2.imread(str(tmp_path / "snap" / f"{n}.png")).shape for n in ("left", "right", "overview")}
    assert shapes == {"left": (480, 640, 3), "right": (480, 640, 3), "overview": (720, 960, 3)}
    assert "wrote" in capsys.readouterr().out


def test_info_lists_arms_tools_and_marker_ids(capsys):
    assert main(["sim", "info", "--variant", "demonstration"]) == 0
    out = capsys.readouterr().out
    assert "driver_a" in out and "[0, 1, 2, 3, 4]" in out and "[10, 11, 12, 13, 14, 15, 16, 17]" in out
    assert "baseline 100 mm" in out and "fx 620 px" in out
