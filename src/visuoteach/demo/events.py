"""Tool-state events: a tool's jaw opening or closing, with a timestamp.

Which tool holds the grasped object is not stored: it follows from the events and the holder at the
start (the object passes to the other closed tool when its holder opens), see
:func:`visuoteach.demo.events.holder_timeline`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

from visuoteach.errors import InvalidInputError

__all__ = ["JawState", "ToolEvent", "holder_timeline"]

JawState = Literal["open", "closed"]


@dataclass(frozen=True)
class ToolEvent:
    """At time ``t`` (s), the jaw of ``tool`` became ``state``."""

    t: float
    tool: str
    state: JawState

    def __post_init__(self) -> None:
        if self.state not in ("open", "closed"):
            raise InvalidInputError(f"tool event at t={self.t}: state must be 'open' or 'closed', got {self.state!r}")


def holder_timeline(
    events: Iterable[ToolEvent],
    initial_states: dict[str, JawState],
    initial_holder: str | None,
) -> list[tuple[float, dict[str, JawState], str | None]]:
    """Replay events into a timeline of (time, jaw states of every tool, holder of the object).

    The object stays with its holder while the holder's jaw is closed. When the holder opens, the object
    passes to the one other tool whose jaw is closed; with none, it is dropped (holder None). A tool that
    closes while the object is dropped does not pick it up (grasping a free object needs a pose check the
    events do not carry).

    Parameters
    ----------
    events : iterable of ToolEvent
        In time order.
    initial_states : dict
        Jaw state of every tool before the first event.
    initial_holder : str or None
        The tool holding the object at the start.

    Returns
    -------
    list of (t, states, holder)
        The state at the start (t = -inf) and after each event.

    Raises
    ------
    InvalidInputError
        Events out of time order, for an unknown tool, or a holder whose jaw is open at the start.
    """
    states = dict(initial_states)
    if initial_holder is not None and states.get(initial_holder) != "closed":
        raise InvalidInputError(f"initial holder {initial_holder!r} must have its jaw closed")
    holder = initial_holder
    out: list[tuple[float, dict[str, JawState], str | None]] = [(float("-inf"), dict(states), holder)]
    last_t = float("-inf")
    for ev in events:
        if ev.tool not in states:
            raise InvalidInputError(f"tool event at t={ev.t:.3f} s for unknown tool {ev.tool!r}")
        if ev.t < last_t:
            raise InvalidInputError(f"tool events out of order at t={ev.t:.3f} s (previous {last_t:.3f} s)")
        last_t = ev.t
        states[ev.tool] = ev.state
        if ev.tool == holder and ev.state == "open":
            others: Sequence[str] = [k for k, v in states.items() if k != holder and v == "closed"]
            holder = others[0] if len(others) == 1 else None
        out.append((ev.t, dict(states), holder))
    return out
