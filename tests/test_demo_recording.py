"""Recording files: round trip, readable by mcap + mcap-ros2-support, crash tolerance, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from visuoteach.demo import ToolEvent
from visuoteach.demo.recording import (
    Recorder,
    RecordingError,
    pose_topic,
    quality_topic,
    read_recording,
    read_tool_poses,
)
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
    assert set(topics) == {
        "/metadata", pose_topic("A"), pose_topic("B"), quality_topic("A"), quality_topic("B"), "/tool_events"
    }  # fmt: skip
    assert json.loads(topics["/metadata"][0].data)["version"] == 2
    assert json.loads(topics["/metadata"][0].data)["tools"] == ["A", "B"]
    p = topics[pose_topic("A")][5]
    assert p.header.frame_id == "cam"
    np.testing.assert_allclose([p.pose.position.x, p.pose.position.y, p.pose.position.z], TA[5, :3, 3])
    q = [p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
    np.testing.assert_allclose(se3.from_quat(q), se3.make(TA[5, :3, :3]), atol=1e-12)
    assert topics["/tool_events"][0].tool == "B" and topics["/tool_events"][0].state == 1
    # Our quality message decodes from the schema stored in the file: one per pose written, lost included.
    qa, qb = topics[quality_topic("A")], topics[quality_topic("B")]
    assert len(qa) == len(qb) == 20 and len(topics[pose_topic("B")]) == 18
    assert qa[5].status == 0 and qb[3].status == 2 and qb[4].status == 1  # detected, lost, tracked
    assert (qa[5].stamp.sec, qa[5].stamp.nanosec) == (p.header.stamp.sec, p.header.stamp.nanosec)
    assert np.all(np.isnan(qa[5].covariance)) and qa[5].n_corners == 0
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


def _quality_pose(rng, t, tool, T, status):
    A = rng.normal(size=(6, 6))
    return ToolPose(t, tool, T, status, covariance=A @ A.T * 1e-8, reprojection_rms_px=rng.uniform(0.05, 0.5),
                    n_corners=int(rng.integers(4, 40)))  # fmt: skip


def test_tool_pose_quality_round_trips(tmp_path, rng):
    T = _poses(rng, 30)
    written = []
    with Recorder(tmp_path / "q", tools=["A", "B"]) as rec:
        for i in range(30):
            status = ("detected", "tracked", "lost")[i % 3]
            a = _quality_pose(rng, 0.1 * i, "A", None if status == "lost" else T[i], status)
            if status == "lost":
                a = ToolPose(a.t, "A", None, "lost")
            b = ToolPose(0.1 * i, "B", T[i], "detected")  # no covariance, RMS or corners
            for p in (a, b):
                rec.write_pose(p)
            written.append(a)
    back = read_tool_poses(tmp_path / "q")
    assert list(back) == ["A", "B"] and len(back["A"]) == 30 and len(back["B"]) == 30
    for w, r in zip(written, back["A"], strict=True):
        assert r.tool == "A" and r.status == w.status and r.t == pytest.approx(w.t, abs=1e-9)
        assert r.n_corners == w.n_corners
        if w.status == "lost":
            assert r.T_cam_tool is None and r.covariance is None and np.isnan(r.reprojection_rms_px)
        else:
            np.testing.assert_allclose(r.T_cam_tool, w.T_cam_tool, atol=1e-12)
            np.testing.assert_array_equal(r.covariance, w.covariance)  # float64 bits, as written
            assert r.reprojection_rms_px == w.reprojection_rms_px
    assert all(r.covariance is None and r.status == "detected" and r.n_corners == 0 for r in back["B"])
    # The demonstration view of the same file is unchanged: lost samples omitted.
    assert len(read_recording(tmp_path / "q").times["A"]) == 20
    with Recorder(tmp_path / "bad", tools=["A"]) as rec:
        with pytest.raises(InvalidInputError, match=r"covariance .* not 6x6"):
            rec.write_pose(ToolPose(0.0, "A", np.eye(4), "detected", covariance=np.eye(3)))
        with pytest.raises(InvalidInputError, match="status 'seen'"):
            rec.write_pose(ToolPose(0.0, "A", np.eye(4), "seen"))  # type: ignore[arg-type]


def _write_version_1(path, T):
    """A recording as version 1 wrote it (no quality topics), with rosbags directly."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from visuoteach.demo.recording import typestore

    ts = typestore()
    Ty = ts.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        meta = w.add_connection("/metadata", "std_msgs/msg/String", typestore=ts)
        conn = w.add_connection(pose_topic("A"), "geometry_msgs/msg/PoseStamped", typestore=ts)
        w.add_connection("/tool_events", "visuoteach_msgs/msg/ToolEvent", typestore=ts)
        doc = json.dumps({"schema": "visuoteach.recording", "version": 1, "tools": ["A"], "task": "old"})
        w.write(meta, 0, ts.serialize_cdr(Ty["std_msgs/msg/String"](data=doc), "std_msgs/msg/String"))
        for i, Ti in enumerate(T):
            q = Rotation.from_matrix(Ti[:3, :3]).as_quat()
            ns = 100_000_000 * i
            msg = Ty["geometry_msgs/msg/PoseStamped"](
                header=Ty["std_msgs/msg/Header"](
                    stamp=Ty["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="cam"
                ),
                pose=Ty["geometry_msgs/msg/Pose"](
                    position=Ty["geometry_msgs/msg/Point"](x=Ti[0, 3], y=Ti[1, 3], z=Ti[2, 3]),
                    orientation=Ty["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            w.write(conn, ns, ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def test_version_1_files_still_read(tmp_path, rng):
    T = _poses(rng, 12)
    _write_version_1(tmp_path / "v1", T)
    demo = read_recording(tmp_path / "v1")
    assert demo.metadata["version"] == 1 and demo.metadata["task"] == "old"
    np.testing.assert_allclose(demo.poses["A"], T, atol=1e-12)
    back = read_tool_poses(tmp_path / "v1")["A"]
    assert [p.status for p in back] == ["detected"] * 12
    assert all(p.covariance is None and p.n_corners == 0 and np.isnan(p.reprojection_rms_px) for p in back)
    np.testing.assert_allclose(np.array([p.T_cam_tool for p in back]), T, atol=1e-12)
