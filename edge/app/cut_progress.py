"""How far a cut got, from the steps its attempts journaled (or the record of one that
failed): "made" (the blade went through: the rotary lowered to the cut height with the
motor on, the shears closed and reopened), "maybe" (the blade was on its way through when
it stopped) or "none" (the blade never reached the leaf). A made cut is never made again;
a maybe is checked with the on-board camera before it is."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, Literal

from drivers.tools.records import PruneRecord

Progress = Literal["made", "maybe", "none"]
Event = tuple[str, str, bool | None]  # (step, "start" | "end", ok)
CUTTING_STEP = {"rotary": "lower", "shears": "close and reopen"}
CUT_POINT_STEP = "cut point"  # journaled before the sequence: the point and the before image


def progress_of(tool: str, events: Iterable[Event]) -> Progress:
    """How far a cut with `tool` got, from its step events."""
    cutting = CUTTING_STEP[tool]
    seen = list(events)
    motor_on = any(step == "motor on" and phase == "end" and ok for step, phase, ok in seen)
    if any(step == cutting and phase == "end" and ok for step, phase, ok in seen) and (
            tool != "rotary" or motor_on):
        return "made"
    if any(step == cutting and phase == "start" for step, phase, _ in seen):
        return "maybe"
    return "none"


def events_of_record(record: PruneRecord) -> list[Event]:
    """The step events of a sequence's record: each step started, and ended ok or not."""
    events: list[Event] = []
    for step in record.steps:
        events.append((step.name, "start", None))
        events.append((step.name, "end", step.ok))
    return events


def events_of_rows(rows: Iterable[Mapping[str, Any]]) -> list[Event]:
    """The step events of journaled cut_steps rows."""
    return [(str(r["step"]), str(r["phase"]), r["ok"]) for r in rows]


def last_cut_point(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The detail of the last journaled cut point (point_cm, before_image), None if none."""
    found = [r["detail"] for r in rows if r["step"] == CUT_POINT_STEP]
    return dict(found[-1]) if found else None
