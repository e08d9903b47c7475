"""The schedule runner: which task of the cycle is due, which were missed and why, and each
task run as the one action when the service is idle (or recorded missed once too late)."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from edge.app.context import GardenContext
from edge.app.machine import AppState
from edge.app.schedule import Occurrence
from edge.garden.state import GardenState

log = logging.getLogger(__name__)


class Runs(GardenContext, Protocol):
    """What the runner needs of the service beyond the context: its actions, and the rule
    of one action at a time."""

    transitioned: asyncio.Event

    @property
    def busy(self) -> bool: ...

    async def run_action(self, coro: Awaitable[Any]) -> Any: ...

    async def irrigate(self, day: int) -> dict[str, Any]: ...

    async def capture_action(self, day: int) -> dict[str, Any]: ...

    async def estimate(self, day: int) -> GardenState | None: ...

    async def prune_session(self, day: int) -> dict[str, Any]: ...


class ScheduleRunner:
    """Runs the garden's timetable (edge.app.schedule) for its service."""

    def __init__(self, garden: Runs) -> None:
        self.garden = garden

    def record_missed(self, now: dt.datetime) -> None:
        """Every past task of the cycle never run (the Pi was off) is recorded as missed."""
        garden = self.garden
        schedule = garden.schedule
        start = schedule.local(0, dt.time(0, 0)) - dt.timedelta(seconds=1)
        for task in schedule.between(start, now):
            if task.kind == "capture" or not schedule.is_late(task, now):
                continue
            if garden.journal_thread.journal.task_status(garden.cycle, task.key) is None:
                self.missed(task, "the service was not running")

    def missed(self, task: Occurrence, reason: str) -> None:
        """Record `task` as missed, with the reason."""
        garden = self.garden
        log.warning("task %s missed: %s", task.key, reason)
        garden.journal_thread.soon(garden.journal_thread.journal.set_task, garden.cycle,
                                   task.key, task.day, task.kind, task.at, "missed", reason)
        garden.report.event("missed", task=task.key, day=task.day, kind=task.kind,
                            reason=reason)

    async def run(self) -> None:
        """The schedule until the cycle is over (cancel to stop)."""
        garden = self.garden
        journal = garden.journal_thread
        schedule = garden.schedule
        cursor = garden.clock.now()
        # tasks of the grace period before the start (a restart after a short outage) run
        # now; a past hourly capture does not (the next one comes within the hour)
        grace = dt.timedelta(minutes=garden.config.schedule.grace_min)
        backlog = [t for t in schedule.between(cursor - grace, cursor)
                   if t.kind != "capture"
                   and await journal.run(journal.journal.task_status, garden.cycle,
                                         t.key) not in ("done", "missed")]
        for task in sorted(backlog):
            await self.run_task(task)
        while True:
            nxt = schedule.next_after(cursor)
            if nxt is None:
                log.info("the cycle is over: no more scheduled tasks")
                garden.report.event("cycle over", day=schedule.day_of(cursor))
                return
            await garden.clock.sleep_until(nxt.at)
            now = garden.clock.now()
            due = schedule.between(cursor, now)
            cursor = now
            captures = [t for t in due if t.kind == "capture"]
            for task in due:
                if task.kind == "capture" and task is not captures[-1]:
                    continue  # only the newest hourly capture of a backlog
                await self.run_task(task)

    async def run_task(self, task: Occurrence) -> None:
        """Run `task` once the service is idle; missed when that comes too late."""
        garden = self.garden
        journal = garden.journal_thread
        status = await journal.run(journal.journal.task_status, garden.cycle, task.key)
        if status in ("done", "missed"):
            return
        while True:
            now = garden.clock.now()
            if garden.schedule.is_late(task, now):
                self.missed(task, f"not run in time (state {garden.machine.state})")
                return
            if garden.machine.state == AppState.IDLE and not garden.busy:
                break
            # busy (a commanded action, paused, e-stopped): wait for the next transition
            # (real seconds, whatever the clock), then look at the time again
            garden.transitioned.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(garden.transitioned.wait(), 1.0)
        await self._set(task, "running")
        actions: dict[str, Callable[[int], Awaitable[Any]]] = {
            "irrigate": garden.irrigate, "capture": garden.capture_action,
            "estimate": garden.estimate, "prune": garden.prune_session}
        try:
            result = await garden.run_action(actions[task.kind](task.day))
        except asyncio.CancelledError:
            if garden.machine.state == AppState.STOPPING:
                raise
            await self._set(task, "failed", garden.why_cancelled())
            return
        except Exception as exc:
            log.exception("task %s failed", task.key)
            garden.report.error("schedule", f"{task.key}: {type(exc).__name__}: {exc}",
                                task.day)
            await self._set(task, "failed", str(exc))
            return
        if task.kind == "estimate":
            ok, reason = result is not None, None if result else \
                garden.report.status.last_error
        else:
            ok, reason = result["ok"], result.get("reason")
        await self._set(task, "done" if ok else "failed", reason)
        if task.kind == "prune" or (task.kind == "estimate"
                                    and not garden.schedule.is_prune_day(task.day)):
            await self.day_summary(task.day)

    async def _set(self, task: Occurrence, status: str, reason: str | None = None) -> None:
        journal = self.garden.journal_thread
        await journal.run(journal.journal.set_task, self.garden.cycle, task.key, task.day,
                          task.kind, task.at, status, reason)

    async def day_summary(self, day: int) -> None:
        """The day's summary event: water, prunes, metrics, the tasks' outcomes."""
        garden = self.garden
        journal = garden.journal_thread
        doses = await journal.run(journal.journal.rows, "doses", garden.cycle, day)
        prunes = await journal.run(journal.journal.rows, "prunes", garden.cycle, day)
        tasks = {r["key"]: r["status"] for r in await journal.run(journal.journal.rows,
                                                                  "tasks", garden.cycle)
                 if r["day"] == day}
        garden.report.event("day summary", day=day,
                            date=garden.schedule.date_of(day).isoformat(),
                            water_ml=sum(r["dose_ml"] for r in doses),
                            prunes=sum(1 for r in prunes if r["outcome"] == "done"),
                            metrics=garden.report.status.last_metrics, tasks=tasks)
