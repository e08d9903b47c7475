"""Clocks for the schedule: the wall clock, and a simulated one that runs faster.

Both give aware datetimes (UTC) and `sleep_until(when)`; the schedule converts to the
garden's zone itself. `SimClock(start, rate=3600)` runs one simulated hour per real second;
`jump_to(when)` moves it forward at once (sleepers whose time has come wake up), which is
how the digital-twin demo skips the quiet hours of a day and how tests reach 19:00 now.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import time
from typing import Protocol


class Clock(Protocol):
    """What the application asks of a clock."""

    def now(self) -> dt.datetime:
        """The current time, aware (UTC)."""
        ...

    async def sleep_until(self, when: dt.datetime) -> None:
        """Return at `when` (at once if it has passed), or earlier if the clock jumps past it."""
        ...


def _aware(when: dt.datetime) -> dt.datetime:
    if when.tzinfo is None:
        raise ValueError(f"naive datetime {when}: give a time zone")
    return when.astimezone(dt.UTC)


class WallClock:
    """The system's clock. Sleeps wake at least every `max_sleep_s` seconds, so a changed
    system time (NTP after a boot without network) is noticed."""

    def __init__(self, max_sleep_s: float = 30.0) -> None:
        self.max_sleep_s = max_sleep_s

    def now(self) -> dt.datetime:
        """UTC now."""
        return dt.datetime.now(dt.UTC)

    async def sleep_until(self, when: dt.datetime) -> None:
        """Sleep until `when` (re-checking the clock every max_sleep_s)."""
        when = _aware(when)
        while True:
            left_s = (when - self.now()).total_seconds()
            if left_s <= 0:
                return
            await asyncio.sleep(min(left_s, self.max_sleep_s))


class SimClock:
    """A simulated clock: `rate` simulated seconds per real second from `start`.

    `rate=0` stops it: time then moves only with `advance()` / `jump_to()`.
    `auto_advance=True` (with rate 0) jumps to the time a sleeper waits for as soon as it
    sleeps: time stands still while an action runs and skips the idle hours, so a 60-day
    cycle takes only as long as its actions (the digital-twin demo).
    """

    def __init__(self, start: dt.datetime, rate: float = 1.0, *,
                 auto_advance: bool = False) -> None:
        if rate < 0:
            raise ValueError("rate must be >= 0")
        if auto_advance and rate != 0:
            raise ValueError("auto_advance needs rate 0")
        self.auto_advance = auto_advance
        self._base = _aware(start)
        self._t0 = time.monotonic()
        self.rate = rate
        self._waiters: set[asyncio.Event] = set()

    def now(self) -> dt.datetime:
        """The simulated time, UTC."""
        return self._base + dt.timedelta(seconds=(time.monotonic() - self._t0) * self.rate)

    def jump_to(self, when: dt.datetime) -> None:
        """Set the clock to `when` (never backwards) and wake every sleeper to re-check."""
        when = _aware(when)
        if when < self.now():
            raise ValueError(f"the clock never goes back ({when} < {self.now()})")
        self._base, self._t0 = when, time.monotonic()
        for event in list(self._waiters):
            event.set()

    def advance(self, seconds: float) -> None:
        """Move the clock `seconds` forward."""
        self.jump_to(self.now() + dt.timedelta(seconds=seconds))

    async def sleep_until(self, when: dt.datetime) -> None:
        """Wait for simulated time `when`, or a jump past it."""
        when = _aware(when)
        if self.auto_advance and when > self.now():
            self.jump_to(when)
        event = asyncio.Event()
        self._waiters.add(event)
        try:
            while True:
                left_s = (when - self.now()).total_seconds()
                if left_s <= 0:
                    return
                event.clear()
                real_s = left_s / self.rate if self.rate > 0 else None
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(event.wait(), real_s)
        finally:
            self._waiters.discard(event)

