"""MQTT commands (`<prefix>/<garden>/cmd/<name>`) and their replies, validated with pydantic.

A payload is a JSON object in UTF-8 (at most MAX_PAYLOAD_BYTES); commands without arguments may be
empty, but `prune` and `irrigate`, which act on every plant without a choice, need one:
`{}` says "every plant", an empty payload (what clearing a retained message sends) says
nothing. Every command may carry an `id` (echoed in its replies). Replies go to
`.../cmd/<name>/result`, a reason shortened to MAX_REASON_CHARS (the first MAX_PROBLEMS
validation problems), so that no hostile command makes a reply the broker refuses:

    {"command": "prune", "id": "42", "status": "accepted"}
    {"command": "prune", "id": "42", "status": "done", "detail": {...}}
    {"command": "prune", "status": "refused", "reason": "cannot trigger prune while e-stopped"}
    {"command": "prune", "status": "error", "reason": "plant: ..."}   (malformed)
"""

from __future__ import annotations

import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from edge.app.config import format_errors


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str | None = Field(None, max_length=64, description="echoed in the replies")


class PruneCommand(_Command):
    """Prune now: the policy's plants, or only `plant` (by `rate`, cut fraction of radius)."""

    plant: str | None = Field(None, min_length=1, max_length=64)
    rate: float | None = Field(None, gt=0, lt=1)
    tool: Literal["rotary", "shears"] | None = None
    confirm: bool = Field(False, description="start only once cmd/confirm follows within "
                                             "CONFIRM_WINDOW_S (Home Assistant's button)")

    @model_validator(mode="after")
    def _rate_of_one(self) -> PruneCommand:
        if self.rate is not None and self.plant is None:  # else ignored: a whole session
            raise ValueError("rate is the cut of one plant: give plant too (a session "
                             "without plant takes the policy's rates)")
        return self


class IrrigateCommand(_Command):
    """Water now: every plant, or only `plants`, with `dose_ml` each (default: schedule's)."""

    plants: list[str] | None = Field(None, min_length=1, max_length=200)
    dose_ml: float | None = Field(None, gt=0, le=5000)
    confirm: bool = Field(False, description="start only once cmd/confirm follows within "
                                             "CONFIRM_WINDOW_S (Home Assistant's button)")


class CorrectCommand(_Command):
    """An operator's correction of a cut waiting after failed servoing (servo_failure =
    "operator"): cut `plant` at `point_cm` (bed cm), at its `planned` point, or `skip` it.
    Without `plant`: the cut that waits, when one does (a Home Assistant button's fixed
    payload)."""

    plant: str | None = Field(None, min_length=1, max_length=64)
    point_cm: tuple[float, float] | None = None
    planned: bool = False
    skip: bool = False

    @model_validator(mode="after")
    def _one(self) -> CorrectCommand:
        if [self.point_cm is not None, self.planned, self.skip].count(True) != 1:
            raise ValueError("give one of point_cm [x, y], planned: true or skip: true")
        return self


class ToolCommand(_Command):
    """The operator says which tool is on the UTM: a tool's name, or null for none (after
    taking it off by hand). Checked with the tool verification pin."""

    mounted: str | None = Field(..., min_length=1, max_length=64)


class PlainCommand(_Command):
    """pause, resume, estop, unlock, capture, confirm: no arguments."""


MODELS: dict[str, type[_Command]] = {
    "prune": PruneCommand,
    "irrigate": IrrigateCommand,
    "pause": PlainCommand,
    "resume": PlainCommand,
    "estop": PlainCommand,
    "unlock": PlainCommand,
    "capture": PlainCommand,
    "confirm": PlainCommand,
    "correct": CorrectCommand,
    "tool": ToolCommand,
}


# how long a session command sent with `confirm: true` waits for cmd/confirm, s
CONFIRM_WINDOW_S = 60.0
MAX_PAYLOAD_BYTES = 16 * 1024  # a command is a few fields; the broker refuses more too
NEEDS_OBJECT = frozenset({"prune", "irrigate"})  # an empty payload must not mean "all"
# a reply stays small whatever the command was (a 16 KiB payload of unknown keys, a topic
# name of 60 kB): a packet over the broker's max_packet_size costs the service its connection
MAX_NAME_CHARS = 64  # of a command's name, as a reply or a reason repeats it
MAX_PROBLEMS = 5  # validation problems listed in a reply
MAX_REASON_CHARS = 1000


class CommandError(ValueError):
    """A malformed command; the message says what is wrong."""


def parse_command(name: str, payload: bytes) -> _Command:
    """The validated command `name` from its payload; CommandError for a bad one."""
    model = MODELS.get(name)
    if model is None:
        raise CommandError(f"unknown command {shorten(name, MAX_NAME_CHARS)!r} "
                           f"(commands: {', '.join(MODELS)})")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise CommandError(f"payload of {len(payload)} bytes (at most {MAX_PAYLOAD_BYTES})")
    try:  # JSON is UTF-8: garbage must not decode to a valid command
        text = payload.decode("utf-8").strip()
    except UnicodeDecodeError as exc:
        raise CommandError(f"payload is not JSON: not UTF-8 text (byte {exc.start})") from None
    if not text:
        if name in NEEDS_OBJECT:
            raise CommandError(f"empty payload: send {{}} to {name} every plant, or name "
                               "them (an empty message is what clearing a retained one sends)")
        doc: Any = {}
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CommandError(f"payload is not JSON ({exc.msg} at column {exc.colno})") from None
        except RecursionError:
            raise CommandError("payload is nested too deeply") from None
        except ValueError as exc:  # an integer of more than 4300 digits
            raise CommandError(f"payload is not JSON we read: {shorten(str(exc), 80)}") \
                from None
    if not isinstance(doc, dict):
        raise CommandError("payload must be a JSON object (or empty)")
    try:
        return model.model_validate(doc)
    except ValidationError as exc:
        problems = format_errors(exc, name).split("\n")
        listed = [shorten(p, 200) for p in problems[:MAX_PROBLEMS]]
        more = len(problems) - len(listed)
        raise CommandError("; ".join(listed) + (f"; and {more} more" if more else "")) \
            from None


def shorten(text: str, limit: int) -> str:
    """`text`, cut to `limit` characters with how many were left out."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


def reply(name: str, status: str, command_id: str | None = None, reason: str | None = None,
          detail: dict[str, Any] | None = None) -> dict[str, Any]:
    """A reply document (status: accepted, waiting (for cmd/confirm), refused, done, failed,
    error); the name and the
    reason are shortened to stay far below any broker's packet limit."""
    doc: dict[str, Any] = {"command": shorten(name, MAX_NAME_CHARS), "status": status}
    if command_id is not None:
        doc["id"] = command_id
    if reason is not None:
        doc["reason"] = shorten(reason, MAX_REASON_CHARS)
    if detail is not None:
        doc["detail"] = detail
    return doc
