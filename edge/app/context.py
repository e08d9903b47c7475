"""What every job of the garden service is given: the garden's configuration, clock and
cycle, the journal's thread, the reporter, the worker, the machine and its state, the tool
keeper (what is on the mount), and the rules of the one action running (its pause
checkpoint and its tool steps).

`GardenApp` is the one implementation; a job's tests may give a smaller one.
"""

from __future__ import annotations

from collections.abc import Awaitable
from typing import TYPE_CHECKING, Protocol, TypeVar

from drivers.farmbot.errors import (
    AxisStalled,
    EchoMismatch,
    FirmwareTimeout,
    GaveUp,
    LinkLost,
    ReplyLost,
)
from edge.app.clock import Clock
from edge.app.config import AppConfig
from edge.app.hardware import Machinery
from edge.app.journal_thread import JournalThread
from edge.app.machine import Machine
from edge.app.reporting import Reporter
from edge.app.schedule import GardenSchedule
from edge.app.worker import Worker
from edge.garden.state import Placement
from edge.garden.types import ParameterSet

if TYPE_CHECKING:  # the keeper is itself given a GardenContext
    from edge.app.tool_keeper import ToolKeeper

T = TypeVar("T")


class GardenContext(Protocol):
    """The parts a job works with (see the module docstring)."""

    config: AppConfig
    clock: Clock
    cycle: int
    schedule: GardenSchedule
    placement: Placement
    params: ParameterSet
    machine: Machine
    machinery: Machinery
    worker: Worker
    journal_thread: JournalThread
    report: Reporter
    tool_keeper: ToolKeeper

    async def checkpoint(self) -> None:
        """Wait while paused (an e-stop cancels the action, waiting or not)."""
        ...

    async def tool_step(self, coro: Awaitable[T]) -> T:
        """Run one tool sequence of the action; Paused when a pause aborted it."""
        ...

    def why_cancelled(self) -> str:
        """Why the action was cancelled (e-stopped, service stopping, fault)."""
        ...


class Paused(Exception):
    """The current tool step was aborted by a pause."""


# what the wire did, not the machine: the link gone (a USB blip, a board reset), a reply
# lost, a line the firmware misread, a command the link gave up on (it e-stopped the
# firmware itself, and the next action's wait for the link lifts that e-stop)
WIRE_FAILURES = (LinkLost, ReplyLost, EchoMismatch, GaveUp)


# a motion that did not complete: the firmware does not retry an axis timeout itself, and a
# branch in the way or a cold motor is often gone on the next try
MOTION_FAILURES = (FirmwareTimeout, AxisStalled)


def worth_another_try(exc: BaseException) -> bool:
    """Whether an action that failed with `exc` (or with what caused it) before its blade or
    water reached the plant may be tried once more, once the link is ready: the link failed
    (WIRE_FAILURES), or an axis timed out or stalled on the way (MOTION_FAILURES). A refused
    mount, a bad configuration or an e-stop is not tried again."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, WIRE_FAILURES + MOTION_FAILURES):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


__all__ = ["GardenContext", "Paused", "worth_another_try"]
