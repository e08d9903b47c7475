"""The digital-twin demo: two identical bed halves from the paper's seed placement, one left
to grow and one pruned, each run by the real application (state machine, schedule,
journal) against the firmware emulator on a pty, gpiozero's mock pins, the twin cameras
and a `GardenWorld` that the tools water and cut through the wire.

Each half has its own simulated clock that jumps from task to task, so a 60-day cycle
takes as long as its actions: daily irrigation, one capture and state estimation a day
(ONNX segmentation with the location prior, bounding-disk tracking), and from the first
prune day a prune session every few days (policy, prune points from the heatmap model,
visual servoing, depth, cut, before / after check). The world's truth is recorded beside
the pipeline's estimates; `edge.app.demo_report` writes the report.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edge.app.app import GardenApp
from edge.app.clock import SimClock
from edge.app.config import AppConfig, parse_config
from edge.app.service import build_app
from edge.errors import UserError
from edge.perception.model_card import MODELS_DIR

log = logging.getLogger(__name__)
CYCLE_START = dt.date(2026, 5, 1)
HALVES = (("unpruned", "left", "none"), ("pruned", "right", "analytic"))
STALL_S = 300.0  # no half finished a day for this long (real time): give up


@dataclass(frozen=True)
class DemoOptions:
    """What the demo runs: days `start_day`..`days` of the cycle, the tool, and where the
    report goes. `time_scale` speeds up the emulated firmware (moves, waits)."""

    days: int = 60
    start_day: int = 1
    tool: str = "rotary"
    out: Path = Path("out/demo")
    first_prune_day: int = 30
    prune_every_days: int = 5
    servo: bool = True
    segmentation: str = "onnx"
    prune_points: str = "model"
    time_scale: float = 2000.0
    twin_px_per_cm: float = 5.8
    seed: int = 1
    tracker: str = "kmeans"
    cuts_per_plant: str = "one"  # garden.cuts_per_plant of the pruned half
    over_representation: str = "canopy"  # garden.over_representation of the pruned half
    # the chosen tool's cut in the world (None: TwinConfig's defaults)
    reach_cm: float | None = None
    take_probability: float | None = None
    recovery_days: int | None = None

    def __post_init__(self) -> None:
        if self.tool not in ("rotary", "shears"):
            raise UserError(f"--tool must be rotary or shears, got {self.tool!r}")
        if not 1 <= self.start_day <= self.days <= 120:
            raise UserError(f"need 1 <= start day ({self.start_day}) <= days ({self.days})"
                            " <= 120")
        if self.segmentation not in ("onnx", "twin-truth"):
            raise UserError("segmentation must be onnx or twin-truth")
        if self.cuts_per_plant not in ("one", "per-window"):
            raise UserError(f"--cuts-per-plant must be one or per-window,"
                            f" got {self.cuts_per_plant!r}")
        if self.over_representation not in ("canopy", "normalised"):
            raise UserError(f"--over-representation must be canopy or normalised,"
                            f" got {self.over_representation!r}")
        if self.tracker not in ("bfs", "kmeans", "mixed"):
            raise UserError(f"--tracker must be bfs, kmeans or mixed, got {self.tracker!r}")


@dataclass
class HalfRun:
    """One half's app while it runs, and what it published."""

    name: str
    half: str
    policy: str
    app: GardenApp
    events: list[dict[str, Any]] = field(default_factory=list)
    done_day: int = 0  # the last day whose state was estimated

    def record(self, event: dict[str, Any]) -> None:
        """The app's event listener: keep every event, follow the estimated days."""
        self.events.append(event)
        if event["type"] == "state estimated":
            self.done_day = max(self.done_day, int(event["day"]))


@dataclass
class DemoRun:
    """Both halves after the run (apps stopped, journals still open), and the wall time."""

    options: DemoOptions
    halves: list[HalfRun]
    seconds: float


