"""The cycle's timetable in the garden's zone, and the clocks."""

from __future__ import annotations

import asyncio
import datetime as dt
import zoneinfo

import pytest

from edge.app.clock import SimClock, WallClock
from edge.app.config import GardenConfig, ScheduleConfig
from edge.app.schedule import GardenSchedule

BERLIN = zoneinfo.ZoneInfo("Europe/Berlin")


def schedule(**garden: object) -> GardenSchedule:
    config = GardenConfig.model_validate({"cycle_start": "2026-03-01",
                                          "timezone": "Europe/Berlin", **garden})
    return GardenSchedule(config, ScheduleConfig())


def test_a_day_of_tasks_in_local_time() -> None:
    s = schedule()
    tasks = s.day_tasks(30)
    kinds = [t.kind for t in tasks if t.kind != "capture"]
    assert kinds == ["irrigate", "estimate", "prune"]
    assert len([t for t in tasks if t.kind == "capture"]) == 24
    irrigate = next(t for t in tasks if t.kind == "irrigate")
    assert irrigate.at.astimezone(BERLIN).time() == dt.time(9, 0)
    assert irrigate.key == "irrigate@30"
    assert next(t for t in tasks if t.kind == "capture").key == "capture@30T00:00"
    assert tasks == sorted(tasks)


def test_daylight_saving_keeps_local_times() -> None:
    s = schedule()
    # 2026-03-29: Berlin goes from UTC+1 to UTC+2
    before = next(t for t in s.day_tasks(27) if t.kind == "irrigate")
    after = next(t for t in s.day_tasks(28) if t.kind == "irrigate")
    assert before.at.hour == 8 and after.at.hour == 7  # UTC
    assert {t.at.astimezone(BERLIN).hour for t in (before, after)} == {9}


def test_prune_days_and_cycle_bounds() -> None:
    s = schedule()
    prune_days = [d for d in range(0, 70) if any(t.kind == "prune" for t in s.day_tasks(d))]
    assert prune_days == [30, 35, 40, 45, 50, 55]
    assert s.day_tasks(-1) == [] and s.day_tasks(61) == []
    last = s.local(60, dt.time(23, 59))
    assert s.next_after(last) is None


def test_between_and_next_after() -> None:
    s = schedule()
    start = s.local(5, dt.time(8, 30))
    nxt = s.next_after(start)
    assert nxt is not None and nxt.kind == "capture" and nxt.slot == "09:00"
    found = s.between(start, s.local(5, dt.time(9, 0)))
    assert [t.kind for t in found] == ["capture", "irrigate"]
    assert s.is_late(found[1], found[1].at + dt.timedelta(minutes=121))
    assert not s.is_late(found[1], found[1].at + dt.timedelta(minutes=119))


async def test_sim_clock_sleepers_wake_on_a_jump() -> None:
    start = dt.datetime(2026, 5, 1, 8, 0, tzinfo=dt.UTC)
    clock = SimClock(start, rate=0.0)
    woke = asyncio.Event()

    async def sleeper() -> None:
        await clock.sleep_until(start + dt.timedelta(hours=1))
        woke.set()

    task = asyncio.create_task(sleeper())
    await asyncio.sleep(0.01)
    clock.advance(1800)
    await asyncio.sleep(0.01)
    assert not woke.is_set()
    clock.jump_to(start + dt.timedelta(hours=2))
    await asyncio.wait_for(task, 2)
    assert clock.now() >= start + dt.timedelta(hours=2)
    with pytest.raises(ValueError, match="never goes back"):
        clock.jump_to(start)


async def test_fast_sim_clock_and_wall_clock() -> None:
    start = dt.datetime(2026, 5, 1, 8, 0, tzinfo=dt.UTC)
    clock = SimClock(start, rate=36_000.0)  # ten simulated hours per real second
    await clock.sleep_until(start + dt.timedelta(minutes=30))
    assert clock.now() >= start + dt.timedelta(minutes=30)
    wall = WallClock()
    assert wall.now().tzinfo is not None
    await wall.sleep_until(wall.now() - dt.timedelta(seconds=1))  # past: returns at once
    with pytest.raises(ValueError, match="naive"):
        await wall.sleep_until(dt.datetime(2026, 1, 1))


async def test_auto_advance_jumps_to_each_wake_up() -> None:
    start = dt.datetime(2026, 5, 1, 8, 0, tzinfo=dt.UTC)
    clock = SimClock(start, rate=0.0, auto_advance=True)
    await asyncio.wait_for(clock.sleep_until(start + dt.timedelta(days=3)), 1.0)
    assert clock.now() == start + dt.timedelta(days=3)
    with pytest.raises(ValueError, match="rate 0"):
        SimClock(start, rate=2.0, auto_advance=True)
