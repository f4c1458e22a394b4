"""The Demonstration model: streams in, annotation files, save and read back."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.demo import Demonstration, ToolEvent, read_annotations, read_recording
from visuoteach.demo.synthetic import sewing_demo
from visuoteach.errors import InvalidInputError
from visuoteach.vision.records import ToolPose


def test_from_streams_skips_lost_and_sorts(rng):
    T = np.eye(4)
    poses = [ToolPose(0.2, "A", T, "detected"), ToolPose(0.1, "A", T, "tracked"), ToolPose(0.15, "A", None, "lost")]
    poses += [ToolPose(0.1, "B", T, "detected"), ToolPose(0.3, "B", T, "detected")]
    d = Demonstration.from_streams(poses, [ToolEvent(0.25, "B", "closed")], {"task": "x", "tools": ["A", "B"]})
    np.testing.assert_array_equal(d.times["A"], [0.1, 0.2])
    assert d.initial_states == {"B": "open"}  # inferred from B's first event; A has no jaw events
    assert d.start_s == 0.1 and d.end_s == 0.3


def test_annotation_file(tmp_path):
    f = tmp_path / "events.csv"
    f.write_text("t,tool,state\n# pedal\n2.5, B, closed\n1.0,A,open\n\n3.0,A,closed\n")
    events, initial = read_annotations(f)
    assert events == [ToolEvent(1.0, "A", "open"), ToolEvent(2.5, "B", "closed"), ToolEvent(3.0, "A", "closed")]
    assert initial == {"A": "closed", "B": "open"}
    f.write_text("1.0,A,ajar\n")
    with pytest.raises(InvalidInputError, match=r"events.csv, line 1: state must be open or closed"):
        read_annotations(f)
    f.write_text("0.5,A,open\nx,A,open\n")
    with pytest.raises(InvalidInputError, match=r"line 2: bad time 'x'"):
        read_annotations(f)


def test_save_and_read_back(tmp_path, rng):
    d = sewing_demo(rng, n_per_primitive=30)
    d.save(tmp_path / "demo")
    back = read_recording(tmp_path / "demo")
    assert back.tools == d.tools
    # Times are stored to the nanosecond.
    assert [(e.tool, e.state) for e in back.events] == [(e.tool, e.state) for e in d.events]
    np.testing.assert_allclose([e.t for e in back.events], [e.t for e in d.events], atol=1e-9)
    assert back.metadata["grasps"] == d.metadata["grasps"] and back.task_frame == "mandrel"
    for tool in d.tools:
        np.testing.assert_allclose(back.poses[tool], d.poses[tool], atol=1e-12)
        np.testing.assert_allclose(back.times[tool], d.times[tool], atol=1e-9)


def test_validation():
    t = np.array([0.0, 0.1, 0.1])
    with pytest.raises(InvalidInputError, match=r"d\.mcap: tool 'A': times must be finite and strictly increasing"):
        Demonstration({"A": t}, {"A": np.broadcast_to(np.eye(4), (3, 4, 4))}, source="d.mcap")
    with pytest.raises(InvalidInputError, match="unknown tool 'C'"):
        Demonstration(
            {"A": t[:2]}, {"A": np.broadcast_to(np.eye(4), (2, 4, 4))}, (ToolEvent(0.05, "C", "open"),), source="d"
        )
