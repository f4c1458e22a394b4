"""Segmentation by tool states: the 5 primitives of Table I; mismatches reported with times."""

from __future__ import annotations

import pytest

from visuoteach.demo import ToolEvent
from visuoteach.demo.segment import check_sequences, segment
from visuoteach.demo.synthetic import sewing_demos

TABLE_I = [
    ({"A": "closed", "B": "open"}, "A"),
    ({"A": "closed", "B": "closed"}, "A"),
    ({"A": "open", "B": "closed"}, "B"),
    ({"A": "closed", "B": "closed"}, "B"),
    ({"A": "closed", "B": "open"}, "A"),
]


@pytest.fixture(scope="module")
def demos():
    return sewing_demos(3, seed=1, n_per_primitive=60)


def test_table_one(demos):
    segs = segment(demos[0])
    assert [(s.states, s.holder) for s in segs] == TABLE_I
    assert segs[0].t0 == demos[0].start_s and segs[-1].t1 == demos[0].end_s
    ev = demos[0].events
    assert [s.t0 for s in segs[1:]] == [e.t for e in ev]
    assert segs[0].label == "A closed, B open; holder A"


def test_generic_tools_and_no_op_events(demos):
    d = demos[0]
    # Closing an already closed jaw starts nothing; two events at one time make one boundary.
    ev = list(d.events)
    t_mid = 0.5 * (ev[0].t + ev[1].t)
    extra = [ToolEvent(t_mid, "A", "closed")]
    assert len(segment(d.with_events(sorted(ev + extra, key=lambda e: e.t)))) == 5
    # No events: one primitive.
    assert len(segment(d.with_events([]))) == 1


def test_extra_state_change_reported_with_time(demos):
    d = demos[1]
    ev = list(d.events)
    t_bad = round(0.5 * (ev[0].t + ev[1].t), 3)  # B opens and closes again during primitive 2
    extra = [ToolEvent(t_bad, "B", "open"), ToolEvent(t_bad + 0.05, "B", "closed")]
    bad = d.with_events(sorted(ev + extra, key=lambda e: e.t))
    segs = [segment(x) for x in (demos[0], bad, demos[2])]
    ref, problems = check_sequences(segs, ["d0", "d1", "d2"])
    assert len(ref) == 5 and len(problems) == 1
    assert problems[0].startswith("d1: primitive 3") and f"t={t_bad:.3f} s" in problems[0]
    assert "extra state change" in problems[0]
    # A demonstration that stops early is reported too.
    short = d.with_events(ev[:2])
    _, problems = check_sequences([segment(demos[0]), segment(short), segment(demos[2])], ["a", "b", "c"])
    assert problems == [f"b: only 3 primitives, expected 5 (ends at t={d.end_s:.3f} s)"]
