"""``visuoteach track``: a rendered stereo sequence (image folders, a video pair) into a recording; one-line
errors for bad rig and tool files, unreadable videos and mismatched image sizes."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from test_vision_track import RIG, TOOLS, truth_pose, write_sequence
from visuoteach.cli import main
from visuoteach.demo.recording import read_recording
from visuoteach.geometry import se3
from visuoteach.vision import CameraModel, StereoRig
from visuoteach.vision.rigfile import save_rig

N = 12


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_track")
    left, right = write_sequence(d, ["driver_a", "mandrel"], n=N)
    save_rig(RIG, d / "rig.yaml")
    return d, left, right


def _run(capsys, argv):
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _one_line_error(capsys, argv):
    code, _, err = _run(capsys, argv)
    assert code == 1, err
    err = err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("visuoteach: error:"), err
    return err


def _args(files, out, **over):
    d, left, right = files
    a = {"--rig": str(d / "rig.yaml"), "--left": str(left), "--right": str(right), "-o": str(out)}
    a.update(over)
    argv = ["track"]
    for k, v in a.items():
        if v is not None:
            argv += [k, v]
    return [*argv, "--rate-hz", "30", "--threads", "1"]


def test_track_folders_writes_the_recording_and_the_table(files, tmp_path, capsys):
    out = tmp_path / "poses.mcap"
    code, text, err = _run(capsys, [*_args(files, out), "--tool", "driver_a", "--tool", "mandrel"])
    assert code == 0, err
    assert f"wrote {out}: {N} stereo pairs over {(N - 1) / 30:.3f} s" in text
    demo = read_recording(out)
    assert demo.metadata["rig"].endswith("rig.yaml") and demo.metadata["tools"] == ["driver_a", "mandrel"]
    for name in ("driver_a", "mandrel"):
        row = re.search(rf"^{name}\s+\S\s+(\d+)/{N} \(([0-9.]+) %\)\s+\S\s+([0-9.]+) %\s+\S\s+([0-9.]+) %\s+\S\s+"
                        r"([0-9.]+) px", text, flags=re.M)  # fmt: skip
        assert row, text
        n_pose, det, trk, rms = int(row.group(1)), float(row.group(3)), float(row.group(4)), float(row.group(5))
        assert n_pose == len(demo.times[name]) >= N - 1
        assert det + trk == pytest.approx(100.0, abs=0.15)
        assert 0.0 < rms < 1.0
        k = np.round(demo.times[name] * 30).astype(int)
        truth = np.stack([truth_pose(name, i) for i in k])
        body = TOOLS[name].T_tool_body
        assert np.max(se3.translation_distance(demo.poses[name] @ body, truth @ body)) < 1e-3
    assert "fewer than two pairs" not in text


def test_tools_not_in_view_are_reported(files, tmp_path, capsys):
    code, text, err = _run(capsys, [*_args(files, tmp_path / "p.mcap"), "--max-frames", "3"])
    assert code == 0, err
    assert re.search(r"^driver_b\s+\S\s+0/3 \(0\.0 %\)", text, flags=re.M), text
    assert "seen in fewer than two pairs (left out of the recording's tools): driver_b" in text
    assert read_recording(tmp_path / "p.mcap").metadata["unseen_tools"] == ["driver_b"]


def test_track_video_files(files, tmp_path, capsys):
    _d, left, right = files
    for side, folder in (("left", left), ("right", right)):
        w = cv2.VideoWriter(str(tmp_path / f"{side}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
        assert w.isOpened()
        for f in sorted(folder.iterdir()):
            w.write(cv2.imread(str(f)))
        w.release()
    out = tmp_path / "v.mcap"
    argv = _args(files, out, **{"--left": str(tmp_path / "left.avi"), "--right": str(tmp_path / "right.avi")})
    code, _text, err = _run(capsys, [*argv, "--tool", "driver_a"])
    assert code == 0, err
    demo = read_recording(out)
    k = np.round(demo.times["driver_a"] * 30).astype(int)
    assert len(k) >= N - 2  # JPEG compression costs a frame at most
    truth = np.stack([truth_pose("driver_a", i) for i in k])
    body = TOOLS["driver_a"].T_tool_body
    assert np.median(se3.translation_distance(demo.poses["driver_a"] @ body, truth @ body)) < 0.5e-3


def test_rig_file_errors(files, tmp_path, capsys):
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--rig": str(tmp_path / "none.yaml")}))
    assert "rig file" in err and "none.yaml not found" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML 1.2\n---\nK1: [unclosed\n")
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--rig": str(bad)}))
    assert "bad.yaml" in err and "not a readable OpenCV FileStorage" in err
    fs = cv2.FileStorage(str(tmp_path / "nok.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_size", np.array([640, 480]))
    fs.release()
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--rig": str(tmp_path / "nok.yaml")}))
    assert "nok.yaml" in err and "image_size" in err
    assert not (tmp_path / "o").exists()


def test_tool_file_errors(files, tmp_path, capsys):
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--tools": str(tmp_path / "t.yaml")}))
    assert "tool file" in err and "t.yaml not found" in err
    bad = tmp_path / "tools.yaml"
    bad.write_text("version: 1\ntools:\n  x:\n    dictionary: DICT_4X4_50\n    prism: {faces: 5}\n")
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--tools": str(bad)}))
    assert "tools.yaml" in err and "prism" in err
    bad.write_text("tools: [1, 2\n")
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--tools": str(bad)}))
    assert "tools.yaml" in err and "not valid YAML" in err
    err = _one_line_error(capsys, [*_args(files, tmp_path / "o"), "--tool", "scalpel"])
    assert "--tool scalpel: no such tool" in err and "driver_a" in err


def test_image_errors(files, tmp_path, capsys):
    _d, _left, right = files
    small = tmp_path / "small"
    small.mkdir()
    for f in sorted(right.iterdir()):
        cv2.imwrite(str(small / f.name), cv2.resize(cv2.imread(str(f)), (320, 240)))
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--right": str(small)}))
    assert "left images are 640x480 but right images 320x240" in err
    cam = CameraModel.ideal(300.0, (320, 240))
    save_rig(StereoRig(cam, cam, RIG.T_right_left), tmp_path / "rig320.yaml")
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--rig": str(tmp_path / "rig320.yaml")}))
    assert "images are 640x480 but rig" in err and "rig320.yaml was calibrated at 320x240" in err
    for side in ("l", "r"):
        (tmp_path / f"{side}.avi").write_bytes(b"not a video at all" * 100)
    err = _one_line_error(
        capsys, _args(files, tmp_path / "o", **{"--left": str(tmp_path / "l.avi"), "--right": str(tmp_path / "r.avi")})
    )
    assert "l.avi" in err and "cannot be opened by cv2.VideoCapture" in err
    err = _one_line_error(capsys, _args(files, tmp_path / "o", **{"--left": str(tmp_path / "l.avi")}))
    assert "must both be folders or both video files" in err
    (tmp_path / "exists.mcap").mkdir()
    err = _one_line_error(capsys, _args(files, tmp_path / "exists.mcap"))
    assert "already exists" in err
    assert not (tmp_path / "o").exists()


def test_pairing_by_timestamp(files, tmp_path, capsys):
    """--tolerance-s pairs the two folders by capture time (here 1/30 s apart, the same in both)."""
    argv = [*_args(files, tmp_path / "ts.mcap"), "--tolerance-s", "0.005", "--tool", "driver_a", "--max-frames", "4"]
    code, text, err = _run(capsys, argv)
    assert code == 0, err
    assert "4 stereo pairs over 0.100 s" in text
    # Not a terminal (captured): plain progress lines with the elapsed time, the stage and its last count.
    assert re.search(r"^\[\s*\d+\.\d s\] tracking stereo pairs \(0/4\)$", text, flags=re.M), text
    assert re.search(r"^\[\s*\d+\.\d s\] tracking stereo pairs: 4/4$", text, flags=re.M), text
    np.testing.assert_allclose(read_recording(tmp_path / "ts.mcap").times["driver_a"], np.arange(4) / 30)


@pytest.mark.slow
def test_a_killed_track_leaves_a_recording_that_reads_up_to_its_last_chunk(files, tmp_path):
    """``visuoteach track`` killed (SIGKILL) mid-run, before driver_b was ever seen: the file holds whole
    chunks and a cut-off tail; it reads up to its last complete chunk, driver_b named as unseen."""
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import time

    from test_demo_recording import chunk_spans

    d, left, right = files
    # A long stream: the 12 rendered pairs over and over (tracking them takes far longer than the kill).
    long_left, long_right = tmp_path / "L", tmp_path / "R"
    for src, dst in ((left, long_left), (right, long_right)):
        dst.mkdir()
        frames = sorted(src.iterdir())
        for k in range(240):
            shutil.copy(frames[k % len(frames)], dst / f"frame_{k:04d}.png")
    out = tmp_path / "killed.mcap"
    argv = [sys.executable, "-m", "visuoteach", "track", "--rig", str(d / "rig.yaml"), "--left", str(long_left),
            "--right", str(long_right), "-o", str(out), "--rate-hz", "10", "--threads", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        # Chunks close every second of recorded time, 10 pairs at 10 Hz: wait for three, then kill.
        for _ in range(6000):
            if proc.poll() is not None or (out.exists() and len(chunk_spans(out.read_bytes())) >= 3):
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    demo = read_recording(out)
    assert demo.truncated
    assert demo.tools == ("driver_a", "mandrel") and demo.metadata["unseen_tools"] == ["driver_b"]
    n = len(demo.times["driver_a"])
    assert 20 <= n < 240
    # What survives is the stream's prefix, pair by pair, at 10 Hz.
    np.testing.assert_allclose(demo.times["driver_a"], np.arange(n) / 10, atol=1e-9)


def test_track_takes_its_cameras_rig_and_tools_from_a_cell_file(files, tmp_path, capsys):
    import yaml

    d, left, right = files
    cell = tmp_path / "cell.yaml"
    doc = {
        "cameras": {"rig": str(d / "rig.yaml"), "left": str(left), "right": str(right), "rate_hz": 30},
        "robots": {"A": {"adapter": "bus", "arm": "iiwa14", "tool": "driver_a", "base": {"xyz_m": [0, 0, 0]}}},
        "roles": {"holders": {"A": "driver_a"}, "task_frame": "mandrel"},
    }
    cell.write_text(yaml.safe_dump(doc))
    out = tmp_path / "poses.mcap"
    argv = ["track", "--cell", str(cell), "-o", str(out), "--tool", "driver_a", "--threads", "1"]
    code, text, err = _run(capsys, argv)
    assert code == 0, err
    assert f"wrote {out}: {N} stereo pairs over {(N - 1) / 30:.3f} s" in text
    demo = read_recording(out)
    assert demo.metadata["cell"] == str(cell) and len(demo.times["driver_a"]) >= N - 1
    code, _, err = _run(capsys, ["track", "--cell", str(cell), "--rig", str(d / "rig.yaml"), "-o", f"{out}2"])
    assert code == 2 and len(err.strip().splitlines()) == 1  # a usage error
    assert "--cell gives the cameras, rig and tools: not with --rig" in err
    cell.write_text(cell.read_text().replace("iiwa14", "iiwa7"))
    err = _one_line_error(capsys, ["track", "--cell", str(cell), "-o", f"{out}3"])
    assert "robots.A.arm: unknown arm type 'iiwa7'" in err
