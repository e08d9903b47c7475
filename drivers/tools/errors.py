"""Errors of drivers.tools.

Hierarchy::

    ToolError
      ToolConfigError    a configuration or argument that cannot work (also a ValueError)
      ToolMountError     the tool verification pin disagrees after mounting / unmounting
      DepthOutOfRange    a depth reading outside the sensor's valid range (has .raw, .cm)
      TravelRefused      an x/y move that would drag a tool or the vertical shears
      DeviceClosed       a part used after close()
      SequenceFailed     a prune or irrigation failed; outputs were made safe (.record)
"""

from __future__ import annotations

from typing import Any


class ToolError(Exception):
    """Base of every error raised by drivers.tools."""


class ToolConfigError(ToolError, ValueError):
    """A configuration value or an argument that cannot work; the message names it."""


class ToolMountError(ToolError):
    """Mounting or unmounting a tool did not verify (UTM pin 63 reads 0 when mounted)."""


class DepthOutOfRange(ToolError):
    """The depth sensor read a distance outside its valid range."""

    def __init__(self, message: str, *, raw: float, cm: float | None) -> None:
        super().__init__(message)
        self.raw = raw
        self.cm = cm


class TravelRefused(ToolError):
    """A move refused because a tool is below the safe height or the shears are vertical."""


class DeviceClosed(ToolError):
    """A part was used after it was closed."""


class SequenceFailed(ToolError):
    """A sequence stopped on an error after making every output safe.

    `record` is the sequence's record (a PruneRecord or IrrigationRecord) up to the failure.
    """

    def __init__(self, message: str, record: Any) -> None:
        super().__init__(message)
        self.record = record
