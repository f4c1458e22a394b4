"""Tool events and who holds the needle: the paper's Table I cycle."""

from __future__ import annotations

import pytest

from visuoteach.demo import ToolEvent, holder_timeline
from visuoteach.errors import InvalidInputError


def test_table_one_cycle():
    # Primitive 1: A closed, B open, needle with A; 2: both closed; 3: A open, with B; 4: both closed,
    # with B; 5: A closed, B open, with A.
    events = [
        ToolEvent(1.0, "B", "closed"),
        ToolEvent(2.0, "A", "open"),
        ToolEvent(3.0, "A", "closed"),
        ToolEvent(4.0, "B", "open"),
    ]
    tl = holder_timeline(events, {"A": "closed", "B": "open"}, "A")
    assert [h for _, _, h in tl] == ["A", "A", "B", "B", "A"]
    assert tl[2][1] == {"A": "open", "B": "closed"}


def test_drop_and_errors():
    tl = holder_timeline([ToolEvent(1.0, "A", "open")], {"A": "closed", "B": "open"}, "A")
    assert tl[-1][2] is None
    with pytest.raises(InvalidInputError, match="unknown tool"):
        holder_timeline([ToolEvent(1.0, "C", "open")], {"A": "closed"}, "A")
    with pytest.raises(InvalidInputError, match="out of order"):
        holder_timeline([ToolEvent(2.0, "A", "open"), ToolEvent(1.0, "A", "closed")], {"A": "closed"}, "A")
    with pytest.raises(InvalidInputError, match="jaw closed"):
        holder_timeline([], {"A": "open"}, "A")
    with pytest.raises(InvalidInputError):
        ToolEvent(0.0, "A", "ajar")
