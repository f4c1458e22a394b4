"""Demonstrations: tool-state events (and, as it lands, the demonstration data model and files)."""

from visuoteach.demo.events import JawState, ToolEvent, holder_timeline

__all__ = ["JawState", "ToolEvent", "holder_timeline"]
