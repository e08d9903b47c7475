"""The garden cycle's timetable: which task falls when, in the garden's time zone.

Day `d` of the cycle is the local date `cycle_start + d` (day 0 is seeding); the cycle runs
days 0..cycle_days. Each day: irrigation at `irrigation_time`, a capture every
`capture_every_min` minutes from local midnight, state estimation at `estimate_time`, and
on prune days (from `prune_first_day` every `prune_every_days`, before `cycle_days`)
pruning at `prune_time`. Times are built in the local zone (a daylight-saving change moves
nothing: 09:00 stays 09:00 local).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Literal

from edge.app.config import GardenConfig, ScheduleConfig
from edge.garden.policy import PruningSchedule

TaskKind = Literal["irrigate", "capture", "estimate", "prune"]
KINDS: tuple[TaskKind, ...] = ("irrigate", "capture", "estimate", "prune")


@dataclass(frozen=True, order=True)
class Occurrence:
    """One scheduled task: when (UTC), which, on which cycle day; `slot` names it in a day."""

    at: dt.datetime
    kind: TaskKind
    day: int
    slot: str

    @property
    def key(self) -> str:
        """Its identity in the journal's task table (`estimate@12`, `capture@12T09:00`)."""
        return f"{self.kind}@{self.day}" + (f"T{self.slot}" if self.kind == "capture" else "")


class GardenSchedule:
    """The timetable of one cycle (see the module docstring)."""

    def __init__(self, garden: GardenConfig, schedule: ScheduleConfig) -> None:
        self.garden = garden
        self.config = schedule
        self.tz = garden.tz
        self.pruning = PruningSchedule(schedule.prune_first_day, schedule.prune_every_days,
                                       garden.cycle_days)

    def day_of(self, when: dt.datetime) -> int:
        """The cycle day of `when` (negative before the start, above cycle_days after it)."""
        return (when.astimezone(self.tz).date() - self.garden.cycle_start).days

    def date_of(self, day: int) -> dt.date:
        """The local date of cycle day `day`."""
        return self.garden.cycle_start + dt.timedelta(days=day)

    def local(self, day: int, at: dt.time) -> dt.datetime:
        """Local time `at` on cycle day `day`, as UTC."""
        local = dt.datetime.combine(self.date_of(day), at, tzinfo=self.tz)
        return local.astimezone(dt.UTC)

    def in_cycle(self, day: int) -> bool:
        """Whether `day` is a day of the cycle."""
        return 0 <= day <= self.garden.cycle_days

    def is_prune_day(self, day: int) -> bool:
        """Whether pruning is scheduled on `day`."""
        return self.pruning.is_prune_day(day)

    def day_tasks(self, day: int) -> list[Occurrence]:
        """Every task of cycle day `day`, in time order (empty outside the cycle)."""
        if not self.in_cycle(day):
            return []
        c = self.config
        tasks = [
            Occurrence(self.local(day, c.irrigation_time), "irrigate", day,
                       c.irrigation_time.strftime("%H:%M")),
            Occurrence(self.local(day, c.estimate_time), "estimate", day,
                       c.estimate_time.strftime("%H:%M")),
        ]
        if self.is_prune_day(day):
            tasks.append(Occurrence(self.local(day, c.prune_time), "prune", day,
                                    c.prune_time.strftime("%H:%M")))
        minute = 0
        while minute < 24 * 60:
            at = dt.time(minute // 60, minute % 60)
            tasks.append(Occurrence(self.local(day, at), "capture", day, at.strftime("%H:%M")))
            minute += c.capture_every_min
        return sorted(tasks)

    def between(self, after: dt.datetime, until: dt.datetime) -> list[Occurrence]:
        """Tasks with `after` < time <= `until`, in time order."""
        first, last = self.day_of(after), self.day_of(until)
        found = []
        for day in range(max(first, 0), min(last, self.garden.cycle_days) + 1):
            found.extend(t for t in self.day_tasks(day) if after < t.at <= until)
        return found

    def next_after(self, when: dt.datetime) -> Occurrence | None:
        """The first task after `when`; None once the cycle is over."""
        day = max(self.day_of(when), 0)
        while day <= self.garden.cycle_days:
            later = [t for t in self.day_tasks(day) if t.at > when]
            if later:
                return later[0]
            day += 1
        return None

    def is_late(self, task: Occurrence, now: dt.datetime) -> bool:
        """Whether `task` is past its grace period at `now` (then it is recorded as missed)."""
        return now - task.at > dt.timedelta(minutes=self.config.grace_min)