def half_config(options: DemoOptions, name: str, half: str, policy: str) -> AppConfig:
    """The application configuration of one demo half."""
    doc: dict[str, Any] = {
        "garden": {"id": f"demo-{name}", "cycle": options.seed, "cycle_start": CYCLE_START,
                   # a short demo before the first prune day still has a valid schedule
                   "cycle_days": max(options.days, options.first_prune_day + 1),
                   "timezone": "UTC", "placement": "paper-20",
                   "half": half, "tool": options.tool, "policy": policy,
                   "cuts_per_plant": options.cuts_per_plant,
                   "over_representation": options.over_representation,
                   "parameters": "calibrated"},
        "schedule": {"capture_every_min": 1440, "prune_first_day": options.first_prune_day,
                     "prune_every_days": options.prune_every_days,
                     "irrigation_time": dt.time(9, 0), "estimate_time": dt.time(19, 0),
                     "prune_time": dt.time(19, 30)},
        "mqtt": {"enabled": False},
        "hardware": {"farmbot": "emulator", "gpio": "mock", "time_scale": options.time_scale},
        "camera": {"source": "twin", "twin_px_per_cm": options.twin_px_per_cm,
                   "px_per_cm": options.twin_px_per_cm},
        "perception": {"segmentation": options.segmentation,
                       "model": str(MODELS_DIR / "segmentation.onnx"), "tracker": options.tracker,
                       "prune_points": options.prune_points,
                       "prune_point_model": str(MODELS_DIR / "prunepoints.onnx"),
                       "servo": options.servo, "onboard_camera": "twin",
                       "servo_failure": "skip", "verify_cuts": options.servo},
        "service": {"data_dir": str((options.out / name).resolve()), "loop_tick_s": 0.5,
                    "worker_stuck_s": 600.0},
        "twin": {k: v for k, v in (
            (f"{options.tool}_reach_cm", options.reach_cm),
            (f"{options.tool}_take_probability", options.take_probability),
            (f"{options.tool}_recovery_days", options.recovery_days)) if v is not None},
        # the motor's pin guard counts firmware seconds, which the emulator's time scale
        # makes of the host's milliseconds: at 60 s (30 ms of real time at 2000x) a slow
        # moment of the host stopped the blade mid-approach in some runs and not others
        "tools": {"depth": {"samples": 1}, "shears": {"settle_s": 0.1},
                  "rotary": {"motor_max_on_s": 600.0}},
    }
    return parse_config(doc, f"demo {name}", env={})


def _start_time(options: DemoOptions) -> dt.datetime:
    day0 = dt.datetime.combine(CYCLE_START, dt.time(0, 0), tzinfo=dt.UTC)
    return day0 + dt.timedelta(days=options.start_day, minutes=1)


def _grown_by_protocol(app: GardenApp, start_day: int) -> None:
    """Journal the tasks due before the demo's start day as skipped: the demo grows the
    garden by the protocol up to that day, so they were never the service's to run (else
    its start records them as missed)."""
    schedule, journal = app.schedule, app.journal
    first = schedule.local(0, dt.time(0, 0)) - dt.timedelta(seconds=1)
    for task in schedule.between(first, app.clock.now()):
        if task.day < start_day and journal.task_status(app.cycle, task.key) is None:
            journal.set_task(app.cycle, task.key, task.day, task.kind, task.at, "skipped",
                             "grown by the protocol before the demo's start day")


async def run_demo(options: DemoOptions,
                   progress: Callable[[list[HalfRun]], None] | None = None) -> DemoRun:
    """Run both halves to the end of day `options.days`; the stopped runs."""
    options.out.mkdir(parents=True, exist_ok=True)
    configs = [half_config(options, name, half, policy) for name, half, policy in HALVES]
    for config in configs:
        # a fresh cycle each run: the twin's journal and its archived renders go together
        # (an empty journal beside an earlier run's images is refused as a lost journal)
        journal = config.journal_path
        for stale in (journal, journal.with_suffix(".sqlite-wal"),
                      journal.with_suffix(".sqlite-shm")):
            stale.unlink(missing_ok=True)
        shutil.rmtree(config.data_path(config.camera.archive_dir), ignore_errors=True)
    started = time.perf_counter()
    runs: list[HalfRun] = []
    try:
        for (name, half, policy), config in zip(HALVES, configs, strict=True):
            clock = SimClock(_start_time(options), 0.0, auto_advance=True)
            app = await build_app(config, clock=clock)
            run = HalfRun(name, half, policy, app)
            app.add_event_listener(run.record)
            runs.append(run)
        for run in runs:
            _grown_by_protocol(run.app, options.start_day)
            await run.app.start()
        end = dt.datetime.combine(CYCLE_START, dt.time(0, 0), tzinfo=dt.UTC) + \
            dt.timedelta(days=options.days + 1)
        shown, moved_at = -1, time.monotonic()
        while True:
            for run in runs:
                if run.app.machine.state in ("fault", "e-stopped"):
                    raise RuntimeError(f"demo half {run.name}: {run.app.machine.state}: "
                                       f"{run.app.status.last_error}")
            day = min(r.done_day for r in runs)
            if day != shown:
                if progress is not None:
                    progress(runs)
                shown, moved_at = day, time.monotonic()
            elif time.monotonic() - moved_at > STALL_S:
                raise RuntimeError(f"demo stalled at day {day} for {STALL_S:.0f} s: "
                                   + "; ".join(f"{r.name} {r.app.machine.state}"
                                               f" ({r.app.status.last_error})" for r in runs))
            finished = all(r.app.clock.now() >= end or
                           (r.done_day >= options.days and not r.app.busy) for r in runs)
            if finished:
                break
            await asyncio.sleep(0.05)
    finally:
        for run in runs:
            await run.app.stop("demo over")
    return DemoRun(options, runs, time.perf_counter() - started)
