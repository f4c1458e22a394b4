"""Demonstrations: the data model, recording files, importers, segmentation and object-centric frames."""

from visuoteach.demo.demonstration import Demonstration, read_annotations
from visuoteach.demo.events import JawState, ToolEvent, holder_timeline
from visuoteach.demo.recording import Recorder, RecordingError, read_recording

__all__ = [
    "Demonstration",
    "JawState",
    "Recorder",
    "RecordingError",
    "ToolEvent",
    "holder_timeline",
    "read_annotations",
    "read_recording",
]
