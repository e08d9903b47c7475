"""What the service tells: its status beside the machine state, one event per thing that
happened (MQTT and in-process listeners), and errors (journaled, published)."""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from edge.app.clock import Clock
from edge.app.journal_thread import JournalThread
from edge.logs import event_level, event_line

log = logging.getLogger(__name__)


@dataclass
class Status:
    """What `.../state` reports besides the machine state."""

    action: str | None = None
    plant: str | None = None
    last_error: str | None = None
    last_metrics: dict[str, Any] | None = None
    last_prune: dict[str, Any] | None = None
    last_dose: dict[str, Any] | None = None
    # a session command waiting for cmd/confirm: {"command", "until"}
    awaiting_confirmation: dict[str, Any] | None = None


class Reporter:
    """Events, errors and the status of one garden's cycle.

    `publish_event(doc)` sends an event out (MQTT; set once connected), `publish_state()`
    sends the state document again after the status changed.
    """

    def __init__(self, clock: Clock, cycle: int, journal: JournalThread,
                 publish_state: Callable[[], None]) -> None:
        self.clock = clock
        self.cycle = cycle
        self.journal = journal
        self.publish_state = publish_state
        self.publish_event: Callable[[dict[str, Any]], None] | None = None
        # the latest overhead image with the tracked disks, JPEG (MQTT's image entity)
        self.publish_image: Callable[[bytes], None] | None = None
        self.status = Status()
        self._listeners: list[Callable[[dict[str, Any]], None]] = []

    def event(self, event_type: str, **fields: Any) -> None:
        """One event: logged, published, given to every listener."""
        # event_id: the event's own idempotency key (a farm's store keeps each once)
        doc = {"type": event_type, "cycle": self.cycle, "at": self.clock.now().isoformat(),
               "event_id": uuid.uuid4().hex, **fields}
        level = event_level(doc)
        if log.isEnabledFor(level):  # the line is built only when it is written
            log.log(level, "%s", event_line(doc))
        if event_type in ("pruned", "irrigated"):  # the last of each, for the state topic
            last = {"at": doc["at"], "day": fields.get("day"), "plant": fields.get("plant"),
                    **({"tool": fields.get("tool")} if event_type == "pruned"
                       else {"dose_ml": fields.get("dose_ml")})}
            if event_type == "pruned":
                self.status.last_prune = last
            else:
                self.status.last_dose = last
        if self.publish_event is not None:
            self.publish_event(doc)
        for listener in tuple(self._listeners):
            try:
                listener(doc)
            except Exception:
                log.exception("event listener failed")

    def add_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener(event document)` for every event (as published on MQTT)."""
        self._listeners.append(listener)

    def error(self, source: str, message: str, day: int | None = None) -> None:
        """An error of `source` on `day`: the status' last error, journaled, an event."""
        self.status.last_error = f"{source}: {message}"
        self.journal.soon(self.journal.journal.record_error, source, message, self.cycle, day)
        self.event("error", source=source, message=message, day=day)
        self.publish_state()

    def set_action(self, action: str | None, plant: str | None = None) -> None:
        """What the service is doing now (and on which plant)."""
        self.status.action, self.status.plant = action, plant
        self.publish_state()
