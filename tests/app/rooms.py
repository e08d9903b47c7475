"""The small garden context the room tests share: a real journal, configuration, clock,
reporter and worker, with fakes for the machine and the cameras (see test_rooms)."""

from __future__ import annotations

import asyncio
import datetime as dt
from collections.abc import Awaitable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from drivers.camera import CameraError, Capture
from drivers.tools.errors import ToolError
from drivers.tools.records import IrrigationRecord, PartRecord, PlantDose, PruneRecord, StepRecord
from edge.app.clock import SimClock
from edge.app.config import AppConfig, parse_config
from edge.app.journal import Journal
from edge.app.journal_thread import JournalThread
from edge.app.machine import AppState, Machine
from edge.app.reporting import Reporter
from edge.app.schedule import GardenSchedule
from edge.app.tool_keeper import ToolKeeper
from edge.app.worker import Worker
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set

T = TypeVar("T")
START = dt.datetime(2026, 5, 1, 8, 0, tzinfo=dt.UTC)


class FakeMachinery:
    """The machine: records what it is asked; `fail_on` plants fail their dose."""

    def __init__(self) -> None:
        self.doses: list[tuple[str, float]] = []
        self.cuts: list[tuple[tuple[float, float], tuple[float, float], str]] = []
        self.fail_on: set[str] = set()
        self.mounted: str | None = None
        self.returned: list[str | None] = []

    async def irrigate(self, plants: dict[str, Any], dose_ml: float, *,
                       half: str) -> IrrigationRecord:
        (name, center), = plants.items()
        if name in self.fail_on:
            raise ToolError(f"valve of {name} stuck")
        self.doses.append((name, dose_ml))
        return IrrigationRecord(half, (name,), (PlantDose(name, center, dose_ml, 1.0),),
                                dose_ml, 0.0, "now", 1.0, "done", ())

    async def prune(self, center: Any, point: Any, tool: str, *, half: str) -> PruneRecord:
        self.cuts.append((tuple(center), tuple(point), tool))
        lower = StepRecord("lower", 0.0, 0.1, True)
        return PruneRecord(tool, None, half, tuple(center), tuple(point), (0.0, 0.0), "now",
                           1.0, "done", (lower,), depth_cm=20.0)

    async def travel_over(self, point_cm: Any, *, half: str) -> None:
        return None

    def tool_on_mount(self) -> str | None:
        return self.mounted

    async def return_tool(self) -> PartRecord:
        self.returned.append(self.mounted)
        self.mounted = None
        return PartRecord("rack", "now", 1.0, "done", ())


@dataclass
class Garden:
    """A GardenContext of real parts (config, clock, journal, reporter, worker) and fakes."""

    config: AppConfig
    clock: SimClock
    journal: Journal
    machinery: FakeMachinery = field(default_factory=FakeMachinery)
    machine: Machine = field(default_factory=Machine)
    worker: Worker = field(default_factory=Worker)
    paused: asyncio.Event = field(default_factory=asyncio.Event)
    transitioned: asyncio.Event = field(default_factory=asyncio.Event)
    events: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.cycle = self.config.garden.cycle
        self.schedule = GardenSchedule(self.config.garden, self.config.schedule)
        self.placement = load_placement("paper-16")
        self.params = load_parameter_set("calibrated")
        self.journal_thread = JournalThread(self.journal)
        self.report = Reporter(self.clock, self.cycle, self.journal_thread, lambda: None)
        self.report.add_listener(self.events.append)
        self.tool_keeper = ToolKeeper(self)
        self.machine.to(AppState.IDLE, "test")
        self.paused.set()

    async def checkpoint(self) -> None:
        await self.paused.wait()

    async def tool_step(self, coro: Awaitable[T]) -> T:
        return await coro

    def why_cancelled(self) -> str:
        return "cancelled"

    def types(self) -> list[str]:
        return [e["type"] for e in self.events]



class FakeCamera:
    def __init__(self, image: np.ndarray | None) -> None:
        self.image = image
        self.shots = 0

    async def capture(self) -> Capture:
        self.shots += 1
        if self.image is None:
            raise CameraError("the camera is off")
        return Capture(self.image, START, "fake", b"png", ".png")

    def close(self) -> None:
        return None


def make_garden(tmp_path: Path) -> Garden:
    """A Garden on paper-16, MQTT off, data under `tmp_path`."""
    config = parse_config({"garden": {"cycle_start": dt.date(2026, 5, 1), "timezone": "UTC",
                                      "placement": "paper-16"},
                           "mqtt": {"enabled": False},
                           "service": {"data_dir": str(tmp_path)}}, "test", env={})
    return Garden(config, SimClock(START, 0.0), Journal(tmp_path / "journal.sqlite"))
