"""Recording files: round trip, readable by mcap + mcap-ros2-support, crash tolerance, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from visuoteach.demo import ToolEvent
from visuoteach.demo.recording import Recorder, RecordingError, pose_topic, read_recording
from visuoteach.errors import InvalidInputError
from visuoteach.geometry import se3
from visuoteach.vision.records import ToolPose


def _poses(rng, n):
    return se3.make(Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(0, 0.1, (n, 3)))


def _record(path, rng, n=200, dt=0.02, chunk_period_s=1.0):
    TA, TB = _poses(rng, n), _poses(rng, n)
    meta = {"task": "sewing", "initial_states": {"A": "closed", "B": "open"}, "initial_holder": "A", "date": "2026"}
    with Recorder(path, tools=["A", "B"], metadata=meta, chunk_period_s=chunk_period_s) as rec:
        for i in range(n):
            t = 10.0 + i * dt
            rec.write_pose(ToolPose(t, "A", TA[i], "detected"))
            lost = i % 10 == 3
            rec.write_pose(ToolPose(t, "B", None if lost else TB[i], "lost" if lost else "tracked"))
            if i == min(50, n // 2):
                rec.write_event(ToolEvent(t, "B", "closed"))
    return TA, TB


def test_round_trip(tmp_path, rng):
    TA, TB = _record(tmp_path / "d1", rng)
    demo = read_recording(tmp_path / "d1")
    assert demo.tools == ("A", "B") and not demo.truncated
    assert demo.metadata["task"] == "sewing" and demo.initial_holder == "A"
    assert demo.initial_states == {"A": "closed", "B": "open"}
    np.testing.assert_allclose(demo.poses["A"], TA, atol=1e-12)
    keep = np.arange(200) % 10 != 3  # lost samples are omitted
    np.testing.assert_allclose(demo.poses["B"], TB[keep], atol=1e-12)
    np.testing.assert_allclose(demo.times["A"], 10.0 + np.arange(200) * 0.02, atol=1e-9)
    assert demo.events == (ToolEvent(pytest.approx(11.0), "B", "closed"),)
    # The same file through the .mcap path directly.
    assert len(read_recording(tmp_path / "d1" / "d1.mcap").times["B"]) == keep.sum()


def test_readable_by_mcap_ros2(tmp_path, rng):
    TA, _ = _record(tmp_path / "d1", rng, n=20)
    topics: dict[str, list] = {}
    with open(tmp_path / "d1" / "d1.mcap", "rb") as f:
        for _schema, channel, _msg, decoded in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(decoded)
    assert set(topics) == {"/metadata", pose_topic("A"), pose_topic("B"), "/tool_events"}
    assert json.loads(topics["/metadata"][0].data)["tools"] == ["A", "B"]
    p = topics[pose_topic("A")][5]
    assert p.header.frame_id == "cam"
    np.testing.assert_allclose([p.pose.position.x, p.pose.position.y, p.pose.position.z], TA[5, :3, 3])
    q = [p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
    np.testing.assert_allclose(se3.from_quat(q), se3.make(TA[5, :3, :3]), atol=1e-12)
    assert topics["/tool_events"][0].tool == "B" and topics["/tool_events"][0].state == 1
    assert (tmp_path / "d1" / "metadata.yaml").is_file()


def test_truncated_file_loses_at_most_last_chunk(tmp_path, rng):
    _record(tmp_path / "d1", rng, n=500, dt=0.02, chunk_period_s=1.0)  # 10 s: about 10 chunks
    full = read_recording(tmp_path / "d1")
    data = (tmp_path / "d1" / "d1.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    for frac in (0.93, 0.6, 0.31):
        cut.write_bytes(data[: int(len(data) * frac)])
        demo = read_recording(cut)
        assert demo.truncated
        n = len(demo.times["A"])
        # What survives is a prefix, and no more than one chunk (1 s = 50 samples) short of the cut.
        np.testing.assert_array_equal(demo.times["A"], full.times["A"][:n])
        assert n >= frac * 500 - 2 * 50, (frac, n)


def test_crash_without_close_still_loads(tmp_path, rng):
    rec = Recorder(tmp_path / "d2", tools=["A"], metadata={"task": "x"}, chunk_period_s=0.5)
    T = _poses(rng, 100)
    for i in range(100):
        rec.write_pose(ToolPose(i * 0.02, "A", T[i], "detected"))
    # Simulate the process dying: the file is flushed to its last closed chunk, nothing more is written.
    rec._writer.storage.bio.flush()
    demo = read_recording(tmp_path / "d2")
    assert demo.truncated and 70 <= len(demo.times["A"]) < 100
    rec._writer.storage.bio.close()  # what the dead process's exit would have done


def test_bad_input(tmp_path, rng):
    with Recorder(tmp_path / "m", tools=["A", "B"], metadata={}) as rec:
        rec.write_pose(ToolPose(0.0, "A", np.eye(4), "detected"))
        rec.write_pose(ToolPose(0.1, "A", np.eye(4), "detected"))
    with pytest.raises(RecordingError, match=r"m.*tool 'B' is listed in the metadata but has no poses"):
        read_recording(tmp_path / "m")
    with Recorder(tmp_path / "n", tools=["A"]) as rec:
        with pytest.raises(InvalidInputError, match="NaN"):
            rec.write_pose(ToolPose(0.0, "A", np.full((4, 4), np.nan), "detected"))
        with pytest.raises(InvalidInputError, match="unknown tool"):
            rec.write_pose(ToolPose(0.0, "C", np.eye(4), "detected"))
    with pytest.raises(InvalidInputError, match="topic tokens"):
        Recorder(tmp_path / "o", tools=["needle driver"])
    with pytest.raises(InvalidInputError, match="exists"):
        Recorder(tmp_path / "n", tools=["A"])
    with pytest.raises(FileNotFoundError, match="nope"):
        read_recording(tmp_path / "nope")


def test_nan_pose_in_file_is_reported(tmp_path):
    # The Recorder refuses NaN poses; a file written by another tool may still hold one.
    from visuoteach.demo.recording import typestore

    rec = Recorder(tmp_path / "nan", tools=["A"])
    rec.write_pose(ToolPose(0.0, "A", np.eye(4), "detected"))
    ts = typestore()
    T = ts.types
    msg = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=500_000_000), frame_id="cam"
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float("nan"), y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    rec._writer.write(rec._pose_conn["A"], 500_000_000, ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
    rec.close()
    with pytest.raises(RecordingError, match=r"nan: NaN pose for tool 'A' at t=0\.500000 s"):
        read_recording(tmp_path / "nan")


def test_quaternion_of_the_hot_path_matches_scipy(rng):
    from visuoteach.demo.recording import _quat_xyzw

    R = Rotation.random(500, random_state=7).as_matrix()
    R[:4] = Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, 0]]).as_matrix()
    for Ri in R:
        q = np.array(_quat_xyzw(se3.make(Ri)))
        ref = Rotation.from_matrix(Ri).as_quat(canonical=True)
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-12
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), Ri, atol=1e-12)
