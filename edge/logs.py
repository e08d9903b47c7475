"""How polyprune logs: one line a record; under systemd each line carries its syslog
priority, so `journalctl -p err -u polyprune` shows the errors."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from typing import Any

# sd-daemon(3) priority prefixes, which journald reads off stderr (SyslogLevelPrefix=yes)
_PRIORITY = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4),
             (logging.INFO, 6))


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (7, debug, below INFO)."""
    return next((p for level, p in _PRIORITY if levelno >= level), 7)


class JournalFormatter(logging.Formatter):
    """`<priority>logger: message` (journald adds the time and the unit)."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record).replace("\n", " | ")
        return f"<{priority(record.levelno)}>{text}"


def configure(level: int, environ: Mapping[str, str] | None = None) -> None:
    """Root logging for the command: journal lines under systemd (JOURNAL_STREAM set),
    else timestamped lines on stderr; nothing when the root logger has handlers already."""
    root = logging.getLogger()
    if root.handlers:  # configured already (as logging.basicConfig, leave it)
        return
    env = os.environ if environ is None else environ
    handler = logging.StreamHandler()
    if env.get("JOURNAL_STREAM"):
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root.addHandler(handler)
    root.setLevel(level)


def event_line(doc: Mapping[str, Any]) -> str:
    """An event document as one line: `type: key=value ...` (values as compact JSON; the
    event's id, a key for machines, is left out)."""
    fields = " ".join(f"{k}={_value(v)}" for k, v in doc.items()
                      if k not in ("type", "event_id"))
    return f"{doc.get('type', 'event')}: {fields}" if fields else str(doc.get("type", "event"))


# a missed task's warning is the schedule runner's own line; its event stays information
_WARNING_EVENTS = ("operator timeout", "not commissioned", "prune skipped")


def event_level(doc: Mapping[str, Any]) -> int:
    """The level an event is logged at: errors and a stop or fault above warnings
    (failures, skips, missed tasks), the rest as information."""
    kind = str(doc.get("type", ""))
    if kind == "error" or (kind == "transition" and doc.get("new") in ("e-stopped", "fault")):
        return logging.ERROR
    if "failed" in kind or kind in _WARNING_EVENTS:
        return logging.WARNING
    return logging.INFO


def _value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v) if (not v or any(c in v for c in ' ="\n')) else v
    return json.dumps(v, separators=(",", ":"), default=str)
