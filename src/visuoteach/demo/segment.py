"""Segmentation of demonstrations into motion primitives by the tools' states (the paper's Table I).

A new primitive starts whenever any tool's jaw state changes; a primitive is named by the jaw states of
all tools and the holder of the grasped object during it. For the sewing task with drivers A and B this
gives the paper's five primitives per stitch:

====  ========  ========  ======
 #     A         B         holder
====  ========  ========  ======
 1     closed    open      A
 2     closed    closed    A
 3     open      closed    B
 4     closed    closed    B
 5     closed    open      A
====  ========  ========  ======

(primitives 1 and 5 share their states; they are told apart by their place in the sequence). Across
demonstrations the sequences must agree: :func:`check_sequences` reports every demonstration that differs,
with the time of its first differing primitive.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from visuoteach.demo.demonstration import Demonstration
from visuoteach.demo.events import JawState, holder_timeline
from visuoteach.errors import InvalidInputError

__all__ = ["PrimitiveMismatchError", "Segment", "check_sequences", "segment"]


class PrimitiveMismatchError(InvalidInputError):
    """Demonstrations whose primitive sequences differ."""


@dataclass(frozen=True)
class Segment:
    """One motion primitive of one demonstration.

    Attributes
    ----------
    index : int
        Place in the demonstration's sequence (0-based).
    t0, t1 : float
        Start and end time (s).
    states : dict
        Jaw state of every tool during the primitive.
    holder : str or None
        The tool holding the object.
    """

    index: int
    t0: float
    t1: float
    states: dict[str, JawState]
    holder: str | None

    @property
    def key(self) -> tuple[tuple[tuple[str, str], ...], str | None]:
        """What identifies the primitive across demonstrations: the states and the holder."""
        return tuple(sorted(self.states.items())), self.holder

    @property
    def label(self) -> str:
        """A readable name, e.g. ``"A closed, B open; holder A"``."""
        s = ", ".join(f"{k} {v}" for k, v in self.states.items())
        return f"{s}; holder {self.holder}" if self.holder is not None else s

    @property
    def duration_s(self) -> float:
        return self.t1 - self.t0


def segment(demo: Demonstration, *, min_duration_s: float = 0.0) -> list[Segment]:
    """Split a demonstration into primitives at every change of a tool's jaw state.

    Events that do not change a state (a closed jaw closing again) start nothing; simultaneous events
    make one boundary.

    Parameters
    ----------
    demo : Demonstration
    min_duration_s : float
        Primitives shorter than this are an error (a bouncing key or pedal), reported with their time.

    Returns
    -------
    list of Segment
        Covering ``[demo.start_s, demo.end_s]`` in order.
    """
    where = f"demonstration {demo.source}"
    tl = holder_timeline(demo.events, demo.initial_states, demo.initial_holder)
    t_start, t_end = demo.start_s, demo.end_s
    # Keep the last state at each distinct time, drop events that changed nothing.
    bounds: list[tuple[float, dict[str, JawState], str | None]] = [(t_start, tl[0][1], tl[0][2])]
    for t, states, holder in tl[1:]:
        if t <= t_start:
            bounds[0] = (t_start, states, holder)
            continue
        if t >= t_end:
            raise InvalidInputError(f"{where}: tool event at t={t:.3f} s after the last pose ({t_end:.3f} s)")
        if t == bounds[-1][0]:
            bounds[-1] = (t, states, holder)
        else:
            bounds.append((t, states, holder))
    merged = [bounds[0]]
    for b in bounds[1:]:
        if (b[1], b[2]) != (merged[-1][1], merged[-1][2]):
            merged.append(b)
    out = []
    for i, (t, states, holder) in enumerate(merged):
        t1 = merged[i + 1][0] if i + 1 < len(merged) else t_end
        if t1 - t < min_duration_s:
            raise InvalidInputError(
                f"{where}: primitive {i + 1} at t={t:.3f} s lasts {t1 - t:.3f} s < {min_duration_s} s"
            )
        out.append(Segment(i, float(t), float(t1), dict(states), holder))
    return out


def check_sequences(
    segmentations: Sequence[Sequence[Segment]], sources: Sequence[str]
) -> tuple[list[tuple], list[str]]:
    """Compare the primitive sequences of several demonstrations.

    The reference sequence is the most common one (the first demonstration's on a tie).

    Returns
    -------
    reference : list of keys
        The reference sequence (:attr:`Segment.key` per primitive).
    mismatches : list of str
        One line per demonstration that differs, naming its source, the first primitive that differs
        and the time that primitive starts (or where the extra / missing primitive is).
    """
    keys = [tuple(s.key for s in segs) for segs in segmentations]
    counts = Counter(keys)
    best = max(counts.values())
    reference = next(k for k in keys if counts[k] == best)
    problems = []
    for segs, k, src in zip(segmentations, keys, sources, strict=True):
        if k == reference:
            continue
        i = next((j for j, (a, b) in enumerate(zip(k, reference, strict=False)) if a != b), min(len(k), len(reference)))
        if i < len(segs):
            s = segs[i]
            what = f"primitive {i + 1} ({s.label}) at t={s.t0:.3f} s"
            if len(k) > len(reference):
                what += f", an extra state change ({len(k)} primitives, expected {len(reference)})"
            else:
                what += " differs from the reference"
        else:
            what = f"only {len(k)} primitives, expected {len(reference)} (ends at t={segs[-1].t1:.3f} s)"
        problems.append(f"{src}: {what}")
    return list(reference), problems
